"""The per-step messages built fast are the messages the public constructors build.

``afm_msgs_py.convert`` fills rosidl's slots directly on the hot path; a peer, a bag
and a recorder must not be able to tell: equal fields, equal types, equal CDR once
deserialized, the same refusals.
"""

import array

import pytest
from rclpy.serialization import deserialize_message, serialize_message

from afm_msgs_py import convert
from afm_msgs_py.topics import TRUTH_FIELDS, message_class

NS = 3 * 1_000_000_000 + 123_456_789
TRUTH = [1e-6, -2.5e-3, 0.31, 1.2e6, 300.0]


def _public(type_name, ns, **fields):
    """Build the message the slow, checked way, as the contract describes it."""
    msg = message_class(type_name)()
    if type_name == 'rosgraph_msgs/msg/Clock':
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 1_000_000_000)
    else:
        convert.set_stamp(msg.header, ns)
    for path, value in fields.items():
        target = msg
        *parents, leaf = path.split('.')
        for part in parents:
            target = getattr(target, part)
        setattr(target, leaf, value)
    return msg


CASES = [
    ('measurement', lambda: convert.measurement(NS, 1.5e-6),
     lambda: _public('geometry_msgs/msg/PointStamped', NS, **{'header.frame_id': 'stage',
                                                              'point.x': 1.5e-6})),
    ('reference frame', lambda: convert.measurement(NS, -2e-6, frame_id='reference'),
     lambda: _public('geometry_msgs/msg/PointStamped', NS, **{'header.frame_id': 'reference',
                                                              'point.x': -2e-6})),
    ('field command', lambda: convert.field_command(NS, 2.5e5),
     lambda: _public('geometry_msgs/msg/Vector3Stamped', NS, **{'vector.x': 2.5e5})),
    ('command from an int', lambda: convert.vector_x(NS, 3),
     lambda: _public('geometry_msgs/msg/Vector3Stamped', NS, **{'vector.x': 3.0})),
    ('truth', lambda: convert.truth(NS, TRUTH),
     lambda: _public('sensor_msgs/msg/JointState', NS, name=list(TRUTH_FIELDS),
                     position=TRUTH)),
    # Outside the range the fast builders serve (before t = 0): the public path, as before.
    ('measurement before zero', lambda: convert.measurement(-1, 0.5),
     lambda: _public('geometry_msgs/msg/PointStamped', -1, **{'header.frame_id': 'stage',
                                                              'point.x': 0.5})),
    ('clock', lambda: convert.clock(NS),
     lambda: _public('rosgraph_msgs/msg/Clock', NS)),
]


@pytest.mark.parametrize('what, fast, public', CASES, ids=[c[0] for c in CASES])
def test_a_fast_message_is_the_public_constructors_message(what, fast, public):
    ours, theirs = fast(), public()
    assert type(ours) is type(theirs)
    assert ours == theirs, (ours, theirs)
    assert repr(ours) == repr(theirs)
    # Through CDR, as a peer or a recorder sees it.
    assert deserialize_message(serialize_message(ours), type(ours)) == theirs


def test_fast_messages_keep_the_generated_field_types():
    msg = convert.truth(NS, TRUTH)
    assert isinstance(msg.position, array.array) and msg.position.typecode == 'd'
    assert isinstance(msg.velocity, array.array) and len(msg.velocity) == 0
    assert isinstance(convert.measurement(NS, 1).point.x, float)
    # A later set through the public setter still works (the scanner sets point.y).
    m = convert.measurement(NS, 1.0, frame_id='cantilever')
    m.point.y = 1.0
    assert m.point.y == 1.0 and convert.read_measurement(m) == (NS, 1.0)


def test_without_the_expected_slots_the_public_constructors_build_the_same(monkeypatch):
    expected = [public() for _, _, public in CASES]
    monkeypatch.setattr(convert, '_served', lambda classes: False)
    assert [fast() for _, fast, _ in CASES] == expected


def test_a_truth_of_the_wrong_length_is_refused():
    with pytest.raises(ValueError, match='truth needs 5 values'):
        convert.truth(NS, TRUTH[:3])
