"""The parameter layer: the specs of every node's parameters, ROS 2 parameter files read offline,
validated configurations, the paper's five experiments as configurations, and the core blocks built
from parameters (:mod:`~backlash_control.params.wiring`).

Depends on the core only; never imports rclpy.
"""
from ..core.model import PlantModel
from .config import TestbenchConfig
from .files import (
                    default_params_file,
                    load_config,
                    node_values,
                    params_yaml,
                    parse_params_text,
                    parse_setting,
                    read_params_file,
                    write_params_file,
)
from .specs import (
                    COMPENSATOR,
                    CONTROLLER,
                    NODE_SPECS,
                    NODES,
                    OBSERVER,
                    PLANT,
                    ParamSpec,
                    validate_node,
)

__all__ = ['PlantModel', 'TestbenchConfig', 'default_params_file', 'load_config', 'node_values',
           'params_yaml', 'parse_params_text', 'parse_setting', 'read_params_file',
           'write_params_file', 'COMPENSATOR', 'CONTROLLER', 'NODE_SPECS', 'NODES', 'OBSERVER',
           'PLANT', 'ParamSpec', 'validate_node']
