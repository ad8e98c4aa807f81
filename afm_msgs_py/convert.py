"""Build and read the contract's messages; time as integer nanoseconds.

Stamps are integer nanoseconds ``k * period_ns`` so that matching a command to
its step is exact (no float round trip).  Readers raise
:class:`afm_msgs_py.errors.MessageError` for content that breaks the contract.
"""

from __future__ import annotations

import array
import functools
import math
from typing import Any, Dict, Mapping, Sequence, Tuple

from afm_msgs_py.errors import MessageError
from afm_msgs_py.topics import TRUTH_FIELDS, message_class

__all__ = ['stamp_ns', 'set_stamp', 'run_mark', 'read_run_mark',
           'field_command', 'read_field_command', 'vector_x',
           'read_vector_x', 'measurement',
           'read_measurement', 'truth', 'read_truth', 'clock', 'diagnostics', 'image',
           'read_image']


@functools.lru_cache(maxsize=None)
def _message(package: str, name: str) -> Any:
    # Imported once, not on every message: a per-call ``from ... import`` cost a
    # composed scan 5% of its time (docs/benchmarks.md, choices in the code).
    return message_class(f'{package}/msg/{name}')


_NS = 1_000_000_000
#: Stamps the fast builders take: what ``builtin_interfaces/Time`` holds (int32 s).
_MAX_NS = (2 ** 31) * _NS


@functools.lru_cache(maxsize=None)
def _direct(package: str, name: str) -> Any:
    """Return the class of ``package/name`` if its fields can be set directly, else ``None``.

    Why: a generated message's constructor and setters check every field in Python,
    and built nested (``Header``, ``Time``, ``Point``) that costs 4-6 us a message, about
    a fifth of a composed scan's step (docs/benchmarks.md, choices in the code).  The
    per-step builders below fill the slots rosidl generates (``_<field>`` and
    ``_check_fields``) with values already of the checked types.  Used only when the
    class has exactly those slots; otherwise (another rosidl) the public constructor.
    """
    cls = _message(package, name)
    fields = {'_' + f for f in cls.get_fields_and_field_types()}
    slots = set(getattr(cls, '__slots__', ()))
    return cls if slots == fields | {'_check_fields'} else None


def _bare(package: str, name: str) -> Any:
    """Return an empty message of ``package/name`` whose slots the caller fills."""
    cls = _direct(package, name)
    msg = cls.__new__(cls)
    msg._check_fields = False
    return msg


def _time(ns: int) -> Any:
    t = _bare('builtin_interfaces', 'Time')
    t._sec, t._nanosec = divmod(ns, _NS)
    return t


def _header(ns: int, frame_id: str) -> Any:
    h = _bare('std_msgs', 'Header')
    h._stamp = _time(ns)
    h._frame_id = frame_id
    return h


def _fast(ns: int, *classes: Tuple[str, str]) -> bool:
    """Return whether the direct builders serve a message of ``classes`` stamped ``ns``."""
    return 0 <= ns < _MAX_NS and _served(classes)


@functools.lru_cache(maxsize=None)
def _served(classes: Tuple[Tuple[str, str], ...]) -> bool:
    return all(_direct(p, n) is not None for p, n in
               (('builtin_interfaces', 'Time'), ('std_msgs', 'Header'), *classes))


def _xyz(package: str, name: str, x: float) -> Any:
    v = _bare(package, name)
    v._x, v._y, v._z = x, 0.0, 0.0
    return v


def stamp_ns(header) -> int:
    """Return ``header.stamp`` as integer nanoseconds."""
    return int(header.stamp.sec) * _NS + int(header.stamp.nanosec)


def set_stamp(header, ns: int) -> None:
    """Set ``header.stamp`` from integer nanoseconds (>= 0)."""
    header.stamp.sec, header.stamp.nanosec = divmod(int(ns), _NS)


def run_mark(ns: int, why: str):
    """Return a ``stage/run_end`` or ``stage/run_until`` message: a run's last step at ``ns``."""
    msg = _message('std_msgs', 'Header')(frame_id=why)
    set_stamp(msg, ns)
    return msg


def read_run_mark(msg) -> Tuple[int, str]:
    """Return ``(stamp_ns of the run's last step, frame_id: why, or who asks)``."""
    return stamp_ns(msg), str(msg.frame_id)


def field_command(ns: int, field: float):
    """Return a ``Vector3Stamped`` field command (V/m) for step time ``ns``."""
    ns = int(ns)
    if _fast(ns, ('geometry_msgs', 'Vector3Stamped'), ('geometry_msgs', 'Vector3')):
        msg = _bare('geometry_msgs', 'Vector3Stamped')
        msg._header = _header(ns, '')
        msg._vector = _xyz('geometry_msgs', 'Vector3', float(field))
        return msg
    msg = _message('geometry_msgs', 'Vector3Stamped')()
    set_stamp(msg.header, ns)
    msg.vector.x = float(field)
    return msg


def read_field_command(msg) -> Tuple[int, float]:
    """Return ``(stamp_ns, field)``; raise for non-finite or nonzero reserved axes."""
    e = msg.vector.x
    if not math.isfinite(e):
        raise MessageError(f'field command vector.x is {e}; expected a finite field in V/m')
    if msg.vector.y != 0.0 or msg.vector.z != 0.0:
        raise MessageError('field command vector.y and vector.z are reserved and must be 0, '
                           f'got ({msg.vector.y}, {msg.vector.z})')
    return stamp_ns(msg.header), e


def vector_x(ns: int, value: float):
    """Return a ``Vector3Stamped`` carrying ``value`` in ``vector.x`` (the command topics)."""
    return field_command(ns, value)


def read_vector_x(msg, what: str = 'command') -> Tuple[int, float]:
    """Return ``(stamp_ns, vector.x)``; raise for non-finite or nonzero reserved axes."""
    v = msg.vector.x
    if not math.isfinite(v):
        raise MessageError(f'{what} vector.x is {v}; expected a finite number')
    if msg.vector.y != 0.0 or msg.vector.z != 0.0:
        raise MessageError(f'{what} vector.y and vector.z are reserved and must be 0')
    return stamp_ns(msg.header), v


def measurement(ns: int, displacement: float, frame_id: str = 'stage'):
    """Return a ``PointStamped`` measured displacement (m)."""
    ns = int(ns)
    if _fast(ns, ('geometry_msgs', 'PointStamped'), ('geometry_msgs', 'Point')):
        msg = _bare('geometry_msgs', 'PointStamped')
        msg._header = _header(ns, str(frame_id))
        msg._point = _xyz('geometry_msgs', 'Point', float(displacement))
        return msg
    msg = _message('geometry_msgs', 'PointStamped')()
    set_stamp(msg.header, ns)
    msg.header.frame_id = frame_id
    msg.point.x = float(displacement)
    return msg


def read_measurement(msg, what: str = 'measurement') -> Tuple[int, float]:
    """Return ``(stamp_ns, point.x)`` of a displacement (measurement or reference, m)."""
    y = msg.point.x
    if not math.isfinite(y):
        raise MessageError(f'{what} point.x is {y}; expected a finite displacement in m')
    return stamp_ns(msg.header), y


def truth(ns: int, values: Sequence[float]):
    """Return a ``JointState`` with ``TRUTH_FIELDS`` and their values."""
    if len(values) != len(TRUTH_FIELDS):
        raise MessageError(f'truth needs {len(TRUTH_FIELDS)} values ({", ".join(TRUTH_FIELDS)}),'
                           f' got {len(values)}')
    ns = int(ns)
    if _fast(ns, ('sensor_msgs', 'JointState')):
        msg = _bare('sensor_msgs', 'JointState')
        msg._header = _header(ns, '')
        msg._name = list(TRUTH_FIELDS)
        # array('d'): what the generated setters store for float64[] fields.
        msg._position = array.array('d', [float(v) for v in values])
        msg._velocity = array.array('d')
        msg._effort = array.array('d')
        return msg
    msg = _message('sensor_msgs', 'JointState')()
    set_stamp(msg.header, ns)
    msg.name = list(TRUTH_FIELDS)
    msg.position = [float(v) for v in values]
    return msg


def read_truth(msg) -> Tuple[int, Dict[str, float]]:
    """Return ``(stamp_ns, {name: value})``."""
    if list(msg.name) != list(TRUTH_FIELDS) or len(msg.position) != len(TRUTH_FIELDS):
        raise MessageError(f'truth message must name {list(TRUTH_FIELDS)}, got {list(msg.name)}')
    return stamp_ns(msg.header), dict(zip(msg.name, msg.position))


def clock(ns: int):
    """Return a ``rosgraph_msgs/Clock`` at ``ns``."""
    ns = int(ns)
    if _fast(ns, ('rosgraph_msgs', 'Clock')):
        msg = _bare('rosgraph_msgs', 'Clock')
        msg._clock = _time(ns)
        return msg
    msg = _message('rosgraph_msgs', 'Clock')()
    msg.clock.sec, msg.clock.nanosec = divmod(int(ns), _NS)
    return msg


def diagnostics(ns: int, name: str, hardware_id: str, level: int, message: str,
                values: Mapping[str, object], node: str = ''):
    """Return a ``DiagnosticArray`` with one status of ``values`` as key-value pairs.

    ``node``, the publishing node's fully qualified name (``/x/stage_sim``), is the
    first key: under namespaces, two nodes of one name are told apart by it.
    """
    if node:
        values = {'node': node, **values}
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    arr = DiagnosticArray()
    arr.header.stamp.sec, arr.header.stamp.nanosec = divmod(int(ns), _NS)
    status = DiagnosticStatus()
    status.level = bytes([level])
    status.name = name
    status.hardware_id = hardware_id
    status.message = message
    status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    arr.status = [status]
    return arr


def image(ns: int, values, frame_id: str = 'scan'):
    """Return a ``sensor_msgs/Image`` of a 2-D float array (m): ``32FC1``, little endian."""
    import numpy as np
    from sensor_msgs.msg import Image
    data = np.ascontiguousarray(values, dtype='<f4')
    if data.ndim != 2:
        raise MessageError(f'an image is 2-D, got shape {data.shape}')
    msg = Image()
    set_stamp(msg.header, ns)
    msg.header.frame_id = frame_id
    msg.height, msg.width = data.shape
    msg.encoding = '32FC1'
    msg.is_bigendian = 0
    msg.step = 4 * data.shape[1]
    msg.data = data.tobytes()
    return msg


def read_image(msg):
    """Return ``(stamp ns, float32 array)`` of a ``32FC1`` image; refuse any other."""
    import numpy as np
    if msg.encoding != '32FC1' or msg.step != 4 * msg.width:
        raise MessageError(f'expected a packed 32FC1 image, got {msg.encoding!r} with step '
                           f'{msg.step} for width {msg.width}')
    dtype = '>f4' if msg.is_bigendian else '<f4'
    values = np.frombuffer(bytes(msg.data), dtype=dtype).reshape(msg.height, msg.width)
    return stamp_ns(msg.header), values
