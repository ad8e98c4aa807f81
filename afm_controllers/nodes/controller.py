"""``controller``: PI, P, on/off, H2 or H-infinity control of the stage.

Pairs ``stage/measurement`` ``y_k`` with ``controller/reference`` ``r_k`` by
stamp and publishes ``controller/command`` ``u_k = K(s (r_k - y_k))`` (C/m^2)
stamped ``t_k``; ``s`` is ``controller.error_sign``, 1 but for the z loop of contact
mode, whose measurement is the cantilever's deflection (``-r stage/measurement:=
cantilever/deflection``, ``s = -1``).  Changing ``controller.type``, gains, weights or the plant
live is validated first (ranges; for H2/H-infinity the standing assumptions
of the new generalized plant), refused with the reason if invalid, and
otherwise designed off the control path in a worker thread; the new controller
takes over bumplessly (matched to the last output) at the next step once it
is ready.  A controller that joins a running stage (a restart: its first step is
not step 0) continues from the last command its inverse filter stepped (the
filter's diagnostics carry it), or, when the stage was stepped without commands
meanwhile, from the command that holds the stage where it is
(``plant.k y / plant.gamma_r``); never from a zero state.  A join is counted
(``joins``) and logged as ``TOUCHED:``: the run goes on, but not as the uninterrupted
one would.  A synthesis that
fails, or a design the verdict refuses, leaves the running controller in place
and is reported in the log and in ``/diagnostics``.  Every verdict refuses a design
whose sampled loop is not stable over ``design.gain_span`` for constant plant gains,
naming both intervals; by default (``design.verdict: describing_function``) it also
reads the hysteresis of ``plant.stage_node`` and the filter of ``design.filter_node``
from their parameter services and refuses a design whose loop that hysteresis would
drive into a limit cycle ("NOT robust to the hysteresis", with the cycle's frequency
and amplitude) -- the offline engine's verdict, its table shared by every design on
that stage and filter (:mod:`afm_controllers.design.describing_cache`).  The first
design is judged so too, before the node drives the stage: refused, the node exits 2.
Only a change to what the active law is made from
(:func:`afm_controllers.schema.design_inputs`) starts a redesign; a new
``design.gain_span`` alone is judged against the running design in the set itself,
and the reply to an accepted set says what follows.

With ``plant.source: stage`` the controller designs for the stage it runs
with: before the first design it reads the actuator parameters (``actuator``,
``rod.*``, ``shell.*``, ``control_period``) from ``plant.stage_node``'s
parameter service -- the stage's actuator parameters are read-only, so they
hold for the whole run -- builds the same actuator model the stage steps,
and sets its own ``plant.*`` to that model's one-mode plant
(:meth:`afm_stage_sim.plant.rod.LinearActuator.design_plant`); they are then
refused live, as they follow the stage.

With ``design.delay_steps: -1`` (the default) the design and its margins assume
the loop delay of the stage's ``mode``, read from the same parameter service: no
delay in lockstep, one period in realtime (a round trip through three processes
takes about one period, so the stage applies the command of the previous
measurement).  The report says which delay and why.

Run: ``ros2 run afm_stage controller --ros-args --params-file config/closed_loop.yaml``.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any, Dict, List, Optional, Tuple

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from afm_controllers.errors import ControllerError, NotRobustError
from afm_controllers.design.describing import describe_controller
from afm_controllers.design.describing_cache import cached_table
from afm_controllers.loop.engine import law_matrices
from afm_controllers.loop.metrics import command_limits
from afm_controllers.nodes.stage_query import loop_hysteresis, stage_actuator, stage_parameters
from afm_controllers.schema import (CONTROLLER_PARAMETERS, JUDGED, NOT_DESIGN,
                                    check_control_value, delay_steps_from, design_inputs,
                                    gain_span_from, make_controller,
                                    not_robust_reason, plant_from, report_with_verdict,
                                    stage_plant, weights_from)
from afm_controllers.warm import warm_controller
from afm_msgs_py import convert, topics
from afm_msgs_py.errors import MessageError
from afm_msgs_py.ros.hotpath import StepGroup
from afm_msgs_py.ros.input_watch import ERROR, InputWatch
from afm_msgs_py.ros.node import (ConfigurationError, declare_schema, lean_events, schema_values,
                                  spin_node, step_qos)
from afm_stage_sim.errors import AfmStageError

__all__ = ['ControllerNode', 'main']

_NAMES = [s.name for s in CONTROLLER_PARAMETERS]
#: The parameters a live change redesigns for.
_DESIGN = [name for name in _NAMES if name not in NOT_DESIGN]
_PLANT = ('plant.m', 'plant.c', 'plant.k', 'plant.gamma_r')


class ControllerNode(Node):
    """Closes the loop: measurement and reference in, command out."""

    def __init__(self, **kwargs) -> None:
        super().__init__('controller', **kwargs)
        self.step_group = StepGroup()   # per-step subscriptions: a HotPath's when run alone
        declare_schema(self, CONTROLLER_PARAMETERS)
        self.counters: Dict[str, int] = dict(steps=0, measurements=0, references=0, repeats=0,
                                             rejected=0, design_requests=0, designs=0,
                                             design_failures=0, restarts=0, joins=0)
        self._pending: Optional[object] = None
        self._lock = threading.Lock()
        self._last_u = 0.0
        self._done = -1                         # stamp of the last step taken
        self._y: Dict[int, float] = {}
        self._r: Dict[int, float] = {}
        self.last_design = ''
        self._actuator: Optional[Any] = None     # the stage's, with plant.source: stage
        self._stage_mode: Optional[str] = None   # the stage's, with design.delay_steps -1
        self._adopting = False                  # setting plant.* from the stage
        #: The parameter values the running controller was designed from.
        self._running: Dict[str, object] = {}
        #: ... and those of the newest design asked for (the running one's when none is).
        self._requested: Dict[str, object] = {}
        #: Why the last redesign was refused, until a later change is accepted.
        self._refused: Optional[str] = None
        self._changes = 0                       # live changes so far (newest wins)
        self._accepted_note = ''                # what the reply to an accepted set says
        self._design_lock = threading.Lock()
        self._closing = False                   # destroy_node has begun
        # Endpoints before the (seconds-long) first design, so discovery runs meanwhile.
        step_pub, qos = step_qos()
        pub_events, sub_events = lean_events()
        self._pub = self.create_publisher(topics.COMMAND.message_class(), topics.COMMAND.name,
                                          step_pub, event_callbacks=pub_events)
        self.create_subscription(topics.MEASUREMENT.message_class(), topics.MEASUREMENT.name,
                                 self._on_measurement, qos, event_callbacks=sub_events,
                                 callback_group=self.step_group)
        self.create_subscription(topics.REFERENCE.message_class(), topics.REFERENCE.name,
                                 self._on_reference, qos, event_callbacks=sub_events,
                                 callback_group=self.step_group)
        self._pub_diag = self.create_publisher(topics.DIAGNOSTICS.message_class(),
                                               topics.DIAGNOSTICS.name, qos)
        self.create_timer(1.0, self._diagnostics)
        self._watch = InputWatch(self, topics.MEASUREMENT.name,
                                 float(self.get_parameter('watch.timeout').value))
        # The filter's last command, for a restart that joins a running stage (bumpless).
        self._filter_node = f'{self.get_namespace().rstrip("/")}/inverse_filter'
        self._filter_last: Optional[Tuple[int, float]] = None
        self._joining_since: Optional[float] = None
        self.create_subscription(topics.DIAGNOSTICS.message_class(), topics.DIAGNOSTICS.name,
                                 self._on_diagnostics, qos)
        # Validate now (exit 2 on bad parameters); synthesize off the executor so the
        # node answers its services at once and nothing blocks the DDS side for seconds.
        reason = self._check(self._values(), live=False)
        if reason:
            raise ConfigurationError(reason)
        self._sign = int(self.get_parameter('controller.error_sign').value)
        self.controller: Optional[object] = None
        self._startup_error: Optional[str] = None
        threading.Thread(target=self._first_design, args=(self._values(),), daemon=True).start()
        self._startup_timer = self.create_timer(0.1, self._check_startup)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._after_set)

    def _values(self, changes: Optional[Dict[str, object]] = None) -> Dict[str, object]:
        values = schema_values(self, CONTROLLER_PARAMETERS)
        values.update(changes or {})
        return values

    # -- live changes ---------------------------------------------------------------------
    def _on_set(self, params: List[Parameter]) -> SetParametersResult:
        changes = {}
        for p in params:
            if p.name not in _NAMES:
                continue
            # plant.* follow the stage; setting one to its value (a dump loaded back) is a no-op.
            if p.name in _PLANT and not self._adopting and \
                    self.get_parameter('plant.source').value == 'stage' and \
                    p.value != self.get_parameter(p.name).value:
                return SetParametersResult(
                    successful=False, reason=f'{p.name} follows the stage (plant.source: '
                    'stage); start the controller with plant.source: parameters to set it')
            reason = check_control_value(p.name, p.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            changes[p.name] = p.value
        if all(name in NOT_DESIGN for name in changes):
            return SetParametersResult(successful=True)     # nothing to design
        values = self._values(changes)
        reason = self._check(values, live=True)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        if self._redesign_for(values):
            return self._accepted(
                f'accepted: designing; judged ({values["design.verdict"]}, design.gain_span) '
                'before it is switched in, the parameters return to the running design\'s if '
                'refused')
        # No redesign: what the running design is judged by is judged now.
        reason = self._judged_now(values, [n for n in changes if n in JUDGED])
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        unused = [n for n in changes if n not in JUDGED and n not in NOT_DESIGN
                  and changes[n] != self._requested.get(n)]
        if unused:
            return self._accepted(f'stored; the {values["controller.type"]} design does not '
                                  f'use {", ".join(unused)}: no redesign')
        return SetParametersResult(successful=True)

    def _accepted(self, note: str) -> SetParametersResult:
        self._accepted_note = note
        return SetParametersResult(successful=True, reason=note)

    def set_parameters_atomically(self, parameter_list: List[Parameter]) -> SetParametersResult:
        """Set as rclpy does; an accepted change's reply says what follows.

        rclpy answers every accepted set with an empty reason; ``ros2 param set`` prints
        a reason after "Set parameter successful", so a redesign that is yet to be judged
        says so there.
        """
        self._accepted_note = ''
        result = super().set_parameters_atomically(parameter_list)
        if result.successful and self._accepted_note:
            result.reason = self._accepted_note
        return result

    def _redesign_for(self, values: Dict[str, object]) -> bool:
        """Return whether ``values`` change what the newest design is made from."""
        if not self._requested:
            return True                         # the first design is still running
        return any(values[name] != self._requested.get(name)
                   for name in design_inputs(str(values['controller.type'])))

    def _judged_now(self, values: Dict[str, object], names: List[str]) -> str:
        """Return why the running design fails the new ``design.gain_span`` ('' if not)."""
        margins = getattr(self.controller, 'margins', None)
        if not names or margins is None:
            return ''                           # on/off, or not designed yet
        span = gain_span_from(values)
        if margins.covers(span):
            return ''
        return (f'{not_robust_reason(margins, span)}: the running design does not cover '
                f'design.gain_span {list(span)}; change the design first')

    def _check(self, values: Dict[str, object], *, live: bool) -> str:
        """Return why ``values`` cannot be designed ('' if they can).

        A live change also has the standing assumptions of its generalized plant
        checked (python-control); at start-up the first design checks them, so a
        design from the cache starts without python-control.
        """
        kind = str(values['controller.type'])
        try:
            if live and kind in ('h2', 'hinf'):
                from afm_controllers.design.robust import check_assumptions, generalized_plant
                scale = float(values['design.length_scale'])  # type: ignore[arg-type]
                G = generalized_plant(plant_from(values), weights_from(values), scale)
                check_assumptions(G, kind)
            gain_span_from(values)
            if values['controller.error_sign'] not in (1, -1):
                raise ControllerError(f'controller.error_sign must be 1 or -1, got '
                                      f'{values["controller.error_sign"]!r}')
            u_min, u_max = values['controller.u_min'], values['controller.u_max']
            if not u_min < u_max:  # type: ignore[operator]
                raise ControllerError('controller.u_min must be below controller.u_max')
        except (ControllerError, AfmStageError) as err:
            return str(err)
        return ''

    def _after_set(self, params: List[Parameter]) -> None:
        self._watch.timeout = float(self.get_parameter('watch.timeout').value)
        if self._adopting or not any(p.name in _DESIGN for p in params):
            return
        values = self._values()
        if not self._redesign_for(values):
            # Stored with the running design: a refused redesign later returns to these.
            stored = {p.name: values[p.name] for p in params if p.name in _NAMES}
            if self._running:
                self._running.update(stored)
            self._requested.update(stored)
            return
        self._changes += 1
        self.counters['design_requests'] += 1
        self._requested = {name: values[name] for name in _NAMES}
        threading.Thread(target=self._design, args=(values, self._changes),
                         daemon=True).start()

    def _stage_actuator(self, values: Dict[str, object]) -> Any:
        """Read the stage's actuator parameters and build its model (``plant.source: stage``)."""
        stage = str(values['plant.stage_node']) or 'stage_sim'
        wait = float(values['plant.stage_wait'])  # type: ignore[arg-type]
        actuator = stage_actuator(
            self, stage, wait,
            why=('plant.source is stage: start the stage (or set plant.stage_node, or '
                 'plant.source: parameters), or a longer plant.stage_wait'),
            on_wait=lambda: self.get_logger().info(
                f'waiting for stage {stage!r} to design for its actuator',
                throttle_duration_sec=5.0))
        plant = stage_plant(values, actuator)
        self._adopting = True
        try:
            self.set_parameters([Parameter(name, value=plant[name]) for name in _PLANT])
        finally:
            self._adopting = False
        self.get_logger().info(
            f'designing for stage {stage!r}: {actuator.describe()}; plant m = '
            f'{plant["plant.m"]:.4g} kg, c = {plant["plant.c"]:.4g} N s/m, k = '
            f'{plant["plant.k"]:.4g} N/m, gamma_r = {plant["plant.gamma_r"]:.4g} N per C/m^2')
        return actuator

    def _mode_for(self, values: Dict[str, object]) -> str:
        """Return the stage's mode, asked once when ``design.delay_steps`` is -1."""
        if self._stage_mode is None and values['design.delay_steps'] == -1:
            stage = str(values['plant.stage_node']) or 'stage_sim'
            self._stage_mode = str(stage_parameters(
                self, stage, ['mode'], float(values['plant.stage_wait']),  # type: ignore[arg-type]
                why=('design.delay_steps is -1 (the delay of the stage\'s mode): start the '
                     'stage, or set design.delay_steps (0 lockstep, 1 realtime)'),
                on_wait=lambda: self.get_logger().info(
                    f'waiting for stage {stage!r} to design for the delay of its mode',
                    throttle_duration_sec=5.0))['mode'])
        return self._stage_mode or 'lockstep'

    def _first_design(self, values: Dict[str, object]) -> None:
        # numba's start-up (the state-space step from its cache) runs beside the design,
        # which waits for its synthesis process part of the time.
        warmed: List[float] = []
        warm = threading.Thread(target=lambda: warmed.append(warm_controller()), daemon=True)
        warm.start()
        try:
            if values['plant.source'] == 'stage':
                self._actuator = self._stage_actuator(values)
                values = self._values()
            controller, report = make_controller(values, actuator=self._actuator,
                                                 stage_mode=self._mode_for(values), cache=True)
            # The first design is judged as a redesign is, before it drives the stage.
            report = self._judge(controller, report, values, first=True)
        except NotRobustError as err:
            self._startup_error = (f'the design of these parameters is refused: {err}; change '
                                   'the design, or set design.verdict: frozen_gain (the span '
                                   'alone)')
            return
        except (ControllerError, AfmStageError) as err:
            self._startup_error = str(err)
            return
        except Exception:       # noqa: BLE001 -- stopped while it waited for the stage
            if not self._stopping():
                raise
            return
        self.last_design = report
        self._running = {name: self._values()[name] for name in _NAMES}
        self._requested = dict(self._running)
        warm.join()
        self.controller = controller
        # The state-space step is compiled (or loaded from the cache) before the run.
        self.get_logger().info(f'numerical kernels ready in {sum(warmed):.1f} s')
        self.get_logger().info(f'controller ready: {report}')

    def _check_startup(self) -> None:
        if self._startup_error is not None:
            raise ConfigurationError(self._startup_error)
        if self.controller is not None:
            self._startup_timer.cancel()       # one wake-up less per 0.1 s from now on

    def _design(self, values: Dict[str, object], change: int) -> None:
        # One design at a time; a change that a newer one overtook is left to that one.
        with self._design_lock:
            if change != self._changes:
                return
            try:
                new, report = make_controller(values, actuator=self._actuator,
                                              stage_mode=self._mode_for(values), cache=True)
                report = self._judge(new, report, values)
            except (ControllerError, AfmStageError) as err:
                self._refuse(str(err), change)
                return
            except Exception:   # noqa: BLE001 -- stopped while it waited for the stage
                if not self._stopping():
                    raise
                return
            with self._lock:
                self._pending = new
            self.counters['designs'] += 1
            self.last_design = report
            self._running = {name: values[name] for name in _NAMES}
            self._refused = None
            self.get_logger().info(f'new controller ready, switching bumplessly: {report}')

    def _judge(self, controller: Any, report: str, values: Dict[str, object], *,
               first: bool = False) -> str:
        """Return the report with its verdict; raise NotRobustError for a design to refuse."""
        margins = controller.margins
        span = gain_span_from(values)
        if margins is None:
            return report                   # on/off: no linear law to judge
        # Every verdict honours the span first (cheap); the describing function then
        # looks at the hysteresis's lag too.
        if not margins.covers(span):
            raise NotRobustError(not_robust_reason(margins, span))
        if values['design.verdict'] == 'frozen_gain':
            return report
        stage = str(values['plant.stage_node']) or 'stage_sim'
        filter_node = str(values['design.filter_node']) or 'inverse_filter'
        self.get_logger().info(f'judging the {"first" if first else "new"} design with the '
                               f'hysteresis of {stage!r} through {filter_node!r} '
                               '(design.verdict describing_function)')
        truth, inverse = loop_hysteresis(
            self, stage, filter_node, float(values['plant.stage_wait']),  # type: ignore[arg-type]
            why=('design.verdict is describing_function: start the stage and the inverse '
                 'filter (or set plant.stage_node, design.filter_node), or set '
                 'design.verdict: frozen_gain'),
            on_wait=lambda: self.get_logger().info(
                f'waiting for stage {stage!r} and filter {filter_node!r} to judge the design',
                throttle_duration_sec=5.0))
        if inverse is None:
            return report                   # no filter: the command is the polarization
        dt = float(values['control_period'])  # type: ignore[arg-type]
        delay, _ = delay_steps_from(values, self._mode_for(values))
        limits = command_limits(controller)
        verdict = describe_controller(law_matrices(controller), plant_from(values), dt, delay,
                                      None, limits,
                                      table=cached_table(truth, inverse, limits, dt))
        if not verdict.robust:
            raise NotRobustError(f'NOT robust to the hysteresis: {verdict.summary()}')
        return report_with_verdict(report, margins, span, verdict)

    def _refuse(self, reason: str, change: int) -> None:
        # The set was accepted before the design could tell: the parameters go back to
        # the running design's, and diagnostics say WARN with the reason until a later
        # change is accepted -- a refused value never looks like the running one.
        self.counters['design_failures'] += 1
        self._refused = f'new design refused, parameters returned to the running design: ' \
            f'{reason}'
        current = self._values()            # plain values: arrays as lists
        back = [Parameter(name, value=value) for name, value in self._running.items()
                if current[name] != value]
        if change != self._changes:
            back = []                       # a newer change decides those values
        if back:
            self._adopting = True           # not a change: no new design
            try:
                self.set_parameters(back)
            finally:
                self._adopting = False
        if change == self._changes:
            self._requested = dict(self._running)
        returned = f'; returned {", ".join(p.name for p in back)} to the running values' \
            if back else ''
        self.get_logger().error(f'new design refused, keeping the running controller: '
                                f'{reason}{returned}')

    def destroy_node(self) -> None:
        """Destroy the node; a design thread still asking the stage then ends quietly."""
        self._closing = True
        super().destroy_node()

    def _stopping(self) -> bool:
        """Return whether the node is going: an error in a design thread is then no fault."""
        return self._closing or not self.context.ok()

    # -- control path ---------------------------------------------------------------------
    def _on_measurement(self, msg) -> None:
        try:
            ns, y = convert.read_measurement(msg)
        except MessageError:
            self.counters['rejected'] += 1
            return
        if topics.starts_a_new_run(ns, self._done):
            self._start_over()
        self._y[ns] = y
        self._watch.heard()
        self.counters['measurements'] += 1
        self._try_step(ns)

    def _start_over(self) -> None:
        """Start as a fresh controller would: the stage restarted and runs from t = 0."""
        if self.controller is not None:
            self.controller.reset()  # type: ignore[attr-defined]
        self._last_u = 0.0
        self._done = -1
        self._filter_last, self._joining_since = None, None
        self._watch.restart()
        for store in (self._y, self._r):      # the old run's pairs; a new r_0 stays
            for old in [k for k in store if k > 0]:
                del store[old]
        self.counters['restarts'] += 1
        self.get_logger().warn('the stage began a new run at t = 0 (it restarted): the '
                               'controller starts over from its initial state')

    def _on_reference(self, msg) -> None:
        try:
            ns, r = convert.read_measurement(msg, 'reference')
        except MessageError:
            self.counters['rejected'] += 1
            return
        self._r[ns] = r
        self.counters['references'] += 1
        self._try_step(ns)

    def _try_step(self, ns: int) -> None:
        if self.controller is None:
            return                              # first design still running: stage re-sends
        if ns == self._done:
            # A re-published measurement (the stage is still waiting: our command
            # may have been sent before the filter was listening): repeat the
            # answer without stepping the controller state again.
            self._y.pop(ns, None)
            self._r.pop(ns, None)
            self.counters['repeats'] += 1
            self._pub.publish(convert.vector_x(ns, self._last_u))
            return
        if ns < self._done or ns not in self._y or ns not in self._r:
            return
        joining = self._done < 0 and ns > 0
        if joining and self._filter_last is None:
            # Wait (the stage waits or holds its field) for word from the filter, a
            # diagnostics period or so; then join from the holding command instead.
            now = time.monotonic()
            self._joining_since = self._joining_since or now
            if now - self._joining_since < _JOIN_WAIT:
                return
        self._done = ns
        y = self._y.pop(ns)
        error = self._sign * (self._r.pop(ns) - y)
        for store in (self._y, self._r):          # forget steps that will never pair
            for old in [k for k in store if k < ns]:
                del store[old]
        if self._pending is not None:
            with self._lock:
                new, self._pending = self._pending, None
            _match(new, self._last_u, error)
            self.controller = new
        elif joining:
            # The stage ran before this controller (a restart): continue from the last
            # command (a zero state kicked the stage by 15 um), or from the one holding it
            # where it is when the watchdog stepped it meanwhile.
            self._last_u, source = self._joining_command(ns, y)
            _match(self.controller, self._last_u, error)
            self.counters['joins'] += 1
            # Bumpless, but its state is not the one an uninterrupted run would have.
            self.get_logger().warn(f'TOUCHED: joining a running stage at t = {ns * 1e-9:.4f} '
                                   f's: starting from {self._last_u:.4g} C/m^2, {source}; the '
                                   'run is no longer the one the offline engine makes')
        u = self.controller.step(error)  # type: ignore[attr-defined]
        self._last_u = u
        self.counters['steps'] += 1
        self._pub.publish(convert.vector_x(ns, u))

    def _on_diagnostics(self, msg) -> None:
        if self._done >= 0:
            return                              # needed before the first step only
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if values.get('node') != self._filter_node or 'last_command' not in values:
                continue
            try:
                self._filter_last = (int(values['last_command_stamp']),
                                     float(values['last_command']))
            except (KeyError, ValueError):
                continue

    def _joining_command(self, ns: int, y: float) -> Tuple[float, str]:
        """Return the command a joining controller continues from, and where it came from."""
        period = int(round(float(self.get_parameter('control_period').value) * 1e9))
        last = self._filter_last
        if last is not None and last[0] >= 0 and 0 < ns - last[0] <= 2 * period:
            return last[1], f'the last command {self._filter_node} stepped'
        if last is None:
            why = f'no word from {self._filter_node}'
        elif last[0] < 0:
            why = f'{self._filter_node} has stepped no command: the loop starts here'
        else:
            why = 'the stage stepped without commands meanwhile (its watchdog)'
        return self._holding_command(y), f'the command holding y = {y * 1e6:.4g} um ({why})'

    def _holding_command(self, y: float) -> float:
        """Return the command (C/m^2) whose static response is the displacement ``y`` (m).

        The design plant ``m u'' + c u' + k u = gamma_r P`` at rest has the static
        gain ``gamma_r / k``, and the inverse filter maps a command to the field that
        gives it; clipped to the controller's output limits.
        """
        def value(name: str) -> float:
            held = self._running.get(name, self.get_parameter(name).value)
            return float(held)  # type: ignore[arg-type]

        u = value('plant.k') * y / value('plant.gamma_r')
        return min(max(u, value('controller.u_min')), value('controller.u_max'))

    def _diagnostics(self) -> None:
        values: Dict[str, object] = dict(self.counters, controller=self.last_design)
        refused, stalled = self._refused, self._watch.check()
        level = ERROR if stalled else 1 if refused else 0
        self._pub_diag.publish(convert.diagnostics(
            0, f'{self.get_fully_qualified_name()}: counters', 'afm_stage', level,
            stalled or refused or 'ok', values, node=self.get_fully_qualified_name()))


#: Wall seconds a joining controller waits for its filter's last command (diagnostics
#: come once a second; a first discovery can take 2-3 s here).
_JOIN_WAIT = 3.0


def _match(controller: Any, u: float, error: float) -> None:
    """Set ``controller``'s state so its next output for ``error`` is ``u`` (bumpless)."""
    controller.match_output(u, error)


def main(args=None) -> int:
    """Run until SIGINT; exit 2 on unusable parameters."""
    return spin_node(ControllerNode, 'controller', args)


if __name__ == '__main__':
    sys.exit(main())
