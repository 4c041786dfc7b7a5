"""ros2 launch backlash_control testbench.launch.py [params_file:=FILE] [scenario:=fig16]
[backend:=sim|sim_realtime|cia402] [use_sim_time:=true] [namespace:=NS] [autostart:=false]
[composed:=true]

The four nodes of the testbench (the node table the ``run`` launcher uses), each with the package's
parameter file and the arguments' overrides (backlash_control.ros.launch_plan); with composed, the
four in one process (testbench_container), whose bridge loop owns the period on the wall clock.
The bridge is a lifecycle node: the launch file configures it and, once it is inactive, activates
it (a composed bridge brings itself up). With autostart (default) the plant starts the run once it
is active and every node is matched; else call
``ros2 service call /plant/start std_srvs/srv/Trigger``. This starts the bench only: recording is
``ros2 bag record -a -s mcap`` beside it, or ``backlash-testbench run`` (which also checks the
run).
"""
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

from backlash_control.ros.launch_plan import LAUNCH_ARGUMENTS, launch_plan
from launch import LaunchDescription


def _managed(n):
    """A lifecycle node, configured at once and activated once it is inactive."""
    node = LifecycleNode(package='backlash_control', executable=n.executable, name=n.name,
                         namespace=n.namespace, parameters=n.parameters, output='screen')

    def change(transition):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                           transition_id=transition))
    activate = RegisterEventHandler(OnStateTransition(
        target_lifecycle_node=node, goal_state='inactive',
        entities=[change(Transition.TRANSITION_ACTIVATE)]))
    return [node, activate, change(Transition.TRANSITION_CONFIGURE)]


def _nodes(context):
    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in LAUNCH_ARGUMENTS}
    actions = []
    for n in launch_plan(**values):
        if n.managed:
            actions += _managed(n)
        else:
            actions.append(Node(package='backlash_control', executable=n.executable,
                                namespace=n.namespace, parameters=n.parameters, output='screen',
                                **({'name': n.name} if n.name else {})))
    return actions


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in LAUNCH_ARGUMENTS]
        + [OpaqueFunction(function=_nodes)])
