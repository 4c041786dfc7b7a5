"""A parameter flood on a running testbench: get, set and describe a block's parameter in a loop
from another process, each call as soon as the one before has been answered — what a dashboard
polling every parameter, or a script retuning in a loop, does to the loop. ``make faults`` runs a
wall-clock run with and without it and compares the loop's age-1 fractions.

    python bench/flood.py [--node NODE] [--param NAME] [--values A B] [--seconds S]

Prints ``flood: started`` once the node's services answer, and at the end ``flood: N rounds in
S s`` (one round: one get, one set, one describe).
"""
import argparse
import time

import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

#: How long one call may wait for its answer (s) before the flood gives up.
ANSWER_S = 10.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--node', default='gear_torque_compensator')
    ap.add_argument('--param', default='Kpf')
    ap.add_argument('--values', nargs=2, type=float, default=(0.6, 0.61),
                    help='set in turn (both must keep the loop stable)')
    ap.add_argument('--seconds', type=float, default=10.0)
    args = ap.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node('parameter_flood')
    client = AsyncParameterClient(node, args.node)

    def answered(future):
        rclpy.spin_until_future_complete(node, future, timeout_sec=ANSWER_S)
        if not future.done():
            raise SystemExit(f'flood: {args.node} did not answer within {ANSWER_S:g} s')
        return future.result()

    if not client.wait_for_services(timeout_sec=60.0):
        raise SystemExit(f'flood: no parameter services of {args.node} within 60 s')
    print('flood: started', flush=True)
    rounds, end = 0, time.monotonic() + args.seconds
    t0 = time.monotonic()
    while time.monotonic() < end:
        answered(client.get_parameters([args.param]))
        value = args.values[rounds % 2]
        answered(client.set_parameters([Parameter(args.param, value=value)]))
        answered(client.describe_parameters([args.param]))
        rounds += 1
    print(f'flood: {rounds} rounds in {time.monotonic() - t0:.1f} s', flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
