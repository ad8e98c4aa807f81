# The truth stage of the Chapter 7 open-loop experiment (`afm-chapter7 --params`), read as a
# stage_sim section: a soft PZT stack driven unipolar (0..E_max), with thermal activation and
# drift.  Its interaction fields are wider than PZT5H's (b), so that -- as on the thesis's AFM
# stack -- the unipolar loop is hysteretic: ~38 um travel with an ~18% loop width.
stage_sim:
  ros__parameters:
    control_period: 1.0e-4      # s
    sensor:
      line_amplitude: 2.0e-8    # m, 60 Hz noise s
      noise_rms: 1.0e-8         # m, noise n above 150 Hz
      seed: 1
    amplifier:
      E_min: 0.0                # V/m: a stack is driven unipolar
      E_max: 3.0e6              # V/m
    drift:
      enabled: true             # runs are not repeatable (thesis Figure 7.7)
      heating: 1.0e-6           # K m^3/W
      time_constant: 30.0       # s
      coefficient: 5.0e-3       # 1/K
    hysteresis:
      density: lognormal_normal
      eta: 1.03e7
      P_R: 1.0
      Ec_bar: 5.0e5             # V/m
      c: 0.239
      b: 1.5e11                 # V^2/m^2
      C: 3.2e-12
      N_i: 80
      N_j: 80
      Ec_max: 4.0e6             # V/m
      Ee_max: 1.1e6             # V/m
      thermal:
        enabled: true
        beta: 0.005             # C/m^2
        tau: 1.0e-3             # s
