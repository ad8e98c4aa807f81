"""A closed-loop run as arrays, to and from a bag of the topic contract.

:func:`write_run` turns the offline engine's per-step arrays into the
messages the ROS graph publishes (same topics, types, stamps ``t_k``; log time
= simulated time), so one reader serves both engines.  :func:`read_run`
aligns a bag's contract topics on the truth's stamps: ``reference``,
``measurement``, ``command`` and ``field`` (the field command held over
``[t_k, t_{k+1})``) at ``t_k``; messages re-sent with the same stamp count once;
a missing value is NaN.  Steps are missing against the run's own extent: from
stamp 0 (a stage's first step) to the stored ``run.duration`` of its stage, or
to as many truth messages as ``metadata.yaml`` lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field as dc_field, replace
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Tuple, Union

import numpy as np

from afm_msgs_py import topics
from afm_msgs_py.bag.qos import profile
from afm_msgs_py.bag.reader import (BagReader, names_block, positions_layout, positions_named,
                                    stamp_of, x_after_header, x_offset)
from afm_msgs_py.bag.schemas import typestore
from afm_msgs_py.bag.verdict import judge, listed_counts
from afm_msgs_py.bag.verify import Damage
from afm_msgs_py.bag.writer import BagWriter
from afm_msgs_py.errors import BagError, DamagedBagError

__all__ = ['RunSeries', 'write_run', 'read_run', 'read_runs', 'RUN_ARRAYS', 'ROLES']

_NS = 1_000_000_000
#: Steps encoded at once by :func:`write_run` (bounds its memory: ~0.5 kB a step).
_BLOCK = 8192
#: The truth's names as they follow its header in CDR.
_TRUTH_NAMES = names_block(topics.TRUTH_FIELDS)
_DISPLACEMENT = topics.TRUTH_FIELDS.index('displacement')
_POLARIZATION = topics.TRUTH_FIELDS.index('polarization')
#: The arrays ``write_run`` takes (SI units, one value per step ``t_k``).
RUN_ARRAYS = ('time', 'reference', 'measurement', 'displacement', 'velocity', 'polarization',
              'field', 'temperature', 'command')


@dataclass
class RunSeries:
    """One run's aligned samples (SI units) with its counters and parameters."""

    source: str
    time: np.ndarray
    reference: np.ndarray
    measurement: np.ndarray
    displacement: np.ndarray
    polarization: np.ndarray
    command: np.ndarray
    field: np.ndarray
    counters: Dict[str, Dict[str, str]] = dc_field(default_factory=dict)
    parameters: Dict[str, str] = dc_field(default_factory=dict)
    complete: bool = True
    #: One line per damaged part of the bag (read around with ``allow_damaged``).
    damage: List[str] = dc_field(default_factory=list)
    #: Steps missing from the time grid: ``(first, last, count)`` with times in s.
    gaps: List[Tuple[float, float, int]] = dc_field(default_factory=list)

    @property
    def skipped_steps(self) -> int:
        """Return how many steps of the run's grid are missing (damage read around)."""
        return sum(n for _, _, n in self.gaps)


def _abs(namespace: str, name: str) -> str:
    if name.startswith('/'):
        return name
    ns = namespace.strip('/')
    return f'/{ns}/{name}' if ns else f'/{name}'


def write_run(path: Union[str, Path], arrays: Mapping[str, np.ndarray],
              parameters: Optional[Mapping[str, str]] = None,
              counters: Optional[Mapping[str, Mapping[str, object]]] = None,
              decimation: int = 1, namespace: str = '') -> int:
    """Write a run's arrays as a contract bag; return the number of messages.

    ``decimation`` keeps every n-th step (small reference bags); ``counters``
    become one final ``/diagnostics`` message per node.
    """
    missing = [name for name in RUN_ARRAYS if name not in arrays]
    if missing:
        raise BagError(f'write_run needs the arrays {", ".join(missing)}')
    n = len(arrays['time'])
    if any(len(arrays[name]) != n for name in RUN_ARRAYS):
        raise BagError('write_run: every array must have one value per step; lengths are '
                       + ', '.join(f'{k}={len(arrays[k])}' for k in RUN_ARRAYS))
    if decimation < 1:
        raise BagError(f'decimation = {decimation} must be >= 1')
    store = typestore()
    T = store.types
    Time, Header = T['builtin_interfaces/msg/Time'], T['std_msgs/msg/Header']
    Point, Vector3 = T['geometry_msgs/msg/Point'], T['geometry_msgs/msg/Vector3']
    h = Header(stamp=Time(sec=0, nanosec=0), frame_id='')
    empty = np.zeros(0)
    # One prototype per topic from the rosbags serializer; each step's message is
    # that prototype with its stamp and values written in (tested equal to
    # serializing every message, which took a third of write_run's time).
    messages = {
        topics.MEASUREMENT: T['geometry_msgs/msg/PointStamped'](header=h, point=Point(
            x=0.0, y=0.0, z=0.0)),
        topics.TRUTH: T['sensor_msgs/msg/JointState'](
            header=h, name=list(topics.TRUTH_FIELDS),
            position=np.zeros(len(topics.TRUTH_FIELDS)), velocity=empty, effort=empty),
        topics.REFERENCE: T['geometry_msgs/msg/PointStamped'](header=h, point=Point(
            x=0.0, y=0.0, z=0.0)),
        topics.COMMAND: T['geometry_msgs/msg/Vector3Stamped'](header=h, vector=Vector3(
            x=0.0, y=0.0, z=0.0)),
        topics.FIELD_COMMAND: T['geometry_msgs/msg/Vector3Stamped'](header=h, vector=Vector3(
            x=0.0, y=0.0, z=0.0)),
    }
    protos = {spec: bytes(store.serialize_cdr(msg, spec.type)) for spec, msg in messages.items()}
    sources = {topics.MEASUREMENT: ['measurement'], topics.TRUTH: list(topics.TRUTH_FIELDS),
               topics.REFERENCE: ['reference'], topics.COMMAND: ['command'],
               topics.FIELD_COMMAND: ['field']}
    names = {spec: _abs(namespace, spec.name) for spec in topics.ALL_TOPICS}
    picked = np.arange(0, n, decimation)
    stamps = np.rint(np.asarray(arrays['time'], dtype=float)[picked] * _NS).astype(np.int64)
    with BagWriter(path) as bag:
        for spec in (topics.MEASUREMENT, topics.TRUTH, topics.REFERENCE, topics.COMMAND,
                     topics.FIELD_COMMAND, topics.DIAGNOSTICS):
            bag.add_topic(names[spec], spec.type, [profile(depth=spec.depth)])
        for node, text in (parameters or {}).items():
            bag.set_parameters(node, text)
        for lo in range(0, len(picked), _BLOCK):
            rows = picked[lo:lo + _BLOCK]
            block = {spec: _encode(proto, stamps[lo:lo + len(rows)],
                                   np.column_stack([np.asarray(arrays[a], dtype=float)[rows]
                                                    for a in sources[spec]]))
                     for spec, proto in protos.items()}
            for i, ns in enumerate(stamps[lo:lo + len(rows)].tolist()):
                for spec in protos:
                    bag.write(names[spec], block[spec][i].tobytes(), ns)
        last_ns = int(stamps[-1]) if len(stamps) else 0
        for node, values in (counters or {}).items():
            bag.write(names[topics.DIAGNOSTICS], _diagnostics(store, last_ns, node, values),
                      last_ns)
        return bag.message_count


def _encode(proto: bytes, stamps: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Return one row of CDR bytes per stamp: ``proto`` with the stamp and ``values`` in it.

    ``proto`` is a little-endian ``*Stamped`` (values: its first doubles) or a
    ``JointState`` with the truth's names (values: ``position``).
    """
    layout = positions_layout(proto, _TRUTH_NAMES)
    first = layout[1] if layout is not None else x_offset(proto)
    rows = np.tile(np.frombuffer(proto, dtype=np.uint8), (len(stamps), 1))
    sec, nsec = np.divmod(stamps, _NS)
    rows[:, 4:8] = sec.astype('<i4').view(np.uint8).reshape(-1, 4)
    rows[:, 8:12] = nsec.astype('<u4').view(np.uint8).reshape(-1, 4)
    width = 8 * values.shape[1]
    rows[:, first:first + width] = np.ascontiguousarray(values, dtype='<f8').view(
        np.uint8).reshape(-1, width)
    return rows


def _diagnostics(store, ns: int, node: str, values: Mapping[str, object]) -> bytes:
    T = store.types
    sec, nsec = divmod(ns, _NS)
    status = T['diagnostic_msgs/msg/DiagnosticStatus'](
        level=0, name=f'{node}: counters', message='ok',
        hardware_id='afm_stage',
        values=[T['diagnostic_msgs/msg/KeyValue'](key=str(k), value=str(v))
                for k, v in values.items()])
    msg = T['diagnostic_msgs/msg/DiagnosticArray'](
        header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=sec, nanosec=nsec), frame_id=''), status=[status])
    return bytes(store.serialize_cdr(msg, topics.DIAGNOSTICS.type))


#: The roles ``read_run`` reads, and the contract topic of each.
ROLES = {'truth': topics.TRUTH, 'reference': topics.REFERENCE, 'measurement': topics.MEASUREMENT,
         'command': topics.COMMAND, 'field': topics.FIELD_COMMAND,
         'diagnostics': topics.DIAGNOSTICS}


def read_run(path: Union[str, Path], namespace: str = '',
             topic_names: Optional[Mapping[str, str]] = None, *,
             allow_damaged: bool = False) -> RunSeries:
    """Return the run recorded in a bag (ROS graph or offline engine) as aligned arrays.

    ``namespace`` prefixes the contract's relative names; ``topic_names`` maps a
    role of :data:`ROLES` to another topic (e.g. ``{'truth': '/x/stage/truth'}``).
    Every chunk's CRC is checked on the way: a bag that the one verdict
    (:func:`afm_msgs_py.bag.verdict.judge`) calls damaged -- a failed CRC, a bad
    ``metadata.yaml``, a truncated file -- raises
    :class:`~afm_msgs_py.errors.DamagedBagError` naming the first finding, unless
    ``allow_damaged``, which reads around them and lists them, with the steps
    missing from the run, in :attr:`RunSeries.damage` and :attr:`RunSeries.gaps`.
    """
    reader = BagReader(path)
    run = _RunReading(reader, path, namespace, topic_names)
    for msg in reader.messages(run.wanted):          # one pass over the file
        run.take(msg)
    return run.series(allow_damaged)


def read_runs(path: Union[str, Path], namespaces: List[str], *,
              allow_damaged: bool = False) -> Dict[str, RunSeries]:
    """Return :func:`read_run` of each namespace of one bag, in one pass over the file.

    What a graph of several stages recorded in one bag (the scan's ``/x``, ``/y``,
    ``/z``): the same series as one :func:`read_run` each, read once.
    """
    reader = BagReader(path)
    runs = {ns: _RunReading(reader, path, ns, None) for ns in namespaces}
    owners: Dict[str, List[_RunReading]] = {}
    for run in runs.values():
        for topic in run.wanted:
            owners.setdefault(topic, []).append(run)
    for msg in reader.messages(list(owners)):
        for run in owners[msg.topic]:
            run.take(msg)
    return {ns: run.series(allow_damaged) for ns, run in runs.items()}


class _RunReading:
    """What one pass over a bag gathers of one namespace's run."""

    def __init__(self, reader: BagReader, path: Union[str, Path], namespace: str,
                 topic_names: Optional[Mapping[str, str]]) -> None:
        self.reader, self.path, self.namespace = reader, path, namespace
        names = {spec: _abs(namespace, spec.name) for spec in topics.ALL_TOPICS}
        for role, name in (topic_names or {}).items():
            if role not in ROLES:
                raise BagError(f'unknown topic role {role!r}; roles are {", ".join(ROLES)}')
            names[ROLES[role]] = name if name.startswith('/') else '/' + name
        needed = (topics.TRUTH, topics.REFERENCE, topics.FIELD_COMMAND)
        absent = [names[s] for s in needed if reader.counts.get(names[s], 0) == 0]
        if absent:
            raise BagError(f'bag {path} has no messages on {", ".join(absent)}; a closed-loop '
                           'run needs the truth, the reference and the field command (it has: '
                           f'{", ".join(t for t in sorted(reader.topics) if reader.counts[t])})')
        self.names = names
        picks = [names[s] for s in (topics.REFERENCE, topics.MEASUREMENT, topics.COMMAND,
                                    topics.FIELD_COMMAND)]
        self.columns: Dict[str, Dict[int, float]] = {name: {} for name in picks}
        self.truth: Dict[int, tuple] = {}
        self.truth_read = 0                            # re-sent ones included
        self.truth_logged: Dict[int, int] = {}         # log time -> stamp, for damage spans
        self.counters: Dict[str, Dict[str, str]] = {}
        self.wanted = [t for t in picks + [names[topics.TRUTH], names[topics.DIAGNOSTICS]]
                       if reader.counts.get(t, 0)]

    def take(self, msg) -> None:
        """Gather one message of a topic in :attr:`wanted`."""
        names, reader = self.names, self.reader
        if msg.topic == names[topics.DIAGNOSTICS]:
            for status in reader.decode(msg).status:
                values = {kv.key: kv.value for kv in status.values}
                node = _node_in(values.get('node') or status.name.split(':')[0],
                                self.namespace)
                if node is not None:
                    self.counters[node] = values
            return
        ns = stamp_of(msg.data)
        if msg.topic == names[topics.TRUTH]:
            self.truth_read += 1
            self.truth_logged.setdefault(msg.log_time, ns)
            if ns not in self.truth:                   # re-sent samples count once
                fast = positions_named(msg.data, _TRUTH_NAMES, len(topics.TRUTH_FIELDS))
                if fast is not None:
                    self.truth[ns] = (fast[_DISPLACEMENT], fast[_POLARIZATION])
                    return
                decoded = reader.decode(msg)
                values = dict(zip(decoded.name, decoded.position))
                self.truth[ns] = (values.get('displacement', np.nan),
                                  values.get('polarization', np.nan))
        elif ns not in self.columns[msg.topic]:
            self.columns[msg.topic][ns] = x_after_header(msg.data)

    def series(self, allow_damaged: bool) -> RunSeries:
        """Return the run gathered, judged by the one verdict on its bag."""
        reader, names, truth = self.reader, self.names, self.truth
        grid = sorted(truth)
        damage = reader.verify()      # known already: the pass checked every chunk
        listed = listed_counts(reader).get(names[topics.TRUTH])
        # More truth messages listed than the file holds, its footer gone: truncated, not
        # a killed recorder (whose metadata.yaml is written after the chunks it counts).
        truncated = listed is not None and not reader.complete and listed > self.truth_read
        # The run's extent: its stage's run.duration, or as many steps as truth messages
        # were written (read, lost in damaged parts, or listed by a truncated file's
        # metadata).
        written = self.truth_read + sum((d.lost or {}).get(names[topics.TRUTH], 0)
                                        for d in damage)
        if truncated and listed is not None:
            written = max(written, listed)
        period = _period(grid)
        end_ns = _run_end_ns(reader.parameters(), self.namespace,
                             self.counters.get('stage_sim', {}))
        if period and written > self.truth_read:
            end_ns = max(end_ns or 0, (written - (self.truth_read - len(grid)) - 1) * period)
        verdict = judge(reader)

        def on_run_clock(d: Damage) -> str:
            return _on_run_clock(d, self.truth_logged, end_ns)

        lines = [line[len('DAMAGED '):] for line in verdict.findings(on_run_clock)]
        if verdict.damaged and not allow_damaged:
            raise DamagedBagError(verdict.refusal(on_run_clock))

        def column(spec) -> np.ndarray:
            values = self.columns[names[spec]]
            return np.array([values.get(ns, np.nan) for ns in grid], dtype=float)

        return RunSeries(
            source=str(self.path), time=np.array(grid, dtype=np.int64) * 1e-9,
            reference=column(topics.REFERENCE), measurement=column(topics.MEASUREMENT),
            displacement=np.array([truth[ns][0] for ns in grid], dtype=float),
            polarization=np.array([truth[ns][1] for ns in grid], dtype=float),
            command=column(topics.COMMAND), field=column(topics.FIELD_COMMAND),
            counters=self.counters, parameters=reader.parameters(), complete=reader.complete,
            damage=lines, gaps=_gaps(grid, period, end_ns))


def _node_in(node: str, namespace: str) -> Optional[str]:
    """Return ``node``'s name relative to ``namespace``, or ``None`` if it lies in another.

    A status names its node fully (``/x/stage_sim``); a bag of an older writer by its
    bare name (``stage_sim``), taken as the run's own.  Nodes of the root namespace
    (``/scanner``) belong to every run of the graph.
    """
    if not node.startswith('/'):
        return node
    prefix = namespace.rstrip('/') + '/'
    if node.startswith(prefix):
        return node[len(prefix):]
    return node[1:] if node.count('/') == 1 else None


def _on_run_clock(damage: Damage, logged: Mapping[int, int], end_ns: Optional[int]) -> str:
    """Describe ``damage`` with its span in simulated time (its steps, not its log time).

    The span runs from the step after the last intact truth logged before the
    damage to the one before the first logged after it (``logged``: log time ->
    stamp; after the last, the run's end ``end_ns`` when known), so it reads on
    the clock of the run's missing steps.
    """
    if damage.start_ns is None or damage.end_ns is None or not logged:
        return damage.describe(clock='simulated time')
    logs = np.fromiter(sorted(logged), dtype=np.int64)
    stamps = np.array([logged[t] for t in logs], dtype=np.int64)
    period = int(np.median(np.diff(stamps))) if len(stamps) > 2 else 0
    i = int(np.searchsorted(logs, damage.start_ns, side='left'))
    j = int(np.searchsorted(logs, damage.end_ns, side='right'))
    start = int(stamps[i - 1]) + period if i > 0 else 0
    end = int(stamps[j]) - period if j < len(stamps) else (
        end_ns if end_ns is not None else int(stamps[-1]) + period)
    return replace(damage, start_ns=start, end_ns=max(start, end)).describe(
        clock='simulated time')


def _run_end_ns(parameters: Mapping[str, str], namespace: str,
                stage_counters: Mapping[str, str]) -> Optional[int]:
    """Return the last step's stamp of a run whose stage stored ``run.duration``, ns.

    A run stopped before its duration (Ctrl-C) ends where the stage's last
    recorded counters say it had stepped to, if that is earlier: steps never run
    are not missing.
    """
    import yaml
    text = parameters.get(_abs(namespace, 'stage_sim'))
    if not text:
        return None
    try:
        section = next(iter(yaml.safe_load(text).values()))['ros__parameters']
        duration = float(section.get('run', {}).get('duration', 0.0))
        period = float(section['control_period'])
    except (yaml.YAMLError, AttributeError, KeyError, StopIteration, TypeError, ValueError):
        return None
    if not duration > 0 or not period > 0:
        return None
    steps = int(round(duration / period))
    try:
        steps = min(steps, int(stage_counters['steps']))
    except (KeyError, ValueError):
        pass
    return steps * int(round(period * _NS))


def _period(grid: List[int]) -> int:
    """Return the step of a uniform grid of stamps (ns; its median spacing), 0 if unknown."""
    if len(grid) < 3:
        return 0
    return max(0, int(np.median(np.diff(np.asarray(grid, dtype=np.int64)))))


def _gaps(grid: List[int], period: int,
          end_ns: Optional[int] = None) -> List[Tuple[float, float, int]]:
    """Return the runs of steps missing from a uniform grid (ns): (first s, last s, count).

    The run begins at stamp 0 and ends at ``end_ns`` when known: steps missing
    before the first or after the last stamp count too.
    """
    if period <= 0:
        return []
    diffs = np.diff(np.asarray(grid, dtype=np.int64))
    out = []
    if grid[0] >= period:
        out.append((0.0, (grid[0] - period) * 1e-9, int(round(grid[0] / period))))
    for k in np.flatnonzero(diffs > period * 3 // 2):
        missing = int(round(diffs[k] / period)) - 1
        out.append(((grid[k] + period) * 1e-9, (grid[k + 1] - period) * 1e-9, missing))
    if end_ns is not None and end_ns - grid[-1] >= period:
        out.append(((grid[-1] + period) * 1e-9, end_ns * 1e-9,
                    int(round((end_ns - grid[-1]) / period))))
    return out
