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

"""map-log --mcap: the scans and the map of every iteration, for Foxglove (issue 15 point 5)."""

from __future__ import annotations

import json
from pathlib import Path

from experiments.test_maplog import _simulated_log
from imgp_mapping.experiments.maplog import main
from imgp_mapping.files import maps
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

FLAGS = ['--resolution', '0.25', '--iterations', '5', '--burn-in', '1', '--quiet']


def _read(path: Path) -> tuple[dict[str, tuple[str, int]], list]:
    """Return the file's channels (type, count) and its map messages, in order."""
    with AnyReader([path]) as reader:
        channels = {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}
        grids = [reader.deserialize(data, conn.msgtype) for conn, _, data in
                 reader.messages([c for c in reader.connections if c.topic == '/map'])]
    return channels, grids


@pytest.mark.parametrize('engine', ['batch', 'session'])
def test_map_log_records_its_scans_and_every_map_to_an_mcap_file(tmp_path: Path,
                                                                 engine: str) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=30, n_beams=30)
    out, mcap = tmp_path / 'out', tmp_path / 'run.mcap'
    assert main([str(log), '--out', str(out), '--mcap', str(mcap), '--engine', engine,
                 *FLAGS]) == 0
    channels, grids = _read(mcap)
    assert channels['/scan'] == ('sensor_msgs/msg/LaserScan', 30)
    assert channels['/pose'] == ('geometry_msgs/msg/PoseStamped', 30)
    assert channels['/map'][0] == channels['/map_variance'][0] == 'nav_msgs/msg/OccupancyGrid'
    report = json.loads((out / 'report.json').read_text())
    # a map per iteration with a median (after the burn-in) or per step of the session
    want = report['iterations'] - 1 if engine == 'batch' else report['steps']
    assert channels['/map'][1] == channels['/map_variance'][1] == want > 1
    # the geometry and the last values are the written map's
    arrays = np.load(out / 'map.npz')
    last = grids[-1]
    h, w = arrays['probability'].shape
    assert (last.info.width, last.info.height) == (w, h)
    assert last.info.resolution == pytest.approx(0.25)
    np.testing.assert_allclose([last.info.origin.position.x, last.info.origin.position.y],
                               arrays['origin'])
    values = np.asarray(last.data).reshape(h, w)
    prob = arrays['probability']
    known = values >= 0
    np.testing.assert_array_equal(values[known],
                                  maps.occupancy_values(prob)[known])
    assert known.mean() > 0.3
    assert main([str(log), '--out', str(tmp_path / 'again'), '--mcap', str(mcap),
                 *FLAGS]) == 2  # never over a file that exists
