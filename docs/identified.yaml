# Identified by backlash-testbench identify from:
#   out/docs-bags/chirp
#   out/docs-bags/reversal
# on the template /work/main/config/testbench.yaml. Estimates (value +/- standard uncertainty, SI):
#   J_1       = 0.00401605 +/- 2.5e-07 kg*m^2
#   J_motor   = 0.00250002 +/- 1.7e-07 kg*m^2
#   J_gear    = 0.00151603 +/- 1.3e-07 kg*m^2
#   J_load    = 0.00292181 +/- 1.9e-07 kg*m^2
#   K_shaft   = 39.2206 +/- 0.0025 N*m/rad
#   c_shaft   = 0 +/- 3.4e-06 N*m*s/rad  (not distinguishable from zero)
#   K_gear    = 1500.02 +/- 0.12 N*m/rad
#   c_gear    = 0.0349973 +/- 2.3e-05 N*m*s/rad
#   B_load    = 0 +/- 4.8e-06 N*m*s/rad  (not distinguishable from zero)
#   backlash  = 0.0259973 +/- 3.8e-06 rad  (from 1 reversal run(s))
/**:
  ros__parameters:
    control_period: 0.0001
    model:
      J_motor: 0.0025000224716073484
      J_gear: 0.0015160319500627274
      J_load: 0.002921809817719278
      K_shaft: 39.220566541756305
      c_shaft: 0.0
      K_gear: 1500.0215549749857
      c_gear: 0.034997267184281255
      B_motor: 0.0
      B_load: 0.0
      backlash: 0.025997315744880872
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
