# Identified by backlash-testbench identify from:
#   out/docs-bags/chirp
#   out/docs-bags/reversal
# on the template config/testbench.yaml. Estimates (value +/- standard uncertainty, SI):
#   J_1       = 0.00401594 +/- 2.5e-08 kg*m^2
#   J_motor   = 0.00249997 +/- 1.7e-08 kg*m^2
#   J_gear    = 0.00151598 +/- 1.3e-08 kg*m^2
#   J_load    = 0.00292098 +/- 1.9e-08 kg*m^2
#   K_shaft   = 39.2091 +/- 0.00025 N*m/rad
#   c_shaft   = 0 +/- 3.4e-07 N*m*s/rad  (not distinguishable from zero)
#   K_gear    = 1499.98 +/- 0.012 N*m/rad
#   c_gear    = 0.0349995 +/- 2.4e-06 N*m*s/rad
#   B_load    = 6.93718e-06 +/- 4.9e-07 N*m*s/rad
#   backlash  = 0.0259993 +/- 5.7e-07 rad  (from 1 reversal run(s))
/**:
  ros__parameters:
    control_period: 0.0001
    model:
      J_motor: 0.0024999650648964227
      J_gear: 0.0015159764511988511
      J_load: 0.0029209761229905215
      K_shaft: 39.20913599200525
      c_shaft: 0.0
      K_gear: 1499.9773282248407
      c_gear: 0.03499945669491768
      B_motor: 0.0
      B_load: 6.937177309175937e-06
      backlash: 0.025999291532103078
      torque_limit: 10.0
    input_bound:
      speed: 10000.0
      torque: 10000.0
    diagnostics_period: 1.0
plant:
  ros__parameters:
    backend: sim
    initial_state: active
    autostart: false
    allow_unstable_start: false
    speed_limit: 1000.0
    watchdog_periods: 10
    first_command_timeout: 5.0
    freeze_timeout_s: 5.0
    preflight_s: 0.0
    preflight_strict: false
    rt_priority: 0
    loop_cpu: -1
    command_token: ''
    can:
      interface: virtual
      channel: backlash_vcan
      bitrate: 1000000
      node_id: 1
      eds_file: ''
      emulate_drive: true
      lockstep: false
      pdo_codec: struct
    substeps: 10
    rigid_gear: false
    command_delay_periods: 0
    friction:
      coulomb_motor: 0.0
      coulomb_load: 0.0
      stribeck_ratio: 1.0
      stribeck_speed: 0.1
      smoothing_speed: 0.01
    current_loop_bandwidth: 0.0
    sensor:
      encoder_counts_motor: 0
      encoder_counts_load: 0
      speed_noise: 0.0
      noise_seed: 0
    drive:
      torque_steps: 0
      counts_per_rev: 0
    scenario:
      speed_reference: 20.0
      reference_time: 0.0
      disturbance_torque: 1.0
      disturbance_time: 0.15
      duration: 0.3
      excitation:
        kind: none
        start: 0.0
        torque_amplitude: 0.0
        frequency_low: 1.0
        frequency_high: 500.0
        speed_amplitude: 0.0
        reversal_period: 1.0
gear_torque_observer:
  ros__parameters:
    discretization: momentum
speed_controller:
  ros__parameters:
    gains_from_design: true
    gamma:
    - 2.5
    - 2.0
    - 2.0
    adjust_Kd: true
    Kd_margin: 0.2
    Kp: 0.0
    Ki: 0.0
    Kd: 0.0
    setpoint_weight: 0.3
    derivative_filter: 0.0
    torque_reference_limit: 10.0
