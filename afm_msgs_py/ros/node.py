"""What every node's ``main`` runs on: its parameters declared and validated, and the spin.

:func:`declare_schema` declares a schema of :class:`ParameterSpec` with
descriptors (unit, range, read-only); :func:`validating_callback` refuses a
live change with a reason; :func:`spin_node` runs the node until a signal and
turns unusable parameters into exit status 2 with one line.
"""

from __future__ import annotations

import contextlib
import math
from typing import Callable, Dict, Iterable, Iterator, List, Optional, Tuple

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.node import Node
from rclpy.parameter import Parameter

from afm_msgs_py.parameters import ParameterSpec, plain_value
from afm_msgs_py.text import names

__all__ = ['ConfigurationError', 'RunFinished', 'STANDARD_PARAMETERS', 'declare_schema',
           'schema_values', 'validating_callback', 'spin_node', 'check_overrides',
           'shared_overrides', 'close_executor', 'ignore_stop_signals', 'check_parameter_files',
           'step_qos', 'run_end_qos', 'quiet_lost_replies']

#: Parameters rclpy declares on every node.
STANDARD_PARAMETERS = ('use_sim_time', 'start_type_description_service')


class ConfigurationError(ValueError):
    """The node's start-up parameters are unusable; the message says which and why.

    ``exit_status`` is the process's exit status (2: a usage error; 1: the input
    itself is bad, e.g. a damaged bag).
    """

    def __init__(self, message: str, exit_status: int = 2) -> None:
        super().__init__(message)
        self.exit_status = exit_status


class RunFinished(Exception):
    """Raised from a callback when the node's run is complete; ``spin_node`` exits 0."""


def _descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    desc = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.choices:
        desc.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    scalar = spec.default
    if isinstance(scalar, bool) or spec.low is None or spec.high is None:
        return desc
    if isinstance(scalar, int):
        desc.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                           step=1)]
    elif isinstance(scalar, float):
        desc.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                        to_value=float(spec.high), step=0.0)]
    return desc


def declare_schema(node: Node, specs: Iterable[ParameterSpec]) -> None:
    """Declare every parameter with its default and descriptor.

    Raises :class:`ConfigurationError` naming the parameter when an override
    (params file, ``-p``) has the wrong type or is out of range, and (but
    inside :func:`shared_overrides`) when an override names no parameter of the
    node: a node declares its whole schema in one call.
    """
    for spec in specs:
        try:
            node.declare_parameter(spec.name, spec.default, _descriptor(spec))
        except InvalidParameterTypeException as err:
            # 3.0e6 is a double to rcl but a string to ros2 param set's YAML 1.1 parser;
            # these two forms are doubles to both.
            hint = (' (write a decimal point for a double, in a form every ROS tool reads as '
                    'one: 3000000.0 or 3.0e+6)') \
                if isinstance(spec.default, float) else ''
            raise ConfigurationError(f'parameter {spec.name} has the wrong type: {err}{hint}; '
                                     f'expected {type(spec.default).__name__}: '
                                     f'{spec.description}') from err
        except (InvalidParameterValueException, ParameterException) as err:
            raise ConfigurationError(f'parameter {spec.name} is refused: {err}; '
                                     f'{spec.description}') from err
    if not _SHARED_OVERRIDES:
        # Now, before the node warms up, starts or says it is ready.
        check_overrides(node)
    node.add_pre_set_parameters_callback(lambda params: [_as_declared(node, p) for p in params])


def _float_literal(text: object) -> Optional[float]:
    # '1e-06' is a string to YAML 1.1 (a float needs a dot there) but a number to Python.
    if not isinstance(text, str):
        return None
    try:
        number = float(text)
    except ValueError:
        return None
    return number if math.isfinite(number) else None     # 'nan' stays a string, refused


def _as_declared(node: Node, param: Parameter) -> Parameter:
    """Return ``param`` with a number sent as a string turned into the double it means.

    ``ros2 param load`` re-reads every value of the file through ``str()`` and
    YAML 1.1 (rclpy's ``parameter_dict_from_yaml_file``), so a double whose
    Python form has no dot (``1e-06``, from a node's own dump) arrives as the
    string ``'1e-06'``, and an array holding one as a string or a string array.
    Only a value the declared type can take this way is changed; anything else
    goes on to the type check and its refusal.
    """
    if not node.has_parameter(param.name):
        return param
    declared = node.get_parameter(param.name).type_
    value = param.value
    if declared == Parameter.Type.DOUBLE and param.type_ == Parameter.Type.STRING:
        number = _float_literal(value)
        return param if number is None else Parameter(param.name, Parameter.Type.DOUBLE, number)
    if declared == Parameter.Type.DOUBLE_ARRAY and param.type_ in (
            Parameter.Type.STRING, Parameter.Type.STRING_ARRAY):
        import yaml
        items = value
        if param.type_ == Parameter.Type.STRING:
            try:
                items = yaml.safe_load(value)
            except yaml.YAMLError:
                return param
        if not isinstance(items, list):
            return param
        # Floats and float literals only: an integer is not a double to rcl either.
        numbers = [v if isinstance(v, float) else _float_literal(v) for v in items]
        if all(isinstance(v, float) for v in numbers):
            return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY, numbers)
    return param


#: Non-empty inside :func:`shared_overrides`.
_SHARED_OVERRIDES: List[bool] = []


@contextlib.contextmanager
def shared_overrides() -> Iterator[None]:
    """Build nodes of one process that share its command line: no node refuses the others'.

    Inside, :func:`declare_schema` does not refuse an override its node does
    not declare: a ``-p`` given to ``afm-closed-loop`` may be meant for a sibling.
    """
    _SHARED_OVERRIDES.append(True)
    try:
        yield
    finally:
        _SHARED_OVERRIDES.pop()


def schema_values(node: Node, specs: Iterable[ParameterSpec]) -> Dict[str, object]:
    """Return ``{name: value}`` of the schema's current values, as plain Python values.

    A double array set through the parameter services arrives as
    ``array.array``; the cores get a list, as from a parameter file.
    """
    return {spec.name: plain_value(node.get_parameter(spec.name).value) for spec in specs}


def validating_callback(
        check: Callable[[str, object], Optional[str]],
        cross_check: Optional[Callable[[Dict[str, object]], Optional[str]]] = None,
        current: Optional[Callable[[], Dict[str, object]]] = None,
        standard_check: Callable[[str, object], Optional[str]] = lambda name, value: None,
) -> Callable[[List[Parameter]], SetParametersResult]:
    """Build an on-set-parameters callback that refuses with a reason.

    ``check(name, value)`` returns a reason or ``None`` per parameter;
    ``cross_check(values)`` sees the current values with the proposed ones
    applied (e.g. ``E_min < E_max``).  The parameters every rclpy node has
    (:data:`STANDARD_PARAMETERS`) go to ``standard_check`` instead (default:
    accepted, as on any node).  Values are checked as plain Python values
    (:func:`~afm_msgs_py.parameters.plain_value`).
    """
    def callback(params: List[Parameter]) -> SetParametersResult:
        proposed = dict(current() if current else {})
        for p in params:
            value = plain_value(p.value)
            reason = standard_check(p.name, value) if p.name in STANDARD_PARAMETERS else \
                check(p.name, value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            proposed[p.name] = value
        if cross_check is not None:
            reason = cross_check(proposed)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)
    return callback


def check_parameter_files(argv: List[str]) -> Tuple[Optional[str], List[str]]:
    """Return ``(problem, warnings)`` for the ``--params-file`` arguments of ``argv``.

    ``problem`` (or ``None``) is why rcl must not be given them: what
    :mod:`afm_msgs_py.param_screen` refuses (missing, too
    large, not text, empty, not YAML, too deeply nested, anchors and aliases), in
    the words the offline tools use.  ``warnings`` name a key set twice in one
    mapping, with both lines (rcl silently takes the last).
    """
    import yaml

    from afm_msgs_py.errors import ParameterTextError
    from afm_msgs_py.param_screen import compose_parameter_text, read_parameter_file
    files = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == '--params-file']
    notes: List[str] = []
    for path in files:
        try:
            root = compose_parameter_text(read_parameter_file(path), path)
        except ParameterTextError as err:
            return str(err), notes
        stack = [root] if root is not None else []
        while stack:
            node = stack.pop()
            if isinstance(node, yaml.MappingNode):
                seen: Dict[str, int] = {}
                for key, value in node.value:
                    line = key.start_mark.line + 1
                    if key.value in seen:
                        notes.append(f'parameter file {path}: {key.value} is set at line '
                                     f'{seen[key.value]} and again at line {line}; the '
                                     'last one is used')
                    seen[key.value] = line
                    stack.append(value)
            elif isinstance(node, yaml.SequenceNode):
                stack.extend(node.value)
    return None, notes


def check_overrides(node: Node) -> None:
    """Refuse a parameter given to ``node`` (``-p``, ``--params-file``) it does not declare.

    Raises :class:`ConfigurationError` naming the unknown names.  Called once
    every parameter is declared and before anything starts (by
    :func:`declare_schema`), so a misspelt name stops the node before it warms
    up, steps or says it is ready.
    """
    unknown = sorted(set(node._parameter_overrides) - set(node._parameters))
    if unknown:
        raise ConfigurationError(
            f'{names(unknown)}: not a parameter of {node.get_name()} (a misspelt '
            f'name, or a section meant for another node); ros2 param list '
            f'/{node.get_name()} lists what it takes')


def close_executor(executor) -> None:
    """Shut ``executor`` (may be None) down while the context lives, its guard conditions too.

    Left to the garbage collector, an executor destroys its SIGINT guard
    condition after the context is gone and prints a traceback on the way out
    (rclpy's ``Executor.__del__``); a node stopped by SIGTERM showed it.
    """
    if executor is None:
        return
    from rclpy._rclpy_pybind11 import InvalidHandle
    try:
        executor.shutdown(timeout_sec=1.0)
    except InvalidHandle:
        pass        # an external shutdown has destroyed the guard conditions already


def quiet_lost_replies() -> None:
    """Do not print rclpy's warning for a service reply its client cannot receive.

    When a request arrives before the service has matched the client's reply reader
    (the discovery race of a client just made: the recorder's snapshot of each node's
    parameters, a controller's query of its stage), Fast DDS gives the reply up and
    rclpy warns ``RuntimeWarning: failed to send response``, at any time up to a normal
    end.  Every client of these nodes asks again (the recorder after 3 s, the queries
    until ``plant.stage_wait``), so a lost reply costs a retry, never a result: it is
    no warning to the user.
    """
    import warnings
    warnings.filterwarnings('ignore', message='failed to send response',
                            category=RuntimeWarning)


def spin_node(factory, name: str, args=None) -> int:
    """Run ``factory()`` on a SingleThreadedExecutor until SIGINT (the nodes' ``main``).

    A node with a ``step_group`` (:class:`afm_msgs_py.ros.hotpath.StepGroup`)
    has its per-step subscriptions served by a :class:`HotPath` thread (unless
    the environment sets ``AFM_HOT_PATH=0``: all on the executor).  Exit
    status 0 on a clean stop, 2 (with one line on stderr) when the node's
    parameters are unusable.
    """
    import os
    import sys

    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from afm_msgs_py.ros.hotpath import HotPath, StepGroup

    problem, notes = check_parameter_files(list(sys.argv if args is None else args))
    for note in notes:
        print(f'{name}: warning: {note}', file=sys.stderr)
    if problem is not None:
        print(f'{name}: error: {problem}', file=sys.stderr)
        return 2
    # Until spin starts, a stop signal interrupts start-up at once; after, it only asks
    # for the stop, so the node's last messages are delivered before it goes (rclpy's
    # own handler would shut the context down under them).
    stop = _StopRequest()
    quiet_lost_replies()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop.install()
    node = None
    hot_path = None
    executor = None
    try:
        node = factory()             # declare_schema has refused unknown overrides
        group = getattr(node, 'step_group', None)
        if isinstance(group, StepGroup) and os.environ.get('AFM_HOT_PATH', '1') != '0':
            hot_path = HotPath(node, group)
        # A periodic wake-up: a SIGINT that shut the context down while the wait
        # set was being rebuilt can leave spin() waiting with nothing to wake it
        # (seen: ~1 in 4 SIGINTs to an idle node hung until SIGKILL).
        # It also looks for a stop request, rather than a timer of its own: every executor
        # wake-up holds the GIL that the node's other threads (a realtime tick) wait for.
        node.create_timer(0.25, stop.check)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        stop.spinning = True
        executor.spin()
    except ConfigurationError as err:     # at start-up, or raised by a start-up check timer
        print(f'{name}: error: {err}', file=sys.stderr)
        return err.exit_status
    except (KeyboardInterrupt, ExternalShutdownException, RunFinished, _Stop):
        pass
    except RCLError:
        # SIGINT shuts the context down under a running callback; its publish then
        # fails.  That is a clean stop, not a crash.
        if rclpy.ok():
            raise
    finally:
        # The stop is under way: a second Ctrl-C (or a SIGTERM after the SIGINT) must
        # not interrupt closing the hot path or finalizing a bag half way.
        ignore_stop_signals()
        if hot_path is not None:
            hot_path.close()
        if node is not None:
            if stop.requested and rclpy.ok():
                on_stop = getattr(node, 'on_stop', None)    # the node's last step, if any
                if on_stop is not None:
                    on_stop()
                deliver_published(node)
        close_executor(executor)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        ignore_stop_signals()          # try_shutdown puts rclpy's handlers back
    return 0


class _Stop(Exception):
    """Raised from a timer once a stop signal arrived during spin."""


class _StopRequest:
    """SIGINT/SIGTERM: raise KeyboardInterrupt during start-up, set a flag during spin."""

    def __init__(self) -> None:
        self.requested = False
        self.spinning = False

    def install(self) -> None:
        import signal
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum, frame) -> None:
        self.requested = True
        if not self.spinning:
            raise KeyboardInterrupt()

    def check(self) -> None:
        if self.requested:
            raise _Stop()


def deliver_published(node, timeout: float = 1.0) -> None:
    """Wait (``timeout`` s in all) until every subscriber acknowledged ``node``'s messages.

    Reliable samples still in a writer's history are dropped when the publisher
    is destroyed; a stage stopped by Ctrl-C must not lose its last step.
    """
    import time

    from rclpy.duration import Duration
    deadline = time.monotonic() + timeout
    for pub in list(node.publishers):
        left = deadline - time.monotonic()
        if left <= 0:
            return
        try:
            pub.wait_for_all_acked(Duration(seconds=left))
        except Exception:  # noqa: B902 - best effort on the way out, whatever rmw raises
            continue


def ignore_stop_signals() -> None:
    """Ignore SIGINT and SIGTERM from now on: a stop has begun and must finish."""
    import signal
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def step_qos():
    """Return the (publisher, subscription) QoS of a per-step topic: reliable, keep-last.

    The publisher's history is :data:`afm_msgs_py.topics.WRITER_HISTORY_DEPTH` deep, so
    a reader that matched a moment late still receives a run's first steps; the
    subscription's is :data:`afm_msgs_py.topics.CONTROL_QOS_DEPTH`.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from afm_msgs_py import topics
    return (QoSProfile(depth=topics.WRITER_HISTORY_DEPTH, reliability=ReliabilityPolicy.RELIABLE),
            QoSProfile(depth=topics.CONTROL_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE))


def run_end_qos():
    """Return the QoS of ``stage/run_end``: reliable, transient-local, keep-last 1.

    Transient-local, so a peer whose subscription matches after the stage said it (a
    slow discovery at the end of a short run) still hears it.
    """
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def lean_events():
    """Return (publisher, subscription) event callbacks with no QoS-event handlers.

    The executor polls every event handler on each wake-up; on per-step topics
    that is a noticeable part of a lockstep step (docs/benchmarks.md), so they are left
    out there.
    """
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    return (PublisherEventCallbacks(use_default_callbacks=False),
            SubscriptionEventCallbacks(use_default_callbacks=False))


def stop_processes(procs, timeout: float = 10.0) -> None:
    """Stop processes this program started, by PID: SIGINT, then SIGKILL after ``timeout``."""
    import signal
    import subprocess
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
