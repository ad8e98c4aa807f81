"""What intervened in a recorded run, read from its nodes' last diagnostics.

A lockstep run of the graph equals the offline engine's step for step -- unless something
stepped in.  The nodes count each intervention in their ``/diagnostics`` counters, which
the recorder keeps in the bag:

* ``stage_sim``: ``watchdog_steps`` (periods the watchdog stepped toward the safe field,
  in ``watchdog_trips`` trips) **touch** the run; ``stalls`` (silences past
  ``watchdog.timeout`` that the stage held, ``stalled_s`` wall s in all) and ``resends``
  (measurements re-published to a slow peer) leave it unchanged;
* ``controller``: ``joins`` (a restarted controller that continued a running stage)
  **touch** it.

:func:`interventions` turns the counters of one run (``{node: {key: value}}``, node names
relative to the run's namespace, as :func:`afm_msgs_py.bag.runs.read_run` returns them) into
one line each, marking those that touch the run.

Examples
--------
>>> found = interventions({'stage_sim': {'watchdog_steps': '8', 'watchdog_trips': '1',
...                                      'stalls': '0', 'resends': '40'}})
>>> [(i.touches, i.text) for i in found]  # doctest: +NORMALIZE_WHITESPACE
[(True, 'stage_sim: the watchdog stepped 8 periods toward the safe field (1 trip(s))'),
 (False, 'stage_sim: 40 measurement(s) re-sent to a slow peer')]
>>> interventions({'stage_sim': {'steps': '10'}})
[]
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Mapping

__all__ = ['Intervention', 'interventions', 'touched']


@dataclass(frozen=True)
class Intervention:
    """One kind of intervention in a run: what, and whether it changed the run."""

    text: str
    touches: bool


def _count(values: Mapping[str, str], key: str) -> float:
    try:
        return float(values.get(key, 0) or 0)
    except ValueError:
        return 0.0


def interventions(counters: Mapping[str, Mapping[str, str]]) -> List[Intervention]:
    """Return the interventions the counters of a run record, touching ones first."""
    out: List[Intervention] = []
    for node in sorted(counters):
        values = counters[node]
        kind = node.rsplit('/', 1)[-1]
        if kind == 'stage_sim':
            steps, trips = _count(values, 'watchdog_steps'), _count(values, 'watchdog_trips')
            if steps:
                out.append(Intervention(f'{node}: the watchdog stepped {steps:.0f} periods '
                                        f'toward the safe field ({trips:.0f} trip(s))', True))
            stalls = _count(values, 'stalls')
            if stalls:
                out.append(Intervention(
                    f'{node}: {stalls:.0f} stall(s), {_count(values, "stalled_s"):.1f} s in '
                    'all, held (watchdog.lockstep: hold; the run is unchanged)', False))
            resends = _count(values, 'resends')
            if resends:
                out.append(Intervention(f'{node}: {resends:.0f} measurement(s) re-sent to a '
                                        'slow peer', False))
        elif kind == 'controller' and _count(values, 'joins'):
            out.append(Intervention(f'{node}: a restarted controller joined the running stage '
                                    f'{_count(values, "joins"):.0f} time(s)', True))
    return sorted(out, key=lambda i: not i.touches)


def touched(counters: Mapping[str, Mapping[str, str]]) -> bool:
    """Return whether anything in the counters changed the run (it is not the offline one)."""
    return any(i.touches for i in interventions(counters))
