"""QoS profiles as rosbag2 (version 9) writes them in ``offered_qos_profiles``.

Plain dictionaries, so the offline engine (no rclpy) and the recorder (from
``get_publishers_info_by_topic``) produce the same YAML.
"""

from __future__ import annotations

from typing import Dict, List, Mapping, Sequence

import yaml

__all__ = ['INFINITE', 'profile', 'dump_profiles']

#: rmw's "infinite" duration, as rosbag2 writes it.
INFINITE = {'sec': 9223372036, 'nsec': 854775807}


def profile(reliability: str = 'reliable', durability: str = 'volatile',
            history: str = 'keep_last', depth: int = 10,
            liveliness: str = 'automatic') -> Dict[str, object]:
    """Return one QoS profile in rosbag2's layout (policy names in lower case)."""
    return {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability, 'deadline': dict(INFINITE), 'lifespan': dict(INFINITE),
        'liveliness': liveliness, 'liveliness_lease_duration': dict(INFINITE),
        'avoid_ros_namespace_conventions': False,
    }


def dump_profiles(profiles: Sequence[Mapping[str, object]]) -> str:
    """Return the YAML text of a list of profiles (the MCAP channel metadata value)."""
    items: List[Dict[str, object]] = [dict(p) for p in profiles]
    return yaml.safe_dump(items, default_flow_style=False, sort_keys=False).strip()
