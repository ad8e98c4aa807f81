# PZT5H, lognormal/normal densities: the thesis's Section 4.1.1 fit
# (eta, Ec_bar, c, b, C), P_R fixed to 1 by rescaling, N_i = N_j = 80.
# Read by the stage node (--ros-args --params-file) and by `afm-hem --params`.
stage_sim:
  ros__parameters:
    hysteresis:
      density: lognormal_normal
      eta: 1.03e7        # V m / C
      P_R: 1.0           # C / m^2
      Ec_bar: 7.58e5     # V / m
      c: 0.239           # dimensionless
      b: 2.98e10         # (V / m)^2
      C: 1.42e-12        # (V / m)^-2
      N_i: 80
      N_j: 80
      Ec_max: 4.0e6      # V / m, coercive-field truncation K
      Ee_max: 6.0e5      # V / m, effective-field truncation L
      thermal:
        enabled: false
