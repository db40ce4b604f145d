# Copyright 2026 The imgp_mapping Authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
What a node publishes, written to a rosbag2 bag as it goes (``record_bag``, issue 15 point 4).

The messages are serialised by rclpy (``rclpy.serialization``, the CDR that DDS carries) and
written with ``rosbags``' writer in MCAP storage, so the bag opens in ``ros2 bag``, Foxglove
and ``map-bag`` without a ROS install. The bag is finished (its ``metadata.yaml`` written) when
the node closes it; a node killed before has a bag whose ``.mcap`` file still reads up to the
last chunk written.
"""

from __future__ import annotations

import os
import pathlib
import threading
from typing import Any

from rclpy.serialization import serialize_message

__all__ = ['BagRecorder', 'message_type']


def message_type(msg: Any) -> str:
    """Return the ROS type name of an rclpy message, e.g. ``'sensor_msgs/msg/LaserScan'``."""
    package = type(msg).__module__.split('.')[0]
    return f'{package}/msg/{type(msg).__name__}'


class BagRecorder:
    """A bag that messages are written to, topic by topic, from any thread."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import get_typestore, Stores

        self.path = pathlib.Path(path)
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._writer: Any = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.written = 0

    def write(self, topic: str, msg: Any, stamp_ns: int) -> None:
        """Write ``msg`` on ``topic`` (its resolved name) at ``stamp_ns``."""
        data = serialize_message(msg)
        with self._lock:
            if self._writer is None:
                return
            conn = self._connections.get(topic)
            if conn is None:
                conn = self._writer.add_connection(topic, message_type(msg),
                                                   typestore=self._typestore)
                self._connections[topic] = conn
            self._writer.write(conn, int(stamp_ns), data)
            self.written += 1

    def close(self) -> None:
        """Finish the bag (idempotent)."""
        with self._lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None
