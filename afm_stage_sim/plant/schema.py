"""Parameters of the truth stage (``stage_sim`` node and offline engine).

One schema, :data:`STAGE_PARAMETERS` (plus the ``hysteresis.*`` schema of
:mod:`afm_stage_sim.hysteresis.schema`): name, default, description with SI unit,
range, and whether a live change is allowed.  :func:`check_value` is the one
validator the node's set-parameters callback and the offline reader share, so
a value refused live is refused in a file too, with the same reason.
"""

from __future__ import annotations

from typing import Any, Mapping, Optional

from afm_msgs_py.parameters import ParameterSpec, check_against, check_named
from afm_stage_sim.errors import ParameterFileError
from afm_stage_sim.hysteresis.schema import HYSTERESIS_PARAMETERS, model_from_parameters
from afm_stage_sim.plant.rod import INTEGRATORS, RodParameters
from afm_stage_sim.plant.sensor import SensorParameters
from afm_stage_sim.plant.stage import AmplifierLimits, DriftParameters, Stage

__all__ = ['STAGE_PARAMETERS', 'ALL_STAGE_PARAMETERS', 'check_value', 'check_against',
           'sensor_from',
           'drift_from', 'limits_from', 'stage_from_parameters', 'MODES']

MODES = ('lockstep', 'realtime')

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
                  'realtime, wall time in lockstep) drives the field to watchdog.safe_field',
                  read_only=False, low=1e-4, high=3600.0),
    ParameterSpec('watchdog.safe_field', 0.0, 'field applied when the watchdog trips, V/m',
                  read_only=False, low=-1e8, high=1e8),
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
    ParameterSpec('start.unique_wait', 1.0, 'before its first measurement the stage looks this '
                  'long (wall s, overlapping the warm-up) for another node of its name or '
                  'another publisher on its measurement topic, and refuses to start (exit 2) '
                  'if it finds one (found later, its diagnostics report ERROR)',
                  low=0.0, high=60.0),
    ParameterSpec('run.duration', 0.0, 'simulated time after which the stage stops and the '
                  'node exits with status 0, s (0: run until stopped)', low=0.0, high=1.0e7),
)
ALL_STAGE_PARAMETERS = STAGE_PARAMETERS + HYSTERESIS_PARAMETERS
_SPECS = {spec.name: spec for spec in ALL_STAGE_PARAMETERS}


def check_value(name: str, value: Any) -> Optional[str]:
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


def stage_from_parameters(params: Mapping[str, Any], *, strict: bool = True) -> Stage:
    """Build the truth stage from flat parameters (a node's or a file section's).

    With ``strict``, unknown names are errors (a file); nodes pass ``strict=False``.
    """
    if strict:
        unknown = sorted(k for k in params if k not in _SPECS and k != 'use_sim_time')
        if unknown:
            raise ParameterFileError(f'unknown stage parameter(s) {", ".join(unknown)}')
    for name, value in params.items():
        if name in _SPECS:
            reason = check_value(name, value)
            if reason:
                raise ParameterFileError(reason)
    period = period_ns(params) * 1e-9
    rod = RodParameters(**{name.split('.', 1)[1]: float(_get(params, name))
                           for name in _SPECS if name.startswith('rod.') and
                           name.split('.', 1)[1] in RodParameters.__dataclass_fields__})
    return Stage(model_from_parameters(params, strict=strict), period, rod=rod,
                 sensor=sensor_from(params), limits=limits_from(params),
                 drift=drift_from(params), rod_model=_get(params, 'rod.model'),
                 elements=int(_get(params, 'rod.elements')),
                 substeps=int(_get(params, 'rod.substeps')),
                 integrator=_get(params, 'rod.integrator'))
