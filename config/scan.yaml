# The virtual AFM scan: the scanner and both lateral axes, each the closed loop of
# config/closed_loop.yaml (thermal truth, H-infinity, identified model filter), each
# stage's sensor with its own seed; and the z axis, used with scan.z_loop: true
# (afm-scan --z-loop, or --mode tapping): the tube with its own truth, filter and PI
# holding the cantilever's deflection (or, tapping, its oscillation amplitude).  Read by
# the nodes (--params-file; the axes run in the /x, /y and /z namespaces) and by
# `afm-scan` alike.  By hand, each axis's
#   ros2 run afm_stage {controller,inverse_filter,stage_sim} --ros-args \
#       --params-file config/scan.yaml -r __ns:=/x
# and `ros2 run afm_stage scanner --ros-args --params-file config/scan.yaml`: the x stage
# publishes the one /clock, and the scanner tells each stage where the raster ends.  The
# z controller by hand also takes the lever's reading and its mode's error sign:
#   -r stage/measurement:=cantilever/deflection -p controller.error_sign:=-1 (contact),
#   -r stage/measurement:=cantilever/amplitude -p controller.error_sign:=1 (tapping).
scanner:
  ros__parameters:
    sample:
      kind: pillars             # pillars | lines | step | rough | file
      pitch: 3.0e-6             # m
      duty: 0.5
      step_height: 100.0e-9     # m
      width: 30.0e-6            # m
      length: 30.0e-6           # m
    scan:
      size_x: 20.0e-6           # m
      size_y: 20.0e-6           # m
      pixels: 256
      lines: 256
      line_rate: 1.0            # lines/s
      overscan: 0.1             # of size_x, each end
      y_motion: staircase       # staircase | ramp
      lead_in: 0.5              # s
      centre_x: 20.0e-6         # m: stage displacement at the scan's centre
      centre_y: 20.0e-6         # m
    height:
      noise_rms: 0.1e-9         # m
      seed: 7
    image:
      placement: reference      # reference | sensor
      # (the z loop: scan.z_loop: true, or afm-scan --z-loop)
    cantilever:
      spring_constant: 0.2      # N/m
      setpoint: 50.0e-9         # m of deflection held (10 nN)
      approach: 0.0             # m: the cantilever base above the sample's zero, tube at rest
      adhesion: 0.0             # N: pull-off force
      noise_rms: 0.05e-9        # m: the optical lever's noise
      seed: 11
    # Tapping mode (scan.mode: tapping, afm-scan --mode tapping): the z loop holds the
    # lever's amplitude; cantilever.approach is its rest position (docs/scan.md).
    tapping:
      frequency: 300.0e+3       # Hz: f_0, driven at resonance
      quality: 400.0            # Q: tau = 2 Q / omega_0 = 0.42 ms
      spring_constant: 40.0     # N/m
      # A_sp = 80 nm, near the grating's 100 nm step: a step up presses the tip in only
      # 20 nm and the error (80 nm) lifts it within 2 steps (A_0 = 20 nm: 3 % of the
      # pixels pinned at 1 line/s; docs/scan.md, Tapping mode).
      free_amplitude: 100.0e-9  # m: A_0
      setpoint: 0.8             # A_sp / A_0
      detector_bandwidth: 5.0e+3  # Hz: the lock-in's
      noise_rms: 0.05e-9        # m
      seed: 11
      dissipation: 0.0          # J per tap (the phase image's E_dis)
x:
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
  open_loop:                    # the open-loop scanner (scan.drive: open_loop, afm-scan
                                # --controller none): a PZT stack driven unipolar, no sensor
                                # in the loop, as Chapter 7's stack is
    stage_sim:
      ros__parameters:
        mode: lockstep
        control_period: 1.0e-4    # s
        sensor:                   # read by the calibration and recorded, never fed back
          line_amplitude: 2.0e-8  # m
          noise_rms: 1.0e-8       # m
          seed: 1                 # Chapter 7's stack's: its identification runs' noise
        amplifier:
          E_min: 0.0              # V/m: a stack is driven unipolar
          E_max: 3.0e6            # V/m
        poling:                   # poled by its maker: it rests at its remanent strain
          field: 3.0e6            # V/m
          rest: 10.0              # s at zero field before the run
        watchdog:
          timeout: 5.0            # s of wall time
        hysteresis:               # config/chapter7.yaml's stack, its heating drift off
          density: lognormal_normal
          eta: 1.03e7
          P_R: 1.0
          Ec_bar: 5.0e5           # V/m
          c: 0.239
          b: 1.5e11               # V^2/m^2
          C: 3.2e-12
          N_i: 80
          N_j: 80
          Ec_max: 4.0e6           # V/m
          Ee_max: 1.1e6           # V/m
          thermal:
            enabled: true
            beta: 0.005           # C/m^2
            tau: 1.0e-3           # s
    inverse_filter:
      ros__parameters:
        filter:
          type: linear            # linear: the calibrated line | model: Chapter 7's inverse
          E_min: 0.0              # V/m
          E_max: 3.0e6            # V/m
          # The calibrated linear drive E = E_centre + (r - centre) / sensitivity, written
          # by `afm-scan --calibrate` for the default scan (20 um at 1 line/s; `make
          # scan-calibrate`); E_centre is the bias, chosen.
          E_centre: 1.1e6         # V/m
          sensitivity: 1.2212494e-11  # m per V/m
          centre: 116.94795e-6     # m
          rod_gain: 1.081e-4      # m per C/m^2: the rod's static gain
          # Identified from open-loop runs of the stack above, its major loops and minor
          # loops over the scan's fields (`make filter-model`), N = 40; the model follows
          # the stack's poling, so that both start in the same state.
          model_params: filter_stack_n40.yaml   # relative to this file
          poling_field: 3.0e6     # V/m
          poling_rest: 10.0       # s
y:
  stage_sim:
    ros__parameters:
      mode: lockstep
      control_period: 1.0e-4      # s
      sensor:
        line_amplitude: 2.0e-8    # m, 60 Hz noise s
        noise_rms: 1.0e-8         # m, noise n above 150 Hz
        seed: 2
      clock:
        publish: false            # one /clock in a scan: the x stage's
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
  open_loop:                    # the open-loop scanner (scan.drive: open_loop, afm-scan
                                # --controller none): a PZT stack driven unipolar, no sensor
                                # in the loop, as Chapter 7's stack is
    stage_sim:
      ros__parameters:
        mode: lockstep
        control_period: 1.0e-4    # s
        sensor:                   # read by the calibration and recorded, never fed back
          line_amplitude: 2.0e-8  # m
          noise_rms: 1.0e-8       # m
          seed: 22
        amplifier:
          E_min: 0.0              # V/m: a stack is driven unipolar
          E_max: 3.0e6            # V/m
        poling:                   # poled by its maker: it rests at its remanent strain
          field: 3.0e6            # V/m
          rest: 10.0              # s at zero field before the run
        watchdog:
          timeout: 5.0            # s of wall time
        hysteresis:               # config/chapter7.yaml's stack, its heating drift off
          density: lognormal_normal
          eta: 1.03e7
          P_R: 1.0
          Ec_bar: 5.0e5           # V/m
          c: 0.239
          b: 1.5e11               # V^2/m^2
          C: 3.2e-12
          N_i: 80
          N_j: 80
          Ec_max: 4.0e6           # V/m
          Ee_max: 1.1e6           # V/m
          thermal:
            enabled: true
            beta: 0.005           # C/m^2
            tau: 1.0e-3           # s
    inverse_filter:
      ros__parameters:
        filter:
          type: linear            # linear: the calibrated line | model: Chapter 7's inverse
          E_min: 0.0              # V/m
          E_max: 3.0e6            # V/m
          # The calibrated linear drive E = E_centre + (r - centre) / sensitivity, written
          # by `afm-scan --calibrate` for the default scan (20 um at 1 line/s; `make
          # scan-calibrate`); E_centre is the bias, chosen.
          E_centre: 1.1e6         # V/m
          sensitivity: 1.1278907e-11  # m per V/m
          centre: 117.37179e-6     # m
          rod_gain: 1.081e-4      # m per C/m^2: the rod's static gain
          # Identified from open-loop runs of the stack above, its major loops and minor
          # loops over the scan's fields (`make filter-model`), N = 40; the model follows
          # the stack's poling, so that both start in the same state.
          model_params: filter_stack_n40.yaml   # relative to this file
          poling_field: 3.0e6     # V/m
          poling_rest: 10.0       # s
z:
  stage_sim:
    ros__parameters:
      mode: lockstep
      actuator: shell             # the tube: the cylindrical z-shell (shell.*)
      control_period: 1.0e-4      # s
      sensor:
        line_amplitude: 2.0e-10   # m, 60 Hz noise s of the tube's height sensor
        noise_rms: 1.0e-10        # m, noise n above 150 Hz
        seed: 3
      clock:
        publish: false            # one /clock in a scan: the x stage's
      watchdog:
        timeout: 5.0              # s of wall time
      hysteresis:                 # the same PZT as x and y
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
        type: pi                  # pi | h2 | hinf
        # controller.error_sign is the mode's (contact -1: e = deflection - setpoint;
        # tapping 1: e = A_sp - amplitude): a step up retracts the tube either way.
        # The tube's first resonance (4.1 kHz, 7.7 x its static gain) bounds the loop:
        # gain margin 3.8 dB, integral gain K_c/T_i g = 1280 /s (docs/scan.md).
        Kc: 200.0                 # C/m^2 per m
        Ti: 1.7e-5                # s
  inverse_filter:
    ros__parameters:
      filter:
        type: model               # model | linear | none
        # Identified from open-loop runs of the truth stage above at three rates
        # (`make filter-model`): general densities with thermal activation, N = 24 --
        # not the truth's own density family, grid or parameters.  The thesis's
        # rate-independent PZT5H fit: config/filter_lognormal_n48.yaml.
        model_params: filter_thermal_n24.yaml   # relative to this file
