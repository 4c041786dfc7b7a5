# layered over: testbench.yaml
# The bench profile: what a wall-clock bench holds, layered over the main file (its model, its
# controllers), which keeps the 10 kHz of the simulation. The tools read the line above and layer
# this file over testbench.yaml themselves:
#   backlash-testbench run --params config/bench.yaml --scenario fig16 --composed
#   backlash-testbench bench up --params config/bench.yaml
# A ROS install gives the nodes both files, the main one first (a later file overrides):
#   ros2 run backlash_control testbench_container --ros-args \
#     --params-file config/testbench.yaml --params-file config/bench.yaml
# config/socketcan.yaml layers over this one for a real CiA 402 drive on can0.
#
# 1 kHz: what rclpy holds here in the layout that owns the period (docs/performance.md); a CiA 402
# drive on a 1 Mbit/s bus carries the loop's frames at about half the bus (docs/bench.md). The
# observer bandwidth is left out, so it is derived from the period: min(8000, 0.6 pi/Tc) = 1885
# rad/s. The design is checked with the drive's delay of one period (the sampled loop at
# ~/start; `backlash-testbench design --params config/bench.yaml` checks it with that delay).
/**:
  ros__parameters:
    control_period: 1.0e-3          # s, Tc (1 kHz)

plant:
  ros__parameters:
    backend: sim_realtime           # the simulated bench on the wall clock; cia402: a drive
    rt_priority: 50                 # SCHED_FIFO for the bridge's loop (needs CAP_SYS_NICE)
    loop_cpu: 1                     # the bridge's loop on CPU 1 alone, the rest elsewhere
    preflight_s: 1.0                # s, the chain timed at zero torque before step 0
