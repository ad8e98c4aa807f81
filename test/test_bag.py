"""Bags: what the writer puts in, two independent readers (rosbags, mcap) read back."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import yaml

from afm_msgs_py import topics
from afm_msgs_py.bag import BagReader, BagWriter
from afm_msgs_py.bag.reader import names_block, positions_named, stamp_of, x_after_header
from afm_msgs_py.bag.runs import RUN_ARRAYS, read_run, write_run
from afm_msgs_py.bag.schemas import typestore
from afm_msgs_py.cli import bag as bag_cli
from afm_msgs_py.errors import BagError, BagExistsError

STORE = typestore()
T = STORE.types


def point_stamped(ns, x, frame=''):
    """CDR bytes of a PointStamped as rosbags serializes it."""
    msg = T['geometry_msgs/msg/PointStamped'](
        header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame),
        point=T['geometry_msgs/msg/Point'](x=x, y=0.0, z=0.0))
    return bytes(STORE.serialize_cdr(msg, 'geometry_msgs/msg/PointStamped'))


def small_bag(folder, n=200):
    """Write two topics and parameters; return what was written."""
    written = []
    with BagWriter(folder, flush_period=0.05) as bag:
        bag.add_topic('/stage/measurement', 'geometry_msgs/msg/PointStamped')
        bag.add_topic('/chatter', 'std_msgs/msg/String')
        bag.set_parameters('/stage_sim', 'stage_sim:\n  ros__parameters:\n    seed: 3\n')
        for k in range(n):
            data = point_stamped(k * 100_000, k * 1e-9)
            bag.write('/stage/measurement', data, 1_000 + k * 100_000)
            written.append(('/stage/measurement', 1_000 + k * 100_000, data))
            if k % 20 == 19:
                bag.flush()         # several chunks, as a long recording has
            if k % 50 == 0:
                s = bytes(STORE.serialize_cdr(T['std_msgs/msg/String'](data=f'k={k}'),
                                              'std_msgs/msg/String'))
                bag.write('/chatter', s, 1_000 + k * 100_000 + 1)
                written.append(('/chatter', 1_000 + k * 100_000 + 1, s))
    return written


def test_rosbags_reads_every_message_back_as_written(tmp_path):
    from rosbags.rosbag2 import Reader
    written = small_bag(tmp_path / 'b')
    with Reader(tmp_path / 'b') as reader:
        got = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
        types = {c.topic: c.msgtype for c in reader.connections}
    assert sorted(got) == sorted(written)
    assert types == {'/stage/measurement': 'geometry_msgs/msg/PointStamped',
                     '/chatter': 'std_msgs/msg/String'}


def test_mcap_reads_the_ros2_profile_schemas_and_qos(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    written = small_bag(tmp_path / 'b')
    with open(tmp_path / 'b' / 'b_0.mcap', 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        decoded = list(reader.iter_decoded_messages())
        summary = reader.get_summary()
    assert len(decoded) == len(written)
    for (schema, channel, message, obj), (topic, log_time, data) in zip(decoded, written):
        assert (channel.topic, message.log_time, message.data) == (topic, log_time, data)
        assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
        assert schema.name == {'/chatter': 'std_msgs/msg/String'}.get(
            topic, 'geometry_msgs/msg/PointStamped')
        qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
        assert qos[0]['reliability'] == 'reliable' and qos[0]['depth'] == 10
        assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
    xs = [obj.point.x for _, c, _, obj in decoded if c.topic == '/stage/measurement']
    assert xs == [k * 1e-9 for k in range(200)]
    assert summary.statistics.message_count == len(written)


def test_metadata_yaml_is_rosbag2_version_9(tmp_path):
    small_bag(tmp_path / 'b')
    info = yaml.safe_load((tmp_path / 'b' / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['b_0.mcap']
    assert info['message_count'] == 204
    assert info['starting_time']['nanoseconds_since_epoch'] == 1_000
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['topics_with_message_count']}
    assert counts == {'/stage/measurement': 200, '/chatter': 4}
    meta = info['topics_with_message_count'][0]['topic_metadata']
    assert meta['serialization_format'] == 'cdr'
    assert meta['type_description_hash'].startswith('RIHS01_')
    assert 'seed: 3' in info['custom_data']['afm_stage.parameters./stage_sim']


def test_our_reader_gives_topics_counts_and_parameters(tmp_path):
    written = small_bag(tmp_path / 'b')
    reader = BagReader(tmp_path / 'b')
    assert reader.complete and reader.profile == 'ros2'
    assert reader.counts == {'/stage/measurement': 200, '/chatter': 4}
    assert [(m.topic, m.log_time, m.data) for m in reader.messages()] == written
    assert reader.parameters() == {'/stage_sim': 'stage_sim:\n  ros__parameters:\n    seed: 3\n'}
    assert 'CUT SHORT' not in reader.describe()


def test_a_bag_is_never_overwritten(tmp_path):
    (tmp_path / 'b').mkdir()
    with pytest.raises(BagExistsError, match='exists already'):
        BagWriter(tmp_path / 'b')


@pytest.mark.parametrize('make, match', [
    (lambda p: None, 'does not exist'),
    (lambda p: p.mkdir(), 'holds no .mcap file'),
    (lambda p: p.write_bytes(b'not an mcap file at all'), 'not an MCAP file'),
])
def test_unreadable_bags_get_a_clear_error(tmp_path, make, match):
    make(tmp_path / 'x')
    with pytest.raises(BagError, match=match):
        BagReader(tmp_path / 'x')


def test_a_truncated_file_reads_up_to_its_last_complete_chunk(tmp_path):
    small_bag(tmp_path / 'b')
    path = tmp_path / 'b' / 'b_0.mcap'
    data = path.read_bytes()
    path.write_bytes(data[:len(data) // 2])
    reader = BagReader(tmp_path / 'b')
    assert not reader.complete and 'cut short' in reader.problem
    stamps = [stamp_of(m.data) for m in reader.messages(['/stage/measurement'])]
    assert 0 < len(stamps) < 200
    assert stamps == [k * 100_000 for k in range(len(stamps))]   # a prefix, in order


def test_unknown_topic_and_type_are_refused_by_name(tmp_path):
    small_bag(tmp_path / 'b')
    with pytest.raises(BagError, match='no topic /nope; it has: /chatter, /stage/measurement'):
        BagReader(tmp_path / 'b').messages(['/nope'])
    with BagWriter(tmp_path / 'c') as bag:
        with pytest.raises(BagError, match='not of the form pkg/msg/Type'):
            bag.add_topic('/x', 'PointStamped')
        with pytest.raises(BagError, match='unknown to the ROS 2 Jazzy type store'):
            bag.add_topic('/x', 'my_pkg/msg/Thing')
        with pytest.raises(BagError, match='was not added'):
            bag.write('/y', b'', 0)


@pytest.mark.parametrize('frame', ['', 'a', 'base_link', 'sensor_frame_1234567'])
def test_header_fast_paths_agree_with_the_full_decoder(frame):
    for ns, x in [(0, 0.0), (123_456_789_012, -3.5e-6), (5, 1e300)]:
        data = point_stamped(ns, x, frame)
        decoded = STORE.deserialize_cdr(data, 'geometry_msgs/msg/PointStamped')
        assert stamp_of(data) == ns
        assert x_after_header(data) == decoded.point.x == x


def joint_state(ns, names, position, frame=''):
    """CDR of a sensor_msgs/JointState from the rosbags serializer."""
    T = STORE.types
    sec, nsec = divmod(ns, 1_000_000_000)
    msg = T['sensor_msgs/msg/JointState'](
        header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=sec, nanosec=nsec), frame_id=frame),
        name=list(names), position=np.asarray(position, dtype=float), velocity=np.zeros(0),
        effort=np.zeros(0))
    return bytes(STORE.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


@pytest.mark.parametrize('frame', ['', 'a', 'abc', 'stage', 'sensor_frame_1234567'])
def test_the_truth_fast_path_agrees_with_the_full_decoder_or_declines(frame):
    block = names_block(topics.TRUTH_FIELDS)
    rng = np.random.default_rng(len(frame))
    position = rng.standard_normal(5)
    data = joint_state(123_456_789, topics.TRUTH_FIELDS, position, frame)
    decoded = STORE.deserialize_cdr(data, 'sensor_msgs/msg/JointState')
    assert positions_named(data, block, 5) == tuple(decoded.position) == tuple(position)
    # Other names, another order or count, big endian: not the contract's -- decode.
    for names in (['a', 'b', 'c', 'd', 'e'], list(reversed(topics.TRUTH_FIELDS)),
                  list(topics.TRUTH_FIELDS[:4])):
        other = joint_state(5, names, position[:len(names)], frame)
        assert positions_named(other, block, 5) is None
    assert positions_named(data[:1] + b'\x00' + data[2:], block, 5) is None
    assert positions_named(data[:-30], block, 5) is None


def test_write_run_messages_are_what_the_rosbags_serializer_makes(tmp_path):
    # write_run fills per-topic prototypes; each message must be the bytes the
    # full serializer gives, stamps rounded as the graph stamps them.
    rng = np.random.default_rng(7)
    n = 9000                                         # more than one encoding block
    arrays = {name: rng.standard_normal(n) * 1e-5 for name in RUN_ARRAYS}
    arrays['time'] = np.arange(n) * 1e-4
    write_run(tmp_path / 'run', arrays, decimation=2)
    seen = 0
    for msg in BagReader(tmp_path / 'run').messages():
        k = seen // 5 * 2
        ns = int(round(float(arrays['time'][k]) * 1e9))
        if msg.topic == '/stage/truth':
            expected = joint_state(ns, topics.TRUTH_FIELDS,
                                   [arrays[q][k] for q in topics.TRUTH_FIELDS])
        else:
            role = {'/stage/measurement': 'measurement', '/controller/reference': 'reference',
                    '/controller/command': 'command', '/stage/field_command': 'field'}[msg.topic]
            if role in ('measurement', 'reference'):
                expected = point_stamped(ns, float(arrays[role][k]))
            else:
                sec, nsec = divmod(ns, 1_000_000_000)
                expected = bytes(STORE.serialize_cdr(T['geometry_msgs/msg/Vector3Stamped'](
                    header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
                        sec=sec, nanosec=nsec), frame_id=''),
                    vector=T['geometry_msgs/msg/Vector3'](
                        x=float(arrays[role][k]), y=0.0, z=0.0)),
                    'geometry_msgs/msg/Vector3Stamped'))
        assert msg.data == expected and msg.log_time == ns, (msg.topic, k)
        seen += 1
    assert seen == 5 * ((n + 1) // 2)


KILLED_WRITER = textwrap.dedent('''
    import sys, time
    sys.path.insert(0, {root!r})
    from afm_msgs_py.bag import BagWriter
    from test_bag import point_stamped
    bag = BagWriter({folder!r}, flush_period=0.2)
    bag.add_topic('/m', 'geometry_msgs/msg/PointStamped')
    k = 0
    while True:
        bag.write('/m', point_stamped(k, float(k)), time.time_ns())
        k += 1
        if k == 100:
            print('writing', flush=True)
        time.sleep(0.0005)
''')


def test_a_killed_writer_loses_at_most_a_flush_period_and_reindex_repairs_it(tmp_path):
    from rosbags.rosbag2 import Reader
    folder = tmp_path / 'killed'
    code = KILLED_WRITER.format(root=os.path.dirname(__file__), folder=str(folder))
    proc = subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE, text=True,
                            cwd=os.path.dirname(os.path.dirname(__file__)))
    assert proc.stdout.readline().strip() == 'writing'
    time.sleep(1.5)                 # let it run: what is lost is measured against the kill
    killed_at = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    proc.stdout.close()
    reader = BagReader(folder)
    assert not reader.complete
    times = [m.log_time for m in reader.messages()]
    assert len(times) > 100
    assert killed_at - times[-1] < 1.0e9, 'more than 1 s of data was lost'
    stamps = [stamp_of(m.data) for m in reader.messages()]
    assert stamps == list(range(len(stamps)))          # a gap-free prefix
    info = yaml.safe_load((folder / 'metadata.yaml').read_text())
    assert info['rosbag2_bagfile_information']['message_count'] > 0
    assert bag_cli.main(['reindex', str(folder)]) == 0
    with Reader(folder) as whole:
        assert [bytes(d) for _, _, d in whole.messages()] == \
            [m.data for m in BagReader(folder).messages()]
    assert BagReader(folder).complete
    assert bag_cli.main(['reindex', str(folder)]) == 2       # complete now: nothing to do


def run_arrays(n=50):
    t = np.arange(n) * 1e-4
    return {name: (t if name == 'time' else np.sin(t * (i + 1) * 100))
            for i, name in enumerate(RUN_ARRAYS)}


def test_a_run_round_trips_through_a_bag(tmp_path):
    arrays = run_arrays()
    params = {'/controller': 'controller:\n  ros__parameters:\n    controller:\n'
                             "      type: 'pi'\n"}
    count = write_run(tmp_path / 'run', arrays, params, {'stage_sim': {'clamped': 2}})
    assert count == 5 * 50 + 1
    run = read_run(tmp_path / 'run')
    for name in ('reference', 'measurement', 'displacement', 'polarization', 'command', 'field'):
        np.testing.assert_array_equal(getattr(run, name), arrays[name])
    np.testing.assert_allclose(run.time, arrays['time'], rtol=0, atol=1e-12)
    assert run.counters == {'stage_sim': {'clamped': '2'}}
    assert run.parameters == params
    half = read_run(_decimated(tmp_path, arrays))
    np.testing.assert_array_equal(half.reference, arrays['reference'][::2])


@pytest.mark.parametrize('stepped, missing', [(49, []), (20, []), (80, [(0.005, 0.008, 31)])],
                         ids=['ran its steps', 'stopped early', 'lost its tail'])
def test_steps_count_as_missing_only_where_the_stage_had_stepped(tmp_path, stepped, missing):
    # A stage with run.duration 1 s, stopped (Ctrl-C) after what its last counters say:
    # the steps it never ran are not missing; ones it ran and the bag lacks are.
    stage = ('stage_sim:\n  ros__parameters:\n    control_period: 0.0001\n'
             '    run:\n      duration: 1.0\n')
    write_run(tmp_path / 'run', run_arrays(), {'/stage_sim': stage},
              {'stage_sim': {'steps': stepped}})
    gaps = read_run(tmp_path / 'run').gaps
    assert [(round(a, 9), round(b, 9), n) for a, b, n in gaps] == missing


def _decimated(tmp_path, arrays):
    write_run(tmp_path / 'half', arrays, decimation=2)
    return tmp_path / 'half'


def test_write_run_and_read_run_refuse_unsuitable_input(tmp_path):
    arrays = run_arrays()
    del arrays['command']
    with pytest.raises(BagError, match='needs the arrays command'):
        write_run(tmp_path / 'a', arrays)
    arrays = run_arrays()
    arrays['field'] = arrays['field'][:-1]
    with pytest.raises(BagError, match='one value per step'):
        write_run(tmp_path / 'b', arrays)
    small_bag(tmp_path / 'c')
    with pytest.raises(BagError, match='needs the truth, the reference and the field command'):
        read_run(tmp_path / 'c')


def test_afm_bag_params_writes_a_params_file_and_refuses_to_overwrite(tmp_path, capsys):
    small_bag(tmp_path / 'b')
    out = tmp_path / 'run.yaml'
    assert bag_cli.main(['params', str(tmp_path / 'b'), '--output', str(out)]) == 0
    from afm_stage_sim.io.parameter_file import load_parameter_file
    assert load_parameter_file(str(out)) == {'/stage_sim': {'seed': 3}}
    assert bag_cli.main(['params', str(tmp_path / 'b'), '--output', str(out)]) == 2
    assert 'exists' in capsys.readouterr().err
    assert bag_cli.main(['info', str(tmp_path / 'missing')]) == 2
    assert 'does not exist' in capsys.readouterr().err


def test_a_namespaced_run_is_read_by_namespace_or_by_topic_names(tmp_path):
    from afm_msgs_py.bag.runs import ROLES
    arrays = run_arrays()
    write_run(tmp_path / 'ns', arrays, namespace='/x')
    by_namespace = read_run(tmp_path / 'ns', namespace='x')
    np.testing.assert_array_equal(by_namespace.reference, arrays['reference'])
    names = {role: f'/x/{spec.name}' for role, spec in ROLES.items()}
    by_names = read_run(tmp_path / 'ns', topic_names=names)
    np.testing.assert_array_equal(by_names.field, arrays['field'])
    with pytest.raises(BagError, match="unknown topic role 'pose'"):
        read_run(tmp_path / 'ns', topic_names={'pose': '/x'})
    with pytest.raises(BagError, match='has no messages on /stage/truth'):
        read_run(tmp_path / 'ns')
