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
#   B_load    = 6.93728e-06 +/- 4.9e-07 N*m*s/rad
#   backlash  = 0.0259993 +/- 5.7e-07 rad  (from 1 reversal run(s))
/**:
  ros__parameters:
    control_period: 0.0001
    model:
      J_motor: 0.0024999650582980776
      J_gear: 0.0015159764458329773
      J_load: 0.002920976113866612
      K_shaft: 39.20913587051325
      c_shaft: 0.0
      K_gear: 1499.9773231288013
      c_gear: 0.03499945606427897
      B_motor: 0.0
      B_load: 6.937279496866668e-06
      backlash: 0.025999291522682443
      torque_limit: 10.0
plant:
  ros__parameters:
    backend: sim
    speed_limit: 1000.0
    watchdog_periods: 10
    rt_priority: 0
    can:
      interface: virtual
      channel: backlash_vcan
      bitrate: 1000000
      node_id: 1
      eds_file: ''
      emulate_drive: true
      lockstep: false
    substeps: 10
    rigid_gear: false
    command_delay_periods: 0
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
    bandwidth: 8000.0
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
    torque_limit: 10.0
gear_torque_compensator:
  ros__parameters:
    Kpf: 0.0
