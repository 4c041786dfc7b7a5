# layered over: bench.yaml
# Overlay for a real bench: a CiA 402 drive on a SocketCAN interface, instead of the emulated one,
# layered over the bench profile (1 kHz, the levers), which is layered over the main file. The
# tools follow the line above; a ROS install gives the nodes the whole chain, in this order:
#   ros2 run backlash_control testbench_container --ros-args --params-file config/testbench.yaml \
#     --params-file config/bench.yaml --params-file config/socketcan.yaml
# Bring the interface up first (as root):  ip link set can0 up type can bitrate 1000000
# Then set eds_file to your drive's EDS and node_id to its CANopen node id; the bridge reads the
# drive's PDO mapping from the drive itself (docs/bench.md lists the objects it must carry).
plant:
  ros__parameters:
    backend: cia402
    can:
      interface: socketcan
      channel: can0
      bitrate: 1000000              # bit/s, as the interface was brought up
      node_id: 1                    # the drive's CANopen node id
      eds_file: ''                  # path to the drive's EDS; '' = the built-in dictionary
      emulate_drive: false          # a real drive on the bus: no emulation
      lockstep: false               # the wall clock: one SYNC per period
