"""rosbag2-compatible MCAP bags: write, read, repair (no rclpy needed).

A bag is a folder with ``metadata.yaml`` (rosbag2 version 9) and one ``.mcap``
file (``ros2`` profile, ``ros2msg`` schemas named ``pkg/msg/Type``, ``cdr``
messages, the offered QoS profiles per channel) -- what ``ros2 bag info``,
``ros2 bag play``, Foxglove and the ``rosbags`` library read.

Modules, one job each: :mod:`.schemas` (message definitions and hashes),
:mod:`.qos` (QoS profiles as rosbag2 writes them), :mod:`.writer` (the
front end over the ``mcap`` library's writer), :mod:`.reader` (complete and
killed bags), :mod:`.series` (a bag's contract topics as numpy arrays).
"""

from afm_msgs_py.bag.reader import BagReader, RecordedMessage
from afm_msgs_py.bag.writer import BagWriter

__all__ = ['BagReader', 'BagWriter', 'RecordedMessage']
