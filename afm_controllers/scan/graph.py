"""The scan on the ROS graph: one parameter file for every node, and the image from a bag.

:func:`graph_parameters` writes what ``scripts/launch_scan.sh`` starts the graph with: the
``scanner`` section (the scan file's, with the command line's values) and, under ``/x``
and ``/y``, each axis's ``stage_sim``, ``controller`` and ``inverse_filter`` with the
overrides applied, ``run.duration`` = the raster's steps, the stages' start conditions,
and ``clock.publish: false`` on the y stage (one ``/clock``); with the z loop the same
under ``/z`` for the tube, its controller taking the cantilever's deflection
(``controller.error_sign: -1``), or in tapping mode the lever's amplitude
(``controller.error_sign: 1``).  File paths are absolute, so the file works from
anywhere.

:func:`images_from_bag` forms the scan's images from a recording of that graph: each
axis's truth and measurement at each step (:func:`afm_msgs_py.bag.runs.read_run`), fed
to the same :class:`~afm_controllers.scan.imaging.ImageAccumulator` as ``afm-scan``,
so a lockstep graph gives the offline engine's image sample for sample; with the z
loop, also the tube's sensor and command and the lever's readings
(``/z/cantilever/deflection``, tapping ``/z/cantilever/amplitude``).
"""

from __future__ import annotations

from typing import Any, Dict

import numpy as np

from afm_controllers.errors import ScanError
from afm_controllers.scan.engine import ContactCount, ScanRun, check_travel, check_z_reach
from afm_controllers.scan.schema import AXES, Z_AXIS, ScanSetup
from afm_msgs_py.parameters import format_parameter_file

__all__ = ['graph_parameters', 'images_from_bag', 'recorded_with_z_loop']


def graph_parameters(setup: ScanSetup, *, record: bool = True, composed: bool = False) -> str:
    """Return the text of the graph's parameter file; see the module docstring.

    ``composed``: for ``afm-scan-graph``, the nodes in one process, recorded from inside
    it: a stage's first measurement waits for no DDS subscriber.
    """
    from afm_controllers.scan.z_loop import Z_ERROR_SIGN, check_error_sign
    check_travel(setup)
    check_z_reach(setup)
    if setup.scanner.get('feedforward.type', 'none') != 'none' or \
            setup.scanner.get('feedforward.z', 'none') != 'none':
        raise ScanError('feedforward.type ilc and feedforward.z line run in the offline engine '
                        '(afm-scan) only: on the graph the scanner does not learn yet')
    if setup.filter_kind == 'none' or setup.z_filter == 'none':
        raise ScanError('--filter none (no hysteresis at all) exists offline only: on the '
                        'graph the stage always has its hysteresis; use model or linear')
    r = setup.raster
    feedback = setup.drive == 'feedback'
    sections: Dict[str, Dict[str, Any]] = {'/scanner': dict(setup.scanner)}
    for axis in AXES:
        nodes = setup.axes[axis]
        stage = dict(nodes['stage_sim'])
        stage['run.duration'] = r.steps * r.period_ns * 1e-9
        # The first measurement waits for its subscribers: scanner, controller, recorder.
        _start_conditions(stage, composed, 1 + int(feedback) + int(record), 1 + int(record))
        stage['clock.publish'] = axis == 'x'
        stage['truth.decimation'] = 1
        sections[f'/{axis}/stage_sim'] = stage
        controller = dict(nodes['controller'])
        if setup.controller:
            controller['controller.type'] = setup.controller
        if feedback:
            sections[f'/{axis}/controller'] = controller
        filt = dict(nodes['inverse_filter'])
        if setup.filter_kind:
            filt['filter.type'] = setup.filter_kind
        sections[f'/{axis}/inverse_filter'] = filt
    if setup.z is not None:
        stage = dict(setup.z['stage_sim'])
        stage['run.duration'] = r.steps * r.period_ns * 1e-9
        # The tube's measurement and truth go to the scanner (and the recorder); its
        # controller takes the lever's deflection instead.
        _start_conditions(stage, composed, 1 + int(record), 1 + int(record))
        stage['clock.publish'] = False
        stage['truth.decimation'] = 1
        sections[f'/{Z_AXIS}/stage_sim'] = stage
        controller = dict(setup.z['controller'])
        check_error_sign(controller, setup.mode)
        controller['controller.error_sign'] = Z_ERROR_SIGN[setup.mode]
        if setup.z_controller:
            controller['controller.type'] = setup.z_controller
        sections[f'/{Z_AXIS}/controller'] = controller
        filt = dict(setup.z['inverse_filter'])
        if setup.z_filter:
            filt['filter.type'] = setup.z_filter
        sections[f'/{Z_AXIS}/inverse_filter'] = filt
    header = (f'The virtual scan\'s graph: {r.pixels} x {r.lines} at {r.line_rate:g} lines/s, '
              f'{r.steps} steps; written by afm-scan --graph-params.')
    return '\n'.join(format_parameter_file(node, values, header if node == '/scanner' else '')
                     for node, values in sections.items())


def _start_conditions(stage: Dict[str, Any], composed: bool, measurement: int,
                      truth: int) -> None:
    """Set a stage's start conditions: its DDS subscribers, or none when composed."""
    if composed:
        # One process: nothing waits on DDS, and its claim refuses a second stage on this
        # host at once (no discovery wait).
        stage.update({'start.measurement_subscribers': 0, 'start.truth_subscribers': 0,
                      'start.unique_wait': 0.0})
    else:
        stage.update({'start.measurement_subscribers': measurement,
                      'start.truth_subscribers': truth})


def images_from_bag(path: str, setup: ScanSetup, *, allow_damaged: bool = False) -> ScanRun:
    """Form the scan's images from a recorded scan (the lines both axes completed).

    A bag the one verdict calls damaged (:func:`afm_msgs_py.bag.verdict.judge`) raises
    :class:`~afm_msgs_py.errors.DamagedBagError`, unless ``allow_damaged``; what was
    read around, a recording cut short and the lines it lacks are the run's
    :attr:`~afm_controllers.scan.engine.ScanRun.warnings`.
    """
    from afm_msgs_py.bag.runs import read_runs
    from afm_msgs_py.errors import BagError, DamagedBagError
    r = setup.raster
    try:
        # Both axes in one pass over the file (it is most of the time this takes).
        read = read_runs(path, [f'/{axis}' for axis in AXES], allow_damaged=allow_damaged)
    except DamagedBagError:
        raise
    except BagError as err:
        raise ScanError(f'{path}: not a recorded scan ({err})') from err
    series = {axis: read[f'/{axis}'] for axis in AXES}
    warnings = [f'read around damage: {line}' for line in series['x'].damage]
    found = _interventions({axis: getattr(run, 'counters', {}) for axis, run in series.items()})
    if not series['x'].complete:
        warnings.append(f'{path} is cut short (its writer stopped before closing it): the '
                        'steps up to its last complete chunk are imaged')
    mode = recorded_with_z_loop(path)
    if setup.z is None and mode:
        # Its heights are the z loop's: imaged without it, they would be the sample's.
        raise ScanError(f'{path} was recorded with the z loop closed ({mode} mode): form '
                        f'its image with --mode {mode} (scan.z_loop: true)')
    if setup.z is not None and mode and mode != setup.mode:
        raise ScanError(f'{path} was recorded in {mode} mode: form its image with --mode '
                        f'{mode}, not {setup.mode}')
    k_of = {axis: np.rint(s.time / (r.period_ns * 1e-9)).astype(np.int64)
            for axis, s in series.items()}
    # Steps 0..n-1 both axes recorded, without a gap from line 0 on.  The lead-in is not
    # imaged: a step missing there (a recorder that matched the stage a moment late)
    # only advances the z noise, which the raster's own position stands in for.
    lead = r.lead_in_steps
    n = r.steps
    have = {}
    for axis in AXES:
        k = k_of[axis]
        have[axis] = np.zeros(r.steps, dtype=bool)
        have[axis][k[(k >= 0) & (k < r.steps)]] = True
        missing = np.flatnonzero(~have[axis][lead:])
        n = min(n, lead + int(missing[0]) if missing.size else r.steps)
    if n <= lead:
        raise _no_line(path, series, 'the recording ends before the scan\'s first line '
                       'began')
    k_all = np.arange(n, dtype=np.int64)
    refs = r.references(k_all)
    at = {axis: np.clip(np.searchsorted(k_of[axis], k_all), 0, len(k_of[axis]) - 1)
          for axis in AXES}
    values = {}
    for i, axis in enumerate(AXES):
        recorded, index = have[axis][:n], at[axis]
        measured = np.where(recorded, series[axis].measurement[index], refs[i])
        true = np.where(recorded, series[axis].displacement[index], refs[i])
        values[axis] = (measured, true)
    z_values, counts = None, None
    if setup.z is not None:
        z_values, counts, n_z, z_clamped, tube_counters = _z_from_bag(path, setup, n,
                                                                      allow_damaged)
        if n_z < n:                 # the tube's recording ends first: image up to it
            n = n_z
            k_all, refs = k_all[:n], (refs[0][:n], refs[1][:n])
            values = {a: (v[0][:n], v[1][:n]) for a, v in values.items()}
        if n <= lead:
            raise ScanError(f'{path}: the tube\'s recording ends before the first line')
    acc = setup.accumulator()
    acc.add(k_all, refs[0], refs[1], values['x'][0], values['y'][0], values['x'][1],
            values['y'][1], z=z_values)
    lines = r.lines if n >= r.steps else int(r.phase(np.array([n]))[0][0])
    if lines < 1:
        raise _no_line(path, series, 'the recording ends before the scan\'s first line was '
                       'done')
    # Fields outside the amplifier's limits, which the stage clamped, counted from the
    # recorded fields: the same count the offline engine makes, damage or not.
    from afm_stage_sim.plant.schema import ALL_STAGE_PARAMETERS
    defaults = {s.name: s.default for s in ALL_STAGE_PARAMETERS}
    from afm_controllers.loop.metrics import saturated
    from afm_controllers.schema import CONTROLLER_PARAMETERS
    control = {s.name: s.default for s in CONTROLLER_PARAMETERS}
    clamped, at_limit = {}, {}
    for axis in AXES:
        stage = dict(defaults, **setup.axes[axis]['stage_sim'])
        field = np.where(have[axis][:n], series[axis].field[at[axis]], 0.0)
        outside = (field < float(stage['amplifier.E_min'])) | \
            (field > float(stage['amplifier.E_max']))
        clamped[axis] = int(np.count_nonzero(outside))
        # As the offline engine counts it: the feedback law's output at its limits too.
        law = dict(control, **setup.axes[axis]['controller'])
        limits = ((float(law['controller.u_min']), float(law['controller.u_max']))
                  if setup.drive == 'feedback' else (-np.inf, np.inf))
        command = np.where(have[axis][:n], series[axis].command[at[axis]], 0.0)
        at_limit[axis] = int(np.count_nonzero(saturated(outside, command, limits)))
    reports = {axis: f'recorded on the ROS graph ({path})' for axis in AXES}
    if setup.z is not None:
        reports[Z_AXIS] = reports['x']
        clamped[Z_AXIS] = z_clamped
    if lines < r.lines:
        warnings.append(f'the recording holds {lines} of the scan\'s {r.lines} lines: the '
                        'image is of those')
    if setup.z is not None:
        found += _interventions({Z_AXIS: tube_counters})
    for item in sorted(found, key=lambda i: not i.touches):
        warnings.append(f'TOUCHED: {item.text}: this is not the run the offline engine makes'
                        if item.touches else item.text)
    return ScanRun(acc.images(lines), reports, clamped, n, interrupted=lines < r.lines,
                   contact=counts, warnings=warnings, saturated_steps=at_limit,
                   interventions=[i.text for i in found],
                   touched=any(i.touches for i in found), accumulator=acc)


def _interventions(by_axis: Dict[str, Dict[str, Any]]) -> list:
    """Return what intervened in each axis's recorded run (its stage's and controller's)."""
    from afm_msgs_py.interventions import interventions
    counters = {f'/{axis}/{node}': values for axis, nodes in by_axis.items()
                for node, values in nodes.items() if node in ('stage_sim', 'controller')}
    return interventions(counters)


def _no_line(path: str, series: Dict[str, Any], what: str) -> Exception:
    """Return the error for a recording with no whole line: damage's, if damage did it."""
    from afm_msgs_py.errors import DamagedBagError
    damage = [line for s in series.values() for line in s.damage]
    if damage:
        return DamagedBagError(f'{path}: the damage leaves no complete line to image ({what}):'
                               f' {damage[0]}')
    return ScanError(f'{path}: {what}')


def recorded_with_z_loop(path: str) -> str:
    """Return the z loop's mode a recorded scan holds the lever's readings of, or ''."""
    from afm_msgs_py import topics
    from afm_msgs_py.bag.reader import BagReader
    counts = BagReader(path).counts
    for mode, spec in topics.LEVER_READING.items():
        if counts.get(f'/{Z_AXIS}/{spec.name}', 0):
            return mode
    return ''


def _z_from_bag(path: str, setup: ScanSetup, n: int, allow_damaged: bool) -> tuple:
    """Return the z loop's imaged quantities of steps ``0..m-1``, contact, ``m``, clamps, counters.

    ``m <= n`` is where the tube's record (sensor, command, lever) first misses a step;
    the clamps count the tube's fields outside its amplifier's limits.
    """
    from afm_msgs_py import topics
    from afm_msgs_py.bag.reader import BagReader
    from afm_msgs_py.bag.runs import read_run
    from afm_msgs_py.convert import stamp_ns
    from afm_msgs_py.errors import BagError, DamagedBagError
    r = setup.raster
    assert setup.z is not None
    step_s = r.period_ns * 1e-9
    try:
        tube = read_run(path, namespace=f'/{Z_AXIS}', allow_damaged=allow_damaged)
    except DamagedBagError:
        raise
    except BagError as err:
        raise ScanError(f'{path}: not a recorded z loop ({err})') from err
    reader = BagReader(path)
    topic = f'/{Z_AXIS}/{topics.LEVER_READING[setup.mode].name}'
    reading, free, pinned = np.full(n, np.nan), np.zeros(n), np.zeros(n)
    for msg in reader.messages([topic]):
        decoded = reader.decode(msg)
        k = int(round(stamp_ns(decoded.header) / r.period_ns))
        if 0 <= k < n:
            p = decoded.point
            reading[k], free[k], pinned[k] = p.x, p.y, p.z
    k_z = np.rint(tube.time / step_s).astype(np.int64)
    inside = (k_z >= 0) & (k_z < n)
    command, measured, field = np.full(n, np.nan), np.full(n, np.nan), np.zeros(n)
    command[k_z[inside]] = tube.command[inside]
    measured[k_z[inside]] = tube.measurement[inside]
    field[k_z[inside]] = tube.field[inside]
    # As for the lateral axes, a step missing in the lead-in (not imaged) does not count.
    lead = min(n, r.lead_in_steps)
    for values in (reading, command, measured):
        values[:lead] = np.nan_to_num(values[:lead])
    missing = np.flatnonzero(~(np.isfinite(reading) & np.isfinite(command) &
                               np.isfinite(measured)))
    m = int(missing[0]) if missing.size else n
    from afm_stage_sim.plant.schema import stage_from_parameters
    stage = stage_from_parameters(setup.z['stage_sim'])
    gain = stage.actuator.static_gain
    clamped = int(np.count_nonzero((field[:m] < stage.limits.E_min) |
                                   (field[:m] > stage.limits.E_max)))
    tapping = setup.mode == 'tapping'
    z_values = setup.cantilever().imaged(gain, {
        'command': command[:m], 'measurement': measured[:m], 'deflection': reading[:m],
        'free': free[:m], 'pinned': pinned[:m]})
    counts = ContactCount()
    counts.add(free[:m], r.phase(np.arange(m))[0] >= 0, pinned[:m] if tapping else None)
    return z_values, counts.as_dict(tapping), m, clamped, tube.counters
