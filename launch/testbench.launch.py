"""ros2 launch backlash_control testbench.launch.py [params_file:=FILE] [scenario:=fig16]
[backend:=sim|sim_realtime|cia402] [use_sim_time:=true] [namespace:=NS] [autostart:=false]
[composed:=true]

The four nodes of the testbench (the node table the ``run`` launcher uses), each with the package's
parameter file and the arguments' overrides (backlash_control.ros.launch_plan); with composed, the
four in one process (testbench_container), whose bridge loop owns the period on the wall clock.
With autostart (default) the plant starts the run once every node is matched; else call
``ros2 service call /plant/start std_srvs/srv/Trigger``. This starts the bench only: recording is
``ros2 bag record -a -s mcap`` beside it, or ``backlash-testbench run`` (which also checks the run).
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from backlash_control.ros.launch_plan import LAUNCH_ARGUMENTS, launch_plan


def _nodes(context):
    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in LAUNCH_ARGUMENTS}
    return [Node(package='backlash_control', executable=n.executable, namespace=n.namespace,
                 parameters=n.parameters, output='screen', **({'name': n.name} if n.name else {}))
            for n in launch_plan(**values)]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in LAUNCH_ARGUMENTS]
        + [OpaqueFunction(function=_nodes)])
