# The testbench: Table 1 of Odai & Hori (2000) as reconstructed in docs/method.md, and the
# controller settings. ROS 2 parameter-file form: every node is started with
#   --ros-args --params-file config/testbench.yaml
# and the offline tools (`backlash-testbench design|simulate|reproduce`) read the same file.
# `/**` holds what every node shares: the nominal plant model and the control period. A node's own
# section may override any of it (for example give `plant` a different J_gear to simulate a
# mismatch between the bench and the design model).
#
# Every parameter the nodes declare is here, or named in a comment (`# name:`) that says why it is
# left at its default. Each node's section has two groups: "read-only" (read once, at start) and
# "live" (`backlash-testbench param set` / `ros2 param set` change them while the nodes run).
# As shipped, the file runs a stable loop: Kpf is left out, so the compensator starts at Kpf*
# computed from the model (the Fig. 16 configuration). A loop that would start unstable is refused
# unless plant.allow_unstable_start says it is meant (the Figs. 14 and 15 scenarios set it).
# SI units throughout: kg*m^2, N*m/rad, N*m*s/rad, rad, rad/s, N*m, s.
/**:
  ros__parameters:
    # read-only
    control_period: 1.0e-4          # s, Tc (10 kHz)
    model:
      J_motor: 2.5e-3               # kg*m^2, motor + motor-side gear (Jm)
      J_gear: 1.516e-3              # kg*m^2, load-side gear (Jg)
      J_load: 2.921e-3              # kg*m^2, load (Jl)
      K_shaft: 39.21                # N*m/rad, shaft stiffness (Ks)
      c_shaft: 0.0                  # N*m*s/rad, shaft damping (cs)
      K_gear: 2000.0                # N*m/rad, mesh stiffness in contact (Kg)
      c_gear: 0.0515                # N*m*s/rad, mesh contact damping (cg)
      B_motor: 0.0                  # N*m*s/rad, motor viscous friction (Bm)
      B_load: 0.0                   # N*m*s/rad, load viscous friction (Bl)
      backlash: 0.017453292519943295  # rad, total dead-zone width (1 deg); simulation only
      torque_limit: 10.0            # N*m, the drive's torque limit |Tm| (the bridge clips to it)
    input_bound:
      speed: 1.0e4                  # rad/s, a larger |speed| input is rejected like NaN
      torque: 1.0e4                 # N*m, a larger |torque| input is rejected like NaN
    diagnostics_period: 1.0         # s, each node's /diagnostics status
    # cpu_affinity: left out (any CPU); e.g. [1] in one node's section pins its process
    # wall_clock: left out: the blocks follow the plant's backend (stated, it must agree)

plant:
  ros__parameters:
    # read-only
    backend: sim                    # sim: lockstep simulation; sim_realtime; cia402
    initial_state: active           # lifecycle state once up (unconfigured, inactive, active)
    autostart: false                # true: start the run once every loop topic is matched
    allow_unstable_start: false     # true: start even if the sampled loop is unstable
    speed_limit: 1000.0             # rad/s, a faster joint trips the bridge's fault
    watchdog_periods: 10            # wall-clock backends: no fresh command for this long -> fault
    first_command_timeout: 5.0      # s; wall-clock backends: no command at all after the start -> fault
    freeze_timeout_s: 5.0           # s; wall-clock: the whole process stopped -> tracebacks, exit
    preflight_s: 0.0                # s; wall-clock: zero-torque loop timed before step 0 (run: 1 s)
    preflight_strict: false         # true: a preflight below 99 % at age 1 refuses the run
    rt_priority: 0                  # wall-clock backends: SCHED_FIFO priority of the bridge (0: off)
    loop_cpu: -1                    # wall-clock backends: a CPU for the bridge's loop alone (-1: any)
    command_token: ''               # the run's: the loop's seals are keyed by it and the host's
                                    # key; '' for nodes started by hand, one per run by the launcher
    # hold_steps: left out (none); the launcher sets it for scheduled retunes
    can:                            # backend cia402 (CANopen CiA 402, cyclic synchronous torque)
      interface: virtual            # python-can interface: socketcan on a bench
      channel: backlash_vcan        # can0 ...
      bitrate: 1000000              # bit/s
      node_id: 1
      eds_file: ''                  # the drive's EDS; '' = the built-in emulated drive
      emulate_drive: true           # run the emulated drive on the same bus (no hardware)
      lockstep: false               # true: one SYNC per command, no wall clock (deterministic)
      pdo_codec: struct             # per-period PDO frames by struct codecs (canopen: its own path)
    substeps: 10                    # RK4 substeps per control period (the mesh is stiff)
    rigid_gear: false               # true: two-inertia plant without backlash (Fig. 13)
    command_delay_periods: 0        # lockstep: 1 = apply the command of sample k from k + 1, as a
                                    # drive does (the twin of a wall-clock bench)
    # A real bench's imperfections, all off here (the ideal bench); `reproduce --sensitivity` runs
    # a typical industrial one. Simulation backends only (the emulated CiA 402 drive is ideal).
    friction:
      coulomb_motor: 0.0            # N*m, Coulomb friction on the motor
      coulomb_load: 0.0             # N*m, on the load
      stribeck_ratio: 1.0           # breakaway / Coulomb (1: no Stribeck rise)
      stribeck_speed: 0.1           # rad/s, the rise halves at this speed
      smoothing_speed: 0.01         # rad/s, regularised sign() near zero speed
    current_loop_bandwidth: 0.0     # rad/s, first-order lag command -> motor torque (0: none)
    sensor:
      encoder_counts_motor: 0       # counts/rev (0: exact); speed = count difference / Tc
      encoder_counts_load: 0        # counts/rev
      speed_noise: 0.0              # rad/s, std of white noise on each measured speed
      noise_seed: 0
    drive:                          # a digital drive's resolution (0: exact); a CiA 402 run's
      torque_steps: 0               # twin has 1000 (torque in per mille of the limit) and
      counts_per_rev: 0             # 2^20 counts/rev (angles and speeds)
    # live (before ~/start only: a run under way keeps its scenario)
    scenario:
      speed_reference: 20.0         # rad/s, step height
      reference_time: 0.0           # s, step time
      disturbance_torque: 1.0       # N*m, load disturbance step
      disturbance_time: 0.15        # s
      duration: 0.3                 # s
      excitation:                   # identification experiments (backlash-testbench excite)
        kind: none                  # none, chirp, prbs (torque added to the command), reversal
        start: 0.0                  # s, when it begins (after the bias and preload settle)
        torque_amplitude: 0.0       # N*m, chirp/prbs
        frequency_low: 1.0          # Hz, chirp/prbs band
        frequency_high: 500.0       # Hz
        speed_amplitude: 0.0        # rad/s, reversal: triangle on the speed reference
        reversal_period: 1.0        # s, reversal: two torque reversals per period

gear_torque_observer:
  ros__parameters:
    # read-only
    discretization: momentum        # momentum: exact for a held torque; zoh: the held-wm form,
                                    # biased by (g Tc/(1 - exp(-g Tc)) - 1) Jmn alpha
    # live
    # bandwidth: left out: derived from the period, min(8000 rad/s, 0.6 pi/control_period) (rad/s,
    # observer bandwidth g, nominal Jm from model.J_motor): method.md's 8000 at 10 kHz, 1885 at
    # 1 kHz. A number here overrides it; one at or above Nyquist (pi/control_period) is an error.

speed_controller:
  ros__parameters:
    # live (each change is checked: one that would leave the sampled loop unstable is refused)
    gains_from_design: true         # true: CDM gains from the model; false: Kp, Ki, Kd below
    gamma: [2.5, 2.0, 2.0]          # CDM stability indices (gamma1, gamma2, gamma3)
    adjust_Kd: true                 # apply eq. (19) when eq. (17) says the 3-inertia loop is unstable
    Kd_margin: 0.2                  # m in eq. (19): Kd = -(1 - m) * Jmn
    Kp: 0.0                         # N*m*s/rad, used when gains_from_design is false
    Ki: 0.0                         # N*m/rad
    Kd: 0.0                         # N*m*s^2/rad
    setpoint_weight: 0.3            # b in eq. (16)
    derivative_filter: 0.0          # s, first-order filter time constant on the D term (0: none)
    torque_reference_limit: 10.0    # N*m, output saturation of the torque reference Tm*

# gear_torque_compensator: nothing to set here. Its command_token follows the plant's (stated, it
# must agree), as every block's does. Its one live parameter, Kpf (0: off .. 1: full), is left out, so the compensator
# starts at Kpf* computed from the model (eq. 15); the scenarios set it, and a number overrides it:
# gear_torque_compensator:
#   ros__parameters:
#     Kpf: 0.5
