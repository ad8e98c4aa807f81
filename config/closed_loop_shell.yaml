# The closed loop of Figure 6.1 on a tube scanner: the truth stage's actuator is the
# cylindrical z-shell of Sections 2.5.2 and 3.5 (docs/model.md, "The cylindrical shell"),
# and the controller designs for it (plant.source: stage). Everything else is
# config/closed_loop.yaml's. Read by the nodes (--params-file) and by `afm-sim` alike.
stage_sim:
  ros__parameters:
    mode: lockstep
    control_period: 1.0e-4      # s
    actuator: shell             # the defaults: a PZT tube, 40 mm x 3 mm radius x 0.5 mm wall,
                                # 20 g on top; 40.3 um at 0.37 C/m^2, first mode 4.14 kHz
    shell:
      splines: 8
      substeps: 10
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
    plant:
      source: stage             # the one-mode plant of the stage's actuator, read from the
                                # stage node's parameters (offline: from the section above)
    controller:
      type: hinf                # pi | p | onoff | h2 | hinf
      Kc: 300.0                 # C/m^2 per m
      Ti: 5.0e-5                # s: on the sampled loop gain margin 6.3 dB, phase margin
                                # 92 deg (1e-4: a 0.21 um lag at 1 Hz without any d)
    weights:                    # lengths in um, u and d in C/m^2 (docs/closed_loop.md)
      Wu: 1.0                   # the thesis in these units: 5
      Wd:
        gain: 0.03              # the thesis in these units: 1e-6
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
