"""An absolute monotonic tick schedule and its lateness statistics (ROS-free).

A realtime stage must keep time: tick ``k`` is due at ``t0 + k T`` on the
monotonic clock, whatever the previous ticks cost, so small delays never
accumulate (a relative timer, re-armed after each callback, drifts by each
callback's latency).  A tick that is late is run at once (catch-up) and its
lateness recorded; only when the schedule falls more than ``max_behind`` behind
are the missed deadlines dropped and counted as lost, so sim time stays locked
to wall time.

Lateness is kept as a histogram of 10 us bins up to 100 ms (fixed memory for a
soak of any length) plus the exact maximum.  :class:`RealtimeTicker` is the thread
that keeps such a schedule for a node.
"""

from __future__ import annotations

import gc
import math
import os
import sys
import threading
import time
from typing import Callable, ContextManager, Optional

import numpy as np

__all__ = ['TickSchedule', 'RealtimeTicker', 'tune_for_realtime']

_BIN_S = 10e-6
_BINS = 10_000


class TickSchedule:
    """Deadlines ``t0 + k * period`` on a monotonic clock, with lateness statistics.

    Parameters
    ----------
    period : float
        Tick period, s (> 0).
    max_behind : float
        Catch up while at most this far behind, s; beyond, the missed deadlines
        are dropped (:attr:`lost`).
    spin : float
        The last ``spin`` seconds before a deadline are waited for by polling the
        clock instead of sleeping (a sleep wakes 50-100 us late, more under
        load); 0 sleeps only.  Costs up to ``spin / period`` of a core.
    clock : callable
        Monotonic time, s (``time.monotonic``).

    Attributes
    ----------
    ticks : int
        Ticks returned by :meth:`wait`.
    overruns : int
        Ticks that started more than half a period after their deadline.
    lost : int
        Deadlines dropped because the schedule fell more than ``max_behind``
        behind.

    Examples
    --------
    >>> now = [0.0]
    >>> s = TickSchedule(0.001, clock=lambda: now[0])
    >>> s.start()
    >>> now[0] = 0.0016                 # the first tick wakes 0.6 ms late
    >>> s.wait(sleep=lambda dt: None), s.overruns
    (True, 1)
    >>> round(s.max_lateness * 1e3, 3), round(s.next_deadline, 4)
    (0.6, 0.002)
    """

    def __init__(self, period: float, *, max_behind: float = 0.1, spin: float = 0.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not (period > 0 and math.isfinite(period)):
            raise ValueError(f'period = {period!r} s must be a finite number > 0')
        if not max_behind >= period:
            raise ValueError(f'max_behind = {max_behind!r} s must be at least the period '
                             f'{period} s')
        if not 0.0 <= spin < period:
            raise ValueError(f'spin = {spin!r} s must be in [0, period = {period} s)')
        self.period = float(period)
        self.spin = float(spin)
        self.max_behind = float(max_behind)
        self._clock = clock
        self._t0 = 0.0
        self._k = 0
        self.started = False
        self.ticks = 0
        self.overruns = 0
        self.lost = 0
        self.max_lateness = 0.0
        self._histogram = np.zeros(_BINS + 1, dtype=np.int64)

    def start(self, at: Optional[float] = None) -> None:
        """Set ``t0`` (default: now); the first tick is due one period later."""
        self._t0 = self._clock() if at is None else float(at)
        self._k = 0
        self.started = True

    def elapsed(self) -> float:
        """Return the monotonic time since ``t0``, s (0 before :meth:`start`)."""
        return self._clock() - self._t0 if self.started else 0.0

    @property
    def next_deadline(self) -> float:
        """Return the monotonic time the next tick is due, s."""
        return self._t0 + (self._k + 1) * self.period

    def wait(self, stop: Optional[threading.Event] = None,
             sleep: Callable[[float], None] = time.sleep) -> bool:
        """Sleep until the next deadline and record the lateness; False if ``stop`` was set.

        The stop event is waited on instead of sleeping when given, so a
        shutdown wakes the waiter at once.
        """
        deadline = self.next_deadline
        delay = deadline - self._clock()
        spin = self.spin
        if delay > spin:
            if stop is not None:
                if stop.wait(delay - spin):
                    return False
            else:
                sleep(delay - spin)
        elif stop is not None and stop.is_set():
            return False
        while spin and self._clock() < deadline:
            pass        # the last ``spin`` seconds: a sleep's wake-up is late by 50-100 us
        now = self._clock()
        late = max(0.0, now - deadline)
        if late > self.max_behind:
            # Too far behind to catch up: drop the missed deadlines, restart from now.
            missed = int(late // self.period)
            self.lost += missed
            self._k += missed
            late -= missed * self.period
        self._k += 1
        self.ticks += 1
        if late > 0.5 * self.period:
            self.overruns += 1
        self.max_lateness = max(self.max_lateness, late)
        self._histogram[min(int(late / _BIN_S), _BINS)] += 1
        return True

    def lateness_quantile(self, q: float) -> float:
        """Return the ``q`` quantile of the ticks' lateness, s (10 us resolution; 0 if none)."""
        if not 0.0 <= q <= 1.0:
            raise ValueError(f'q = {q!r} must be in [0, 1]')
        total = int(self._histogram.sum())
        if total == 0:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self._histogram), max(1, math.ceil(q * total))))
        return min((k + 1) * _BIN_S, self.max_lateness) if k < _BINS else self.max_lateness


def tune_for_realtime(priority: int = 0,
                      warn: Callable[[str], None] = lambda text: None) -> None:
    """Set this process up for a tick thread: GIL hand-over, scheduling, no GC pauses.

    Call from the thread that starts the node's other threads, just before them:
    ``priority`` > 0 asks ``SCHED_FIFO`` for it and every thread started after it
    (``warn`` says why when refused), so the GIL's holder never waits for a core.
    """
    # A thread that wants the GIL waits up to the switch interval (5 ms by default)
    # for the one holding it: far more than half a tick.
    sys.setswitchinterval(1e-4)
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as err:
            warn(f'realtime_priority {priority} refused ({err.strerror}): normal '
                 'scheduling (run as root or grant CAP_SYS_NICE)')
    # What exists now lives for the run: no collection pause walks it again.
    gc.freeze()


class RealtimeTicker:
    """A thread that runs ``step()`` once a tick of ``schedule``, holding ``lock``.

    It waits until ``ready()`` is true, starts the schedule, then steps on each
    deadline until ``step`` returns False (the run's end) or :meth:`stop`.  An
    exception in ``step`` ends the thread and is kept in :attr:`error` for the
    owner to raise where it can (a node: on its executor).
    """

    def __init__(self, schedule: TickSchedule, lock: ContextManager,
                 ready: Callable[[], bool], step: Callable[[], bool],
                 name: str = 'ticks') -> None:
        self.schedule = schedule
        self._lock = lock
        self._ready = ready
        self._step = step
        self._stop = threading.Event()
        self._done = threading.Event()
        #: What ended the thread, if ``step`` raised.
        self.error: Optional[BaseException] = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    @property
    def done(self) -> bool:
        """Return whether the thread has ended (the run's end, a stop or an error)."""
        return self._done.is_set()

    def start(self) -> None:
        """Start the thread (after :func:`tune_for_realtime`, in a realtime node)."""
        self._thread.start()

    def wait(self, timeout: Optional[float] = None) -> bool:
        """Wait up to ``timeout`` s for the thread's end; return whether it ended."""
        return self._done.wait(timeout)

    def stop(self, timeout: float = 2.0) -> None:
        """Stop ticking and wait up to ``timeout`` s for the thread."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout)

    def _run(self) -> None:
        try:
            while not self._ready():
                if self._stop.wait(0.005):
                    return
            self.schedule.start()
            while self.schedule.wait(self._stop):
                with self._lock:
                    going = self._step()
                if not going:
                    return
        except Exception as err:  # noqa: B902 - handed to the owner, which ends the node
            if not self._stop.is_set():
                self.error = err
        finally:
            self._done.set()
