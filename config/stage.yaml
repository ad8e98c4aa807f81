# The truth stage for `ros2 run afm_stage stage_sim --ros-args --params-file config/stage.yaml`.
# Every parameter with its unit: `ros2 param describe /stage_sim <name>`.
stage_sim:
  ros__parameters:
    mode: lockstep            # lockstep | realtime
    control_period: 1.0e-4    # s
    rod:
      model: lumped           # lumped | complete
      substeps: 10            # integration steps per control period
    sensor:
      line_amplitude: 2.0e-8  # m, 60 Hz noise s
      noise_rms: 1.0e-8       # m, high-frequency noise n above 150 Hz
      noise_corner: 150.0     # Hz
      seed: 1
    amplifier:
      E_min: -3.0e6           # V/m
      E_max: 3.0e6            # V/m
    watchdog:
      # s of wall time in lockstep: keep above the slowest peer.  The plant is frozen while
      # it waits, so a long timeout costs nothing; 1 s tripped at step 1 under CI load
      # (a start-up stall of the field source) and stepped with the safe field.
      timeout: 5.0
      safe_field: 0.0         # V/m
    hysteresis:
      density: lognormal_normal
      eta: 1.03e7
      P_R: 1.0
      Ec_bar: 7.58e5
      c: 0.239
      b: 2.98e10
      C: 1.42e-12
      N_i: 80
      N_j: 80
      Ec_max: 4.0e6
      Ee_max: 6.0e5
      thermal:
        enabled: false
