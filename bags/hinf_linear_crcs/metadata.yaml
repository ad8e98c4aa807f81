rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 3999500000
  starting_time:
    nanoseconds_since_epoch: 0
  message_count: 40001
  topics_with_message_count:
  - topic_metadata:
      name: /stage/measurement
      type: geometry_msgs/msg/PointStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
    message_count: 8000
  - topic_metadata:
      name: /stage/truth
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 8000
  - topic_metadata:
      name: /controller/reference
      type: geometry_msgs/msg/PointStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_4c0296af86e01e562e9e0405d138a01537247580076c58ea38d7923ac1045897
    message_count: 8000
  - topic_metadata:
      name: /controller/command
      type: geometry_msgs/msg/Vector3Stamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
    message_count: 8000
  - topic_metadata:
      name: /stage/field_command
      type: geometry_msgs/msg/Vector3Stamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
    message_count: 8000
  - topic_metadata:
      name: /diagnostics
      type: diagnostic_msgs/msg/DiagnosticArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
    message_count: 1
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - hinf_linear_crcs_0.mcap
  files:
  - path: hinf_linear_crcs_0.mcap
    starting_time:
      nanoseconds_since_epoch: 0
    duration:
      nanoseconds: 3999500000
    message_count: 40001
  custom_data:
    afm_stage.parameters./stage_sim: "stage_sim:\n  ros__parameters:\n    control_period:
      0.0001\n    hysteresis:\n      C: 1.42e-12\n      Ec_bar: 758000.0\n      Ec_max:
      4000000.0\n      Ee_max: 600000.0\n      N_i: 80\n      N_j: 80\n      P_R:
      1.0\n      b: 29800000000.0\n      c: 0.239\n      density: 'lognormal_normal'\n
      \     eta: 10300000.0\n      thermal:\n        beta: 0.005\n        enabled:
      true\n        tau: 0.001\n    mode: 'lockstep'\n    sensor:\n      line_amplitude:
      2e-08\n      noise_rms: 1e-08\n      seed: 1\n    watchdog:\n      timeout:
      5.0\n"
    afm_stage.parameters./controller: "controller:\n  ros__parameters:\n    controller:\n
      \     Kc: 300.0\n      Ti: 5e-05\n      type: 'hinf'\n    design:\n      delay_steps:
      -1\n      gain_span: [0.22945745125638892, 6.934750955226748]\n      gamma_backoff:
      1.1\n    weights:\n      Wd:\n        gain: 0.03\n      Wu: 1.0\n"
    afm_stage.parameters./inverse_filter: "inverse_filter:\n  ros__parameters:\n    filter:\n
      \     model_params: 'package://afm_stage/config/filter_thermal_n24.yaml'\n      type:
      'linear'\n"
    afm_stage.parameters./reference: "reference:\n  ros__parameters:\n    reference:\n
      \     amplitude: 1e-05\n      frequency: 0.25\n      kind: 'crcs'\n      r0:
      0.0\n      r1: 1.5e-05\n      t1: 0.5\n      t2: 1.5\n      t3: 2.0\n"
  ros_distro: jazzy
