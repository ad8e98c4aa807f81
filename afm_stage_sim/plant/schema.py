"""Parameters of the truth stage (``stage_sim`` node and offline engine).

One schema, :data:`STAGE_PARAMETERS` (plus the ``hysteresis.*`` schema of
:mod:`afm_stage_sim.hysteresis.schema`): name, default, description with SI unit,
range, and whether a live change is allowed.  :func:`check_stage_value` is the one
validator the node's set-parameters callback and the offline reader share, so
a value refused live is refused in a file too, with the same reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, List, Mapping, Optional, Tuple

from afm_msgs_py.parameters import ParameterSpec, check_against, check_named
from afm_stage_sim.errors import ParameterFileError
from afm_stage_sim.hysteresis.schema import HYSTERESIS_PARAMETERS, model_from_parameters
from afm_stage_sim.plant.rod import INTEGRATORS, LinearActuator, Rod, RodParameters
from afm_stage_sim.plant.sensor import SensorParameters
from afm_stage_sim.plant.stage import AmplifierLimits, DriftParameters, Stage
from afm_stage_sim.plant.waveforms import WAVEFORM_KINDS, FieldWaveform

__all__ = ['STAGE_PARAMETERS', 'ALL_STAGE_PARAMETERS', 'check_stage_value', 'check_against',
           'sensor_from',
           'drift_from', 'limits_from', 'actuator_from', 'stage_from_parameters', 'MODES',
           'ACTUATORS', 'ineffective_parameters', 'ineffective_reason', 'WatchdogSettings',
           'StageNodeSettings', 'watchdog_from', 'node_settings_from', 'WAVEFORM_PARAMETERS',
           'waveform_from']

MODES = ('lockstep', 'realtime')
ACTUATORS = ('rod', 'shell')

STAGE_PARAMETERS = (
    ParameterSpec('mode', 'lockstep', 'lockstep: advance one period per command stamped with '
                  'the current step; realtime: wall timer, zero-order hold', choices=MODES),
    ParameterSpec('control_period', 1.0e-4, 'control period, s (a whole number of ns)',
                  low=1e-6, high=1.0),
    ParameterSpec('realtime_factor', 1.0, 'realtime mode: simulated seconds per wall second',
                  low=1e-3, high=100.0),
    ParameterSpec('realtime_spin', 3.0e-4, 'realtime mode: the last seconds before each '
                  'tick are waited for by polling the clock, not sleeping (a sleep wakes '
                  '50-100 us late); costs up to realtime_spin / period of a core; capped at '
                  'half a period; 0: sleep only (a loaded machine), s', low=0.0, high=0.1,
                  read_only=True),
    ParameterSpec('realtime_priority', 0, 'realtime mode: SCHED_FIFO priority of the '
                  "stage's threads (tick, hot path, executor), 1-99 (needs root or "
                  'CAP_SYS_NICE, else a warning and normal scheduling); 0: normal scheduling',
                  low=0, high=99, read_only=True),
    ParameterSpec('actuator', 'rod', 'rod: the stacked actuator (rod.*, Section 2.5.1); shell: '
                  'the cylindrical z-shell of a tube scanner (shell.*, Sections 2.5.2, 3.5)',
                  choices=ACTUATORS),
    ParameterSpec('rod.model', 'lumped', 'lumped (3.63)-(3.68) or complete (3.36)-(3.62) rod',
                  choices=('lumped', 'complete')),
    ParameterSpec('rod.elements', 8, 'finite elements of the complete rod', low=1, high=200),
    ParameterSpec('rod.substeps', 10, 'integration steps per control period', low=1,
                  high=10000),
    ParameterSpec('rod.integrator', 'trapezoid', 'trapezoid (3.60)-(3.62) or backward_euler '
                  '(3.68)', choices=INTEGRATORS),
    ParameterSpec('rod.youngs_modulus', 6.0e10, 'Y^P, Pa', low=1e6, high=1e13),
    ParameterSpec('rod.density', 7500.0, 'rho, kg/m^3', low=1.0, high=1e5),
    ParameterSpec('rod.area', 1.0e-5, 'cross-section A, m^2', low=1e-12, high=1.0),
    ParameterSpec('rod.length', 0.02, 'length l, m', low=1e-6, high=10.0),
    ParameterSpec('rod.kelvin_voigt_damping', 4.6e4, 'c^P, Pa s', low=0.0, high=1e12),
    ParameterSpec('rod.coupling', 5.405e-3, 'gamma: strain per polarization, m^2/C',
                  low=1e-9, high=1.0),
    ParameterSpec('rod.tip_mass', 0.05, 'M_l, kg', low=0.0, high=1e3),
    ParameterSpec('rod.tip_stiffness', 0.0, 'k_l, N/m', low=0.0, high=1e12),
    ParameterSpec('rod.tip_damping', 100.0, 'c_l, N s/m', low=0.0, high=1e9),
    ParameterSpec('shell.length', 0.04, 'length l of the z-shell, m', low=1e-4, high=10.0),
    ParameterSpec('shell.thickness', 5.0e-4, 'wall thickness h, m (below shell.radius)',
                  low=1e-6, high=1.0),
    ParameterSpec('shell.radius', 3.0e-3, 'radius R of the neutral surface, m', low=1e-5,
                  high=10.0),
    ParameterSpec('shell.youngs_modulus', 6.0e10, 'Y^P, Pa', low=1e6, high=1e13),
    ParameterSpec('shell.density', 7500.0, 'rho, kg/m^3', low=1.0, high=1e5),
    ParameterSpec('shell.poisson_ratio', 0.31, 'nu, dimensionless, [0, 0.5)', low=0.0,
                  high=0.4999),
    ParameterSpec('shell.coupling', 2.7e-3, 'beta of (2.48): free in-plane strain per '
                  'polarization (d31), m^2/C', low=1e-9, high=1.0),
    ParameterSpec('shell.kelvin_voigt_damping', 2.3e5, 'c^P: strain-rate coefficient of the '
                  'stress, Pa s', low=0.0, high=1e12),
    ParameterSpec('shell.tip_mass', 0.02, 'm: the x-y shell and the sample on the free end, kg',
                  low=0.0, high=1e3),
    ParameterSpec('shell.splines', 8, 'cubic B-spline intervals in x (graded toward the clamp)',
                  low=1, high=200),
    ParameterSpec('shell.fourier_modes', [0], 'circumferential wave numbers n assembled for the '
                  'natural frequencies (afm-modes); the stage steps n = 0, the only one a '
                  'uniform polarization drives and the tip displacement sees', low=0, high=50),
    ParameterSpec('shell.substeps', 10, 'integration steps per control period', low=1,
                  high=10000),
    ParameterSpec('shell.integrator', 'trapezoid', 'trapezoid (3.60)-(3.62) or backward_euler '
                  '(3.68)', choices=INTEGRATORS),
    ParameterSpec('sensor.line_amplitude', 0.0, 'amplitude of the 60 Hz noise s, m',
                  read_only=False, low=0.0, high=1e-3),
    ParameterSpec('sensor.line_frequency', 60.0, 'line frequency, Hz', read_only=False,
                  low=1.0, high=1e4),
    ParameterSpec('sensor.line_phase', 0.0, 'phase of the line noise, rad', read_only=False,
                  low=-1e3, high=1e3),
    ParameterSpec('sensor.line_harmonics', [0.0], 'amplitudes of line harmonics 2, 3, ..., m',
                  read_only=False, low=0.0, high=1e-3),
    ParameterSpec('sensor.noise_rms', 0.0, 'RMS of the high-frequency noise n, m',
                  read_only=False, low=0.0, high=1e-3),
    ParameterSpec('sensor.noise_corner', 150.0, 'high-pass corner of n, Hz', read_only=False,
                  low=1e-3, high=1e6),
    ParameterSpec('sensor.noise_order', 2, 'Butterworth order of the high-pass', low=1,
                  high=8),
    ParameterSpec('sensor.quantization', 0.0, 'measurement resolution, m (0: none)',
                  read_only=False, low=0.0, high=1e-3),
    ParameterSpec('sensor.seed', 0, 'seed of the noise stream', low=0, high=2**31 - 1),
    ParameterSpec('amplifier.E_min', -3.0e6, 'lowest field the amplifier delivers, V/m',
                  read_only=False, low=-1e8, high=1e8),
    ParameterSpec('amplifier.E_max', 3.0e6, 'highest field the amplifier delivers, V/m',
                  read_only=False, low=-1e8, high=1e8),
    ParameterSpec('poling.field', 0.0, 'the stack was poled before the run: a triangle 0 -> '
                  'this field -> 0 over 1 s, then poling.rest at zero field, before t = 0, '
                  'V/m (0: the virgin state)', low=-1e8, high=1e8),
    ParameterSpec('poling.rest', 10.0, 'time at zero field after poling, before t = 0, s',
                  low=0.0, high=60.0),
    ParameterSpec('drift.enabled', False, 'slow thermal drift of the stage on/off',
                  read_only=False),
    ParameterSpec('drift.heating', 1.0e-6, 'h: temperature rise per power density, K m^3/W',
                  read_only=False, low=0.0, high=1.0),
    ParameterSpec('drift.time_constant', 30.0, 'tau_theta of the temperature, s',
                  read_only=False, low=1e-3, high=1e6),
    ParameterSpec('drift.coefficient', 5.0e-3, 'kappa: relative drive change per K, 1/K',
                  read_only=False, low=-1.0, high=1.0),
    ParameterSpec('drift.initial_temperature', 0.0, 'temperature rise at start, K',
                  low=-100.0, high=100.0),
    ParameterSpec('watchdog.timeout', 1.0, 'no command for this long (s: sim time in '
                  'realtime, wall time in lockstep) drives the field to watchdog.safe_field '
                  '(lockstep: as watchdog.lockstep says)', read_only=False, low=1e-4,
                  high=3600.0),
    ParameterSpec('watchdog.lockstep', 'hold', 'lockstep, a silence past watchdog.timeout: '
                  'hold (wait, counted as a stall: simulated time does not pass, the run '
                  'stays the offline engine\'s) | ramp (step toward watchdog.safe_field each '
                  'timeout: the run is touched)', read_only=False, choices=('hold', 'ramp')),
    ParameterSpec('watchdog.safe_field', 0.0, 'field the watchdog brings the stage to when it '
                  'trips, V/m', read_only=False, low=-1e8, high=1e8),
    ParameterSpec('watchdog.ramp_rate', 1.0e8, 'rate at which a tripped watchdog ramps the '
                  'field to watchdog.safe_field, V/m/s of simulated time (1e8: 1 MV/m in '
                  '10 ms; a jump would ring the rod at its resonance)', read_only=False,
                  low=1.0, high=1.0e15),
    ParameterSpec('lockstep.resend_period', 0.2, 'lockstep: re-publish the waiting '
                  'measurement after this many wall seconds without a command', low=1e-3,
                  high=60.0),
    ParameterSpec('diagnostics.period', 1.0, 'wall seconds between /diagnostics messages',
                  low=0.01, high=3600.0),
    ParameterSpec('truth.decimation', 1, 'publish stage/truth every n-th step', low=1,
                  high=1000000),
    ParameterSpec('start.measurement_subscribers', 0, 'the first measurement goes out only '
                  'once stage/measurement has this many matched subscriptions (a launch '
                  'script sets it so the recorder misses nothing)', low=0, high=1000),
    ParameterSpec('start.truth_subscribers', 0, 'likewise for stage/truth', low=0, high=1000),
    ParameterSpec('start.unique_wait', 0.5, 'before its first measurement the stage looks this '
                  'long (wall s from its creation, overlapping its build and warm-up) for '
                  'another node of its name or another publisher on its measurement topic, '
                  'and refuses to start (exit 2) if it finds one (found later, its '
                  'diagnostics report ERROR)',
                  low=0.0, high=60.0),
    ParameterSpec('run.duration', 0.0, 'simulated time after which the stage stops and the '
                  'node exits with status 0, s (0: run until stopped)', low=0.0, high=1.0e7),
    ParameterSpec('clock.publish', True, 'publish /clock (false on all stages but one of a '
                  'graph that runs several: one clock, the x stage\'s in a scan)'),
)
ALL_STAGE_PARAMETERS = STAGE_PARAMETERS + HYSTERESIS_PARAMETERS
_SPECS = {spec.name: spec for spec in ALL_STAGE_PARAMETERS}


def check_stage_value(name: str, value: Any) -> Optional[str]:
    """Return why ``value`` is not acceptable for ``name``, or ``None`` if it is."""
    return check_named(_SPECS, name, value)


def _get(params: Mapping[str, Any], name: str) -> Any:
    return params.get(name, _SPECS[name].default)


def sensor_from(params: Mapping[str, Any]) -> SensorParameters:
    """Return the sensor parameters of a flat mapping."""
    return SensorParameters(
        line_amplitude=float(_get(params, 'sensor.line_amplitude')),
        line_frequency=float(_get(params, 'sensor.line_frequency')),
        line_phase=float(_get(params, 'sensor.line_phase')),
        line_harmonics=tuple(float(v) for v in _get(params, 'sensor.line_harmonics')),
        noise_rms=float(_get(params, 'sensor.noise_rms')),
        noise_corner=float(_get(params, 'sensor.noise_corner')),
        noise_order=int(_get(params, 'sensor.noise_order')),
        quantization=float(_get(params, 'sensor.quantization')),
        seed=int(_get(params, 'sensor.seed')))


def drift_from(params: Mapping[str, Any]) -> DriftParameters:
    """Return the drift parameters of a flat mapping."""
    return DriftParameters(enabled=bool(_get(params, 'drift.enabled')),
                           heating=float(_get(params, 'drift.heating')),
                           time_constant=float(_get(params, 'drift.time_constant')),
                           coefficient=float(_get(params, 'drift.coefficient')),
                           initial_temperature=float(_get(params, 'drift.initial_temperature')))


def limits_from(params: Mapping[str, Any]) -> AmplifierLimits:
    """Return the amplifier limits of a flat mapping."""
    return AmplifierLimits(E_min=float(_get(params, 'amplifier.E_min')),
                           E_max=float(_get(params, 'amplifier.E_max')))


def period_ns(params: Mapping[str, Any]) -> int:
    """Return the control period in integer nanoseconds; refuse non-integer periods."""
    period = float(_get(params, 'control_period'))
    ns = round(period * 1e9)
    if abs(ns - period * 1e9) > 1e-4 or ns <= 0:
        raise ParameterFileError(f'control_period = {period!r} s must be a whole number of '
                                 'nanoseconds')
    return int(ns)


def actuator_from(params: Mapping[str, Any], period: float) -> LinearActuator:
    """Return the configured actuator (``actuator``: rod or shell) stepped at ``period`` s."""
    kind = _get(params, 'actuator')
    section = f'{kind}.'
    if kind != 'rod':
        # Imported here: scipy.interpolate and scipy.linalg would slow every start.
        from afm_stage_sim.plant.shell import Shell, ShellParameters
    dataclass = RodParameters if kind == 'rod' else ShellParameters
    fields = {name[len(section):]: float(_get(params, name)) for name in _SPECS
              if name.startswith(section) and
              name[len(section):] in dataclass.__dataclass_fields__}
    if kind == 'rod':
        return Rod(RodParameters(**fields), period, int(_get(params, 'rod.substeps')),
                   model=_get(params, 'rod.model'), elements=int(_get(params, 'rod.elements')),
                   integrator=_get(params, 'rod.integrator'))
    return Shell(ShellParameters(**fields), period, int(_get(params, 'shell.substeps')),
                 splines=int(_get(params, 'shell.splines')),
                 integrator=_get(params, 'shell.integrator'))


def ineffective_parameters(params: Mapping[str, Any]) -> List[str]:
    """Return the other actuator's parameters given other than their defaults."""
    other = 'shell.' if _get(params, 'actuator') == 'rod' else 'rod.'
    return sorted(k for k, v in params.items()
                  if k.startswith(other) and k in _SPECS and v != _SPECS[k].default)


def ineffective_reason(params: Mapping[str, Any]) -> Optional[str]:
    """Return why the other actuator's parameters in ``params`` are refused, or ``None``."""
    unused = ineffective_parameters(params)
    if not unused:
        return None
    return (f'{", ".join(unused)} set, but actuator is {_get(params, "actuator")}: they would '
            'have no effect (set actuator, or remove them)')


def stage_from_parameters(params: Mapping[str, Any], *, strict: bool = True) -> Stage:
    """Build the truth stage from flat parameters (a node's or a file section's).

    With ``strict``, unknown names are errors (a file), and so are parameters of
    the actuator not chosen by ``actuator`` set to other than their defaults
    (they would have no effect); nodes pass ``strict=False``.
    """
    if strict:
        unknown = sorted(k for k in params if k not in _SPECS and k != 'use_sim_time')
        if unknown:
            raise ParameterFileError(f'unknown stage parameter(s) {", ".join(unknown)}')
    for name, value in params.items():
        if name in _SPECS:
            reason = check_stage_value(name, value)
            if reason:
                raise ParameterFileError(reason)
    if strict:
        reason = ineffective_reason(params)
        if reason:
            raise ParameterFileError(reason)
    period = period_ns(params) * 1e-9
    stage = Stage(model_from_parameters(params, strict=strict), period,
                  sensor=sensor_from(params), limits=limits_from(params),
                  drift=drift_from(params), actuator=actuator_from(params, period))
    poling = float(_get(params, 'poling.field'))
    if poling != 0.0:
        stage.pole(poling, float(_get(params, 'poling.rest')))
    return stage


@dataclass(frozen=True)
class WatchdogSettings:
    """What a silent controller makes the stage do (``watchdog.*``)."""

    timeout: float          # s without a command (wall s in lockstep, simulated in realtime)
    safe_field: float       # V/m the stage ramps to
    ramp_rate: float        # V/m per simulated s
    lockstep: str = 'hold'  # lockstep: hold (a stall) or ramp past the timeout


@dataclass(frozen=True)
class StageNodeSettings:
    """The ``stage_sim`` node's own parameters (not the stage's), parsed once and typed."""

    mode: str
    period_ns: int
    truth_decimation: int
    watchdog: WatchdogSettings
    run_duration: float                 # simulated s; 0: run until stopped
    diagnostics_period: float           # wall s
    start_subscribers: Tuple[int, int]  # (measurement, truth) subscriptions to wait for
    unique_wait: float                  # wall s spent looking for another stage
    publish_clock: bool
    resend_period: float                # lockstep: wall s
    realtime_factor: float
    realtime_spin: float                # s
    realtime_priority: int

    @property
    def last_step(self) -> Optional[int]:
        """Return the step index at which a ``run.duration`` run ends (None: never)."""
        if self.run_duration <= 0:
            return None
        return int(round(self.run_duration * 1e9 / self.period_ns))


def watchdog_from(params: Mapping[str, Any]) -> WatchdogSettings:
    """Return the watchdog settings of a flat mapping."""
    return WatchdogSettings(float(_get(params, 'watchdog.timeout')),
                            float(_get(params, 'watchdog.safe_field')),
                            float(_get(params, 'watchdog.ramp_rate')),
                            str(_get(params, 'watchdog.lockstep')))


def node_settings_from(params: Mapping[str, Any]) -> StageNodeSettings:
    """Return the ``stage_sim`` node's settings of a flat mapping (values checked already)."""
    return StageNodeSettings(
        mode=str(_get(params, 'mode')), period_ns=period_ns(params),
        truth_decimation=int(_get(params, 'truth.decimation')),
        watchdog=watchdog_from(params),
        run_duration=float(_get(params, 'run.duration')),
        diagnostics_period=float(_get(params, 'diagnostics.period')),
        start_subscribers=(int(_get(params, 'start.measurement_subscribers')),
                           int(_get(params, 'start.truth_subscribers'))),
        unique_wait=float(_get(params, 'start.unique_wait')),
        publish_clock=bool(_get(params, 'clock.publish')),
        resend_period=float(_get(params, 'lockstep.resend_period')),
        realtime_factor=float(_get(params, 'realtime_factor')),
        realtime_spin=float(_get(params, 'realtime_spin')),
        realtime_priority=int(_get(params, 'realtime_priority')))


#: The ``field_source`` node's parameters: the open-loop field it plays.
WAVEFORM_PARAMETERS = (
    ParameterSpec('waveform.type', 'triangle', 'waveform kind', read_only=False,
                  choices=WAVEFORM_KINDS),
    ParameterSpec('waveform.amplitude', 2.5e6, 'amplitude (triangle: peak above offset), V/m',
                  read_only=False, low=-1e8, high=1e8),
    ParameterSpec('waveform.frequency', 2.79, 'frequency, Hz', read_only=False, low=1e-6,
                  high=1e5),
    ParameterSpec('waveform.offset', 0.0, 'offset, V/m', read_only=False, low=-1e8, high=1e8),
    ParameterSpec('waveform.duration', 0.0, 'after this many s the field is the offset '
                  '(0: forever)', read_only=False, low=0.0, high=1e7),
    ParameterSpec('waveform.csv_path', '', 'CSV file with columns t (s), E (V/m) for type csv',
                  read_only=False),
)


def waveform_from(values: Mapping[str, Any]) -> FieldWaveform:
    """Return the field waveform of a flat mapping of ``waveform.*`` values."""
    return FieldWaveform(values['waveform.type'], amplitude=values['waveform.amplitude'],
                         frequency=values['waveform.frequency'], offset=values['waveform.offset'],
                         duration=values['waveform.duration'],
                         csv_path=values['waveform.csv_path'])
