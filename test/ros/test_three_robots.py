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
Three robots with 360-degree lasers in three rooms feed one OM_IMGP mapper (issue 14).

At sensor rate, then after a pause in one burst.
"""

import time

from imgp_mapping.options.generate import load_profile
from imgp_mapping.sim import world
from nodes_common import Feeder, stamp_of, WAIT
import numpy as np

ROOMS = (0.0, 10.0, 20.0)  # x of each room's left wall; the rooms are 6 m x 5 m
ANGLES = np.linspace(-np.pi, np.pi, 90, endpoint=False)  # a 360-degree laser, 90 beams
RATE = 5.0  # scans a second per robot
SECONDS = 10.0
PAUSE = 3.0  # s without scans before the burst
BURST = 15  # scans each robot sends at once after the pause

# OM_IMGP with the real_laser profile (split steps and halves, admission, bounded local
# steps), at 0.2 m cells and a 0.6 m length-scale for the simulated rooms, every beam kept
IMGP_PARAMS = {
    **load_profile('real_laser'),
    'backend': 'imgp', 'robots': ['robot1', 'robot2', 'robot3'], 'iteration_period': 0.0,
    'pose_wait': 600.0, 'max_beams': 1000, 'bounds': [-0.6, -0.6, 26.6, 5.6],
    'resolution': 0.2, 'max_length_scale': 0.6, 'admission_cell': 0.2, 'beam_stride': 1,
    'publish_period': 0.5,
}


def rooms() -> world.World:
    """Return three closed rooms side by side, 4 m apart, each with a box inside."""
    boxes = []
    for x0 in ROOMS:
        boxes += [world.wall(x0, 0.0, x0 + 6.0, 0.0), world.wall(x0, 5.0, x0 + 6.0, 5.0),
                  world.wall(x0, 0.0, x0, 5.0), world.wall(x0 + 6.0, 0.0, x0 + 6.0, 5.0),
                  world.Box(x0 + 4.0, 3.0, x0 + 4.6, 3.6)]
    return world.World(tuple(boxes))


def test_three_robots_streaming_at_once_are_all_in_the_map_within_seconds(start_fed):
    # Each robot drives across its own room at 5 scans a second for 10 s, the three
    # interleaved (1,350 beams a second in all); after its last scan, the map holding every
    # robot's last scan comes within a few seconds, and each room's walls are in it.
    fed = start_fed(**IMGP_PARAMS)
    watcher = fed.watcher
    feeders = [fed.feeder]
    for k in (2, 3):
        feeder = Feeder(watcher, scan_topic=f'robot{k}/scan', pose_topic=f'robot{k}/pose')
        feeder.connect()
        feeders.append(feeder)
    counts = type(fed.counts)(watcher)
    w = rooms()
    n = int(SECONDS * RATE)
    t0 = time.monotonic()
    last = 0
    for i in range(n):
        for k, (feeder, x0) in enumerate(zip(feeders, ROOMS)):
            pose = (x0 + 1.0 + 4.0 * i / n, 1.2 + 0.8 * k, 0.3 * i)
            scan = world.simulate_scan(w, pose, ANGLES, range_max=8.0)
            last = feeder.send(pose, scan.angles, scan.ranges, range_max=8.0)
        time.sleep(max(0.0, t0 + (i + 1) / RATE - time.monotonic()))
    sent = time.monotonic()
    # every scan integrated (the three robots' topics may deliver out of order) and a map
    # published that holds the last one
    assert watcher.wait_for(lambda: counts('scans_integrated') == 3 * n
                            and stamp_of(watcher) >= last, WAIT), watcher.mapper_status
    lag = time.monotonic() - sent
    status = watcher.mapper_status
    # keeping up: not minutes of backlog (on a machine as slow as CI's, a few seconds)
    assert lag < 20.0, (lag, status)
    assert_rooms_mapped(watcher)
    dropped = {k: v for k, v in status.items() if k.startswith('dropped')}  # the probes'
    # A pause (the mapper mixes on its own), then a burst: each robot sends the scans it
    # queued, back across its room, all at once (a reconnecting link, a bag played fast)
    time.sleep(PAUSE)
    for i in range(BURST):
        for k, (feeder, x0) in enumerate(zip(feeders, ROOMS)):
            pose = (x0 + 5.0 - 4.0 * i / BURST, 3.6 - 0.8 * k, -0.3 * i)
            scan = world.simulate_scan(w, pose, ANGLES, range_max=8.0)
            last = feeder.send(pose, scan.angles, scan.ranges, range_max=8.0)
    burst = time.monotonic()
    assert watcher.wait_for(lambda: counts('scans_integrated') == 3 * (n + BURST)
                            and stamp_of(watcher) >= last, WAIT), watcher.mapper_status
    burst_lag = time.monotonic() - burst
    # not one scan of the burst dropped
    assert {k: v for k, v in watcher.mapper_status.items() if k.startswith('dropped')} \
        == dropped
    assert_rooms_mapped(watcher)  # what was mapped before the burst is still there
    status = watcher.mapper_status
    print(f'three robots: last scan in the map {lag:.2f} s after it was sent; after a '
          f'{PAUSE:.0f} s pause and a burst of {3 * BURST} scans, {burst_lag:.2f} s; '
          f"{status.get('beams_offered')} beams offered, {status.get('beams_admitted')} "
          f"admitted, {status.get('experts')} experts")


def assert_rooms_mapped(watcher) -> None:
    """Check that each room's bottom wall reads occupied and its middle free in the map."""
    grid, values = watcher.map_arrays('map')
    xy = grid.cell_centers()
    occupied = values.ravel() >= 65
    for x0 in ROOMS:
        # each room's bottom wall, seen by its robot only, reads occupied in the map
        on_wall = (np.abs(xy[:, 1]) < 0.15) & (xy[:, 0] > x0 + 1.0) & (xy[:, 0] < x0 + 5.0)
        assert occupied[on_wall].mean() > 0.5, (x0, occupied[on_wall].mean())
        inside = ((xy[:, 1] > 1.0) & (xy[:, 1] < 2.5) & (xy[:, 0] > x0 + 1.0)
                  & (xy[:, 0] < x0 + 3.5))
        assert occupied[inside].mean() < 0.1, (x0, occupied[inside].mean())
