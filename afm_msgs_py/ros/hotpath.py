"""A node's per-step subscriptions served by one dedicated thread, off its executor.

Why: on every wake-up rclpy's ``SingleThreadedExecutor`` rebuilds its wait set
from all of a node's entities (six parameter services, timers, subscriptions)
and wraps the callback in a task; a lockstep step of the closed loop crosses
three processes, so that cost is paid three times per step.  A thread that
waits on the per-step subscriptions alone and calls their callbacks directly
halves a cross-process round trip (docs/benchmarks.md, choices in the code).
Parameter services, timers and everything else stay on the node's executor.

A node puts its per-step subscriptions in a :class:`StepGroup`.  Until a
:class:`HotPath` takes that group over the executor runs it like any other
group (composed in one process, :mod:`afm_controllers.nodes.composed`, nothing
changes); after, the executor leaves those entities alone and the thread serves
them.  Both sides then hold ``StepGroup.lock`` while they touch the node's loop
state: the thread around each callback, the node around its timers and
parameter callbacks (:func:`locked`).  An exception from a callback in the
thread is raised again on the executor, so ``spin_node`` handles it as before.
"""

from __future__ import annotations

import functools
import threading
from contextlib import ExitStack
from typing import Any, Callable, List, Optional, TypeVar

from rclpy.callback_groups import CallbackGroup
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerGuardCondition

__all__ = ['StepGroup', 'HotPath', 'locked']

F = TypeVar('F', bound=Callable[..., Any])

#: Longest wait of the thread before it looks at the context again, ns.
_WAIT_NS = 250_000_000


class StepGroup(CallbackGroup):
    """Callback group of a node's per-step subscriptions (reentrant until taken over)."""

    def __init__(self) -> None:
        super().__init__()
        self.lock = threading.RLock()
        self.dedicated = False

    def can_execute(self, entity) -> bool:
        """Return whether the executor may run ``entity``: not once a HotPath serves it."""
        return not self.dedicated

    def beginning_execution(self, entity) -> bool:
        """Let the executor start ``entity`` unless a HotPath serves it."""
        return not self.dedicated

    def ending_execution(self, entity) -> None:
        """Nothing to release (reentrant)."""


def locked(method: F) -> F:
    """Run a node method under its ``step_group.lock`` (timers, parameter callbacks)."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self.step_group.lock:
            return method(self, *args, **kwargs)
    return wrapper  # type: ignore[return-value]


class HotPath:
    """Serve ``node``'s subscriptions in ``group`` from a thread of their own.

    Parameters
    ----------
    node : rclpy.node.Node
        The node; its executor keeps everything outside ``group``.
    group : StepGroup
        The group to take over (subscriptions added to it later are served too).
    """

    def __init__(self, node: Node, group: StepGroup) -> None:
        self._node = node
        self._group = group
        self._stop = False
        self._error: Optional[BaseException] = None
        self._wake = GuardCondition(None, None, context=node.context)
        self._sigint = SignalHandlerGuardCondition(context=node.context)
        # Fires on the executor to raise there what a callback raised here.
        self._relay = node.create_guard_condition(self._raise_on_executor)
        group.dedicated = True
        self._thread = threading.Thread(target=self._run, name=f'{node.get_name()} hot path',
                                        daemon=True)
        self._thread.start()

    def _raise_on_executor(self) -> None:
        if self._error is not None:
            raise self._error

    def _subscriptions(self) -> List[Any]:
        return [s for s in self._node.subscriptions if s.callback_group is self._group]

    def _run(self) -> None:
        context = self._node.context
        wait_set = None
        waited: List[Any] = []
        try:
            while not self._stop and context.ok():
                subs = self._subscriptions()
                if wait_set is None or subs != waited:
                    wait_set = _rclpy.WaitSet(len(subs), 2, 0, 0, 0, 0, context.handle)
                    waited = subs
                with ExitStack() as stack:
                    wait_set.clear_entities()
                    for sub in subs:
                        stack.enter_context(sub.handle)
                        wait_set.add_subscription(sub.handle)
                    for guard in (self._wake, self._sigint):
                        stack.enter_context(guard.handle)
                        wait_set.add_guard_condition(guard.handle)
                    wait_set.wait(_WAIT_NS)
                    ready = wait_set.get_ready_entities('subscription')
                    for sub in subs:
                        if sub.handle.pointer not in ready:
                            continue
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                        if taken is not None:
                            with self._group.lock:
                                sub.callback(taken[0])
        except Exception as err:  # noqa: B902 -- handed to the executor, which decides
            if context.ok() and not self._stop:
                self._error = err
                self._relay.trigger()

    def close(self, timeout: float = 2.0) -> None:
        """Stop the thread (the executor gets the group back)."""
        self._stop = True
        try:
            self._wake.trigger()
        except Exception:  # noqa: B902 -- a shut-down context: the thread is leaving anyway
            pass
        self._thread.join(timeout)
        self._group.dedicated = False
        self._sigint.destroy()
        self._wake.destroy()
