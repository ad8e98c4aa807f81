"""The suite as a ROS user runs it: paths, parameter services, first start, signals."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from afm_stage_sim.errors import ParameterFileError
from afm_stage_sim.io.parameter_file import (load_parameter_file, parameter_files,
                                             resolve_parameter_paths)
from afm_stage_sim.io.paths import package_share, resolve_path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'


@pytest.mark.parametrize('value, base, expected', [
    ('model.yaml', '/etc/afm', '/etc/afm/model.yaml'),
    ('../data/model.yaml', '/etc/afm/config', '/etc/afm/data/model.yaml'),
    ('/abs/model.yaml', '/etc/afm', '/abs/model.yaml'),
    ('', '/etc/afm', ''),
])
def test_resolve_path_table(value, base, expected):
    assert resolve_path(value, base) == expected


def test_package_paths_resolve_against_the_share_directory():
    share = package_share()
    assert (share / 'config' / 'closed_loop.yaml').is_file()
    assert resolve_path('package://afm_stage/config/closed_loop.yaml') == \
        str(share / 'config' / 'closed_loop.yaml')
    with pytest.raises(ParameterFileError, match='only package://afm_stage/'):
        resolve_path('package://other_pkg/config/x.yaml')
    with pytest.raises(ParameterFileError, match=r'expected package://afm_stage/<path>'):
        resolve_path('package://afm_stage')


def test_a_parameter_file_resolves_its_relative_paths_against_its_own_directory():
    params = load_parameter_file(str(CONFIG / 'closed_loop.yaml'))
    assert params['/inverse_filter']['filter.model_params'] == \
        str(CONFIG / 'filter_thermal_n24.yaml')
    raw = load_parameter_file(str(CONFIG / 'closed_loop.yaml'), resolve_paths=False)
    assert raw['/inverse_filter']['filter.model_params'] == 'filter_thermal_n24.yaml'


def test_a_node_resolves_a_path_where_it_was_set(tmp_path, monkeypatch):
    first = tmp_path / 'a' / 'one.yaml'
    second = tmp_path / 'b' / 'two.yaml'
    for path, value in ((first, 'm1.yaml'), (second, 'm2.yaml')):
        path.parent.mkdir()
        path.write_text(f'inverse_filter:\n  ros__parameters:\n    filter:\n'
                        f'      model_params: {value}\n')
    argv = ['inverse_filter', '--ros-args', '--params-file', str(first), '--params-file',
            str(second), '-p', 'x:=1']
    assert parameter_files(argv) == [str(first), str(second)]
    values = {'filter.model_params': 'm2.yaml', 'filter.type': 'model'}
    got = resolve_parameter_paths(values, '/inverse_filter', argv)
    assert got['filter.model_params'] == str(second.parent / 'm2.yaml')   # the last file wins
    # Set on the command line (no file holds this value): the working directory's.
    monkeypatch.chdir(tmp_path)
    got = resolve_parameter_paths({'filter.model_params': 'cli.yaml'}, '/inverse_filter', argv)
    assert got['filter.model_params'] == str(tmp_path / 'cli.yaml')


@pytest.mark.ros
@pytest.mark.parametrize('where', ['source tree', 'install'])
@pytest.mark.parametrize('exe', ['inverse_filter', 'controller', 'reference', 'stage_sim'])
def test_the_shipped_closed_loop_file_starts_every_node_anywhere(procs, tmp_path, where, exe):
    import shutil
    from rosgraph import Driver
    config = CONFIG / 'closed_loop.yaml'
    if where == 'install':          # the layout setup.py installs: share/afm_stage/config/
        share = tmp_path / 'share' / 'afm_stage' / 'config'
        shutil.copytree(CONFIG, share)
        config = share / 'closed_loop.yaml'
    proc = procs.start(exe, '--ros-args', '--params-file', str(config))
    driver = Driver()
    try:
        got = driver.get_parameters(exe, 'use_sim_time')
    finally:
        driver.close()
    assert got == [False]
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err


def _parameter_dump(driver, node):
    """Every parameter of ``node`` as ParameterValue messages, with its read-only flag."""
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters
    names = driver.call(node, 'list_parameters', ListParameters,
                        ListParameters.Request()).result.names
    values = driver.call(node, 'get_parameters', GetParameters,
                         GetParameters.Request(names=names)).values
    described = driver.call(node, 'describe_parameters', DescribeParameters,
                            DescribeParameters.Request(names=names)).descriptors
    return list(zip(names, values, (d.read_only for d in described)))


@pytest.mark.ros
@pytest.mark.parametrize('exe', ['stage_sim', 'field_source', 'controller', 'inverse_filter',
                                 'reference'])
def test_a_nodes_own_dump_loads_back_through_the_parameter_service(procs, exe):
    # What `ros2 param dump` then `ros2 param load` sends: every value as the
    # ParameterValue message the node gave, arrays as array.array on the node's side.
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.srv import SetParameters
    from rosgraph import Driver
    proc = procs.start(exe)
    driver = Driver()
    try:
        dump = _parameter_dump(driver, exe)
        assert any(v.type == 8 for _, v, _ in dump) or exe != 'stage_sim'   # a double array
        for name, value, read_only in dump:
            request = SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)])
            result = driver.call(exe, 'set_parameters', SetParameters, request).results[0]
            if read_only:
                assert not result.successful and 'read-only' in result.reason, name
            else:
                assert result.successful, f'{name}: {result.reason}'
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err


def _dump_as_ros2_param_dump(driver, node):
    # ros2 param dump: every parameter through AsyncParameterClient, names split on '.'
    # into nested mappings, written with PyYAML under /<node>: ros__parameters.
    import yaml
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(driver.node, node)
    assert client.wait_for_services(timeout_sec=30)
    # A reply lost to the DDS race of a just-found service is asked for again.
    listed = driver.answered(client.list_parameters, what='list_parameters')
    names = list(listed.result().result.names)
    got = driver.answered(lambda: client.get_parameters(names), what='get_parameters')
    params: dict = {}
    for name, value in zip(names, got.result().values):
        *path, leaf = name.split('.')
        where = params
        for part in path:
            where = where.setdefault(part, {})
        where[leaf] = parameter_value_to_python(value)
    return yaml.dump({f'/{node}': {'ros__parameters': params}}, default_flow_style=False)


@pytest.mark.ros
@pytest.mark.parametrize('where', ['source tree', 'install'])
def test_a_nodes_own_dump_starts_it_again_from_another_folder(procs, tmp_path, where):
    import shutil
    from rosgraph import Driver
    config = CONFIG / 'closed_loop.yaml'        # filter.model_params: a relative path
    if where == 'install':
        share = tmp_path / 'share' / 'afm_stage' / 'config'
        shutil.copytree(CONFIG, share)
        config = share / 'closed_loop.yaml'
    proc = procs.start('inverse_filter', '--ros-args', '--params-file', str(config))
    driver = Driver()
    try:
        dump = _dump_as_ros2_param_dump(driver, 'inverse_filter')
    finally:
        driver.close()
    assert procs.interrupt(proc)[0] == 0
    elsewhere = tmp_path / 'dumps'
    elsewhere.mkdir()
    (elsewhere / 'inverse_filter.yaml').write_text(dump)
    assert 'filter_thermal_n24.yaml' in dump
    proc = procs.start('inverse_filter', '--ros-args', '--params-file',
                       str(elsewhere / 'inverse_filter.yaml'))
    driver = Driver()
    try:
        value = driver.get_parameters('inverse_filter', 'filter.model_params')[0]
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    # Inside the package's share (this source tree, outside an ament prefix): package://;
    # a copy anywhere else: its absolute path.
    if where == 'source tree':
        assert value == 'package://afm_stage/config/filter_thermal_n24.yaml', value
    else:
        assert value == str(config.parent / 'filter_thermal_n24.yaml'), value


@pytest.mark.ros
@pytest.mark.parametrize('exe', ['stage_sim', 'field_source', 'controller', 'inverse_filter',
                                 'reference'])
def test_ros2_param_load_of_a_nodes_own_dump_sets_every_parameter(procs, tmp_path, exe):
    # ros2 param load: parameter_dict_from_yaml_file, then set_parameters; it re-reads
    # each value through str() and YAML 1.1, so the dump's 1.0e-08 arrives as '1e-08'.
    from rclpy.parameter import parameter_dict_from_yaml_file
    from rclpy.parameter_client import AsyncParameterClient
    from rosgraph import Driver
    args = () if exe == 'field_source' else ('--params-file', str(CONFIG / 'closed_loop.yaml'))
    if exe == 'controller':     # alone: not waiting (plant.stage_wait) for a stage's mode
        args += ('-p', 'design.delay_steps:=0', '-p', 'design.verdict:=frozen_gain')
    proc = procs.start(exe, '--ros-args', *args)
    driver = Driver()
    try:
        dump = tmp_path / 'dump.yaml'
        dump.write_text(_dump_as_ros2_param_dump(driver, exe))
        sent = parameter_dict_from_yaml_file(str(dump))
        assert any(v.value.type == 4 and 'e-' in v.value.string_value
                   for v in sent.values()) or exe not in ('stage_sim', 'controller')
        before = {n: driver.get_parameters(exe, n)[0] for n in sent}
        client = AsyncParameterClient(driver.node, exe)
        assert client.wait_for_services(timeout_sec=30)
        future = driver.answered(lambda: client.load_parameter_file(str(dump)), wait=20,
                                 what='load_parameter_file')
        read_only = {n for n, _, ro in _parameter_dump(driver, exe) if ro}
        for name, result in zip(sent, future.result().results):
            if name in read_only:
                assert not result.successful and 'read-only' in result.reason, name
            else:
                assert result.successful, f'{name}: {result.reason}'
        after = {n: driver.get_parameters(exe, n)[0] for n in sent}
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    assert {n: list(v) if hasattr(v, '__len__') and not isinstance(v, str) else v
            for n, v in after.items()} == \
        {n: list(v) if hasattr(v, '__len__') and not isinstance(v, str) else v
         for n, v in before.items()}                        # the same values, as doubles


@pytest.mark.ros
def test_a_path_set_live_is_stored_in_the_form_a_dump_can_start_from(procs, tmp_path):
    from rosgraph import Driver
    model = (CONFIG / 'filter_lognormal_n24.yaml').read_text()
    (Path(procs.cwd) / 'my_model.yaml').write_text(model)
    proc = procs.start('inverse_filter', '--ros-args', '--params-file',
                       str(CONFIG / 'closed_loop.yaml'))
    driver = Driver()
    try:
        ok = driver.set_parameters('inverse_filter', filter__model_params='my_model.yaml')[0]
        assert ok.successful, ok.reason
        value = driver.get_parameters('inverse_filter', 'filter.model_params')[0]
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    assert value == str(Path(procs.cwd).resolve() / 'my_model.yaml'), value


@pytest.mark.ros
def test_the_stage_accepts_use_sim_time_false_and_refuses_true_with_the_reason(procs):
    from rosgraph import Driver
    proc = procs.start('stage_sim')
    driver = Driver()
    try:
        assert driver.set_parameters('stage_sim', use_sim_time=False)[0].successful
        refused = driver.set_parameters('stage_sim', use_sim_time=True)[0]
        assert not refused.successful
        assert 'the stage owns /clock' in refused.reason
        ok = driver.set_parameters('stage_sim', sensor__line_harmonics=[0.0, 1e-9])[0]
        assert ok.successful, ok.reason
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err


def kernel_cache_probe():
    """Return ``(code, called)``: a program printing numba's cache misses, hits and unused kernels.

    It runs the warm-up, then counts over every kernel the Python side calls
    (``called``: those of hem.py and thermal.py, the state-space step, the compiled
    loop, the sensor's high-pass).
    """
    import re
    called = sorted({name for module in ('hem.py', 'thermal.py') for name in re.findall(
        r'_kernels\.(\w+)\(', (ROOT / 'afm_stage_sim' / 'hysteresis' / module).read_text())})
    assert 'relay_forward_one' in called and 'thermal_forward_packed' in called
    code = ('from afm_controllers.warm import warm_kernels; warm_kernels(); '
            'from afm_stage_sim.hysteresis import _kernels; '
            'from afm_stage_sim.plant import highpass; '
            'from afm_controllers.loop import loop_kernel; '
            'from afm_controllers.design import statespace; '
            f'ds = [getattr(_kernels, n) for n in {called!r}] + [statespace._step, '
            'loop_kernel._block, highpass._cascade]; '
            'print(sum(len(d.stats.cache_misses) for d in ds), '
            'sum(len(d.stats.cache_hits) for d in ds), '
            "','.join(d.__name__ for d in ds if not d.signatures) or '-')")
    return code, called


def test_numba_kernels_are_cached_by_the_warm_up_the_install_runs():
    # make venv runs the warm-up; after it, a new process loads every kernel the Python
    # side calls from the cache and compiles none (a first start pays nothing).
    code, called = kernel_cache_probe()
    for _ in range(2):                  # the first run may compile (the code changed)
        out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                             timeout=300, check=True).stdout.split()
    misses, hits, unused = int(out[0]), int(out[1]), out[2]
    assert unused == '-', f'kernels the warm-up never runs: {unused}'
    assert misses == 0 and hits >= len(called)


def loaded_by(statement, modules):
    """Return which of ``modules`` a fresh interpreter has loaded after ``statement``."""
    code = (f'import sys; {statement}; '
            f'print(sorted(m for m in {tuple(modules)!r} if m in sys.modules))')
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60, check=True).stdout.strip()


def test_afm_hem_help_does_not_load_the_model():
    assert loaded_by('from afm_stage_sim.cli import hem', ('numba', 'scipy', 'numpy')) == '[]'


@pytest.mark.parametrize('module', ['afm_controllers.nodes.reference',
                                    'afm_controllers.nodes.inverse_filter',
                                    'afm_controllers.nodes.controller',
                                    'afm_stage_sim.nodes.stage_sim'])
def test_nodes_start_without_the_libraries_that_cost_seconds_to_import(module):
    # python-control with the matplotlib it loads (1.5 s), scipy.signal (1.2-1.5 s) and
    # scipy.interpolate (the shell's, 0.5 s) would be paid by every start of a node, and
    # the controller needs python-control only when its design is not in the cache.
    heavy = ('control', 'matplotlib', 'scipy.signal', 'scipy.interpolate')
    assert loaded_by(f'import {module}', heavy) == '[]'


STOPPABLE = [
    ('stage_sim', ()),
    ('field_source', ()),
    ('controller', ()),
    ('inverse_filter', ()),
    ('reference', ()),
]


@pytest.mark.ros
@pytest.mark.parametrize('signals', [(signal.SIGINT, signal.SIGINT), (signal.SIGTERM,),
                                     (signal.SIGINT, signal.SIGTERM)],
                         ids=['double SIGINT', 'SIGTERM', 'SIGINT then SIGTERM'])
@pytest.mark.parametrize('exe, args', STOPPABLE, ids=[e for e, _ in STOPPABLE])
def test_any_stop_signals_end_a_node_cleanly(procs, exe, args, signals):
    from rosgraph import Driver
    proc = procs.start(exe, *args)
    driver = Driver()
    try:
        driver.get_parameters(exe, 'use_sim_time')       # up and serving
    finally:
        driver.close()
    for k, sig in enumerate(signals):
        if k:
            time.sleep(0.05)            # the stimulus: a second signal 50 ms later
        proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert 'Traceback' not in err and 'KeyboardInterrupt' not in err


@pytest.mark.ros
def test_a_double_sigint_to_the_recorder_still_finalizes_the_bag(procs, tmp_path):
    from afm_msgs_py.bag import BagReader
    from rosgraph import Driver
    bag = tmp_path / 'bag'
    proc = procs.start('recorder', '--ros-args', '-p', f'output:={bag}')
    driver = Driver()
    try:
        driver.get_parameters('recorder', 'use_sim_time')
    finally:
        driver.close()
    proc.send_signal(signal.SIGINT)
    time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert 'Traceback' not in err
    assert BagReader(str(bag)).complete


@pytest.mark.ros
@pytest.mark.parametrize('content, message', [
    ('stage_sim:\n  ros__parameters:\n\tmode: lockstep\n',
     'is not valid YAML at line 3, column 1'),
    ('stage_sim:\n  ros__parameters:\n    sensor:\n      nosie_rms: 1.0e-8\n',
     'sensor.nosie_rms: not a parameter of stage_sim'),
    ('stage_sim:\n  ros__parameters:\n    junk: "' + 'x' * (1 << 20) + '"\n',
     'a parameter file of this suite is at most 1,048,576'),
], ids=['tab', 'unknown key', 'too large'])
def test_a_bad_parameter_file_exits_2_with_one_line(procs, tmp_path, content, message):
    path = tmp_path / 'bad.yaml'
    path.write_text(content)
    proc = procs.start('stage_sim', '--ros-args', '--params-file', str(path))
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert message in err and 'Traceback' not in err
    assert len([line for line in err.splitlines() if 'error' in line]) == 1, err


@pytest.mark.ros
@pytest.mark.parametrize('exe, misspelt', [
    ('stage_sim', 'sensor.nosie_rms'), ('field_source', 'waveform.amplitud'),
    ('controller', 'controller.Kp'), ('inverse_filter', 'filter.kind'),
    ('reference', 'reference.amplitud'), ('scanner', 'scan.line_rat'),
    ('recorder', 'outptu'),
])
def test_a_misspelt_parameter_stops_a_node_before_it_says_ready(procs, exe, misspelt):
    # The check runs once the node's schema is declared: before the warm-up, the first
    # step or the "ready" line a user (or a launch script) takes for a good start.
    proc = procs.start(exe, '--ros-args', '-p', f'{misspelt}:=1.0')
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert f'{misspelt}: not a parameter of {exe}' in err, err
    assert ' ready' not in out + err and 'Traceback' not in err, err


@pytest.mark.ros
@pytest.mark.parametrize('asked', ['feedforward.type:=ilc', 'feedforward.z:=line'])
def test_a_scanner_asked_to_learn_refuses_rather_than_ignore_it(procs, asked):
    proc = procs.start('scanner', '--ros-args', '-p', asked)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert 'feedforward.z line run in the offline engine (afm-scan) only' in err, err
    assert ' ready' not in out + err and 'Traceback' not in err, err


@pytest.mark.ros
def test_a_key_set_twice_is_a_warning_naming_both_lines(procs, tmp_path):
    from rosgraph import Driver
    path = tmp_path / 'twice.yaml'
    path.write_text('stage_sim:\n  ros__parameters:\n    sensor:\n      noise_rms: 1.0e-8\n'
                    '      noise_rms: 2.0e-8\n')
    proc = procs.start('stage_sim', '--ros-args', '--params-file', str(path))
    driver = Driver()
    try:
        assert driver.get_parameters('stage_sim', 'sensor.noise_rms') == [2.0e-8]  # as rcl
    finally:
        driver.close()
    rc, _, err = procs.interrupt(proc)
    assert rc == 0, err
    assert 'noise_rms is set at line 4 and again at line 5; the last one is used' in err


def _stage_level(driver):
    return driver.node_level.get('/stage_sim: counters')


def test_a_second_stage_of_one_name_or_topic_refuses_to_start_naming_the_first(procs):
    from rosgraph import Driver
    first = procs.start('stage_sim', '--ros-args', '-p', 'control_period:=0.001')
    driver = Driver(answer=lambda k, ns: 0.0)    # the first stage runs a loop
    driver.period_ns = 1_000_000
    # Both cores saturated, and no wait for discovery at all: the refusal on this host
    # cannot depend on how soon the first stage is discovered.
    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(3)]
    try:
        driver.spin_until(lambda: len(driver.measurements) > 10, 60)
        wait = ['-p', 'start.unique_wait:=0.0']
        for args, says in ((['--ros-args'] + wait,
                            'another node named /stage_sim runs in ROS_DOMAIN_ID='),
                           (['--ros-args', '-r', '__node:=stage_b'] + wait,
                            'another publisher on /stage/measurement in ROS_DOMAIN_ID=')):
            second = procs.start('stage_sim', *args)
            deadline = time.monotonic() + 60
            while second.poll() is None:
                if time.monotonic() > deadline:
                    second.kill()
                    raise AssertionError(f'not refused: {second.communicate()[1]}')
                driver.executor.spin_once(timeout_sec=0.05)   # the loop keeps running
            err = second.stderr.read()
            assert second.returncode == 2, err
            assert says in err.splitlines()[-1] and 'stage_sim: error: another ' in err, err
            assert f'the stage of PID {first.pid} on this host' in err, err
        steps = len(driver.measurements)
        driver.spin_until(lambda: len(driver.measurements) > steps + 10, 30)
        assert first.poll() is None, 'the running stage must be left alone'
    finally:
        for proc in busy:
            proc.kill()
            proc.wait()
        driver.close()
    # Once the first has stopped, its name is free again.
    assert procs.interrupt(first)[0] == 0
    again = procs.start('stage_sim', '--ros-args', '-p', 'start.unique_wait:=0.0')
    driver = Driver()
    try:
        driver.spin_until(lambda: driver.node_status.get('/stage_sim: counters'), 60)
    finally:
        driver.close()
    assert procs.interrupt(again)[0] == 0


def test_a_stage_that_meets_a_second_publisher_later_reports_error_until_it_goes(procs):
    from geometry_msgs.msg import PointStamped

    from rosgraph import Driver
    procs.start('stage_sim', '--ros-args', '-p', 'control_period:=0.001')
    driver = Driver(answer=lambda k, ns: 0.0)    # a running loop, past its first step
    driver.period_ns = 1_000_000
    try:
        driver.spin_until(lambda: _stage_level(driver) is not None and
                          len(driver.measurements) > 10, 60)
        assert _stage_level(driver)[0] == 0
        intruder = driver.node.create_publisher(PointStamped, '/stage/measurement', 10)
        driver.spin_until(lambda: _stage_level(driver)[0] == 2, 30)
        assert '/test_driver' in _stage_level(driver)[1]
        driver.node.destroy_publisher(intruder)
        driver.spin_until(lambda: _stage_level(driver)[0] == 0, 30)
    finally:
        driver.close()


def test_the_first_start_after_an_install_takes_the_shipped_design_from_the_cache(
        procs, tmp_path, monkeypatch):
    # What make venv and colcon build run after installing; then the controller of the
    # shipped file, with its stage, designs nothing at its first start.
    from rosgraph import Driver
    monkeypatch.setenv('AFM_STAGE_CACHE', str(tmp_path / 'cache'))
    out = subprocess.run([sys.executable, '-m', 'afm_controllers.warm', '--designs',
                          str(CONFIG)], capture_output=True, text=True, check=True,
                         timeout=300, cwd=tmp_path).stdout
    assert 'closed_loop.yaml /controller (lockstep): designed in' in out, out
    config = str(CONFIG / 'closed_loop.yaml')
    stage = procs.start('stage_sim', '--ros-args', '--params-file', config)
    controller = procs.start('controller', '--ros-args', '--params-file', config,
                             '-p', 'design.verdict:=frozen_gain')     # no filter here
    driver = Driver()
    status = lambda: driver.node_status.get('/controller: counters', {})   # noqa: E731
    try:
        driver.spin_until(lambda: status().get('controller'), 60)
        report = status()['controller']
    finally:
        driver.close()
    assert 'design from the cache' in report and 'hinf: gamma' in report, report
    assert 'loop delay 0 periods (design.delay_steps -1: the stage runs lockstep)' in report
    for proc in (controller, stage):
        assert procs.interrupt(proc)[0] == 0


@pytest.mark.ros
def test_a_controller_stopped_while_it_waits_for_its_stage_ends_without_a_traceback(
        monkeypatch):
    # Its first design runs in a thread that asks the stage for its mode; the node is
    # destroyed (a stop signal) while the context still lives, under that thread's client.
    import threading

    import rclpy
    from afm_controllers.nodes.controller import ControllerNode
    escaped = []
    monkeypatch.setattr(threading, 'excepthook', lambda a: escaped.append(a.exc_type))
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '-p', 'plant.stage_wait:=20.0'], context=context)
    try:
        node = ControllerNode(context=context)
        first = [t for t in threading.enumerate() if '_first_design' in t.name]
        assert first, 'the first design runs in its own thread'
        time.sleep(1.5)             # the stimulus: it is waiting for a stage that never comes
        node.destroy_node()
        first[0].join(timeout=10)
        assert not first[0].is_alive() and escaped == [] and node.controller is None
    finally:
        rclpy.try_shutdown(context=context)


_WRITER = '''
import time
import rclpy
from rclpy.node import Node
from std_msgs.msg import Int64
from afm_msgs_py.ros.node import step_qos
rclpy.init()
node = Node('early_writer')
pub = node.create_publisher(Int64, 'first_steps', step_qos()[0])
while pub.get_subscription_count() < 1:     # as the stage waits for start.*_subscribers
    rclpy.spin_once(node, timeout_sec=0.001)
for k in range(300):
    pub.publish(Int64(data=k))
    time.sleep(0.001)
pub.wait_for_all_acked()
'''

_READER = '''
import time
import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64
import afm_msgs_py.ros.node     # as long to start as the writer: both start together
rclpy.init()
node = Node('late_reader')
got = []
node.create_subscription(Int64, 'first_steps', lambda m: got.append(m.data),   # a recorder's
                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
end = time.monotonic() + 5
while len(got) < 300 and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.01)
print(min(got) if got else -1, len(got))
'''


@pytest.mark.ros
def test_a_reader_the_writer_matched_first_still_gets_every_first_step(tmp_path):
    # The stage counts a recorder as matched once its own side has matched; the
    # recorder's side can follow some 60 ms later and drop what came meanwhile. The
    # writer's history (step_qos) lets reliable repair deliver it: a recording starts
    # at step 0. Repeated, since discovery decides the order (4 of 12 lost steps before).
    for _ in range(8):
        reader = subprocess.Popen([sys.executable, '-c', _READER], stdout=subprocess.PIPE,
                                  text=True, cwd=tmp_path)
        writer = subprocess.Popen([sys.executable, '-c', _WRITER], cwd=tmp_path)
        out, _ = reader.communicate(timeout=60)
        assert writer.wait(timeout=60) == 0
        assert reader.returncode == 0
        assert out.split() == ['0', '300'], out
