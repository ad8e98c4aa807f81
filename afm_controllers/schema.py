"""Parameters of the controller, inverse-filter and reference nodes (and ``afm-sim``).

One schema per node (name, default, description with SI unit, range, live or
not), shared by the nodes and the offline engine, and builders that turn a
flat ``{name: value}`` mapping into the core objects.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Dict, Mapping, Optional, Tuple, Union

from afm_controllers.errors import ControllerError
from afm_controllers.filters.inverse_filter import FILTER_KINDS, InverseFilter
from afm_controllers.design.pi import LAWS, PIController, PIGains
from afm_controllers.filters.reference import REFERENCE_KINDS, Reference
from afm_controllers.design.weights import BandPass, Butterworth, PlantParameters, Weights
from afm_msgs_py.parameters import ParameterSpec, check_named
from afm_stage_sim.io.paths import resolve_path
from afm_stage_sim.plant.rod import RodParameters
from afm_stage_sim.plant.schema import MODES, STAGE_PARAMETERS

# python-control (with the matplotlib and scipy.signal it loads) takes seconds to
# import: only the design builders below load it, so the reference and inverse-filter
# nodes, which need the schemas alone, start without it.
if TYPE_CHECKING:
    from afm_controllers.loop.adaptive_loop import OnlineInverse
    from afm_controllers.design.describing import DescribingVerdict
    from afm_controllers.design.margins import LoopMargins

__all__ = ['CONTROLLER_TYPES', 'CONTROLLER_PARAMETERS', 'FILTER_PARAMETERS',
           'REFERENCE_PARAMETERS', 'PLANT_SOURCES', 'gains_from', 'weights_from', 'plant_from',
           'stage_plant',
           'make_controller', 'make_filter', 'make_reference', 'check_control_value',
           'default_filter_model', 'gain_span_from', 'delay_steps_from', 'STAGE_MODES',
           'robustness_report', 'not_robust_reason', 'report_with_verdict', 'WATCH_PARAMETER',
           'NOT_DESIGN', 'VERDICTS', 'design_inputs', 'JUDGED']

CONTROLLER_TYPES = LAWS + ('h2', 'hinf')
#: The stage's modes, and the transport delay ``design.delay_steps: -1`` makes of each.
STAGE_MODES = dict(zip(MODES, (0, 1)))
PLANT_SOURCES = ('parameters', 'stage')
_P = ParameterSpec
#: The defaults the design's parameters take (one source: the dataclasses' own).
_W, _PLANT = Weights(), PlantParameters()
#: The stage's control_period, which the controller and the filter share (its default, range).
_PERIOD = next(spec for spec in STAGE_PARAMETERS if spec.name == 'control_period')

#: Every node of the loop but the stage watches its per-step input (one source for all).
WATCH_PARAMETER = _P('watch.timeout', 2.0, 'wall seconds without its per-step input (a stage '
                     'stalled or gone) after which the node logs an error and its '
                     'diagnostics report ERROR, s', read_only=False, low=0.01, high=3600.0)

#: How the controller node judges a live redesign against the hysteresis.
VERDICTS = ('describing_function', 'frozen_gain')

#: Controller parameters that are not part of its design (no redesign, no new cache key).
NOT_DESIGN = (WATCH_PARAMETER.name, 'design.verdict', 'design.filter_node',
              'controller.error_sign')

#: Controller parameters a design is judged by, not made from: a change is checked against
#: the running design at once, with no redesign.
JUDGED = ('design.gain_span',)
#: What every law's design and margins are made from.
_LAW_INPUTS = ('controller.type', 'control_period', 'controller.u_min', 'controller.u_max',
               'design.delay_steps', 'plant.source', 'plant.m', 'plant.c', 'plant.k',
               'plant.gamma_r')
#: What each law adds: (5.1)-(5.7) for the PI family, the weights of Chapter 6 for H2/H-inf.
_OWN_INPUTS = {
    'pi': ('controller.Kc', 'controller.Ti', 'controller.e0', 'controller.u0'),
    'p': ('controller.Kc', 'controller.e0', 'controller.u0'),
    'onoff': ('controller.u0',),
    'h2': ('design.length_scale',),
    'hinf': ('design.length_scale', 'design.gamma_backoff'),
}


def design_inputs(kind: str) -> Tuple[str, ...]:
    """Return the parameters the design of a ``kind`` controller is made from.

    A live change to any other parameter (``controller.Kc`` of an H-infinity
    controller, a weight of a PI) leaves the running controller as it is.

    Examples
    --------
    >>> 'controller.Kc' in design_inputs('hinf'), 'weights.Wu' in design_inputs('hinf')
    (False, True)
    >>> 'weights.Wu' in design_inputs('pi')
    False
    """
    if kind not in _OWN_INPUTS:
        raise ControllerError(f'unknown controller.type {kind!r}; choose one of '
                              f'{", ".join(CONTROLLER_TYPES)}')
    weights = tuple(spec.name for spec in CONTROLLER_PARAMETERS
                    if spec.name.startswith('weights.')) if kind in ('h2', 'hinf') else ()
    return _LAW_INPUTS + _OWN_INPUTS[kind] + weights


CONTROLLER_PARAMETERS: Tuple[ParameterSpec, ...] = (
    WATCH_PARAMETER,
    _P('controller.type', 'pi', 'control law: pi | p | onoff (5.1)-(5.7), h2 | hinf (Ch. 6)',
       read_only=False, choices=CONTROLLER_TYPES),
    _P('control_period', _PERIOD.default, 'loop period, s (the stage\'s control_period)',
       low=_PERIOD.low, high=_PERIOD.high),
    _P('controller.Kc', 300.0, 'PI/P gain K_c, C/m^2 per m', read_only=False, low=1e-9,
       high=1e12),
    _P('controller.Ti', 1.0e-4, 'PI reset time T_i, s', read_only=False, low=1e-9, high=1e6),
    _P('controller.e0', 1.0e-4, 'half-width e_0 of the proportional band, m', read_only=False,
       low=1e-12, high=1.0),
    _P('controller.u0', 0.0, 'P law: output at zero error u_0, C/m^2', read_only=False,
       low=-10.0, high=10.0),
    _P('controller.u_min', -0.37, 'lowest command, C/m^2', read_only=False, low=-10.0,
       high=10.0),
    _P('controller.error_sign', 1, 'the error is error_sign (r_k - y_k): 1 for a stage\'s '
       'position; -1 where the measurement falls as the command rises (the cantilever\'s '
       'deflection over the z tube: e = d - delta_sp), dimensionless', low=-1, high=1),
    _P('controller.u_max', 0.37, 'highest command, C/m^2', read_only=False, low=-10.0,
       high=10.0),
    _P('weights.Ws.order', _W.Ws.order, 'W_s Chebyshev band-pass order (even)',
       read_only=False, low=2, high=20),
    _P('weights.Ws.low', _W.Ws.low, 'W_s lower edge, Hz', read_only=False, low=1e-6, high=1e6),
    _P('weights.Ws.high', _W.Ws.high, 'W_s upper edge, Hz', read_only=False, low=1e-6, high=1e6),
    _P('weights.Ws.gain', _W.Ws.gain, 'W_s gain: line noise s, design length units '
       '(design.length_scale: um) per unit input', read_only=False, low=0.0, high=1e6),
    _P('weights.Wn.order', _W.Wn.order, 'W_n Butterworth high-pass order', read_only=False, low=1,
       high=10),
    _P('weights.Wn.corner', _W.Wn.corner, 'W_n corner, Hz', read_only=False, low=1e-6, high=1e6),
    _P('weights.Wn.gain', _W.Wn.gain, 'W_n gain: sensor noise n, design length units (um) per '
       'unit input', read_only=False, low=0.0, high=1e6),
    _P('weights.Wr.order', _W.Wr.order, 'W_r Chebyshev band-pass order (even)',
       read_only=False, low=2, high=20),
    _P('weights.Wr.low', _W.Wr.low, 'W_r lower edge, Hz', read_only=False, low=1e-6, high=1e6),
    _P('weights.Wr.high', _W.Wr.high, 'W_r upper edge, Hz', read_only=False, low=1e-6, high=1e6),
    _P('weights.Wr.gain', _W.Wr.gain, 'W_r gain: reference r, design length units (um) per unit '
       'input', read_only=False, low=0.0, high=1e6),
    _P('weights.Wd.order', _W.Wd.order, 'W_d Butterworth low-pass order', read_only=False, low=1,
       high=10),
    _P('weights.Wd.corner', _W.Wd.corner, 'W_d corner, Hz', read_only=False, low=1e-6, high=1e6),
    _P('weights.Wd.gain', _W.Wd.gain, 'W_d gain: disturbance d at the plant input, C/m^2 per unit '
       'input (the thesis in these units: 1e-6, see docs/closed_loop.md)', read_only=False,
       low=0.0, high=1e6),
    _P('weights.gamma_e', _W.gamma_e, 'W_e = gamma_e / (s + eps_e) on the error e in design '
       'length units (um): gain, rad/s', read_only=False, low=1e-9, high=1e9),
    _P('weights.eps_e', _W.eps_e, 'W_e pole, rad/s', read_only=False, low=0.0, high=1e6),
    _P('weights.Wu', _W.Wu, 'W_u on the command u: per C/m^2, against W_e e (the thesis in '
       'these units: 5)', read_only=False, low=0.0, high=1e9),
    _P('design.length_scale', 1.0e6, 'length unit of the design, 1/m (1e6: micrometres)',
       low=1.0, high=1e12),
    _P('design.gamma_backoff', 1.1, 'H-infinity: design at this multiple of the optimal gamma '
       '(1: the optimum, whose Riccati solutions are near singular), dimensionless',
       read_only=False, low=1.0, high=100.0),
    _P('design.gain_span', [1.0, 1.0], 'plant gains [low, high] (dimensionless) the sampled '
       'loop must stay stable for: the hysteresis seen through the inverse filter '
       '(docs/closed_loop.md); under either design.verdict a live redesign that does not '
       'cover it is refused, and a new span the running design does not cover is refused '
       'at once', read_only=False, low=1e-6, high=1e6),
    _P('design.delay_steps', -1, 'periods of transport delay the design and its margins '
       'assume, an integer: 0 (the lockstep graph: each command is applied at the step it '
       'was computed for), 1 (realtime: a round trip through the nodes takes about one '
       'period), or -1: from the stage\'s mode (plant.stage_node: 1 if realtime, else 0; '
       'the offline engine: its file\'s stage section)', read_only=False, low=-1, high=100),
    _P('design.timeout', 60.0, 'time limit of one synthesis, s', read_only=False, low=0.01,
       high=3600.0),
    _P('design.verdict', VERDICTS[0], 'what a live redesign must pass to be switched in, '
       'besides design.gain_span (the sampled loop stable for constant plant gains over it): '
       'describing_function (also: the stage\'s hysteresis through the filter node\'s '
       'filter, its lag included, must close no limit cycle; the node reads both nodes\' '
       'parameters, plant.stage_node and design.filter_node, and waits plant.stage_wait s '
       'for them) or frozen_gain (the span alone)', read_only=False, choices=VERDICTS),
    _P('design.filter_node', 'inverse_filter', 'design.verdict describing_function: the '
       'inverse-filter node whose filter.* parameters the verdict uses (relative names '
       'resolve in the controller\'s namespace)', read_only=False),
    _P('plant.source', 'parameters', "where the design plant comes from: parameters "
       "(plant.m, plant.c, plant.k, plant.gamma_r) or stage (the one-mode plant of the stage's "
       "configured actuator, rod or shell: LinearActuator.design_plant; the controller node "
       "reads the actuator parameters from plant.stage_node's parameter service, the offline "
       "engine from the same file's stage section, and plant.* then follow it)",
       choices=PLANT_SOURCES),
    _P('plant.stage_node', 'stage_sim', 'plant.source stage: the stage node whose parameters '
       'the controller node reads (relative names resolve in its namespace)'),
    _P('plant.stage_wait', 30.0, 'plant.source stage: how long the controller node waits for '
       "that node's parameter service before it gives up (exit 2), s", low=0.1, high=3600.0),
    _P('plant.m', _PLANT.m, 'design plant mass m, kg (3.64)', read_only=False, low=1e-9,
       high=1e6),
    _P('plant.c', _PLANT.c, 'design plant damping c, N s/m', read_only=False, low=0.0, high=1e12),
    _P('plant.k', _PLANT.k, 'design plant stiffness k, N/m', read_only=False, low=1e-9,
       high=1e15),
    _P('plant.gamma_r', _PLANT.gamma_r, 'design plant coupling gamma_r, N per C/m^2',
       read_only=False, low=1e-12, high=1e12),
)

FILTER_PARAMETERS: Tuple[ParameterSpec, ...] = (
    WATCH_PARAMETER,
    _P('filter.type', 'model', 'model (HEM inverse) | linear (scaling) | none (Fig. 5.3)',
       read_only=False, choices=FILTER_KINDS),
    _P('filter.model_params', '', 'parameter file of the identified model (hysteresis.*); '
       'empty: the shipped config/filter_lognormal_n48.yaml', read_only=False),
    _P('filter.model_node', '', 'node section of that file (empty: the first with '
       'hysteresis parameters)', read_only=False),
    _P('filter.E_min', -3.0e6, 'lowest output field, V/m', read_only=False, low=-1e8,
       high=1e8),
    _P('filter.E_max', 3.0e6, 'highest output field, V/m', read_only=False, low=-1e8,
       high=1e8),
    _P('filter.P_max', 0.375, 'linear filter: polarization at E_max, C/m^2', read_only=False,
       low=1e-9, high=10.0),
    _P('filter.sensitivity', 0.0, 'linear filter calibrated: the stage\'s displacement per '
       'field s, m per V/m; E = E_centre + (rod_gain u - centre) / s (0: E = u E_max / P_max)',
       read_only=False, low=0.0, high=1.0),
    _P('filter.centre', 0.0, 'calibrated linear filter: the displacement at E_centre, m',
       read_only=False, low=-1.0, high=1.0),
    _P('filter.E_centre', 0.0, 'calibrated linear filter: the field at the centre, V/m',
       read_only=False, low=-1e8, high=1e8),
    _P('control_period', _PERIOD.default, 'loop period, s (the stage\'s control_period): the '
       'time step of a model with thermal activation', low=_PERIOD.low, high=_PERIOD.high),
    _P('filter.poling_field', 0.0, 'model filter: the model follows the poling its stage had '
       '(the stage\'s poling.field) before t = 0, V/m (0: none)', low=-1e8, high=1e8),
    _P('filter.poling_rest', 10.0, 'model filter: the stage\'s poling.rest, s', low=0.0,
       high=60.0),
    _P('filter.adaptive', False, 'model filter: re-identify the kernel weights online from the '
       'fields applied and the stage/measurement they produced '
       '(afm_controllers.loop.adaptive_loop)',
       read_only=False),
    _P('filter.adaptive_window', 0.5, 'adaptive: length of each re-identification window, s',
       read_only=False, low=1e-3, high=1e3),
    _P('filter.adaptive_blend', 0.1, 'adaptive: ramp time of the bumpless weight swap, s',
       read_only=False, low=1e-6, high=1e3),
    _P('filter.rod_gain', RodParameters().static_gain,
       'adaptive and calibrated linear: the rod\'s static gain gamma_r / k, m per C/m^2 '
       '(P = y / gain; the default is the default rod\'s)', read_only=False, low=1e-12,
       high=1.0),
)

REFERENCE_PARAMETERS: Tuple[ParameterSpec, ...] = (
    WATCH_PARAMETER,
    _P('reference.kind', 'crcs', 'crcs (constant-ramp-constant-sine) | triangle | sine | step '
       '| csv', read_only=False, choices=REFERENCE_KINDS),
    _P('reference.r0', 0.0, 'crcs: first constant, m', read_only=False, low=-1.0, high=1.0),
    _P('reference.r1', 15.0e-6, 'crcs: second constant (sine centre), m', read_only=False,
       low=-1.0, high=1.0),
    _P('reference.t1', 0.5, 'crcs: ramp start; step: step time, s', read_only=False, low=0.0,
       high=1e6),
    _P('reference.t2', 1.5, 'crcs: ramp end, s', read_only=False, low=0.0, high=1e6),
    _P('reference.t3', 2.0, 'crcs: sine start, s', read_only=False, low=0.0, high=1e6),
    _P('reference.amplitude', 10.0e-6, 'sine/triangle/step amplitude, m', read_only=False,
       low=-1.0, high=1.0),
    _P('reference.frequency', 0.25, 'sine/triangle frequency, Hz', read_only=False, low=1e-6,
       high=1e5),
    _P('reference.offset', 0.0, 'triangle/sine/step offset, m', read_only=False, low=-1.0,
       high=1.0),
    _P('reference.csv_path', '', 'csv: file with columns t (s), r (m)', read_only=False),
)

_SPECS = {s.name: s for s in CONTROLLER_PARAMETERS + FILTER_PARAMETERS + REFERENCE_PARAMETERS}


def check_control_value(name: str, value: Any) -> Optional[str]:
    """Return why ``value`` is not acceptable for ``name``, or ``None``."""
    return check_named(_SPECS, name, value)


def _get(p: Mapping[str, Any], name: str) -> Any:
    return p.get(name, _SPECS[name].default)


def gains_from(p: Mapping[str, Any]) -> PIGains:
    """Return the PI-family gains of a flat mapping (``controller.type`` in pi|p|onoff)."""
    return PIGains(law=_get(p, 'controller.type'), Kc=float(_get(p, 'controller.Kc')),
                   Ti=float(_get(p, 'controller.Ti')), e0=float(_get(p, 'controller.e0')),
                   u0=float(_get(p, 'controller.u0')), u_min=float(_get(p, 'controller.u_min')),
                   u_max=float(_get(p, 'controller.u_max')))


def weights_from(p: Mapping[str, Any]) -> Weights:
    """Return the Chapter 6 weights of a flat mapping."""

    def g(name: str) -> Any:
        return _get(p, f'weights.{name}')
    return Weights(Ws=BandPass(int(g('Ws.order')), float(g('Ws.low')), float(g('Ws.high')),
                               gain=float(g('Ws.gain'))),
                   Wn=Butterworth(int(g('Wn.order')), float(g('Wn.corner')), 'highpass',
                                  float(g('Wn.gain'))),
                   Wr=BandPass(int(g('Wr.order')), float(g('Wr.low')), float(g('Wr.high')),
                               gain=float(g('Wr.gain'))),
                   Wd=Butterworth(int(g('Wd.order')), float(g('Wd.corner')), 'lowpass',
                                  float(g('Wd.gain'))),
                   gamma_e=float(g('gamma_e')), eps_e=float(g('eps_e')), Wu=float(g('Wu')))


def stage_plant(p: Mapping[str, Any], actuator: Any) -> Dict[str, Any]:
    """Return ``p`` with ``plant.*`` from ``actuator`` when ``plant.source`` is ``stage``.

    ``actuator`` is the stage's :class:`afm_stage_sim.plant.rod.LinearActuator`
    (``stage.actuator``); with ``plant.source: parameters`` ``p`` is returned as
    it is (a copy).
    """
    out = dict(p)
    if _get(p, 'plant.source') == 'stage':
        m, c, k, gamma_r = actuator.design_plant()
        out.update({'plant.m': float(m), 'plant.c': float(c), 'plant.k': float(k),
                    'plant.gamma_r': float(gamma_r)})
    return out


def plant_from(p: Mapping[str, Any]) -> PlantParameters:
    """Return the lumped-rod design plant of a flat mapping."""
    return PlantParameters(float(_get(p, 'plant.m')), float(_get(p, 'plant.c')),
                           float(_get(p, 'plant.k')), float(_get(p, 'plant.gamma_r')))


def delay_steps_from(p: Mapping[str, Any], stage_mode: str = 'lockstep') -> Tuple[int, str]:
    """Return ``(d, why)``: the periods of loop delay to design for, and where ``d`` came from.

    ``design.delay_steps`` if it is 0 or more; -1 takes it from ``stage_mode``
    (:data:`STAGE_MODES`).
    """
    value = int(_get(p, 'design.delay_steps'))
    if value >= 0:
        return value, 'design.delay_steps'
    if value != -1 or stage_mode not in STAGE_MODES:
        raise ControllerError(f'design.delay_steps -1 takes the delay from the stage\'s mode '
                              f'({" or ".join(STAGE_MODES)}), got {value} and mode '
                              f'{stage_mode!r}')
    return STAGE_MODES[stage_mode], f'design.delay_steps -1: the stage runs {stage_mode}'


def make_controller(p: Mapping[str, Any], *, actuator: Any = None,
                    stage_mode: str = 'lockstep', cache: bool = False):
    """Return ``(controller, report)``: a PI-family controller or a discretized design.

    With ``plant.source: stage`` the design plant is ``actuator``'s
    (:func:`stage_plant`), which must then be given.  ``stage_mode`` is the
    stage's ``mode``, for ``design.delay_steps: -1`` (the offline engine's loop is
    lockstep).  The design plant and the sampled margins both carry the loop
    delay, and the report says which delay and why.  ``cache``: take the result
    from :mod:`afm_controllers.design_cache` when these parameters were designed
    before (the controller node's start), else design and store it.
    """
    if _get(p, 'plant.source') == 'stage':
        if actuator is None:
            raise ControllerError("plant.source is stage, but no stage actuator was given to "
                                  "design for (the offline engine passes the file's stage)")
        p = stage_plant(p, actuator)
    kind = _get(p, 'controller.type')
    if kind not in CONTROLLER_TYPES:
        raise ControllerError(f'unknown controller.type {kind!r}; choose one of '
                              f'{", ".join(CONTROLLER_TYPES)}')
    gain_span_from(p)
    delay_steps_from(p, stage_mode)
    if not cache:
        return _design_controller(p, actuator, stage_mode)
    from afm_controllers.design_cache import cached_controller
    return cached_controller(
        {spec.name: _get(p, spec.name) for spec in CONTROLLER_PARAMETERS
         if spec.name not in NOT_DESIGN}, stage_mode,
        lambda: _design_controller(p, actuator, stage_mode),
        lambda: PIController(gains_from(p), float(_get(p, 'control_period'))))


def _design_controller(p: Mapping[str, Any], actuator: Any, stage_mode: str):
    import control

    from afm_controllers.design.margins import loop_margins
    from afm_controllers.design.robust import design
    plant = plant_from(p)
    source = (f"the stage's {actuator.describe()}" if _get(p, 'plant.source') == 'stage'
              else 'plant.*')
    about = (f'design plant ({source}): m = {plant.m:.4g} kg, c = {plant.c:.4g} N s/m, '
             f'k = {plant.k:.4g} N/m, gamma_r = {plant.gamma_r:.4g} N per C/m^2')
    kind = _get(p, 'controller.type')
    dt = float(_get(p, 'control_period'))
    span = gain_span_from(p)
    delay, why = delay_steps_from(p, stage_mode)
    delay_note = f'loop delay {delay} period{"" if delay == 1 else "s"} ({why})'
    if kind in LAWS:
        gains = gains_from(p)
        pi = PIController(gains, dt)
        law = pi.linear_law()
        if law is not None:
            pi.margins = loop_margins(law, plant, dt, delay)
        return pi, '; '.join([f'{kind}: Kc = {gains.Kc:g}, Ti = {gains.Ti:g} s',
                              robustness_report(pi.margins, span), delay_note, about])
    result = design(kind, plant, weights_from(p),
                    length_scale=float(_get(p, 'design.length_scale')),
                    gamma_backoff=float(_get(p, 'design.gamma_backoff')),
                    timeout=float(_get(p, 'design.timeout')), delay=delay * dt)
    ctl = result.discretize(dt, u_min=float(_get(p, 'controller.u_min')),
                            u_max=float(_get(p, 'controller.u_max')))
    ctl.margins = loop_margins(control.ss(ctl.A, ctl.B, ctl.C, ctl.D, dt), plant, dt, delay)
    ctl.performance = result.performance          # gamma or the H2 norm
    return ctl, '; '.join([result.summary(), robustness_report(ctl.margins, span),
                           delay_note, *result.notes, about])


def gain_span_from(p: Mapping[str, Any]) -> Tuple[float, float]:
    """Return ``design.gain_span`` as ``(low, high)``: plant gains the design must tolerate."""
    span = [float(v) for v in _get(p, 'design.gain_span')]
    if len(span) != 2 or not 0.0 < span[0] <= span[1] < math.inf:
        raise ControllerError(f'design.gain_span must be [low, high] with 0 < low <= high, '
                              f'got {span}')
    return (span[0], span[1])


def robustness_report(margins: Optional[LoopMargins], span: Tuple[float, float],
                      describing: Optional['DescribingVerdict'] = None) -> str:
    """Return the margins, the frozen-gain check of ``span`` and the robustness verdict.

    The frozen-gain check (the interval of constant plant gains against the
    hysteresis's gain ``span``) does not see the hysteresis's lag, so it never says
    "robust" alone: the verdict is the describing function's (``describing``, from
    :func:`afm_controllers.design.describing.describe_loop`), or, without one, the
    report says the lag was not checked.
    """
    if margins is None:
        return 'margins: none (on/off is not a linear law)'
    frozen = (f'stable with frozen gains over the hysteresis gain span ({span[0]:.3g}, '
              f'{span[1]:.3g})' if margins.covers(span) else not_robust_reason(margins, span))
    if describing is None:
        verdict = ('the hysteresis\'s lag not checked (the describing function: '
                   'afm-sim --describe, design.verdict)')
    elif describing.robust:
        verdict = f'{describing.summary()}: robust to the hysteresis'
    else:
        verdict = f'NOT robust to the hysteresis: {describing.summary()}'
    return f'sampled loop {margins.summary()}; {frozen}; {verdict}'


def report_with_verdict(report: str, margins: Optional[LoopMargins], span: Tuple[float, float],
                        describing: Optional['DescribingVerdict']) -> str:
    """Return a design ``report`` whose robustness part carries ``describing``'s verdict.

    The report (of :func:`make_controller`, or the design cache's, made by the same
    code) holds :func:`robustness_report` without a verdict; that part is replaced.
    """
    return report.replace(robustness_report(margins, span),
                          robustness_report(margins, span, describing))


def not_robust_reason(margins: LoopMargins, span: Tuple[float, float]) -> str:
    """Return why the frozen-gain interval of ``margins`` does not cover the gain ``span``."""
    low, high = margins.gain_interval
    return (f'NOT stable with frozen gains over the hysteresis gain span: the loop is stable '
            f'for plant gain k in ({low:.3g}, {high:.3g}) only, and the hysteresis through the '
            f'filter spans ({span[0]:.3g}, {span[1]:.3g}) (design.gain_span)')


#: The filter model a ``model`` filter inverts when ``filter.model_params`` is empty.
DEFAULT_FILTER_MODEL = 'package://afm_stage/config/filter_lognormal_n48.yaml'


def default_filter_model() -> str:
    """Return the shipped filter model file (installed share/ or the source tree)."""
    return resolve_path(DEFAULT_FILTER_MODEL)


def make_filter(p: Mapping[str, Any]) -> Union[InverseFilter, 'OnlineInverse']:
    """Return the inverse filter of a flat mapping (loads the identified model file).

    An :class:`InverseFilter`, or with ``filter.adaptive`` an
    :class:`afm_controllers.loop.adaptive_loop.OnlineInverse` (same ``step``; it also
    ``observe``s measurements).
    """
    kind = _get(p, 'filter.type')
    model = None
    if kind == 'model':
        from afm_stage_sim.hysteresis.schema import model_from_parameters
        from afm_stage_sim.io.parameter_file import load_parameter_file, select_node
        path = _get(p, 'filter.model_params') or default_filter_model()
        node = _get(p, 'filter.model_node') or None
        model = model_from_parameters(select_node(load_parameter_file(path), node))
    if bool(_get(p, 'filter.adaptive')):
        if model is None:
            raise ControllerError(f"filter.adaptive needs filter.type 'model', got {kind!r}")
        from afm_controllers.loop.adaptive_loop import OnlineInverse
        return OnlineInverse(model, gain=float(_get(p, 'filter.rod_gain')),
                             E_min=float(_get(p, 'filter.E_min')),
                             E_max=float(_get(p, 'filter.E_max')),
                             period=float(_get(p, 'control_period')),
                             window=float(_get(p, 'filter.adaptive_window')),
                             blend=float(_get(p, 'filter.adaptive_blend')))
    E_max = float(_get(p, 'filter.E_max'))
    P_max, E_offset = float(_get(p, 'filter.P_max')), 0.0
    s = float(_get(p, 'filter.sensitivity'))
    if s > 0.0 and kind == 'linear':
        # E = E_c + (g u - y_c) / s, as the affine scaling E = E_offset + u E_max / P_max.
        gain = float(_get(p, 'filter.rod_gain'))
        P_max = E_max * s / gain
        E_offset = float(_get(p, 'filter.E_centre')) - float(_get(p, 'filter.centre')) / s
    out = InverseFilter(kind, model, E_min=float(_get(p, 'filter.E_min')), E_max=E_max,
                        P_max=P_max, E_offset=E_offset, period=float(_get(p, 'control_period')))
    poling = float(_get(p, 'filter.poling_field'))
    if poling != 0.0 and model is not None:
        from afm_stage_sim.errors import ModelError
        from afm_stage_sim.plant.stage import poling_history
        try:
            out.follow(poling_history(poling, float(_get(p, 'filter.poling_rest')),
                                      out.period))
        except ModelError as err:
            raise ControllerError(str(err)) from err
    return out


def make_reference(p: Mapping[str, Any]) -> Reference:
    """Return the reference trajectory of a flat mapping."""
    return Reference(kind=_get(p, 'reference.kind'), r0=float(_get(p, 'reference.r0')),
                     r1=float(_get(p, 'reference.r1')), t1=float(_get(p, 'reference.t1')),
                     t2=float(_get(p, 'reference.t2')), t3=float(_get(p, 'reference.t3')),
                     amplitude=float(_get(p, 'reference.amplitude')),
                     frequency=float(_get(p, 'reference.frequency')),
                     offset=float(_get(p, 'reference.offset')),
                     csv_path=_get(p, 'reference.csv_path'))
