# The inverse filter's model until identification exists: the thesis's second
# PZT5H lognormal/normal fit (eta = 8.94e6, c = 0.237, b = 3.24e10, C = 1.35e-12)
# on an N = 48 grid (coarser than the truth's N = 80), rate independent --
# deliberately not the truth stage's own parameters, grid or thermal activation.
# config/filter_lognormal_n24.yaml is the same fit on N = 24 (larger jumps: see
# the README's fidelity table).
inverse_filter:
  ros__parameters:
    hysteresis:
      density: lognormal_normal
      eta: 8.94e6
      P_R: 1.0
      Ec_bar: 7.58e5
      c: 0.237
      b: 3.24e10
      C: 1.35e-12
      N_i: 48
      N_j: 48
      Ec_max: 4.0e6
      Ee_max: 6.0e5
      thermal:
        enabled: false
