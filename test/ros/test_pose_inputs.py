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

"""The pose messages robots publish, over DDS: the base's pose and the laser on it (issue 15)."""

from __future__ import annotations

from imgp_mapping.files import maps
from imgp_mapping.geometry import se2
from nodes_common import offline_ogm, WAIT
import numpy as np
import pytest

OFFSET = [0.3, -0.15, 0.4]  # the laser on the base: x, y [m], yaw [rad]


@pytest.mark.parametrize('kind', ['PoseWithCovarianceStamped', 'Odometry'])
def test_the_base_pose_with_the_laser_offset_maps_as_the_laser_pose(start_fed, kind):
    # AMCL's amcl_pose (PoseWithCovarianceStamped) or an Odometry: the base's pose, the laser
    # mounted at laser_offset. The map must be the one the laser's own poses make.
    fed = start_fed(pose_types=[kind], laser_offset=OFFSET)
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    n = len(feeder.scans)
    feeder.good(n)
    assert counts.reach(scans_integrated=n), watcher.mapper_status
    assert watcher.wait_for(lambda: watcher.mapper_status.get('converged'), WAIT)
    grid, published = watcher.map_arrays('map')
    # the laser's poses, offline: what the PoseStamped input maps
    snap = offline_ogm(feeder.scans)
    want = maps.occupancy_values(snap.prob, snap.var >= 0.9)
    assert published.shape == want.shape
    differ = published != want
    # the same cells known; the values equal but where the offset's rounding tips round()
    assert np.array_equal(published < 0, want < 0)
    assert differ.mean() < 0.002 and np.abs(published.astype(int) - want).max() <= 1
    # had the node ignored the offset (the base's pose taken as the laser's), walls would
    # move by a third of a metre: that map differs in many cells
    bad = offline_ogm(feeder.scans, lambda s: se2.compose(s.pose, se2.inverse(tuple(OFFSET))))
    assert (maps.occupancy_values(bad.prob, bad.var >= 0.9) != published).mean() > 0.01
    # a pose in another frame than map_frame: dropped, counted, warned about once
    feeder.frame = 'odom'
    for _ in range(2):
        feeder.pose((5.0, 5.0, 0.0), 10**9)
    assert counts.reach(dropped_pose_frame=2), watcher.mapper_status
    assert fed.mapper.output().count("not the map frame 'map'") == 1
