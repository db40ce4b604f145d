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

"""The mapper's Foxglove live view, read by a WebSocket client as Foxglove reads it (issue 15)."""

from __future__ import annotations

import json
import socket
import struct
import time

from imgp_mapping.files.logs.rosbag import typestore
from nodes_common import WAIT
import numpy as np
import pytest
from websockets.sync.client import connect

pytestmark = pytest.mark.ros


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def test_a_foxglove_client_reads_the_maps_poses_scans_and_status(start_fed):
    port = _free_port()
    fed = start_fed(foxglove_port=port)
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    feeder.good(3)
    assert counts.reach(scans_integrated=3), watcher.mapper_status
    assert watcher.wait_for(lambda: watcher.mapper_status.get('converged'), WAIT)
    _, published = watcher.map_arrays('map')
    # the Foxglove WebSocket protocol: serverInfo, the channels advertised, a subscription,
    # then binary messages (opcode 1, subscription id, log time, the CDR payload)
    # the subprotocol of this SDK's server; Foxglove offers it and the older one
    with connect(f'ws://127.0.0.1:{port}',
                 subprotocols=['foxglove.sdk.v1', 'foxglove.websocket.v1'],
                 open_timeout=WAIT) as ws:
        assert ws.subprotocol == 'foxglove.sdk.v1'
        channels: dict[str, dict] = {}
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline and not {'/map', '/map_variance'} <= set(channels):
            text = ws.recv(timeout=WAIT)
            if isinstance(text, str):
                op = json.loads(text)
                if op['op'] == 'advertise':
                    channels.update({c['topic']: c for c in op['channels']})
        assert {'/map', '/map_variance', '/mapper/status', '/robot1/scan',
                '/robot1/pose'} <= set(channels), sorted(channels)
        grid = channels['/map']
        assert (grid['schemaName'], grid['encoding'], grid['schemaEncoding']) == (
            'nav_msgs/msg/OccupancyGrid', 'cdr', 'ros2msg')
        assert channels['/robot1/scan']['schemaName'] == 'sensor_msgs/msg/LaserScan'
        ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': 7, 'channelId': grid['id']}]}))
        feeder.good(1)  # a new map, sent to the subscriber as to the ROS topic
        assert counts.reach(scans_integrated=4), watcher.mapper_status
        assert watcher.wait_for(lambda: watcher.mapper_status.get('converged')
                                and watcher.mapper_status.get('scans_integrated') == 4, WAIT)
        assert watcher.wait_for(lambda: not np.array_equal(watcher.map_arrays('map')[1],
                                                           published), WAIT)
        _, final = watcher.map_arrays('map')
        received = []
        try:
            while True:
                data = ws.recv(timeout=3.0)
                if isinstance(data, bytes) and data[0] == 1:
                    received.append(data)
        except TimeoutError:
            pass
    assert received, 'no map reached the subscriber'
    data = received[-1]
    sub, _ = struct.unpack_from('<IQ', data, 1)
    assert sub == 7
    msg = typestore().deserialize_cdr(data[13:], 'nav_msgs/msg/OccupancyGrid')
    assert msg.header.frame_id == 'map'
    values = np.asarray(msg.data).reshape(msg.info.height, msg.info.width)
    # the last map the client got is the last one published on the ROS topic
    np.testing.assert_array_equal(values, final)
