"""z, line to line: the tube's command of one line as the feedforward of the next.

Adjacent lines of a sample are alike, and the fast axis repeats its motion line after line
(its error is periodic in the raster's steady state, and the x learning makes it smaller
still), so the step ``k`` of line ``j + 1`` meets nearly the heights the same step of line
``j`` met.  With ``feedforward.z: line`` the z command is ``u_k = v_{j,k} + c_k``: the z
controller's answer ``c_k`` plus a feedforward ``v_j`` injected at the plant's input (before
the inverse filter), learned from the line before by :mod:`afm_controllers.loop.ilc`'s (2)
with the controller's own output as the learning's error and ``L_l = 1``:

    v_{j+1} = Q (v_j + c_j),                                                          (1)

so the feedforward takes over what the controller had to supply, and the controller only
corrects what differs from the line before.  For the linear loop (the z controller ``C``,
the tube ``P``, ``S = 1 / (1 + P C)``) the controller's answer is ``c_j = C S h_j - T v_j``,
so (1) gives ``v_{j+1} = Q S v_j + Q C S h_j``: the learning converges where

    rho = max_m |Q_m S_m| < 1,                                                       (2)

the z loop's sensitivity under the robustness filter, and with lines alike (``h_{j+1} =
h_j``) the error of line ``j`` falls by ``|Q S|`` a line, to ``(1 - Q) S h`` where ``Q``
stops learning.  ``Q_0 = 0``: the mean of a line (the tube's creep, a tilt, a drift) stays
the controller's integral's.  (2) on the z loop's design model is the verdict; a law it
calls divergent is refused, and the run's watch withdraws a law that diverges on the
hysteretic tube: the controller's share ``c_j`` (its mean off) growing by 10% or more on
each of :data:`GROWING_LINES` lines in a row, by ``feedforward.divergence_ratio`` or more
over them (:meth:`ZLineLearner._growing`).

Where it breaks: a line whose heights differ from the line before (a new feature's edge
across the slow axis, a rough sample whose correlation length is not long against the
line spacing) carries the previous line's command as an error the controller must undo.
"""

from __future__ import annotations

from typing import Any, Dict, List, Mapping, Optional

import numpy as np

from afm_controllers.errors import ScanError
from afm_controllers.loop.ilc import (IlcError, IlcVerdict, Learner, complementary_sensitivity,
                                      harmonics, robustness_filter, verdict)
from afm_controllers.scan.feedforward import LineWise, period_steps
from afm_controllers.scan.raster import Raster

__all__ = ['Z_FEEDFORWARD', 'GROWING_LINES', 'GROWTH', 'ZLineLearner', 'z_line_learner',
           'z_model_loop']

#: ``feedforward.z``: none, or the command of the line before.
Z_FEEDFORWARD = ('none', 'line')

#: Lines in a row the controller's share must grow, each by :data:`GROWTH` at least, for the
#: z learning to be withdrawn.
GROWING_LINES = 5
#: The least growth a line that counts: a flat line's share moves by 0.85-1.21 line to line
#: (measured on the default pillars), a new feature's edge by 3-640 once or twice.
GROWTH = 1.1


class ZLineLearner(LineWise):
    """The z loop's line-to-line feedforward, fed the commands as blocks of steps run."""

    def __init__(self, raster: Raster, learner: Learner, said: IlcVerdict,
                 divergence_ratio: float = 2.0) -> None:
        """Learn (1) over ``raster``'s lines; :attr:`feedforward` holds ``v`` per step."""
        super().__init__(raster, learner.period_steps, divergence_ratio)
        self.learner = learner
        self.verdict = said
        #: ``v_k`` of every step of the scan (zero until learned), in the command's units.
        self.feedforward = np.zeros(raster.steps)
        self._shares: List[float] = []

    def _learn(self, line: int) -> None:
        if self.withdrawn_line >= 0:
            return                                          # the rest stays zero
        share = self._line - self.feedforward[self.line_steps(line)]     # c_j
        self._shares.append(float(np.std(share)))          # its mean is the integral's
        if self._growing(line):
            self.withdrawn_line = line
            return
        self.learner.learn(share)
        if line + 1 < self.raster.lines:
            nxt = self.line_steps(line + 1)
            self.feedforward[nxt] = self.learner.feedforward

    def _growing(self, line: int) -> bool:
        """Return whether the controller's share grew on each of the last lines, by the ratio.

        Lines differ with the sample, so no one line is a yardstick: a new feature makes the
        share jump once or twice, then the learning shrinks it.  A law diverging makes it
        grow line after line: :data:`GROWING_LINES` lines in a row each growing by
        :data:`GROWTH` or more, by ``divergence_ratio`` or more over them, withdraw it (a
        law growing by less than 10% a line is not caught).  The feedforward itself cannot
        tell: by (1) it is the line before's command filtered, never larger.
        """
        last = self._shares[-(GROWING_LINES + 1):]
        return len(last) == GROWING_LINES + 1 and \
            all(b > GROWTH * a for a, b in zip(last, last[1:])) and \
            last[-1] > self.divergence_ratio * last[0]

    def describe(self) -> str:
        """Return the learning's one-line report."""
        return (f'z feedforward: the line before\'s command, over {self.period_steps}-step '
                f'lines; on the design model {self.verdict.describe()}')

    def withdrawal(self) -> str:
        """Return what the withdrawal says (a warning line), or '' when it never happened."""
        if self.withdrawn_line < 0:
            return ''
        return (f'the z line-to-line feedforward diverged on the tube: the controller\'s share '
                f'grew by {GROWTH:g}x or more on each of the {GROWING_LINES} lines to line '
                f'{self.withdrawn_line}, '
                f'{self.divergence_ratio:g} x or more over them; withdrawn from line '
                f'{self.withdrawn_line + 1} (lower feedforward.z_cutoff)')


def z_line_learner(values: Mapping[str, Any], raster: Raster, parts: Any,
                   loop: Any) -> Optional[ZLineLearner]:
    """Return the z learner of the ``feedforward.z*`` values, or None (``none``).

    ``parts`` the z loop's (its stage's period), ``loop(z)`` its sampled linear part as
    designed.  Refuses (:class:`ScanError`) a raster without whole-step lines, a bad
    cut-off and a law (2) calls divergent on the model.
    """
    if values.get('feedforward.z', 'none') == 'none':
        return None
    n = period_steps(raster, 'feedforward.z line')
    dt = parts.stage.period
    try:
        w = harmonics(n, dt)
        T = complementary_sensitivity(loop, w, dt)
        Q = robustness_filter(w, float(values['feedforward.z_cutoff']))
    except IlcError as err:
        raise ScanError(str(err).replace('feedforward.cutoff', 'feedforward.z_cutoff')) \
            from err
    Q[0] = 0.0                                  # the line's mean stays the integral's
    one = np.ones(Q.shape, dtype=complex)
    # (2) is (4) of loop.ilc with L_l = 1: |Q (1 - T)| = |Q S|.
    said = verdict(T, one, Q, w)
    if not said.convergent:
        raise ScanError(f'feedforward refused: the z line-to-line law with cut-off '
                        f'{float(values["feedforward.z_cutoff"]):g} Hz is not convergent on '
                        f'the z loop\'s model ({said.describe()}); lower '
                        'feedforward.z_cutoff below the tube\'s resonance')
    return ZLineLearner(raster, Learner(one, Q, n), said,
                        float(values.get('feedforward.divergence_ratio', 2.0)))


def z_model_loop(sections: Dict[str, Dict[str, Any]], parts: Any) -> Any:
    """Return the z loop's sampled linear part ``L(z)`` as designed (its law, design plant)."""
    from afm_controllers.design.margins import sampled_loop
    from afm_controllers.loop.engine import linear_law
    from afm_controllers.schema import plant_from, stage_plant
    law = linear_law(parts.controller, parts.stage.period)
    if law is None:
        raise ScanError('feedforward.z line learns through the z loop\'s linear law: an on/off '
                        'controller has none')
    plant = plant_from(stage_plant(sections.get('controller', {}), parts.stage.actuator))
    return sampled_loop(law, plant, parts.stage.period)
