"""``stage_sim``: the virtual AFM stage as a ROS 2 node (owns simulation time).

A thin adapter over :class:`afm_stage_sim.plant.stage.Stage`: it declares the
parameters of :mod:`afm_stage_sim.plant.schema` and ``hysteresis.*``, turns
field commands into :meth:`Stage.advance` calls and publishes the contract of
:mod:`afm_msgs_py.topics` (measurement, truth, ``/clock``, ``/diagnostics``).

Modes (``mode``):

* ``lockstep``: the measurement ``y_k`` is published stamped ``t_k``; the stage
  advances one period only when the command stamped ``t_k`` arrives.  Commands
  with another stamp are rejected and counted (``rejected_stale``, ``rejected_future``);
  the command of the step just taken, sent again (a peer's reply to a re-sent
  measurement), is a ``duplicate_commands``, harmless.  While waiting, the measurement
  is re-published every ``lockstep.resend_period`` wall seconds (so a late
  subscriber gets it; counted: ``start_resends`` before the first command,
  ``resends`` after).  Once commands have started, a silence
  longer than ``watchdog.timeout`` wall seconds is a stall (``stalls``, ``stalled_s``):
  with ``watchdog.lockstep: hold`` (the default) the stage holds its step -- simulated
  time does not pass while it waits, so a paused or slow peer leaves the run as the
  offline engine makes it; with ``ramp`` it advances one period toward
  ``watchdog.safe_field`` (a trip, counted), again after every further timeout: the
  field ramps at ``watchdog.ramp_rate``
  (:func:`afm_stage_sim.plant.safe_field.ramp_toward`), it does not jump, and the run
  is touched.
* A run the watchdog stepped is *touched*: no longer the run the offline engine makes.
  The stage says so in a ``TOUCHED:`` warning (the launch scripts look for it), in its
  diagnostics (``touched``) and in its last log line.
* ``realtime``: a thread of its own ticks on an absolute monotonic schedule
  (tick ``k`` due at ``t0 + k control_period / realtime_factor``,
  :class:`afm_msgs_py.realtime.TickSchedule`) and advances with the latest
  command held (zero-order hold).  A late tick runs at once (the schedule
  catches up, so sim time keeps wall time); one more than 0.1 s behind drops
  the missed ticks (``ticks_lost``).  A step advanced before the command
  stamped for it arrived is a late command (counted once, at that tick); a
  command older than ``watchdog.timeout`` of simulated time starts the ramp
  to ``watchdog.safe_field``.  Ticks that start more than half a period late
  are overruns; the diagnostics carry the lateness median, 99th percentile
  and maximum (``tick_late_*_us``).

The first measurement goes out once ``stage/measurement`` and ``stage/truth``
have ``start.measurement_subscribers`` and ``start.truth_subscribers`` matched
subscriptions (default 0: at once), so a recorder started with the graph
sees step 0.  With ``run.duration`` > 0 the node publishes its final diagnostics after the
step that reaches that simulated time, publishes ``stage/run_end`` (its peers stop watching
for input: a normal end is no stall), waits until its subscribers have acknowledged every
sample, and exits with status 0 (the launch scripts' end); it logs a ``progress:`` line
(steps done / total, steps/s, ETA) every twentieth of the run.  ``stage/run_until`` from a
peer that knows the run's length (the scanner) ends it after that step, the earlier end of
the two winning.

A second stage of the same full name, or publishing the same measurement topic, in the
same domain refuses to start (exit 2): on this host at once, by a claim on each name
(:mod:`afm_msgs_py.host_claim`), and on another host by discovery within
``start.unique_wait`` (found later: diagnostics ``ERROR``).

Run: ``ros2 run afm_stage stage_sim --ros-args --params-file config/stage.yaml``.
"""

from __future__ import annotations

import atexit
import sys
import time
from typing import Dict, List, Optional, Tuple

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy

from afm_msgs_py import convert, topics
from afm_msgs_py.errors import ClaimedError, MessageError
from afm_msgs_py.host_claim import HostClaim, claim
from afm_msgs_py.realtime import RealtimeTicker, TickSchedule, tune_for_realtime
from afm_msgs_py.ros.hotpath import StepGroup, locked
from afm_msgs_py.ros.node import (ConfigurationError, RunFinished, declare_schema, lean_events,
                                  run_end_qos, schema_values, spin_node, step_qos,
                                  validating_callback)
from afm_stage_sim.errors import AfmStageError
from afm_stage_sim.hysteresis.warm import warm_hysteresis_kernels
from afm_stage_sim.plant.schema import (ALL_STAGE_PARAMETERS, StageNodeSettings,
                                        check_stage_value, drift_from, ineffective_reason,
                                        limits_from, node_settings_from, sensor_from,
                                        stage_from_parameters, watchdog_from)
from afm_stage_sim.plant.safe_field import ramp_seconds, ramp_toward
from afm_stage_sim.plant.stage import StageSample

__all__ = ['StageSimNode', 'main']

_COUNTERS = ('steps', 'clamped', 'rejected_nonfinite', 'rejected_invalid', 'rejected_stale',
             'rejected_future', 'duplicate_commands', 'late_commands', 'watchdog_trips',
             'watchdog_steps', 'overruns', 'ticks_lost', 'resends', 'start_resends', 'stalls')


def _cross_check(values: Dict[str, object]) -> Optional[str]:
    if not values['amplifier.E_min'] < values['amplifier.E_max']:  # type: ignore[operator]
        return (f"amplifier.E_min = {values['amplifier.E_min']} must be below amplifier.E_max = "
                f"{values['amplifier.E_max']} V/m")
    nyquist = 0.5 / float(values['control_period'])  # type: ignore[arg-type]
    if not float(values['sensor.noise_corner']) < nyquist:  # type: ignore[arg-type]
        return (f"sensor.noise_corner = {values['sensor.noise_corner']} Hz must be below the "
                f'Nyquist frequency {nyquist} Hz')
    return None


def _own_clock(name: str, value: object) -> Optional[str]:
    """Refuse ``use_sim_time: true``: the stage is what publishes simulated time."""
    if name == 'use_sim_time' and value is not False:
        return ('use_sim_time must be false on stage_sim: the stage owns /clock (it '
                'publishes the simulated time the other nodes run on), so it cannot run on it')
    return None


class StageSimNode(Node):
    """The truth stage with a noisy sensor, publishing sim time."""

    def __init__(self, **kwargs) -> None:
        super().__init__('stage_sim', **kwargs)
        # Discovery of another stage runs from here, during the model's build and warm-up.
        looked_from = time.monotonic()
        self._claim = self._claim_names()
        self.step_group = StepGroup()   # per-step subscriptions: a HotPath's when run alone
        declare_schema(self, ALL_STAGE_PARAMETERS)
        values = schema_values(self, ALL_STAGE_PARAMETERS)
        reason = _cross_check(values) or ineffective_reason(values)
        if reason:
            raise ConfigurationError(reason)
        try:
            self.settings: StageNodeSettings = node_settings_from(values)
            self.stage = stage_from_parameters(values, strict=False)
        except AfmStageError as err:
            raise ConfigurationError(str(err)) from err
        reason = _own_clock('use_sim_time', self.get_parameter('use_sim_time').value)
        if reason:
            raise ConfigurationError(reason)
        self.add_on_set_parameters_callback(validating_callback(
            check_stage_value, _cross_check, lambda: schema_values(self, ALL_STAGE_PARAMETERS),
            standard_check=_own_clock))
        self.add_post_set_parameters_callback(self._apply_parameters)
        settings = self.settings
        self.counters = dict.fromkeys(_COUNTERS, 0)
        actuator = self.stage.actuator
        self._actuator_facts = dict(actuator=actuator.kind,
                                    first_resonance_hz=f'{actuator.first_resonance():.1f}',
                                    static_gain_m_per_C_m2=f'{actuator.static_gain:.6g}')
        self._period_ns = settings.period_ns
        self._watchdog = settings.watchdog          # replaced whole on a live change
        self._tripped = False
        self._stalled_since: Optional[float] = None   # lockstep: waiting past the timeout
        self._stalled_s = 0.0
        self._finished = False                  # run.duration reached: no more steps
        self._last_step = settings.last_step
        self._progress_every = max(1, (self._last_step or 0) // 20)
        self._make_topics()
        self._got_command = False
        self._last_progress = time.monotonic()
        self._ticker: Optional[RealtimeTicker] = None
        self._set_up_stepping()
        self.create_timer(settings.diagnostics_period, self._publish_diagnostics)
        self._started = False
        self._first_step_wall: Optional[float] = None
        self._conflict: Optional[str] = None
        # Compiled (or loaded from the cache) now, not during the first steps of the run.
        warm_seconds = warm_hysteresis_kernels()
        self._refuse_a_second_stage(looked_from + settings.unique_wait)
        self.get_logger().info(f'numerical kernels ready in {warm_seconds:.1f} s')
        self.create_timer(1.0, self._watch_for_other_stage)
        self._start_timer = self.create_timer(0.01, self._start_when_subscribed)
        self._start_when_subscribed()
        self.get_logger().info(
            f'stage_sim ready: {settings.mode}, period {self._period_ns * 1e-9:g} s, '
            f'{self.stage.model.density} N={self.stage.model.shape[0]}x'
            f'{self.stage.model.shape[1]}, thermal '
            f'{"on" if self.stage.model.thermal else "off"}, {self.stage.actuator.describe()}')
        if self._ticker is not None:
            tune_for_realtime(settings.realtime_priority, self.get_logger().warn)
            self._ticker.start()

    def _make_topics(self) -> None:
        step_pub, qos = step_qos()
        # No QoS-event handlers on the per-step topics: each one is polled by the
        # executor on every wake-up (docs/benchmarks.md, choices in the code).
        pub_events, sub_events = lean_events()
        self._pub_meas = self.create_publisher(topics.MEASUREMENT.message_class(),
                                               topics.MEASUREMENT.name, step_pub,
                                               event_callbacks=pub_events)
        self._pub_truth = self.create_publisher(topics.TRUTH.message_class(),
                                                topics.TRUTH.name, step_pub,
                                                event_callbacks=pub_events)
        self._pub_clock = self.create_publisher(
            topics.CLOCK.message_class(), topics.CLOCK.name,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
            event_callbacks=pub_events) if self.settings.publish_clock else None
        self._pub_diag = self.create_publisher(topics.DIAGNOSTICS.message_class(),
                                               topics.DIAGNOSTICS.name, qos)
        self._pub_run_end = self.create_publisher(topics.RUN_END.message_class(),
                                                  topics.RUN_END.name, run_end_qos())
        self.create_subscription(topics.RUN_UNTIL.message_class(), topics.RUN_UNTIL.name,
                                 self._on_run_until, run_end_qos())
        self.create_subscription(topics.FIELD_COMMAND.message_class(),
                                 topics.FIELD_COMMAND.name, self._on_command, qos,
                                 event_callbacks=sub_events, callback_group=self.step_group)

    def _claim_names(self) -> HostClaim:
        # On this host a second stage is refused at once, however slow discovery is.
        domain = self.context.get_domain_id()
        names = (self.get_fully_qualified_name(),
                 self.resolve_topic_name(topics.MEASUREMENT.name))
        try:
            held = claim(domain, names)
        except ClaimedError as err:
            other = (f'another node named {err.name} runs' if err.name == names[0] else
                     f'another publisher on {err.name}')
            raise ConfigurationError(
                f'{other} in ROS_DOMAIN_ID={domain}: the stage of PID {err.holder} on this '
                'host; stop it, or run this stage under another name or namespace '
                '(--ros-args -r __ns:=/other) or ROS_DOMAIN_ID') from err
        atexit.register(held.release)
        return held

    def _refuse_a_second_stage(self, wait_until: float) -> None:
        # Two stages of one name or on one measurement topic would each take half the
        # commands; discovery needs a moment, spent during the warm-up where it can.
        while True:
            other = self._other_stage()
            if other is not None:
                raise ConfigurationError(f'{other}; stop it, or run this stage under another '
                                         'name or namespace (--ros-args -r __ns:=/other) or '
                                         'ROS_DOMAIN_ID')
            if time.monotonic() >= wait_until:
                return
            time.sleep(0.02)

    @locked
    def _set_up_stepping(self) -> None:
        """Make the timers (lockstep) or the tick schedule and thread (realtime) of the mode."""
        settings = self.settings
        if settings.mode == 'lockstep':
            self.create_timer(settings.resend_period, self._resend)
            self.create_timer(min(self._watchdog.timeout / 4.0, 0.05), self._lockstep_watchdog)
            return
        tick = self._period_ns * 1e-9 / settings.realtime_factor
        schedule = TickSchedule(tick, spin=min(settings.realtime_spin, 0.5 * tick))
        # (stamp ns, field) of the newest command: swapped whole, so no lock is needed.
        self._command: Tuple[Optional[int], float] = (None, 0.0)
        self._ticker = RealtimeTicker(schedule, self.step_group.lock, lambda: self._started,
                                      self._tick_step, name='stage_sim ticks')
        # Waiting on the executor for the tick thread's end (or its error).
        self.create_timer(0.1, self._check_ticker)

    def _start_when_subscribed(self) -> None:
        if self._started:
            return
        need_measurement, need_truth = self.settings.start_subscribers
        if self._pub_meas.get_subscription_count() < need_measurement or \
                self._pub_truth.get_subscription_count() < need_truth:
            return
        self._started = True
        self.destroy_timer(self._start_timer)
        self._last_progress = time.monotonic()
        self._publish(None)

    # -- parameters -----------------------------------------------------------------------
    @locked
    def _apply_parameters(self, params: List[Parameter]) -> None:
        values = schema_values(self, ALL_STAGE_PARAMETERS)
        names = {p.name for p in params}
        if any(n.startswith('sensor.') for n in names):
            self.stage.sensor.set_params(sensor_from(values))
        if any(n.startswith('amplifier.') for n in names):
            self.stage.set_limits(limits_from(values))
        if any(n.startswith('drift.') for n in names):
            self.stage.set_drift(drift_from(values))
        self._watchdog = watchdog_from(values)

    # -- stepping -------------------------------------------------------------------------
    @property
    def run_finished(self) -> bool:
        """Return whether the run reached its end (``run.duration`` or ``stage/run_until``)."""
        return self._finished

    @property
    def awaiting_ns(self) -> int:
        """Return the stamp (ns) of the step whose command the stage waits for."""
        return self.stage.step_index * self._period_ns

    def _publish(self, sample: Optional[StageSample]) -> None:
        ns = self.awaiting_ns
        stage = self.stage
        # The measurement first: it is what the loop waits for, so its peers can
        # work while the clock and truth go out (they carry the same stamp).
        self._pub_meas.publish(convert.measurement(ns, stage.measurement))
        if self._pub_clock is not None:
            self._pub_clock.publish(convert.clock(ns))
        if stage.step_index % self.settings.truth_decimation == 0:
            if sample is None:
                values = (stage.actuator.displacement, stage.actuator.velocity, stage.polarization,
                          stage.field, stage.temperature)
            else:
                values = (sample.displacement, sample.velocity, sample.polarization,
                          sample.field, sample.temperature)
            self._pub_truth.publish(convert.truth(ns, values))

    def _advance(self, field: float) -> None:
        if self._finished:
            # A timer that waited on the lock while the hot path finished the run.
            return
        if self._first_step_wall is None:
            self._first_step_wall = time.monotonic()
        sample = self.stage.advance(field)
        self.counters['steps'] += 1
        if sample.clamped:
            self.counters['clamped'] += 1
        self._publish(sample)
        if self._last_step is not None:
            if self.stage.step_index >= self._last_step:
                self._end_run()
            elif self.stage.step_index % self._progress_every == 0:
                self._log_progress()

    def _end_run(self) -> None:
        if self._ticker is not None:
            self._finished = True                # the executor ends the run (_check_ticker)
        else:
            self._finish()

    @locked
    def _on_run_until(self, msg) -> None:
        # A peer that knows the run's length (the scanner) ends it: the earlier end wins.
        ns, who = convert.read_run_mark(msg)
        steps = int(round(ns / self._period_ns))
        if steps <= 0 or self._finished:
            return
        if self._last_step is not None and steps >= self._last_step:
            return
        self._last_step = steps
        self._progress_every = max(1, steps // 20)
        self.get_logger().info(f'{who or "a peer"} ends the run after step {steps} '
                               f'(t = {ns * 1e-9:g} s simulated)')
        if self.stage.step_index >= steps:
            self._end_run()

    def _log_progress(self) -> None:
        # One line per twentieth of the run, for the launch scripts to show.
        assert self._last_step is not None and self._first_step_wall is not None
        done, total = self.stage.step_index, self._last_step
        wall = time.monotonic() - self._first_step_wall
        rate = done / wall if wall > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else 0.0
        self.get_logger().info(f'progress: {done}/{total} steps ({100.0 * done / total:.0f}%), '
                               f'{rate:.0f} steps/s, ETA {eta:.0f} s')

    def _finish(self) -> None:
        # Final counters, then wait until every subscriber has the last samples
        # (a recorder must not lose the end of the run), then leave spin.
        self._finished = True
        self._publish_diagnostics()
        # The peers' stall watches stop here: a normal end is not a stage gone silent.
        self._pub_run_end.publish(convert.run_mark(self.awaiting_ns, 'complete'))
        for pub in (self._pub_meas, self._pub_truth, self._pub_clock, self._pub_diag,
                    self._pub_run_end):
            if pub is not None:
                pub.wait_for_all_acked(Duration(seconds=2.0))
        wall = time.monotonic() - (self._first_step_wall or time.monotonic())
        steps = self.stage.step_index
        self.get_logger().info(f'run complete: {steps} steps ({self.awaiting_ns * 1e-9:g} s '
                               f'simulated) in {wall:.2f} s wall, '
                               f'{steps / wall if wall > 0 else 0.0:.0f} steps/s; '
                               f'interventions: {self.interventions()}')
        raise RunFinished()

    def _on_command(self, msg) -> None:
        try:
            stamp, field = convert.read_field_command(msg)
        except MessageError as err:
            key = 'rejected_nonfinite' if 'finite' in str(err) else 'rejected_invalid'
            self.counters[key] += 1
            self.get_logger().warn(f'command rejected: {err}', throttle_duration_sec=1.0)
            return
        if self._ticker is not None:
            held = self._command[0]
            if held is not None and stamp <= held:
                self.counters['duplicate_commands' if stamp == held else 'rejected_stale'] += 1
                return
            # Late or not is decided once, at the tick (see _tick).
            self._command = (stamp, field)
            return
        awaiting = self.awaiting_ns
        if stamp == awaiting:
            self._got_command = True
            self._tripped = False
            self._last_progress = time.monotonic()
            if self._stalled_since is not None:
                waited = self._last_progress - self._stalled_since
                self._stalled_s += waited
                self._stalled_since = None
                self.get_logger().info(f'the command for step {self.stage.step_index} came '
                                       f'after {waited:.1f} s more: the run goes on unchanged')
            self._advance(field)
        elif stamp == awaiting - self._period_ns:
            # The step just taken, commanded again: a peer's reply to a re-sent measurement.
            self.counters['duplicate_commands'] += 1
        elif stamp < awaiting:
            self.counters['rejected_stale'] += 1
        else:
            self.counters['rejected_future'] += 1

    @locked
    def _resend(self) -> None:
        waited = time.monotonic() - self._last_progress
        if self._started and not self._finished and \
                waited >= self.get_parameter('lockstep.resend_period').value:
            # Before the first command a resend only reaches peers still coming up; once
            # the loop runs, it nudges a slow one (the run is unchanged either way).
            self.counters['resends' if self._got_command else 'start_resends'] += 1
            self._publish(None)

    @locked
    def _lockstep_watchdog(self) -> None:
        timeout = self._watchdog.timeout
        if self._finished or not self._got_command or \
                time.monotonic() - self._last_progress < timeout:
            return
        if self._watchdog.lockstep == 'hold':
            if self._stalled_since is None:
                # Simulated time waits with the stage: nothing to protect, nothing changed.
                self._stalled_since = self._last_progress
                self.counters['stalls'] += 1
                self.get_logger().warn(
                    f'stalled: no command for step {self.stage.step_index} for {timeout} s of '
                    'wall time; holding it (watchdog.lockstep: hold; simulated time waits, '
                    'the run stays unchanged)')
            return
        if not self._tripped:
            self._trip(f'no command for {timeout} s of wall time')
        self.counters['watchdog_steps'] += 1
        self._last_progress = time.monotonic()
        self._advance(self._safe_step())

    def _trip(self, why: str) -> None:
        self.counters['watchdog_trips'] += 1
        self._tripped = True
        field, dog = self.stage.field, self._watchdog
        self.get_logger().warn(
            f'TOUCHED: {why} at step {self.stage.step_index}: ramping the field from '
            f'{field:.4g} to the safe field {dog.safe_field:.4g} V/m at {dog.ramp_rate:.3g} '
            f'V/m/s (watchdog.ramp_rate; '
            f'{ramp_seconds(field, dog.safe_field, dog.ramp_rate) * 1e3:.3g} ms simulated): '
            'this run is no longer the one the offline engine makes')

    @property
    def stalled_seconds(self) -> float:
        """Return the wall seconds the stage held steps past the watchdog's timeout."""
        if self._stalled_since is None:
            return self._stalled_s
        return self._stalled_s + time.monotonic() - self._stalled_since

    def interventions(self) -> str:
        """Return one phrase: what intervened in the run so far, or that nothing did."""
        c = self.counters
        parts = []
        if c['watchdog_steps']:
            parts.append(f'the watchdog stepped {c["watchdog_steps"]} periods in '
                         f'{c["watchdog_trips"]} trip(s) (touched)')
        if c['stalls']:
            parts.append(f'{c["stalls"]} stall(s), {self.stalled_seconds:.1f} s held')
        if c['resends']:
            parts.append(f'{c["resends"]} resend(s)')
        return '; '.join(parts) or 'none'

    def _safe_step(self) -> float:
        """Return the field of a watchdog step: one period of the ramp to the safe field."""
        dog = self._watchdog
        return ramp_toward(self.stage.field, dog.safe_field, rate=dog.ramp_rate,
                           period=self._period_ns * 1e-9)

    def _tick_step(self) -> bool:
        """Realtime mode: one tick (the ticker holds the step lock); False once the run ended."""
        if self._finished:
            return False
        self._tick()
        return not self._finished

    def _tick(self) -> None:
        stamp, field = self._command
        awaiting = self.awaiting_ns
        if stamp is not None:
            self._got_command = True
            if stamp != awaiting:
                self.counters['late_commands'] += 1
        timeout = self._watchdog.timeout
        if self._got_command and (stamp is None or awaiting - stamp > timeout * 1e9):
            if not self._tripped:
                # Logged from the tick thread once per trip; rclpy's logger is thread-safe.
                self._trip(f'no command for {timeout} s of simulated time')
            self.counters['watchdog_steps'] += 1
            field = self._safe_step()
        elif self._got_command:
            self._tripped = False
        self._advance(field)

    def _check_ticker(self) -> None:
        # On the executor: the tick thread's run end or error ends spin.
        assert self._ticker is not None
        if self._ticker.error is not None:
            raise self._ticker.error
        if self._ticker.done and self._finished:
            self._finish()

    def on_stop(self) -> None:
        """Stop stepping (a stop signal arrived) and log the last step, which is delivered next."""
        if self._ticker is not None:
            self._ticker.stop()
        self.get_logger().info(f'stopped at step {self.stage.step_index} '
                               f'(t = {self.awaiting_ns * 1e-9:.6f} s simulated)')

    def destroy_node(self) -> None:
        """Stop the tick thread (realtime) before the node's entities go."""
        if self._ticker is not None:
            self._ticker.stop()
        super().destroy_node()
        self._claim.release()

    def _other_stage(self) -> Optional[str]:
        """Describe another node of this full name, or another measurement publisher."""
        me = (self.get_name(), self.get_namespace())
        if self.get_node_names_and_namespaces().count(me) > 1:
            return (f'another node named {self.get_fully_qualified_name()} runs in '
                    f'ROS_DOMAIN_ID={self.context.get_domain_id()}')
        topic = self._pub_meas.topic_name
        others = [info for info in self.get_publishers_info_by_topic(topic)
                  if (info.node_name, info.node_namespace) != me]
        if others:
            # The endpoint can be discovered before its node's name (_NODE_NAME_UNKNOWN_).
            who = ', '.join(sorted({f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                                    if not i.node_name.startswith('_NODE_NAME_UNKNOWN')
                                    else 'a node not yet known by name' for i in others}))
            return (f'another publisher on {topic} in ROS_DOMAIN_ID='
                    f'{self.context.get_domain_id()}: {who}')
        return None

    def _watch_for_other_stage(self) -> None:
        # Not under the step lock: a graph query can take milliseconds, a tick cannot wait.
        conflict = self._other_stage()
        if conflict is not None and conflict != self._conflict:
            self.get_logger().error(f'{conflict}: the run is mixed (each stage takes part of '
                                    'the commands); diagnostics report ERROR until it stops')
        elif conflict is None and self._conflict is not None:
            self.get_logger().info('the other stage is gone')
        self._conflict = conflict

    @locked
    def _publish_diagnostics(self) -> None:
        level = 1 if self._tripped else 0
        schedule = self._ticker.schedule if self._ticker is not None else None
        if schedule is not None:
            self.counters['overruns'] = schedule.overruns
            self.counters['ticks_lost'] = schedule.lost
        values: Dict[str, object] = dict(self.counters)
        values.update(mode=self.settings.mode, sim_time=f'{self.awaiting_ns * 1e-9:.6f}',
                      stalled_s=f'{self.stalled_seconds:.3f}',
                      touched=int(self.counters['watchdog_steps'] > 0),
                      **self._actuator_facts)
        if schedule is not None:
            values.update(
                wall_elapsed=f'{schedule.elapsed():.6f}',
                tick_late_median_us=f'{schedule.lateness_quantile(0.5) * 1e6:.0f}',
                tick_late_p99_us=f'{schedule.lateness_quantile(0.99) * 1e6:.0f}',
                tick_late_max_us=f'{schedule.max_lateness * 1e6:.0f}')
        message = 'watchdog tripped: ramping to the safe field' if self._tripped else 'ok'
        if self._stalled_since is not None:
            level, message = 1, (f'stalled: holding step {self.stage.step_index} for its '
                                 'command (simulated time waits)')
        if self._conflict is not None:
            level, message = 2, self._conflict
        self._pub_diag.publish(convert.diagnostics(
            self.awaiting_ns, f'{self.get_fully_qualified_name()}: counters', 'afm_stage', level,
            message, values, node=self.get_fully_qualified_name()))


def main(args=None) -> int:
    """Run the node until SIGINT; exit 2 with a message on unusable parameters."""
    return spin_node(StageSimNode, 'stage_sim', args)


if __name__ == '__main__':
    sys.exit(main())
