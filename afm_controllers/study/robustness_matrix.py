"""The controller x filter x reference matrix: what each loop does, beside its verdict.

Each (controller, filter) pair of a closed-loop file is judged once by the
describing function (:func:`afm_controllers.loop.engine.build_loop` with
``describe=True``: the truth's hysteresis through the filter, its lag included)
and run offline on every reference of :data:`MATRIX_REFERENCES` -- the
constant-ramp-constant-sine references of Chapters 5 and 6, a step, and triangles
and a sine at scan rates over the travel.  A run *oscillates* when the RMS of its
error above ``max(20 Hz, 8 f)`` (:func:`afm_controllers.loop.metrics.oscillation_rms`,
``f`` the reference's frequency: past the harmonics a tracking lag lives at)
exceeds :data:`OSCILLATION`; the verdict *agrees* when it called robust a loop
that did not oscillate, or not robust one that did.  A verdict of "not robust" on
a reference that does not excite the predicted cycle is *conservative*; a
"robust" loop that oscillates is the verdict's failure, marked in the table.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from afm_controllers.filters.reference import Reference
from afm_controllers.loop.engine import build_loop, simulate
from afm_controllers.loop.metrics import oscillation_rms, tracking_errors

__all__ = ['MATRIX_CONTROLLERS', 'MATRIX_REFERENCES', 'OSCILLATION', 'MatrixRow',
           'robustness_matrix', 'matrix_table']

#: RMS error above the reference's harmonics (m) that counts as a limit cycle: above
#: the 0.15 um the corners of a 5 Hz triangle leave there through the uncompensated
#: hysteresis, far below the cycles seen (4-10 um).
OSCILLATION = 0.5e-6

#: The laws of the matrix: (label, controller.type, controller parameters over the
#: file's).  The last is the earlier release's H-infinity design, which the verdict
#: must catch.
MATRIX_CONTROLLERS: Tuple[Tuple[str, str, Dict[str, Any]], ...] = (
    ('pi', 'pi', {}), ('h2', 'h2', {}), ('hinf', 'hinf', {}),
    ('hinf, W_n at 150 Hz (earlier)', 'hinf', {'weights.Wn.corner': 150.0}),
)

#: (name, reference, duration s, errors from s, frequency Hz of its harmonics).
MATRIX_REFERENCES: Tuple[Tuple[str, Reference, float, float, float], ...] = (
    ('crcs 0.25 Hz (Ch. 6)', Reference('crcs', r0=0.0, r1=15e-6, t1=0.5, t2=1.5, t3=2.0,
                                       amplitude=10e-6, frequency=0.25), 6.0, 3.0, 0.25),
    ('crcs 1 Hz (Ch. 5)', Reference('crcs', r0=0.0, r1=15e-6, t1=0.05, t2=0.15, t3=0.2,
                                    amplitude=10e-6, frequency=1.0), 1.4, 0.4, 1.0),
    ('step 0 -> 10 um', Reference('step', offset=0.0, amplitude=10e-6, t1=0.1, t2=0.1,
                                  t3=0.1), 1.0, 0.5, 1.0),
    ('triangle 1 Hz, 10 -> 30 um', Reference('triangle', frequency=1.0, offset=10e-6,
                                             amplitude=20e-6), 3.0, 1.0, 1.0),
    ('triangle 1 Hz, 0 -> 10 um', Reference('triangle', frequency=1.0, offset=0.0,
                                            amplitude=10e-6), 3.0, 1.0, 1.0),
    ('triangle 5 Hz, 10 -> 30 um', Reference('triangle', frequency=5.0, offset=10e-6,
                                             amplitude=20e-6), 3.0, 1.0, 5.0),
    ('sine 3 Hz, 18 +- 9 um', Reference('sine', frequency=3.0, offset=18e-6, amplitude=9e-6),
     3.0, 1.0, 3.0),
)


@dataclass(frozen=True)
class MatrixRow:
    """One run of the matrix: errors (m) after the transient, and the pair's verdict."""

    controller: str
    filter: str
    reference: str
    rms: float
    max: float
    oscillation: float
    robust: Optional[bool]
    verdict: str

    @property
    def oscillates(self) -> bool:
        """Return whether the run's error above the reference's harmonics is a cycle."""
        return self.oscillation > OSCILLATION

    @property
    def agreement(self) -> str:
        """Return ``yes``, ``conservative`` or ``NO`` (a robust loop that oscillated)."""
        if self.robust is None:
            return '-'
        if self.robust:
            return '**NO**' if self.oscillates else 'yes'
        return 'yes' if self.oscillates else 'conservative'


def _short(parts: Any) -> Tuple[Optional[bool], str]:
    verdict = parts.verdict
    if verdict is None:
        return None, 'nothing to describe'
    if verdict.robust:
        return True, 'robust'
    if verdict.cycles:
        c = verdict.cycles[0]
        return False, f'NOT robust: cycles to +-{c.displacement * 1e6:.2g} um at ' \
            f'{min(x.frequency for x in verdict.cycles):.3g}-' \
            f'{max(x.frequency for x in verdict.cycles):.3g} Hz'
    return False, f'NOT robust: |1 + N L| down to {verdict.closest:.2g}'


def robustness_matrix(sections: Dict[str, Dict[str, Any]], *,
                      controllers: Sequence[Tuple[str, str, Dict[str, Any]]] =
                      MATRIX_CONTROLLERS,
                      filters: Sequence[str] = ('model', 'linear'),
                      references: Sequence[Tuple[str, Reference, float, float, float]] =
                      MATRIX_REFERENCES,
                      on_row: Optional[Callable[[MatrixRow], None]] = None) -> List[MatrixRow]:
    """Return the matrix's rows for the closed-loop file's ``sections``.

    ``on_row`` is called with each row as it is done (a progress bar's step).
    """
    rows = []
    for label, controller, params in controllers:
        chosen = copy.deepcopy(dict(sections))
        chosen['controller'] = dict(chosen['controller'], **params)
        for filter_kind in filters:
            judged = build_loop(chosen, controller=controller, filter_kind=filter_kind,
                                describe=True)
            robust, verdict = _short(judged)
            for name, reference, duration, after, frequency in references:
                # Fresh parts for every run: a run leaves its stage, law and filter's state.
                parts = build_loop(chosen, controller=controller, filter_kind=filter_kind)
                run = simulate(parts._replace(reference=reference),
                               int(round(duration / parts.stage.period)))
                rms, worst = tracking_errors(run, after)
                row = MatrixRow(label, filter_kind, name, rms, worst,
                                oscillation_rms(run, after, max(20.0, 8.0 * frequency)),
                                robust, verdict)
                rows.append(row)
                if on_row is not None:
                    on_row(row)
    return rows


def matrix_table(rows: Sequence[MatrixRow]) -> List[str]:
    """Return the matrix as Markdown table lines (errors in um)."""
    lines = ['| controller | filter | reference | RMS error (um) | max error (um) | '
             'oscillation (um RMS) | verdict (describing function) | agrees |',
             '|---|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append(f'| {r.controller} | {r.filter} | {r.reference} | {r.rms * 1e6:.3f} | '
                     f'{r.max * 1e6:.3f} | {r.oscillation * 1e6:.3f} | {r.verdict} | '
                     f'{r.agreement} |')
    return lines
