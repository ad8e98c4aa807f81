"""Design sweeps and Monte Carlo studies of the closed loop, one Dask task per run.

A :class:`Study` is a base closed-loop parameter file, a grid (the cartesian
product of ``--set NAME=V1,V2,...``) and optional Monte Carlo draws
(``--draw NAME=DIST(args)``, ``N`` draws from one seed).  Each run is the
offline engine (:mod:`afm_controllers.loop.engine`, what ``afm-sim`` runs) on the
base sections with that run's values, returned as one row: the varied values
under their dotted names, the tracking errors, the saturation time, the design's
margins, the wall time and the Dask worker that ran it.

Parameter names are those of the nodes' schemas; each belongs to one node
section (``controller.*``, ``weights.*``, ``design.*``, ``plant.*``: the
controller; ``filter.*``: the inverse filter; ``reference.*``: the reference;
everything else of the stage, ``control_period`` included).  Every value is
checked against its schema before any task is submitted.

A base file with a ``scanner`` section (config/scan.yaml) makes a study of virtual
scans (:mod:`afm_controllers.scan`, what ``afm-scan`` runs, one process per run): the
scanner's parameters by name (``scan.line_rate``, ``sample.pitch``), an axis node's
parameter for one axis with its prefix (``x.controller.Kc``) or for both lateral axes
without one (``controller.Kc``); the z loop's with ``z.`` (``z.controller.Ti``, with
``scan.z_loop: true``; tapping mode's ``tapping.*`` with ``scan.mode: tapping``); the rows
hold the image metrics (:data:`SCAN_METRICS`; the z loop's figures are NaN without it,
the pinned fraction without tapping mode, the learned x errors without ``feedforward.type
ilc``).

Draws use common random numbers: draw ``i`` is the same for every grid point,
so designs are compared on the same stages.  Distributions:
``normal(mean, std)``, ``lognormal(median, sigma)`` (``ln X ~ N(ln median,
sigma^2)``), ``uniform(low, high)``, and ``randint(low, high)`` (inclusive, for
integers such as ``sensor.seed``).
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import re
import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from afm_controllers.errors import ControllerError
from afm_controllers.schema import (CONTROLLER_PARAMETERS, FILTER_PARAMETERS,
                                    REFERENCE_PARAMETERS)
from afm_msgs_py.parameters import ParameterSpec, check_against
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.plant.schema import ALL_STAGE_PARAMETERS

__all__ = ['SweepError', 'Distribution', 'Study', 'Run', 'parse_set', 'parse_draw',
           'section_of', 'run_one', 'scalar_value', 'study_kind', 'METRICS', 'SCAN_METRICS',
           'DISTRIBUTIONS']


class SweepError(ControllerError):
    """A sweep that cannot be set up: a bad name, value, distribution or output folder."""


#: Columns every row has after the varied parameters.
METRICS = ('rms_error_m', 'max_error_m', 'saturated_s', 'stable_gain_low', 'stable_gain_high',
           'phase_margin_deg', 'disk_margin', 'performance')
#: Columns of a scan study's rows (afm-scan's metrics.json names).
SCAN_METRICS = ('x_feature_error_p95_m', 'x_feature_error_max_m', 'x_feature_error_rms_m',
                'trace_retrace_offset_m',
                'x_pitch_error_pct', 'x_nonlinearity_m', 'x_position_error_rms_m',
                'y_position_error_rms_m', 'height_rms_error_m', 'features_reliable',
                'step_height_error_m', 'step_height_error_pct',
                'step_height_at_tip_error_pct', 'edge_width_up_m',
                'edge_width_down_m',
                'overshoot_pct', 'parachuting_max_m', 'free_intervals',
                'free_pixel_fraction', 'pinned_pixel_fraction',
                'x_position_error_rms_learned_m', 'x_position_error_max_learned_m',
                'trace_retrace_offset_learned_m')
#: The two figures a report plots and the third it tabulates, per kind of study.
HEADLINES = {'loop': ('rms_error_m', 'max_error_m', 'saturated_s'),
             'scan': ('x_position_error_rms_m', 'x_feature_error_p95_m',
                      'trace_retrace_offset_m'),
             'z_scan': ('parachuting_max_m', 'edge_width_down_m', 'step_height_error_m')}
DISTRIBUTIONS = ('normal', 'lognormal', 'uniform', 'randint')

_SECTION_OF: Dict[str, Tuple[str, ParameterSpec]] = {}
for _section, _specs in (('stage_sim', ALL_STAGE_PARAMETERS),
                         ('controller', CONTROLLER_PARAMETERS),
                         ('inverse_filter', FILTER_PARAMETERS),
                         ('reference', REFERENCE_PARAMETERS)):
    for _spec in _specs:
        # control_period is the stage's: the offline engine gives it to the others.
        _SECTION_OF.setdefault(_spec.name, (_section, _spec))


def study_kind(sections: Dict[str, Dict[str, Any]]) -> str:
    """Return ``scan`` for a scan file's sections (a ``/scanner`` one), else ``loop``."""
    return 'scan' if '/scanner' in sections else 'loop'


def section_of(name: str, kind: str = 'loop') -> Tuple[str, ParameterSpec]:
    """Return the node section and the schema entry of parameter ``name``.

    In a scan study (``kind='scan'``) the section is ``/scanner``, ``/x/<node>``,
    ``/y/<node>`` or ``/z/<node>`` for a prefixed axis parameter, and ``/*/<node>``
    (both lateral axes) for one without a prefix.

    Examples
    --------
    >>> section_of('weights.Wd.gain')[0]
    'controller'
    >>> section_of('hysteresis.eta')[0]
    'stage_sim'
    >>> section_of('scan.line_rate', 'scan')[0], section_of('x.controller.Kc', 'scan')[0]
    ('/scanner', '/x/controller')
    """
    if kind == 'scan':
        return _scan_section_of(name)
    found = _SECTION_OF.get(name)
    if found is None:
        close = difflib.get_close_matches(name, list(_SECTION_OF), n=3)
        hint = f'; did you mean {", ".join(close)}?' if close else \
            ' (names are the nodes\' parameters: controller.Kc, hysteresis.eta, ...)'
        raise SweepError(f'unknown parameter {name!r}{hint}')
    return found


def _scan_section_of(name: str) -> Tuple[str, ParameterSpec]:
    from afm_controllers.scan.schema import SCANNER_PARAMETERS
    for spec in SCANNER_PARAMETERS:
        if spec.name == name and name != 'control_period':
            return '/scanner', spec
    axis, _, rest = name.partition('.')
    prefixed = axis in ('x', 'y', 'z') and bool(rest)
    try:
        section, spec = section_of(rest if prefixed else name)
    except SweepError:
        scanner = [s.name for s in SCANNER_PARAMETERS]
        close = difflib.get_close_matches(name, scanner + list(_SECTION_OF), n=3)
        hint = f'; did you mean {", ".join(close)}?' if close else ''
        raise SweepError(f'unknown scan parameter {name!r}{hint} (the scanner\'s, or an axis '
                         'node\'s: x.controller.Kc for one axis, controller.Kc for both '
                         'lateral ones, z.controller.Kc for the z loop)'
                         ) from None
    if section == 'reference':
        raise SweepError(f'{name}: a scan\'s references are its raster\'s (scan.*)')
    return (f'/{axis}/{section}' if prefixed else f'/*/{section}'), spec


def _coerce(spec: ParameterSpec, value: Any) -> Any:
    """Return ``value`` as the type of ``spec`` where that loses nothing (``300`` -> ``300.0``)."""
    if isinstance(spec.default, float) and isinstance(value, int) and \
            not isinstance(value, bool):
        return float(value)
    return value


def scalar_value(text: str) -> Any:
    """Parse one command-line value: an integer, a number, true/false, or a string."""
    stripped = text.strip()
    if re.fullmatch(r'[+-]?\d+', stripped):
        return int(stripped)
    try:
        return float(stripped)
    except ValueError:
        pass
    if stripped.lower() in ('true', 'false'):
        return stripped.lower() == 'true'
    return stripped


def _checked(name: str, spec: ParameterSpec, value: Any, what: str) -> Any:
    value = _coerce(spec, value)
    reason = check_against(spec, value)
    if reason:
        raise SweepError(f'{what}: {reason}')
    return value


def parse_set(text: str, kind: str = 'loop') -> Tuple[str, List[Any]]:
    """Parse ``NAME=V1,V2,...`` of ``--set`` into the name and its checked values.

    Examples
    --------
    >>> parse_set('controller.Kc=200,300')
    ('controller.Kc', [200.0, 300.0])
    """
    name, sep, values = text.partition('=')
    name = name.strip()
    if not sep or not name or not values.strip():
        raise SweepError(f'--set {text!r}: expected NAME=V1,V2,... (e.g. controller.Kc=200,300)')
    _, spec = section_of(name, kind)
    if isinstance(spec.default, list):
        raise SweepError(f'--set {name}: array parameters cannot be swept')
    parsed = [_checked(name, spec, scalar_value(v), f'--set {name}') for v in values.split(',')]
    if len(set(map(repr, parsed))) != len(parsed):
        raise SweepError(f'--set {name}: a value is given twice in {values!r}')
    return name, parsed


@dataclass(frozen=True)
class Distribution:
    """A named distribution of one parameter's Monte Carlo draws."""

    name: str
    kind: str
    args: Tuple[float, ...]

    def sample(self, rng: np.random.Generator) -> Any:
        """Draw one value."""
        a, b = self.args
        if self.kind == 'normal':
            return float(rng.normal(a, b))
        if self.kind == 'lognormal':
            return float(a * math.exp(rng.normal(0.0, b)))
        if self.kind == 'uniform':
            return float(rng.uniform(a, b))
        return int(rng.integers(int(a), int(b), endpoint=True))


def parse_draw(text: str, study: str = 'loop') -> Distribution:
    """Parse ``NAME=DIST(a,b)`` of ``--draw``.

    Examples
    --------
    >>> parse_draw('hysteresis.eta=lognormal(1.03e7, 0.1)')
    Distribution(name='hysteresis.eta', kind='lognormal', args=(10300000.0, 0.1))
    """
    name, sep, rest = text.partition('=')
    name = name.strip()
    match = re.fullmatch(r'\s*(\w+)\s*\(([^()]*)\)\s*', rest)
    if not sep or not match:
        raise SweepError(f'--draw {text!r}: expected NAME=DIST(a,b) with DIST one of '
                         f'{", ".join(DISTRIBUTIONS)} (e.g. hysteresis.eta=normal(1.03e7,1e6))')
    kind = match.group(1)
    if kind not in DISTRIBUTIONS:
        raise SweepError(f'--draw {name}: unknown distribution {kind!r}; choose one of '
                         f'{", ".join(DISTRIBUTIONS)}')
    try:
        args = tuple(float(v) for v in match.group(2).split(','))
    except ValueError as err:
        raise SweepError(f'--draw {name}: {kind} takes two numbers, got '
                         f'{match.group(2)!r}') from err
    if len(args) != 2 or not all(math.isfinite(v) for v in args):
        raise SweepError(f'--draw {name}: {kind} takes two finite numbers, got '
                         f'{match.group(2)!r}')
    _, spec = section_of(name, study)
    integer = isinstance(spec.default, int) and not isinstance(spec.default, bool)
    if integer != (kind == 'randint') or isinstance(spec.default, (bool, str, list)):
        want = 'randint(low, high)' if integer else 'normal, lognormal or uniform'
        raise SweepError(f'--draw {name}: a {type(spec.default).__name__} parameter; draw it '
                         f'with {want}')
    a, b = args
    if kind in ('normal', 'lognormal') and not b > 0 or kind == 'lognormal' and not a > 0:
        raise SweepError(f'--draw {name}: {kind}({a:g}, {b:g}) needs a positive spread'
                         f'{" and median" if kind == "lognormal" else ""}')
    if kind in ('uniform', 'randint') and not a < b:
        raise SweepError(f'--draw {name}: {kind}({a:g}, {b:g}) needs low < high')
    return Distribution(name, kind, args)


@dataclass(frozen=True)
class Run:
    """One run of a study: its values (dotted names) and, for draws, the draw index."""

    key: str
    values: Dict[str, Any]
    draw: Optional[int] = None


def _key(values: Dict[str, Any], draw: Optional[int]) -> str:
    text = json.dumps({'values': values, 'draw': draw}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@dataclass
class Study:
    """A grid (and optional draws) over a base closed-loop file, run by the offline engine."""

    sections: Dict[str, Dict[str, Any]]
    grid: List[Tuple[str, List[Any]]] = field(default_factory=list)
    draws: List[Distribution] = field(default_factory=list)
    n_draws: int = 0
    seed: int = 0
    duration: float = 4.0
    after: float = 2.0
    controller: Optional[str] = None
    filter_kind: Optional[str] = None

    @property
    def kind(self) -> str:
        """Return ``loop`` (closed-loop runs) or ``scan`` (virtual scans)."""
        return study_kind(self.sections)

    @property
    def metrics(self) -> Tuple[str, ...]:
        """Return the figure columns of this kind of study's rows."""
        return SCAN_METRICS if self.kind == 'scan' else METRICS

    @property
    def headline(self) -> Tuple[str, str, str]:
        """Return the two columns a report plots and the third it tabulates.

        A scan study with the z loop closed (``scan.z_loop``, in its base file or set)
        is headed by the z loop's figures.
        """
        if self.kind == 'scan' and \
                self.sections_for(self.runs()[0]).get('/scanner', {}).get('scan.z_loop'):
            return HEADLINES['z_scan']
        return HEADLINES[self.kind]

    def __post_init__(self) -> None:
        """Check the grid and draws: distinct names, draws with a count, every draw valid."""
        names = [n for n, _ in self.grid] + [d.name for d in self.draws]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise SweepError(f'{", ".join(twice)} varied twice (by --set and/or --draw)')
        if self.draws and self.n_draws < 1:
            raise SweepError('--draw needs --draws N >= 1')
        if self.n_draws and not self.draws:
            raise SweepError('--draws needs at least one --draw NAME=DIST(a,b)')
        if not 0.0 <= self.after < self.duration:
            raise SweepError(f'--after = {self.after} s must lie in [0, --duration = '
                             f'{self.duration} s)')
        self._drawn = self._draw_values()

    @property
    def varied(self) -> List[str]:
        """Return the varied parameter names: the grid's, then the draws'."""
        return [n for n, _ in self.grid] + [d.name for d in self.draws]

    def _draw_values(self) -> List[Dict[str, Any]]:
        rng = np.random.default_rng(self.seed)
        drawn = []
        for index in range(self.n_draws):
            values = {}
            for dist in self.draws:
                spec = section_of(dist.name, self.kind)[1]
                values[dist.name] = _checked(dist.name, spec, dist.sample(rng),
                                             f'draw {index} of --draw {dist.name}')
            drawn.append(values)
        return drawn

    def runs(self) -> List[Run]:
        """Return every run: the grid's cartesian product, times the draws."""
        names = [n for n, _ in self.grid]
        points = [dict(zip(names, combo)) for combo in
                  itertools.product(*(values for _, values in self.grid))] if names else [{}]
        runs = []
        for point in points:
            if not self.draws:
                runs.append(Run(_key(point, None), point))
                continue
            for index, drawn in enumerate(self._drawn):
                values = dict(point, **drawn)
                runs.append(Run(_key(values, index), values, index))
        return runs

    def fingerprint(self) -> str:
        """Return what must match for a folder's rows to be resumed: everything not varied."""
        fixed = {'sections': self.sections, 'duration': self.duration, 'after': self.after,
                 'controller': self.controller, 'filter': self.filter_kind}
        return hashlib.sha256(json.dumps(fixed, sort_keys=True, default=str)
                              .encode()).hexdigest()[:16]

    def sections_for(self, run: Run) -> Dict[str, Dict[str, Any]]:
        """Return the base sections with ``run``'s values set in their node sections."""
        out = {name: dict(values) for name, values in self.sections.items()}
        for name, value in run.values.items():
            section = section_of(name, self.kind)[0]
            if section.startswith('/*/'):                  # an axis node's, on both axes
                for axis in ('x', 'y'):
                    out.setdefault(f'/{axis}/{section[3:]}', {})[name] = value
            elif section.startswith(('/x/', '/y/', '/z/')):
                out.setdefault(section, {})[name.partition('.')[2]] = value
            else:
                out.setdefault(section, {})[name] = value
        return out

    def check_first(self) -> None:
        """Build the first run's loop (stage, filter, controller), to fail before submitting."""
        from afm_controllers.loop.engine import build_loop, loop_steps
        first = self.runs()[0]
        try:
            if self.kind == 'scan':
                from afm_controllers.scan.engine import check_travel, check_z_reach
                from afm_controllers.scan.schema import ScanSetup
                setup = ScanSetup.from_sections(self.sections_for(first),
                                                controller=self.controller,
                                                filter_kind=self.filter_kind)
                check_travel(setup)
                check_z_reach(setup)
                if setup.z is not None:         # the tube's loop builds, or says why not
                    from afm_controllers.scan.z_loop import ZLoop
                    ZLoop(setup.z, setup.cantilever())
                return
            parts = build_loop(self.sections_for(first), controller=self.controller,
                               filter_kind=self.filter_kind)
            loop_steps(self.duration, self.after, parts.stage.period)
        except (AfmStageError, ControllerError) as err:
            raise SweepError(f'the first run ({_describe(first)}) cannot be built: '
                             f'{err}') from err


def _describe(run: Run) -> str:
    text = ', '.join(f'{k} = {v!r}' for k, v in run.values.items()) or 'the base file'
    return text + ('' if run.draw is None else f', draw {run.draw}')


def run_one(sections: Dict[str, Dict[str, Any]], duration: float, after: float,
            controller: Optional[str], filter_kind: Optional[str]) -> Dict[str, Any]:
    """Run one closed loop offline and return its figures (the body of one Dask task).

    A run whose parameters cannot be built or simulated returns its ``error``
    (with NaN figures) instead of raising: a failed run is a row, not a crash.
    Anything else (a worker lost, a bug) raises, and Dask retries the task.
    """
    from afm_controllers.loop.engine import build_loop, loop_steps, simulate
    from afm_controllers.loop.metrics import loop_figures
    start = time.perf_counter()
    scan = study_kind(sections) == 'scan'
    row: Dict[str, Any] = dict.fromkeys(SCAN_METRICS if scan else METRICS, float('nan'))
    row['error'] = ''
    try:
        if scan:
            row.update(_scan_row(sections, controller, filter_kind))
        else:
            parts = build_loop(sections, controller=controller, filter_kind=filter_kind)
            run = simulate(parts, loop_steps(duration, after, parts.stage.period))
            row.update(loop_figures(run, parts.controller, parts.stage.period, after))
    except (AfmStageError, ControllerError, FloatingPointError) as err:
        row['error'] = f'{type(err).__name__}: {err}'
    row['wall_s'] = time.perf_counter() - start
    row['worker'] = _worker_address()
    return row


def _scan_row(sections: Dict[str, Dict[str, Any]], controller: Optional[str],
              filter_kind: Optional[str]) -> Dict[str, Any]:
    """Scan in this process (a worker's) and return the metrics of :data:`SCAN_METRICS`."""
    from afm_controllers.scan.engine import run_scan, scan_metrics
    from afm_controllers.scan.schema import ScanSetup
    setup = ScanSetup.from_sections(sections, controller=controller, filter_kind=filter_kind)
    metrics = scan_metrics(run_scan(setup, workers=1), setup)
    return {name: float(metrics.get(name, float('nan'))) for name in SCAN_METRICS}


def _worker_address() -> str:
    try:
        from distributed import get_worker
        return str(get_worker().address)
    except (ImportError, ValueError):
        return 'local'


def quantiles(values: Sequence[float], qs: Sequence[float] = (0.05, 0.5, 0.95)) -> List[float]:
    """Return the quantiles of the finite ``values`` (NaN if there are none)."""
    finite = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if finite.size == 0:
        return [float('nan')] * len(qs)
    return [float(np.quantile(finite, q)) for q in qs]
