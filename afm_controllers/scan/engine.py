"""The offline scan: both lateral closed loops of Figure 6.1 driven by the raster, imaged.

Each axis is the offline closed-loop engine (:mod:`afm_controllers.loop.engine`, what
``afm-sim`` runs) built from its sections of the scan file, its reference the raster's
(:class:`ArrayReference`: the value for each step index, computed once).  With
``scan.drive: open_loop`` the axis has no controller: :class:`FeedForward` commands the
polarization ``u_k = r_k / g`` (``g`` the actuator's nominal static gain, m per C/m^2)
and the inverse filter turns it into the field, as an uncompensated scanner does: with
the model filter that is the open-loop inverse compensation of Chapter 7; with the
linear one the shipped PZT, driven through its major loop, misses the raster by
micrometres (docs/scan.md).

Without coupling the axes do not interact (the coupling acts at the tip,
:mod:`afm_controllers.scan.imaging`), so they run in two processes side by side, a
block of lines at a time; the image is formed from each block as it arrives, so a scan
stopped early keeps the lines done.  ``workers=1`` runs both in this process: the same
numbers.

With ``scan.z_loop`` the z loop of contact mode (:mod:`afm_controllers.scan.z_loop`)
runs in this process on each block the lateral axes return -- the heights under the
tip are known only then -- while they run the next one, so on two cores the three
loops take little more than the two (docs/benchmarks.md).
"""

from __future__ import annotations

import math
import multiprocessing
import signal
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from afm_controllers.loop.engine import build_loop
from afm_controllers.errors import ControllerError, ScanError
from afm_controllers.loop.loop import check_engine, run_closed_loop
from afm_controllers.loop.metrics import command_limits, saturated
from afm_controllers.scan.imaging import ImageAccumulator, ScanImages
from afm_controllers.scan.raster import Raster
from afm_controllers.scan.schema import AXES, Z_AXIS, ScanSetup
from afm_stage_sim.errors import AfmStageError

__all__ = ['ArrayReference', 'FeedForward', 'AxisLoop', 'ScanRun', 'run_scan', 'scan_metrics',
           'axis_travel', 'check_travel', 'check_z_reach', 'height_range', 'settled_metrics']


class ArrayReference:
    """A reference that returns ``values[k]`` at ``t_k = k * period``."""

    def __init__(self, values: np.ndarray, period: float) -> None:
        """Hold one value per step (a copy: a learned feedforward changes them)."""
        self.values = np.array(values, dtype=float)
        self._rate = 1.0 / period
        self._list = self.values.tolist()     # a list item is read faster than an array's

    def __call__(self, t: float) -> float:
        """Return the value of the step at ``t`` (s)."""
        return self._list[int(round(t * self._rate))]

    def block(self, t: np.ndarray) -> np.ndarray:
        """Return the values at the times ``t`` (s): :meth:`__call__` of each, at once."""
        return self.values[np.rint(t * self._rate).astype(np.int64)]

    def set(self, start: int, values: np.ndarray) -> None:
        """Replace the values of steps ``start...`` (a feedforward learned for them)."""
        v = np.asarray(values, dtype=float)
        self.values[start:start + v.size] = v
        self._list[start:start + v.size] = v.tolist()


class FeedForward:
    """The open-loop drive: ``step(error)`` ignores the error and returns ``r_k / gain``."""

    def __init__(self, reference: ArrayReference, gain: float) -> None:
        """Command step ``k``'s reference through the static gain (m per C/m^2)."""
        self._array = reference.values / gain
        self._values = self._array.tolist()
        self._k = 0

    def kernel_values(self) -> tuple:
        """Return ``(commands, next index)`` for a compiled loop (C/m^2)."""
        return self._array, self._k

    def kernel_advance(self, steps: int) -> None:
        """Account for ``steps`` commands a compiled loop took."""
        self._k += steps

    def step(self, error: float) -> float:
        """Return the next step's polarization command (C/m^2)."""
        u = self._values[self._k]
        self._k += 1
        return u


def axis_travel(sections: Dict[str, Dict[str, Any]], *, open_loop: bool = False) -> tuple:
    """Return an axis's ``(low, high)`` travel (m): its command range times the static gain.

    ``open_loop`` with a calibrated linear drive (``filter.sensitivity``): the range its
    straight line reaches over the filter's fields, ``y_c + s (E - E_c)``.
    """
    from afm_controllers.loop.run_checks import stage_travel
    from afm_controllers.schema import FILTER_PARAMETERS
    from afm_stage_sim.plant.schema import stage_from_parameters
    filt = dict({p.name: p.default for p in FILTER_PARAMETERS}, **sections['inverse_filter'])
    s = float(filt['filter.sensitivity'])
    if open_loop and s > 0.0:
        y_c, E_c = float(filt['filter.centre']), float(filt['filter.E_centre'])
        return (y_c + s * (float(filt['filter.E_min']) - E_c),
                y_c + s * (float(filt['filter.E_max']) - E_c))
    try:
        stage = stage_from_parameters(sections['stage_sim'])
    except AfmStageError as err:
        raise ScanError(str(err)) from err
    return stage_travel(stage, sections['controller'])


def saturation_warnings(run: 'ScanRun') -> List[str]:
    """Return a line for each lateral axis that sat at its limits most of the scan."""
    from afm_controllers.loop.run_checks import SATURATED
    out = []
    for axis, steps in run.saturated_steps.items():
        if run.steps and steps > SATURATED * run.steps:
            out.append(f'the {axis} loop sat at its limits (command at controller.u_min/u_max '
                       f'or the field clamped) {steps / run.steps:.0%} of the scan: the image '
                       'shows the limits, not the controller')
    return out


def check_travel(setup: ScanSetup) -> None:
    """Refuse a raster that needs a stage beyond its travel."""
    for axis in AXES:
        low, high = axis_travel(setup.axes[axis], open_loop=setup.drive == 'open_loop')
        want = setup.raster.stage_ranges()[AXES.index(axis)]
        if want[0] < low or want[1] > high:
            raise ScanError(
                f'the scan needs the {axis} stage from {want[0] * 1e6:.2f} to '
                f'{want[1] * 1e6:.2f} um; its travel is {low * 1e6:.2f} to {high * 1e6:.2f} um '
                '(controller.u_min/u_max times the actuator\'s static gain; open loop, the '
                'calibrated line over the filter\'s fields): a smaller scan or '
                f'scan.centre_{axis} nearer the travel\'s middle')


def height_range(setup: ScanSetup) -> tuple:
    """Return the lowest and highest sample heights (m) over the area the scan commands."""
    x0, x1, y0, y1 = setup.raster.sample_span(setup.offset)
    heights = setup.sample.render(np.linspace(x0, x1, 512), np.linspace(y0, y1, 256))
    return float(np.min(heights)), float(np.max(heights))


def check_z_reach(setup: ScanSetup) -> None:
    """Refuse a z loop whose tube cannot hold the setpoint over the sample's heights.

    At the setpoint the tube is at ``z = h - o`` for every height ``h`` scanned, ``o`` the
    lever's ``height_offset``: ``z_a + delta_sp`` in contact
    (:mod:`afm_controllers.scan.contact`), ``z_a - A_sp`` tapping
    (:mod:`afm_controllers.scan.tapping`).
    """
    if setup.z is None:
        return
    lever = setup.cantilever()
    low, high = axis_travel(setup.z)
    h_low, h_high = height_range(setup)
    held = 'cantilever.setpoint' if lever.mode == 'contact' else 'tapping.setpoint'
    rest = lever.height_offset - lever.approach
    need = (h_low - lever.height_offset, h_high - lever.height_offset)
    if need[0] < low or need[1] > high:
        raise ScanError(
            f'the tube cannot hold the setpoint over this sample: it needs z from '
            f'{need[0] * 1e6:.3f} to {need[1] * 1e6:.3f} um (heights minus '
            f'cantilever.approach and {held}); its travel is '
            f'{low * 1e6:.3f} to {high * 1e6:.3f} um: set cantilever.approach within '
            f'[{(h_high - rest - high) * 1e6:.3f}, {(h_low - rest - low) * 1e6:.3f}] um')


def _parts(axis: str, setup: ScanSetup) -> Any:
    sections = dict(setup.axes[axis], reference={})
    open_loop = setup.drive == 'open_loop'
    try:
        return build_loop(sections, controller='pi' if open_loop else setup.controller,
                          filter_kind=setup.filter_kind)
    except (ControllerError, AfmStageError) as err:
        raise ScanError(f'axis {axis}: {err}') from err


class AxisLoop:
    """One lateral axis's closed loop, run a block of steps at a time."""

    def __init__(self, axis: str, setup: ScanSetup, reference: np.ndarray, *,
                 engine: str = 'auto') -> None:
        """Build the axis's loop from its sections and the raster's references.

        ``engine`` is :func:`afm_controllers.loop.loop.run_closed_loop`'s: ``auto``
        (compiled where it can) or ``python``.
        """
        self.axis = axis
        self.engine = engine
        open_loop = setup.drive == 'open_loop'
        parts = _parts(axis, setup)
        ref = ArrayReference(reference, parts.stage.period)
        controller = parts.controller
        self.report = parts.report
        if open_loop:
            gain = parts.stage.actuator.static_gain
            controller = FeedForward(ref, gain)
            self.report = (f'open loop: the reference through the filter alone, u = r / '
                           f'{gain:.6g} m per C/m^2 (the actuator\'s static gain)')
        self.parts = parts._replace(reference=ref, controller=controller)
        self.learner = None
        if axis == 'x' and not open_loop:
            from afm_controllers.scan.feedforward import line_learner
            self.learner = line_learner(setup.scanner, setup.raster, setup.axes[axis],
                                        parts.stage, parts.controller, ref)
            if self.learner is not None:
                self.report += '\n' + self.learner.describe()
        self._k = 0

    def run(self, steps: int) -> Dict[str, Any]:
        """Run ``steps`` more periods; return their measurement, displacement and field.

        With a learner the run pauses at each line's end to learn the next line's
        feedforward (:mod:`afm_controllers.scan.feedforward`).
        """
        p = self.parts
        ends = [] if self.learner is None else self.learner.boundaries(self._k, self._k + steps)
        pieces = []
        for end in ends + [self._k + steps]:
            n = end - self._k
            if n <= 0:
                continue
            run = run_closed_loop(p.stage, p.controller, p.inverse_filter, p.reference, n,
                                  engine=self.engine)
            if self.learner is not None:
                self.learner.take(self._k, run.measurement)
            self._k = end
            pieces.append(run)
        names = ('measurement', 'displacement', 'field', 'clamped', 'command')
        out = {name: np.concatenate([getattr(r, name) for r in pieces]) if pieces
               else np.empty(0) for name in names}
        at_limit = saturated(out['clamped'], out.pop('command'), command_limits(p.controller))
        result: Dict[str, Any] = dict(out, saturated=at_limit)
        if self.learner is not None:
            result.update(withdrawn_line=self.learner.withdrawn_line,
                          withdrawal=self.learner.withdrawal())
        return result


def _worker(conn: Any, axis: str, setup: ScanSetup, reference: np.ndarray,
            engine: str) -> None:
    # The parent decides what an interrupt means; a worker just answers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        loop = AxisLoop(axis, setup, reference, engine=engine)
    except (ScanError, ControllerError, AfmStageError) as err:
        conn.send(('error', str(err)))
        return
    conn.send(('ready', loop.report))
    while True:
        steps = conn.recv()
        if steps is None:
            return
        conn.send(('block', loop.run(steps)))


class _Remote:
    """An :class:`AxisLoop` in its own process, answering blocks over a pipe."""

    def __init__(self, axis: str, setup: ScanSetup, reference: np.ndarray, engine: str) -> None:
        ctx = multiprocessing.get_context('fork')
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_worker, args=(child, axis, setup, reference, engine),
                                 name=f'afm-scan {axis}', daemon=True)
        self._proc.start()
        child.close()
        self.axis = axis

    def ready(self) -> str:
        kind, value = self._receive()
        if kind == 'error':
            raise ScanError(value)
        return value

    def _receive(self) -> Any:
        try:
            return self._conn.recv()
        except EOFError as err:
            raise ScanError(f'the {self.axis} axis process ended unexpectedly (exit code '
                            f'{self._proc.exitcode})') from err

    def send(self, steps: int) -> None:
        self._conn.send(steps)

    def result(self) -> Dict[str, np.ndarray]:
        return self._receive()[1]

    def close(self, wait: bool = True) -> None:
        # After an interrupt a worker may be blocked sending a block nobody will read.
        if wait:
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join()


@dataclass(frozen=True)
class ScanRun:
    """What a scan produced: the images, each axis's design report and its counters."""

    images: ScanImages
    reports: Dict[str, str]
    clamped_steps: Dict[str, int]
    steps: int
    interrupted: bool
    #: With the z loop: ``free_steps`` and ``free_intervals`` while imaging (lost contact).
    contact: Optional[Dict[str, int]] = None
    #: What makes the image other than a whole, untouched run (damage read around, a
    #: recording cut short, a watchdog or a stall): one line each, for the user to see.
    warnings: List[str] = field(default_factory=list)
    #: Steps each lateral loop sat at its limits (:func:`afm_controllers.loop.metrics.saturated`).
    saturated_steps: Dict[str, int] = field(default_factory=dict)
    #: What intervened in a recorded run (:mod:`afm_msgs_py.interventions`), one line each,
    #: and whether any of it changed the run: then it is not the offline engine's.
    interventions: List[str] = field(default_factory=list)
    touched: bool = False
    #: What formed the images: the metrics render the sample through it again (its tip
    #: dilation, computed once).
    accumulator: Optional[ImageAccumulator] = None
    #: The line after which the fast axis's learning was withdrawn (-1: never, or no learning).
    learning_withdrawn_line: int = -1
    #: The same for the z loop's line-to-line feedforward.
    z_learning_withdrawn_line: int = -1


class ContactCount:
    """Count the imaging steps the tip was free (or pinned) and the times it lost contact."""

    def __init__(self) -> None:
        """Start with no step seen (the tip counts as in contact before the first)."""
        self.free_steps = 0
        self.free_intervals = 0
        self.pinned_steps = 0
        self._was_free = False

    def add(self, free: np.ndarray, imaging: np.ndarray,
            pinned: Optional[np.ndarray] = None) -> None:
        """Count a block's steps: ``free`` 1 where out of contact, ``imaging`` in a line.

        ``pinned``: 1 where the tapping tip was pressed into the sample.
        """
        imaging = np.asarray(imaging, dtype=bool)
        lost = (np.asarray(free) > 0.5) & imaging
        if pinned is not None:
            self.pinned_steps += int(np.count_nonzero((np.asarray(pinned) > 0.5) & imaging))
        if lost.size:
            starts = lost & ~np.concatenate([[self._was_free], lost[:-1]])
            self.free_intervals += int(np.count_nonzero(starts))
            self.free_steps += int(np.count_nonzero(lost))
            self._was_free = bool(lost[-1])

    def as_dict(self, tapping: bool = False) -> Dict[str, Any]:
        """Return the counts, as ``metrics.json`` names them (tapping: the pinned ones too)."""
        out: Dict[str, Any] = {'free_steps': self.free_steps,
                               'free_intervals': self.free_intervals}
        if tapping:
            out['pinned_steps'] = self.pinned_steps
        return out


def _blocks(raster: Raster, lines_per_block: int) -> List[int]:
    """Return the step index each block ends at: the lead-in and line 0.., then blocks."""
    ends = []
    m = lines_per_block
    while True:
        end = raster.lead_in_steps + int(np.ceil(m * raster.steps_per_line - 1e-9))
        if end >= raster.steps:
            ends.append(raster.steps)
            return ends
        ends.append(end)
        m += lines_per_block


def run_scan(setup: ScanSetup, *, workers: int = 2,
             on_lines: Optional[Callable[[int], None]] = None,
             block_steps: int = 20000, engine: str = 'auto') -> ScanRun:
    """Run the scan; ``on_lines(n)`` after each block of ``n`` lines.

    ``engine``: ``auto`` runs each axis's loop compiled whole where it can
    (:mod:`afm_controllers.loop.loop_kernel`), ``python`` steps it in Python; the
    same image either way.

    A ``KeyboardInterrupt`` during the scan ends it after the lines done: the
    returned run says ``interrupted`` and holds their image.
    """
    from afm_controllers.scan.z_loop import ZLoop
    check_engine(engine)
    check_travel(setup)
    check_z_reach(setup)
    r = setup.raster
    k_all = np.arange(r.steps, dtype=np.int64)
    refs = dict(zip(AXES, r.references(k_all)))
    acc = setup.accumulator()
    z = ZLoop(setup.z, setup.cantilever(), controller=setup.z_controller,
              filter_kind=setup.z_filter, engine=engine) if setup.z is not None else None
    if z is not None:
        z.learn_lines(setup.scanner, r)
    counts = ContactCount()
    loops: Dict[str, Any]
    if workers >= 2:
        loops = {axis: _Remote(axis, setup, refs[axis], engine) for axis in AXES}
    else:
        loops = {axis: AxisLoop(axis, setup, refs[axis], engine=engine) for axis in AXES}
    clamped = dict.fromkeys(AXES + ((Z_AXIS,) if z else ()), 0)
    at_limit = dict.fromkeys(AXES, 0)
    lines_per_block = max(1, int(block_steps // r.steps_per_line))
    start, lines_done, interrupted = 0, 0, False
    withdrawn, warnings = -1, []
    ends = _blocks(r, lines_per_block)
    try:
        reports = {axis: (loop.ready() if workers >= 2 else loop.report)
                   for axis, loop in loops.items()}
        if z is not None:
            reports[Z_AXIS] = z.report
        if workers >= 2:
            for loop in loops.values():
                loop.send(ends[0])
        for i, end in enumerate(ends):
            n = end - start
            if workers >= 2:
                out = {axis: loop.result() for axis, loop in loops.items()}
                if i + 1 < len(ends):       # the next block runs while this one is imaged
                    for loop in loops.values():
                        loop.send(ends[i + 1] - end)
            else:
                out = {axis: loop.run(n) for axis, loop in loops.items()}
            k = k_all[start:end]
            z_values = None
            if z is not None:
                z_run = z.run(acc.surface(out['x']['displacement'], out['y']['displacement'],
                                          k_all[start:end]))
                z_values = z.images_of(z_run)
                clamped[Z_AXIS] += int(np.count_nonzero(z_run['clamped']))
                counts.add(z_run['free'], r.phase(k)[0] >= 0,
                           z_run['pinned'] if z.cantilever.mode == 'tapping' else None)
            acc.add(k, refs['x'][start:end], refs['y'][start:end],
                    out['x']['measurement'], out['y']['measurement'],
                    out['x']['displacement'], out['y']['displacement'], z=z_values)
            for axis in AXES:
                clamped[axis] += int(np.count_nonzero(out[axis]['clamped']))
                at_limit[axis] += int(np.count_nonzero(out[axis]['saturated']))
            if withdrawn < 0 <= out['x'].get('withdrawn_line', -1):
                withdrawn = int(out['x']['withdrawn_line'])
                warnings.append(str(out['x']['withdrawal']))
            start = end
            done = r.lines if end >= r.steps else int(r.phase(np.array([end]))[0][0])
            new, lines_done = done - lines_done, done
            if on_lines is not None and new > 0:
                on_lines(new)
    except KeyboardInterrupt:
        interrupted = True
        if lines_done < 1:
            raise
    finally:
        if workers >= 2:
            for loop in loops.values():
                loop.close(wait=not interrupted)
    if z is not None and z.learner is not None and z.learner.withdrawal():
        warnings.append(z.learner.withdrawal())
    return ScanRun(acc.images(lines_done), reports, clamped, start, interrupted,
                   counts.as_dict(setup.mode == 'tapping') if z is not None else None,
                   warnings=warnings, saturated_steps=at_limit,
                   accumulator=acc, learning_withdrawn_line=withdrawn,
                   z_learning_withdrawn_line=-1 if z is None or z.learner is None
                   else z.learner.withdrawn_line)


#: The lateral figures of :func:`settled_metrics` (``metrics.json``'s ``*_learned_m``).
_SETTLED_LATERAL = ('x_position_error_rms_m', 'x_position_error_max_m', 'trace_retrace_offset_m',
                    'x_feature_error_p95_m')


def settled_metrics(run: ScanRun, setup: ScanSetup, settle: int, *,
                    seen: Optional[Tuple[np.ndarray, ...]] = None) -> Dict[str, Any]:
    """Return the lateral figures (m) of the lines after the first ``settle``.

    What a learning leaves once it has learned, measured on the truth as
    :func:`scan_metrics` measures the whole image: ``x_position_error_rms_m`` and
    ``x_position_error_max_m`` (the ``X error`` channels), ``trace_retrace_offset_m`` and
    ``x_feature_error_p95_m``, with ``reason`` ('' when the lines were there, else why
    the figures are NaN), ``x_features_reason`` and ``trace_retrace_reason`` (why those
    two are NaN, '' when measured); with the z loop, the z figures of those lines too
    (``step_height_error_pct``, ``parachuting_max_m``, ``step_reason``, ...).  ``seen``:
    the accumulator's undistorted images, when known.
    """
    from afm_controllers.scan.image_metrics import image_metrics
    im = run.images
    if im.lines_done <= settle:
        why = (f'{im.lines_done} lines scanned: none after the first {settle} '
               '(feedforward.settle_lines)')
        return dict(dict.fromkeys(_SETTLED_LATERAL, math.nan), reason=why, x_features_reason=why,
                    trace_retrace_reason=why)
    s = slice(settle, im.lines_done)
    if seen is None:
        seen = (run.accumulator or setup.accumulator()).seen(im)
    errors = {f'{a}_{way}': getattr(im, f'{a}_error_{way}')[s]
              for a in ('x', 'y') for way in ('trace', 'retrace')}
    lateral = image_metrics(im.height_trace[s], im.height_retrace[s], im.truth[s],
                            setup.raster.pixel_size,
                            sample_pitch=getattr(setup.sample, 'pitch', None),
                            errors=errors, seen=tuple(v[s] for v in seen))
    both = np.concatenate([errors['x_trace'].ravel(), errors['x_retrace'].ravel()])
    out = {'x_position_error_rms_m': float(np.sqrt(np.mean(both ** 2))),
           'x_position_error_max_m': float(np.max(np.abs(both))),
           'trace_retrace_offset_m': lateral['trace_retrace_offset_m'],
           'x_feature_error_p95_m': lateral['x_feature_error_p95_m'],
           'x_features_reason': lateral['x_features_reason'],
           'trace_retrace_reason': lateral['trace_retrace_reason'], 'reason': ''}
    if im.z_loop:
        out.update(_z_figures(im, setup, seen, s))
    return out


def _z_figures(im: ScanImages, setup: ScanSetup, seen: Tuple[np.ndarray, ...],
               rows: slice = slice(None)) -> Dict[str, Any]:
    """Return the z figures (:func:`~afm_controllers.scan.z_metrics.z_metrics`) of ``rows``."""
    from afm_controllers.scan.image_metrics import align_rows, truth_plane
    from afm_controllers.scan.z_metrics import z_metrics
    # Levelled as the lateral figures are: the tilt off, each line aligned.
    plane = truth_plane(im.truth)[rows]
    expected = seen[2][rows] - plane
    assert im.free_trace is not None
    return z_metrics(align_rows(im.height_trace[rows] - plane, expected),
                     im.truth[rows] - plane, setup.raster.pixel_size[0], im.free_trace[rows],
                     expected=expected)


def _learned_errors(run: ScanRun, setup: ScanSetup,
                    seen: Tuple[np.ndarray, ...]) -> Dict[str, Any]:
    """Return :func:`settled_metrics` after the learning's transient, as ``*_learned_m``."""
    settled = settled_metrics(run, setup, int(setup.scanner['feedforward.settle_lines']),
                              seen=seen)
    out: Dict[str, Any] = {k[:-2] + '_learned_m': settled[k] for k in _SETTLED_LATERAL}
    out['learned_reason'] = settled['reason']
    return out


def scan_metrics(run: ScanRun, setup: ScanSetup) -> Dict[str, Any]:
    """Return the image metrics and the run's counters, as ``metrics.json`` holds them."""
    from afm_controllers.scan.image_metrics import image_metrics
    im = run.images
    pitch = getattr(setup.sample, 'pitch', None)
    errors = {'x_trace': im.x_error_trace, 'x_retrace': im.x_error_retrace,
              'y_trace': im.y_error_trace, 'y_retrace': im.y_error_retrace}
    seen = (run.accumulator or setup.accumulator()).seen(im)
    out: Dict[str, Any] = image_metrics(im.height_trace, im.height_retrace, im.truth,
                                        setup.raster.pixel_size, sample_pitch=pitch,
                                        errors=errors, seen=seen)
    for axis in ('x', 'y'):
        both = np.concatenate([getattr(im, f'{axis}_error_trace').ravel(),
                               getattr(im, f'{axis}_error_retrace').ravel()])
        out[f'{axis}_position_error_rms_m'] = float(np.sqrt(np.mean(both ** 2)))
        out[f'{axis}_position_error_max_m'] = float(np.max(np.abs(both)))
        out[f'{axis}_clamped_steps'] = run.clamped_steps[axis]
        if axis in run.saturated_steps:
            out[f'{axis}_saturated_steps'] = run.saturated_steps[axis]
    if setup.scanner.get('feedforward.type', 'none') != 'none':
        out.update(_learned_errors(run, setup, seen))
        out['learning_withdrawn_line'] = run.learning_withdrawn_line
    # A recorded run that something changed is not the offline engine's run.
    out['touched'] = run.touched
    out['interventions'] = list(run.interventions)
    # Registered on the truth, each direction says whether its figures could be measured;
    # a direction without features (y of a line grating) does not count against them.
    measured = [a for a in ('x', 'y') if out[f'{a}_features_present']]
    reasons = [f'{a}: {out[f"{a}_features_reason"]}' for a in ('x', 'y')
               if out[f'{a}_features_reason'] and (a in measured or not measured)]
    out['features_reliable'] = bool(measured) and all(out[f'{a}_features_reliable']
                                                      for a in measured)
    out['features_reason'] = '' if out['features_reliable'] else '; '.join(reasons)
    if im.z_loop:
        from afm_controllers.scan.image_metrics import align_rows, truth_plane
        from afm_controllers.scan.z_metrics import z_metrics
        dx = setup.raster.pixel_size[0]
        # Levelled as the lateral figures are: the tilt off, each line aligned.
        plane = truth_plane(im.truth)
        truth = im.truth - plane

        def level(image: np.ndarray) -> np.ndarray:
            return align_rows(image - plane, seen[2] - plane)
        out.update(_z_figures(im, setup, seen))
        # The z sensor's image: what a closed-loop instrument shows of the same steps.
        assert im.height_sensor_trace is not None
        sensor = z_metrics(level(im.height_sensor_trace), truth, dx)
        out['z_sensor_step_height_m'] = sensor['step_height_m']
        out['z_sensor_step_height_error_pct'] = sensor['step_height_error_pct']
        out['z_clamped_steps'] = run.clamped_steps.get(Z_AXIS, 0)
        out.update(run.contact or {})
        # What the height channels' mask marks, as a fraction of the trace's pixels.
        assert im.free_trace is not None
        out['free_pixel_fraction'] = float(np.mean(im.free_trace >= 0.5))
        if im.tapping:
            assert im.pinned_trace is not None
            out['pinned_pixel_fraction'] = float(np.mean(im.pinned_trace >= 0.5))
        out['z_mode'] = setup.mode
        if setup.scanner.get('feedforward.z', 'none') != 'none':
            out['z_learning_withdrawn_line'] = run.z_learning_withdrawn_line
    out.update(lines_done=im.lines_done, lines=setup.raster.lines,
               empty_pixels=im.empty_pixels, off_sample_steps=im.off_sample_steps,
               steps=run.steps, interrupted=run.interrupted)
    return out
