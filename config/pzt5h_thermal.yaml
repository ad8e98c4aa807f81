# PZT5H lognormal/normal fit of config/pzt5h_lognormal.yaml with thermal
# activation (2.8)-(2.14) switched on.  beta and tau are illustrative (the
# thesis gives no values): beta = 0.005 C/m^2 is a thermal width of
# eta * beta ~ 5e4 V/m in field, tau = 1 ms makes loops visibly rate dependent
# between 1 and 100 Hz.
stage_sim:
  ros__parameters:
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
        enabled: true
        beta: 0.005      # C / m^2
        tau: 1.0e-3      # s
        eps: 0.1         # dimensionless
