"""A wall-clock chain made slow on purpose (run as a process by test_wall_clock.py).

The four node classes of the product composed in this process, as ``run --composed`` does, on the
simulated wall-clock bench (``sim_realtime``); the compensator sleeps ``SLEEP_PERIODS`` control
periods in every update, so the chain answers at most one sample in that many. Prints, as JSON,
the command age of every period the bridge applied a command in and each block's counts.

    python slow_chain.py PARAMS_FILE SLEEP_PERIODS

SLEEP_PERIODS ``hold-gil``: instead, the compensator's 300th update calls C's ``sleep(30)``
through ``ctypes.PyDLL``, which keeps the GIL (as a native deadlock would): every Python thread
of the process stops.
"""
import ctypes
import json
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from std_srvs.srv import Trigger

from backlash_control.ros.compensator_node import GearTorqueCompensatorNode
from backlash_control.ros.controller_node import SpeedControllerNode
from backlash_control.ros.dds import apply_dds_environment
from backlash_control.ros.executable import make_executor
from backlash_control.ros.observer_node import GearTorqueObserverNode
from plant_node.node import PlantNode


def main(params_file: str, sleep_periods: int | str) -> dict:
    class SlowCompensator(GearTorqueCompensatorNode):
        updates = 0

        def on_step(self, stamp, reference, estimate):
            if sleep_periods == 'hold-gil':
                self.updates += 1
                if self.updates == 300:
                    ctypes.PyDLL(None).sleep(30)
            else:
                time.sleep(int(sleep_periods) * self.params['control_period'])
            super().on_step(stamp, reference, estimate)

    apply_dds_environment()
    rclpy.init(args=['slow_chain', '--ros-args', '--params-file', params_file])
    nodes = [PlantNode(), GearTorqueObserverNode(), SpeedControllerNode(), SlowCompensator()]
    plant, *blocks = nodes
    executor = make_executor()
    for n in nodes:
        executor.add_node(n)
    try:
        end = time.monotonic() + 30.0       # the loop's publishers matched their readers
        while time.monotonic() < end and not (
                plant.pub_js.get_subscription_count() >= 2
                and plant.pub_ref.get_subscription_count() >= 1
                and all(b.pub.get_subscription_count() >= 1 for b in blocks)
                and plant.loop_view.complete):       # the start's stability check can be made
            executor.spin_once(timeout_sec=0.05)
        plant.on_start(Trigger.Request(), Trigger.Response())
        while plant.state == 'running':
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    ages = plant._command_age.ages
    out = {'steps': plant.step, 'fault': plant.safety.fault, 'ages': ages,
           'blocks': {b.get_name(): {'outputs': b.counts['outputs'],
                                     'skipped_samples': b.counts['skipped_samples'],
                                     'unpaired_dropped': getattr(getattr(b, 'pairing', None),
                                                                 'mismatches', 0)}
                      for b in blocks}}
    executor.shutdown()
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()
    return out


if __name__ == '__main__':
    print(json.dumps(main(sys.argv[1], sys.argv[2])))
