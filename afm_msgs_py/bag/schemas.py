"""Message definitions (``ros2msg`` text) and type hashes (RIHS01) of ROS 2 Jazzy types.

The text is what rosbag2 stores as an MCAP schema: the type's ``.msg`` followed
by each dependency after a line of 80 ``=`` and ``MSG: pkg/Type``.  It comes
from the ``rosbags`` library's Jazzy type store, not from a table of ours.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Tuple

from afm_msgs_py.errors import BagError

__all__ = ['typestore', 'definition', 'check_type_name']


@lru_cache(maxsize=1)
def typestore() -> Any:
    """Return the ``rosbags`` type store of ROS 2 Jazzy (built once)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def check_type_name(name: str) -> str:
    """Return ``name`` if it reads ``pkg/msg/Type``; raise :class:`BagError` otherwise."""
    parts = name.split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise BagError(f'message type {name!r} is not of the form pkg/msg/Type '
                       '(e.g. geometry_msgs/msg/PointStamped)')
    return name


@lru_cache(maxsize=None)
def definition(type_name: str) -> Tuple[str, str]:
    """Return ``(ros2msg text, RIHS01 hash)`` of a message type.

    Examples
    --------
    >>> text, rihs = definition('geometry_msgs/msg/PointStamped')
    >>> text.splitlines()[0], rihs[:7]
    ('std_msgs/Header header', 'RIHS01_')
    """
    check_type_name(type_name)
    store = typestore()
    if type_name not in store.types:
        raise BagError(f'message type {type_name} is unknown to the ROS 2 Jazzy type store; '
                       'only standard (common_interfaces, rcl_interfaces, ...) types are recorded')
    text, _ = store.generate_msgdef(type_name, ros_version=2)
    return text, store.hash_rihs01(type_name)
