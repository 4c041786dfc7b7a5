rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    backlash_control.params: "# effective parameters of this run, written by backlash-testbench
      run\nplant:\n  ros__parameters:\n    control_period: 0.0001\n    model:\n  \
      \    J_motor: 0.0025\n      J_gear: 0.001516\n      J_load: 0.002921\n     \
      \ K_shaft: 39.21\n      c_shaft: 0.0\n      K_gear: 2000.0\n      c_gear: 0.0515\n\
      \      B_motor: 0.0\n      B_load: 0.0\n      backlash: 0.017453292519943295\n\
      \      torque_limit: 10.0\n    input_bound:\n      speed: 10000.0\n      torque:
      10000.0\n    backend: sim\n    speed_limit: 1000.0\n    watchdog_periods: 10\n\
      \    freeze_timeout_s: 5.0\n    first_command_timeout: 5.0\n    preflight_s:
      0.0\n    preflight_strict: false\n    rt_priority: 0\n    loop_cpu: -1\n   \
      \ can:\n      interface: virtual\n      channel: backlash_vcan\n      bitrate:
      1000000\n      node_id: 1\n      eds_file: ''\n      lockstep: false\n     \
      \ emulate_drive: true\n      pdo_codec: struct\n    substeps: 10\n    rigid_gear:
      false\n    friction:\n      coulomb_motor: 0.0\n      coulomb_load: 0.0\n  \
      \    stribeck_ratio: 1.0\n      stribeck_speed: 0.1\n      smoothing_speed:
      0.01\n    current_loop_bandwidth: 0.0\n    sensor:\n      encoder_counts_motor:
      0\n      encoder_counts_load: 0\n      speed_noise: 0.0\n      noise_seed: 0\n\
      \    drive:\n      torque_steps: 0\n      counts_per_rev: 0\n    command_delay_periods:
      0\n    scenario:\n      speed_reference: 20.0\n      reference_time: 0.0\n \
      \     disturbance_torque: 1.0\n      disturbance_time: 0.15\n      duration:
      0.3\n      excitation:\n        kind: none\n        start: 0.0\n        torque_amplitude:
      0.0\n        frequency_low: 1.0\n        frequency_high: 500.0\n        speed_amplitude:
      0.0\n        reversal_period: 1.0\n    hold_steps: []\n    autostart: false\n\
      \    allow_unstable_start: false\n    initial_state: active\n    command_token:
      ''\n    diagnostics_period: 1.0\n    cpu_affinity: []\ngear_torque_observer:\n\
      \  ros__parameters:\n    control_period: 0.0001\n    model:\n      J_motor:
      0.0025\n      J_gear: 0.001516\n      J_load: 0.002921\n      K_shaft: 39.21\n\
      \      c_shaft: 0.0\n      K_gear: 2000.0\n      c_gear: 0.0515\n      B_motor:
      0.0\n      B_load: 0.0\n      backlash: 0.017453292519943295\n      torque_limit:
      10.0\n    input_bound:\n      speed: 10000.0\n      torque: 10000.0\n    discretization:
      momentum\n    wall_clock: false\n    command_token: ''\n    diagnostics_period:
      1.0\n    cpu_affinity: []\n    bandwidth: 8000.0\nspeed_controller:\n  ros__parameters:\n\
      \    control_period: 0.0001\n    model:\n      J_motor: 0.0025\n      J_gear:
      0.001516\n      J_load: 0.002921\n      K_shaft: 39.21\n      c_shaft: 0.0\n\
      \      K_gear: 2000.0\n      c_gear: 0.0515\n      B_motor: 0.0\n      B_load:
      0.0\n      backlash: 0.017453292519943295\n      torque_limit: 10.0\n    input_bound:\n\
      \      speed: 10000.0\n      torque: 10000.0\n    gains_from_design: true\n\
      \    gamma:\n    - 2.5\n    - 2.0\n    - 2.0\n    adjust_Kd: true\n    Kd_margin:
      0.2\n    Kp: 0.0\n    Ki: 0.0\n    Kd: 0.0\n    setpoint_weight: 0.3\n    derivative_filter:
      0.0\n    torque_reference_limit: 10.0\n    wall_clock: false\n    command_token:
      ''\n    diagnostics_period: 1.0\n    cpu_affinity: []\ngear_torque_compensator:\n\
      \  ros__parameters:\n    control_period: 0.0001\n    model:\n      J_motor:
      0.0025\n      J_gear: 0.001516\n      J_load: 0.002921\n      K_shaft: 39.21\n\
      \      c_shaft: 0.0\n      K_gear: 2000.0\n      c_gear: 0.0515\n      B_motor:
      0.0\n      B_load: 0.0\n      backlash: 0.017453292519943295\n      torque_limit:
      10.0\n    input_bound:\n      speed: 10000.0\n      torque: 10000.0\n    Kpf:
      0.7408388276744474\n    wall_clock: false\n    command_token: ''\n    diagnostics_period:
      1.0\n    cpu_affinity: []\n"
    backlash_control.run: '{"scenario": "fig16", "mode": "processes", "control_period":
      0.0001, "started": "2026-12-22T07:45:56+0000", "backlash_control": "0.1.0"}'
  duration:
    nanoseconds: 299900000
  files:
  - duration:
      nanoseconds: 299900000
    message_count: 21266
    path: fig16.mcap
    starting_time:
      nanoseconds_since_epoch: 0
  message_count: 21266
  relative_file_paths:
  - fig16.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 0
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 3000
    topic_metadata:
      name: /joint_states
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3000
    topic_metadata:
      name: /speed_reference
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3000
    topic_metadata:
      name: /load_torque
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/Float64
      type_description_hash: 
        RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a
  - message_count: 3000
    topic_metadata:
      name: /gear_torque_estimate
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3000
    topic_metadata:
      name: /torque_reference
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3000
    topic_metadata:
      name: /motor_torque_command
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 3000
    topic_metadata:
      name: /clock
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rosgraph_msgs/msg/Clock
      type_description_hash: 
        RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
  - message_count: 4
    topic_metadata:
      name: /testbench_status
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: std_msgs/msg/String
      type_description_hash: 
        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
  - message_count: 228
    topic_metadata:
      name: /parameter_events
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: volatile
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rcl_interfaces/msg/ParameterEvent
      type_description_hash: 
        RIHS01_043e627780fcad87a22d225bc2a037361dba713fca6a6b9f4b869a5aa0393204
  - message_count: 3
    topic_metadata:
      name: /rosout
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: rcl_interfaces/msg/Log
      type_description_hash: 
        RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac
  - message_count: 31
    topic_metadata:
      name: /diagnostics
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: diagnostic_msgs/msg/DiagnosticArray
      type_description_hash: 
        RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
  - message_count: 0
    topic_metadata:
      name: /plant/refused_commands
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 0
    topic_metadata:
      name: /gear_torque_observer/refused_inputs
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 0
    topic_metadata:
      name: /speed_controller/refused_inputs
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  - message_count: 0
    topic_metadata:
      name: /gear_torque_compensator/refused_inputs
      offered_qos_profiles:
      - avoid_ros_namespace_conventions: false
        deadline:
          nsec: 0
          sec: 0
        depth: 0
        durability: transient_local
        history: keep_last
        lifespan:
          nsec: 0
          sec: 0
        liveliness: automatic
        liveliness_lease_duration:
          nsec: 0
          sec: 0
        reliability: reliable
      serialization_format: cdr
      type: sensor_msgs/msg/JointState
      type_description_hash: 
        RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
  version: 9
