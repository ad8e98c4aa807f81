"""The bag folder's ``metadata.yaml`` in rosbag2's version-9 layout.

Written when the bag opens and again at every flush (atomically: a temporary
file renamed over the old one), so a recorder killed with SIGKILL leaves a
folder that still describes what its ``.mcap`` holds up to the last flush.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import yaml

# libyaml's emitter and parser when PyYAML has them: the pure-Python dumper
# made each refresh slow with a run's parameters in custom_data (docs/benchmarks.md).
_DUMPER = getattr(yaml, 'CSafeDumper', yaml.SafeDumper)
_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)

__all__ = ['VERSION', 'TopicRecord', 'bag_information', 'write_metadata', 'read_metadata',
           'load_metadata']

#: rosbag2 metadata version written (Jazzy's).
VERSION = 9


class TopicRecord:
    """One topic's metadata and running message count."""

    __slots__ = ('name', 'type', 'qos_yaml', 'type_hash', 'count', 'qos_profiles')

    def __init__(self, name: str, type_name: str, qos_yaml: str, type_hash: str) -> None:
        self.name, self.type, self.qos_yaml, self.type_hash = name, type_name, qos_yaml, type_hash
        self.count = 0
        # Parsed once: metadata.yaml is rewritten at every flush.
        self.qos_profiles = yaml.load(qos_yaml, Loader=_LOADER) if qos_yaml else []


def bag_information(file_name: str, topics: Sequence[TopicRecord], start_ns: int, end_ns: int,
                    custom_data: Optional[Mapping[str, str]] = None,
                    compression: str = '') -> Dict[str, object]:
    """Return the ``rosbag2_bagfile_information`` mapping."""
    count = sum(t.count for t in topics)
    duration = max(0, end_ns - start_ns) if count else 0
    start = start_ns if count else 0
    entries: List[Dict[str, object]] = [{
        'topic_metadata': {
            'name': t.name, 'type': t.type, 'serialization_format': 'cdr',
            'offered_qos_profiles': t.qos_profiles,
            'type_description_hash': t.type_hash,
        },
        'message_count': t.count,
    } for t in topics]
    return {
        'version': VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': entries,
        # Compression is per MCAP chunk (storage level), not rosbag2 file/message mode.
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': dict(custom_data or {}),
        'ros_distro': 'jazzy',
    }


def write_metadata(folder: Path, information: Mapping[str, object]) -> None:
    """Write ``folder/metadata.yaml`` atomically."""
    tmp = folder / '.metadata.yaml.tmp'
    with open(tmp, 'w', encoding='utf-8') as f:
        yaml.dump({'rosbag2_bagfile_information': dict(information)}, f, Dumper=_DUMPER,
                  default_flow_style=False, sort_keys=False)
    os.replace(tmp, folder / 'metadata.yaml')


def read_metadata(folder: Path) -> Optional[Dict[str, object]]:
    """Return the ``rosbag2_bagfile_information`` mapping, or ``None`` without a usable one."""
    return load_metadata(folder)[0]


#: What a rosbag2 reader needs of ``rosbag2_bagfile_information`` to open the folder.
_REQUIRED = ('version', 'storage_identifier', 'relative_file_paths', 'message_count',
             'topics_with_message_count')


def load_metadata(folder: Path) -> Tuple[Optional[Dict[str, object]], Optional[str]]:
    """Return ``(information, problem)`` of ``folder/metadata.yaml``.

    ``problem`` is ``None`` for a file rosbag2 can use, else one line saying why it
    cannot (missing, empty, not YAML, not the rosbag2 layout); ``information`` is the
    mapping whenever it parsed as one.
    """
    info, problem = _load(folder / 'metadata.yaml')
    return info, problem and f'{problem}: rosbag2 readers cannot open the folder'


def _load(path: Path) -> Tuple[Optional[Dict[str, object]], Optional[str]]:
    if not path.exists():
        return None, 'metadata.yaml is missing'
    try:
        text = path.read_text(encoding='utf-8')
    except UnicodeDecodeError:
        return None, 'metadata.yaml is not UTF-8 text'
    except OSError as err:
        return None, f'metadata.yaml cannot be read ({err.strerror})'
    try:
        data = yaml.load(text, Loader=_LOADER)
    except yaml.YAMLError as err:
        what = str(err).splitlines()[0] if str(err) else type(err).__name__
        return None, f'metadata.yaml does not parse as YAML ({what})'
    if data is None:
        return None, 'metadata.yaml is empty'
    info = data.get('rosbag2_bagfile_information') if isinstance(data, dict) else None
    if not isinstance(info, dict):
        return None, 'metadata.yaml holds no rosbag2_bagfile_information mapping'
    missing = [key for key in _REQUIRED if key not in info]
    if missing:
        return dict(info), f'metadata.yaml lacks {", ".join(missing)}'
    return dict(info), None
