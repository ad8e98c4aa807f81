# config/closed_loop.yaml with the thesis's Chapter 6 weights mapped exactly into this
# design's units (lengths in um: W_u 5e-6 -> 5 and the W_d gain 1 -> 1e-6), for
# comparison with the shipped weights.  On this stage the design is stable only for
# plant gains of about 0.9-1.2: afm-sim reports it NOT robust to the hysteresis.
stage_sim:
  ros__parameters:
    mode: lockstep
    control_period: 1.0e-4      # s
    sensor:
      line_amplitude: 2.0e-8    # m, 60 Hz noise s
      noise_rms: 1.0e-8         # m, noise n above 150 Hz
      seed: 1
    watchdog:
      timeout: 5.0              # s of wall time
    hysteresis:                 # the truth: N = 80 with thermal activation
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
        beta: 0.005             # C/m^2
        tau: 1.0e-3             # s
controller:
  ros__parameters:
    controller:
      type: h2                  # pi | p | onoff | h2 | hinf
      Kc: 300.0                 # C/m^2 per m
      Ti: 5.0e-5                # s: on the sampled loop gain margin 6.3 dB, phase margin
                                # 92 deg (1e-4: a 0.21 um lag at 1 Hz without any d)
    weights:                    # lengths in um, u and d in C/m^2 (docs/closed_loop.md)
      Wu: 5.0                   # the thesis's 5e-6 with lengths in um
      Wd:
        gain: 1.0e-6            # the thesis's 1 with lengths in um
      Wn:
        corner: 150.0           # Hz, the thesis's (the shipped weights: 50)
    design:
      gamma_backoff: 1.1        # H-infinity at 1.1 x the optimal gamma
      # Plant gains the sampled loop must stay stable for: the truth's hysteresis seen
      # through the model filter below (reversible and steepest slopes, truth over
      # model; afm_controllers.design.margins).  A live redesign that does not cover it is
      # refused.  Through the linear filter the span is [0.229, 6.93].
      gain_span: [0.822, 1.0]
inverse_filter:
  ros__parameters:
    filter:
      type: model               # model | linear | none
      # Identified from open-loop runs of the truth stage above at three rates
      # (`make filter-model`): general densities with thermal activation, N = 24 --
      # not the truth's own density family, grid or parameters.  The thesis's
      # rate-independent PZT5H fit: config/filter_lognormal_n48.yaml.
      model_params: filter_thermal_n24.yaml   # relative to this file
reference:
  ros__parameters:
    reference:
      kind: crcs
      r0: 0.0                   # m
      r1: 15.0e-6               # m
      t1: 0.5                   # s
      t2: 1.5                   # s
      t3: 2.0                   # s
      amplitude: 10.0e-6        # m
      frequency: 0.25           # Hz
