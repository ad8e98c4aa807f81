"""Feedforward that learns the raster: iterative learning control of the fast axis, line by line.

The x reference of a raster repeats every line, ``N`` = ``steps_per_line`` control periods
(a trace and a retrace).  With ``feedforward.type: ilc`` the x loop follows ``r + v_j``
during line ``j``: ``v_j`` is learned from the lines before it by
:mod:`afm_controllers.loop.ilc`'s (2), ``v_{j+1} = Q (v_j + L_l e_j)``, from line ``j``'s
error ``e_j = r - y_j`` as the loop sees it (the x sensor's readings, its noise included;
``Q`` keeps the noise from accumulating).  This is closed-loop injection: the feedforward
enters the reference, so the controller's robustness stays what it was designed for.
What the instrument believes (the image's placement, the ``X error`` channels) stays the
raster's ``r``.

The learning filter is the loop's linear part as designed: the x controller's law and its
design plant (``plant.*``, or the stage's with ``plant.source: stage``), sampled as
:func:`afm_controllers.design.margins.sampled_loop` samples it; (4) of
:mod:`~afm_controllers.loop.ilc` on that model is the verdict, and a law it calls divergent
is refused before the scan starts.  Learning starts at line 0: the first lines carry its
transient (the metrics ``x_position_error_*_learned_m`` leave out the first
``feedforward.settle_lines``).  The slow axis and z are not learned (yet).

The verdict is the design model's; the stage is hysteretic, and through the model inverse
its harmonics depart from the model by more than its linear part says (measured on the
default stage: the loop's gain at 0.5-0.8 kHz is 2-3 times the model's).  So the learner
also watches what the law does on the truth, through the loop's own sensor: when a line's
error RMS exceeds ``feedforward.divergence_ratio`` times the smallest so far (line 0's,
before anything was learned, included) on :data:`DIVERGENT_LINES` lines in a row, the
learning is **withdrawn**: the feedforward goes back to zero from the next line on, nothing
more is learned, and the run says at which line (``learning_withdrawn_line``).
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional

import numpy as np

from afm_controllers.errors import ScanError
from afm_controllers.loop.ilc import (IlcError, IlcVerdict, Learner, complementary_sensitivity,
                                      harmonics, learning_filter, robustness_filter, verdict)
from afm_controllers.scan.raster import Raster

__all__ = ['FEEDFORWARD_TYPES', 'DIVERGENT_LINES', 'LineWise', 'LineLearner', 'line_learner',
           'period_steps']

#: ``feedforward.type``: none, or iterative learning control of the fast axis.
FEEDFORWARD_TYPES = ('none', 'ilc')

#: Lines in a row whose error exceeds the divergence ratio before the learning is withdrawn
#: (one line may carry a transient the learning has not yet answered).
DIVERGENT_LINES = 2


def period_steps(raster: Raster, what: str = 'feedforward.type ilc') -> int:
    """Return the whole number of control periods a line lasts, or refuse the raster."""
    n = raster.steps_per_line
    if abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise ScanError(f'{what} learns a line as a period of whole control steps: '
                        f'scan.line_rate {raster.line_rate:g} lines/s gives {n:.6g} steps a line '
                        f'at control_period {raster.period:g} s; choose a rate that divides '
                        f'{1.0 / raster.period:g} steps/s evenly')
    return int(round(n))


def _model_loop(sections: Mapping[str, Mapping[str, Any]], stage: Any, controller: Any) -> Any:
    """Return the x loop's sampled linear part ``L(z)`` as designed (its law, design plant)."""
    from afm_controllers.design.margins import sampled_loop
    from afm_controllers.loop.engine import linear_law
    from afm_controllers.schema import plant_from, stage_plant
    p = sections.get('controller', {})
    law = linear_law(controller, stage.period)
    if law is None:
        raise ScanError('feedforward.type ilc learns through the loop\'s linear law: an on/off '
                        'controller has none')
    plant = plant_from(stage_plant(p, stage.actuator))
    return sampled_loop(law, plant, stage.period)     # lockstep offline: no transport delay


class LineWise:
    """A raster's steps taken a line at a time: where to pause, and each line's values.

    The base of the learners: a subclass's ``_learn(line)`` runs at each line's end with
    the line's values in ``self._line``, and sets :attr:`withdrawn_line` when its watch
    withdraws the learning.
    """

    def __init__(self, raster: Raster, period_steps: int, divergence_ratio: float) -> None:
        """Split ``raster``'s lines of ``period_steps`` steps; watch with the ratio."""
        self.raster = raster
        self.period_steps = int(period_steps)
        self.divergence_ratio = float(divergence_ratio)
        #: The line after which the learning was withdrawn (-1: it never was).
        self.withdrawn_line = -1
        self._line = np.full(self.period_steps, np.nan)          # the current line's values

    def line_of(self, k: int) -> int:
        """Return the line step ``k`` belongs to (-1 in the lead-in)."""
        lead = self.raster.lead_in_steps
        return -1 if k < lead else (k - lead) // self.period_steps

    def line_steps(self, line: int) -> slice:
        """Return the steps of ``line``."""
        lead, n = self.raster.lead_in_steps, self.period_steps
        return slice(lead + line * n, lead + (line + 1) * n)

    def boundaries(self, start: int, stop: int) -> List[int]:
        """Return where a run of steps ``[start, stop)`` must pause to learn: line ends."""
        ends = []
        for line in range(max(0, self.line_of(start)), self.raster.lines):
            end = self.line_steps(line).stop
            if end > stop:
                break
            if end > start:
                ends.append(end)
        return ends

    def take(self, start: int, values: np.ndarray) -> None:
        """Take the values of steps ``start...``; learn at each line's end."""
        y = np.asarray(values, dtype=float)
        stop = start + y.size
        # Line by line, a slice each: the block may hold the lead-in and several lines.
        for line in range(max(0, self.line_of(start)), self.raster.lines):
            first, end = self.line_steps(line).start, self.line_steps(line).stop
            if first >= stop:
                break
            lo, hi = max(first, start), min(end, stop)
            self._line[lo - first:hi - first] = y[lo - start:hi - start]
            if hi == end:
                self._learn(line)
                self._line[:] = np.nan

    def _learn(self, line: int) -> None:
        raise NotImplementedError


class LineLearner(LineWise):
    """The fast axis's learning, fed the loop's measurements as blocks of steps run."""

    def __init__(self, raster: Raster, reference: Any, learner: Learner,
                 said: IlcVerdict, divergence_ratio: float = 2.0) -> None:
        """Learn over ``raster``'s lines into ``reference`` (an ``ArrayReference``)."""
        super().__init__(raster, learner.period_steps, divergence_ratio)
        self.reference = reference
        self.learner = learner
        self.verdict = said
        self._base = np.array(reference.values, copy=True)       # the raster's own r
        self._smallest = np.inf
        self._above = 0

    def _learn(self, line: int) -> None:
        if self.withdrawn_line >= 0:
            return                            # the lines after it hold the raster's r
        error = self._base[self.line_steps(line)] - self._line
        withdrawn = self._diverging(line, error)
        if not withdrawn:
            self.learner.learn(error)
        if line + 1 < self.raster.lines:      # withdrawn: the raster alone from the next line
            nxt = self.line_steps(line + 1)
            self.reference.set(nxt.start, self._base[nxt] + (
                0.0 if withdrawn else self.learner.feedforward))

    def _diverging(self, line: int, error: np.ndarray) -> bool:
        """Watch a line's error; True: withdraw after it.

        Diverging: its RMS above the ratio times the smallest so far, on
        :data:`DIVERGENT_LINES` lines in a row.
        """
        rms = float(np.sqrt(np.mean(error ** 2)))
        self._above = self._above + 1 if rms > self.divergence_ratio * self._smallest else 0
        self._smallest = min(self._smallest, rms)
        if self._above >= DIVERGENT_LINES:
            self.withdrawn_line = line
            return True
        return False

    def describe(self) -> str:
        """Return the learning's one-line report."""
        return (f'feedforward: iterative learning over {self.period_steps}-step lines, on the '
                f'design model {self.verdict.describe()}; withdrawn if a line\'s error exceeds '
                f'{self.divergence_ratio:g} x the smallest on {DIVERGENT_LINES} lines in a row')

    def withdrawal(self) -> str:
        """Return what the withdrawal says (a warning line), or '' when it never happened."""
        if self.withdrawn_line < 0:
            return ''
        return (f'the x learning diverged on the stage: line {self.withdrawn_line}\'s error '
                f'exceeded {self.divergence_ratio:g} x the smallest on {DIVERGENT_LINES} lines '
                f'in a row; feedforward withdrawn from line {self.withdrawn_line + 1} '
                '(the stage departs from the design model by more than the law tolerates: '
                'lower feedforward.alpha or feedforward.cutoff)')


def line_learner(values: Mapping[str, Any], raster: Raster, sections: Dict[str, Any],
                 stage: Any, controller: Any, reference: Any) -> Optional[LineLearner]:
    """Return the fast axis's learner of the ``feedforward.*`` values, or None (``none``).

    Refuses (:class:`ScanError`) a raster without whole-step lines, a loop without a
    linear law, bad learning parameters and a law the model's verdict calls divergent.
    """
    if values.get('feedforward.type', 'none') == 'none':
        return None
    n = period_steps(raster)
    try:
        w = harmonics(n, stage.period)
        T = complementary_sensitivity(_model_loop(sections, stage, controller), w,
                                      stage.period)
        Q = robustness_filter(w, float(values['feedforward.cutoff']))
        alpha = float(values['feedforward.alpha'])
        L = learning_filter(str(values['feedforward.learning']), alpha, T, Q)
        said = verdict(T, L, Q, w, alpha=alpha if values['feedforward.learning'] == 'model'
                       else None)
    except IlcError as err:
        raise ScanError(str(err)) from err
    if not said.convergent:
        raise ScanError(f'feedforward refused: the {values["feedforward.learning"]} learning law '
                        f'with alpha {alpha:g} and cut-off {float(values["feedforward.cutoff"]):g}'
                        f' Hz is not convergent on the x loop\'s model ({said.describe()}); '
                        'lower feedforward.alpha or feedforward.cutoff')
    return LineLearner(raster, reference, Learner(L, Q, n), said,
                       float(values.get('feedforward.divergence_ratio', 2.0)))
