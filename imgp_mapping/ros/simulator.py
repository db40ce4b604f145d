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
The scan-simulator node: replays the paper's two-robot scenario, or a CARMEN log.

Publications: ``robotN/scan`` (``sensor_msgs/LaserScan``, ``frame_id`` ``robotN/laser``, 17
beams over [-pi/2, pi/2], ``range_max`` 8 m, ``+inf`` for no return) and ``robotN/pose``
(``geometry_msgs/PoseStamped`` in ``map_frame``, the same stamp as its scan, published just
before it), one scan every ``1 / rate`` seconds, once or in a ``loop``; ``ground_truth_map``
(``nav_msgs/OccupancyGrid``, 100 occupied / 0 free, reliable + transient local) at
``ground_truth_resolution``; ``~/status`` (``std_msgs/String`` JSON: scans published, total, done;
transient local).

With ``log_path`` the scans of a CARMEN log (plain or gzip) are streamed as ``robot1`` instead,
with no ground truth. The log is read as ``python3 -m imgp_mapping map-log`` reads it, so the
stream can equal map-log's training set: beam angles by ``angles`` (default ``half_open``, as
map-log), readings below ``range_min`` (default 0.05 m, as map-log) are left for the mapper to
skip, readings at the cap are ``+inf``; ``exclude`` (scan index ranges such as
``394-433,864-903``, 0-based, inclusive, in FLASER order: map-log's ``--exclude`` plus the
held-out blocks) leaves scans out and ``scan_stride`` then keeps every k-th remaining scan
(map-log's ``--scan-stride``); ``max_scans`` keeps only the first scans of what is left.
Beam thinning is the mapper's ``beam_stride`` (map-log's ``--beam-stride``: both call
:func:`imgp_mapping.geometry.observations.scan_to_beams` with it).

``time_scale`` > 0 paces a log by its own timestamps, that many times faster than real time
(10: ten times real time; timestamps that run backwards count as no gap); 0 publishes one scan
every ``1 / rate`` seconds. Stamps are the wall clock at publication, so a map's stamp (its
newest integrated scan's) tells how old its data is. With ``wait_for_subscribers`` replay
starts once every scan and pose topic has ``min_subscribers`` subscribers (then ``start_delay``
more seconds), so a mapper (and an observer) started at the same time misses nothing.

"""

from __future__ import annotations

from dataclasses import dataclass
import json
import math
import os
import sys
import time
from typing import Any, Sequence

from geometry_msgs.msg import PoseStamped
from imgp_mapping.files.logs.base import parse_ranges as parse_exclude
from imgp_mapping.options import build
from imgp_mapping.ros import convert, parameters, record
from imgp_mapping.ros.config import SIMULATOR_PARAMETERS, SimulatorConfig
from imgp_mapping.ros.spin import spin_node
from nav_msgs.msg import OccupancyGrid
import numpy as np
from numpy.typing import NDArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String

__all__ = ['ReplayScan', 'SimulatorNode', 'load_scenario', 'load_log', 'main', 'parse_exclude',
           'schedule']

LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
STREAM_QOS = QoSProfile(depth=20, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)


@dataclass(frozen=True)
class ReplayScan:
    """
    One scan to publish.

    Attributes
    ----------
    robot
        robot namespace, e.g. ``robot1``.
    pose
        laser pose ``(x [m], y [m], yaw [rad])``.
    angles, ranges
        ``(n,)`` beam angles [rad] and readings [m] (``+inf``: no return).
    range_min, range_max
        valid reading interval [m].
    index
        the scan's index in its log (-1 for the scenario).
    timestamp
        the log's timestamp of the scan [s] (NaN for the scenario).

    """

    robot: str
    pose: tuple[float, float, float]
    angles: NDArray[np.float64]
    ranges: NDArray[np.float64]
    range_min: float
    range_max: float
    index: int = -1
    timestamp: float = math.nan


def load_scenario(*, noise_std: float = 0.0, seed: int = 0,
                  resolution: float = 0.2) -> tuple[list[ReplayScan], Any, NDArray[np.int8]]:
    """
    Return the two-robot scenario's scans, its grid and the ``(H, W)`` ground truth (0/100).

    Robot ``k`` of :func:`imgp_mapping.sim.world.two_robot_scenario` is published as
    ``robot{k + 1}``.
    """
    from imgp_mapping.sim import world

    rng = np.random.default_rng(seed) if noise_std > 0 else None
    scenario = world.two_robot_scenario(noise_std=noise_std, rng=rng)
    scans = [ReplayScan(robot=f'robot{int(s.robot) + 1}', pose=_pose(s.pose), angles=s.angles,
                        ranges=s.ranges, range_min=s.range_min, range_max=s.range_max)
             for s in scenario.scans]
    grid = scenario.grid(resolution)
    truth = np.where(scenario.world.ground_truth(grid), 100, 0).astype(np.int8)
    return scans, grid, truth


def load_log(path: str, *, angles: str = 'half_open', range_min: float = 0.05,
             exclude: Sequence[tuple[int, int]] = (), scan_stride: int = 1) -> list[ReplayScan]:
    """
    Return the scans of a log as ``robot1``; readings at the range limit are no returns.

    Scans in the inclusive index ranges ``exclude`` are left out, then every
    ``scan_stride``-th of the rest is kept: the selection of map-log's training set
    (:func:`imgp_mapping.files.logs.base.select_scans`). ``angles`` is the CARMEN beam-angle
    convention; ``range_min`` raises a scan's own shortest valid reading [m].
    """
    from imgp_mapping.files.logs.base import select_scans
    from imgp_mapping.files.logs.registry import open_log

    log = open_log(path, options={'carmen': {'convention': angles}})
    chosen = select_scans(len(log), exclude=exclude, scan_stride=scan_stride)
    out = []
    for s in (log.scans[int(i)] for i in chosen):
        low = max(float(range_min), s.range_min)
        if not 0.0 <= low < s.range_max:
            msg = f'range_min must be in [0, {s.range_max!r}), got {range_min!r}'
            raise ValueError(msg)
        out.append(ReplayScan(robot='robot1', pose=_pose(s.pose), angles=s.angles,
                              ranges=s.ranges, range_min=low, range_max=float(s.range_max),
                              index=int(s.index), timestamp=float(s.stamp)))
    return out


def schedule(scans: Sequence[ReplayScan], time_scale: float) -> NDArray[np.float64]:
    """
    Return ``(n,)`` publication times of scans after the first [s], paced by their timestamps.

    A gap is the timestamp difference divided by ``time_scale``; backward steps count as 0.
    """
    t = np.array([s.timestamp for s in scans], dtype=float)
    if t.shape[0] == 0:
        return t
    gaps = np.diff(t)
    gaps = np.where(np.isfinite(gaps), np.maximum(gaps, 0.0), 0.0)
    return np.concatenate([[0.0], np.cumsum(gaps)]) / float(time_scale)


def _pose(pose: Sequence[float]) -> tuple[float, float, float]:
    return (float(pose[0]), float(pose[1]), float(pose[2]))


class SimulatorNode(Node):
    """Publish recorded or simulated scans and poses at a fixed rate."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('simulator', **kwargs)
        parameters.declare(self, SIMULATOR_PARAMETERS)
        cfg = build(SimulatorConfig, parameters.values(self, SIMULATOR_PARAMETERS))
        rate, log_path = cfg.rate, cfg.log_path
        self._time_scale, self._loop, self._frame = cfg.time_scale, cfg.loop, cfg.map_frame
        self._wait, self._start_delay = cfg.wait_for_subscribers, cfg.start_delay
        self._min_subscribers, max_scans = cfg.min_subscribers, cfg.max_scans
        exclude = parse_exclude(cfg.exclude)
        self._matched_at: float | None = None
        self._scans = (load_log(log_path, angles=cfg.log.angles, range_min=cfg.log.range_min,
                                exclude=exclude, scan_stride=cfg.log.scan_stride)
                       if log_path else [])
        truth_msg = None
        if not log_path:
            self._scans, grid, truth = load_scenario(noise_std=cfg.noise_std, seed=cfg.seed,
                                                     resolution=cfg.ground_truth_resolution)
            truth_msg = convert.grid_to_occupancy(grid, truth,
                                                  stamp_ns=self.get_clock().now().nanoseconds,
                                                  frame_id=self._frame)
        if max_scans:
            self._scans = self._scans[:max_scans]
        self._offsets = (schedule(self._scans, self._time_scale) if self._time_scale > 0
                         else None)
        self._t_start = 0.0
        self._last_index = -1
        robots = sorted({s.robot for s in self._scans})
        self._scan_pubs = {r: self.create_publisher(LaserScan, f'{r}/scan', STREAM_QOS)
                           for r in robots}
        self._pose_pubs = {r: self.create_publisher(PoseStamped, f'{r}/pose', STREAM_QOS)
                           for r in robots}
        self._recorder: record.BagRecorder | None = None
        if cfg.record_bag:
            if os.path.exists(cfg.record_bag):
                msg = f'record_bag {cfg.record_bag!r} exists; name a new folder'
                raise ValueError(msg)
            self._recorder = record.BagRecorder(os.path.expanduser(cfg.record_bag))
        self._truth_pub = self.create_publisher(OccupancyGrid, 'ground_truth_map', LATCHED_QOS)
        self._status_pub = self.create_publisher(String, '~/status', LATCHED_QOS)
        if truth_msg is not None:
            self._truth_pub.publish(truth_msg)
        self._next = 0
        self._published = 0
        self._started = not self._wait
        self._done = False
        self.create_timer(0.01 if self._offsets is not None else 1.0 / rate, self._tick)
        self._publish_status()
        pace = (f'{self._time_scale}x real time' if self._offsets is not None
                else f'{rate} Hz')
        self.get_logger().info(
            f'replaying {len(self._scans)} scans of {robots} at {pace}'
            + (' in a loop' if self._loop else '')
            + (' once every topic has a subscriber' if self._wait else ''))

    def _tick(self) -> None:
        if self._done or not self._scans:
            return
        if not self._started:
            pubs = [*self._scan_pubs.values(), *self._pose_pubs.values()]
            if any(p.get_subscription_count() < self._min_subscribers for p in pubs):
                self._matched_at = None
                return
            # Matching is seen here before the subscriber's side has finished discovery.
            now = time.monotonic()
            if self._matched_at is None:
                self._matched_at = now
            if now - self._matched_at < self._start_delay:
                return
            self._started = True
            self.get_logger().info('subscribers matched, replay starts')
        if self._offsets is None:
            self._publish_next()
            return
        if self._next == 0 and self._published % len(self._scans) == 0:
            self._t_start = time.monotonic()
        elapsed = time.monotonic() - self._t_start
        while not self._done and self._offsets[self._next] <= elapsed:
            self._publish_next()
            if self._next == 0:
                break  # a loop starts again at the next tick

    def _publish_next(self) -> None:
        scan = self._scans[self._next]
        stamp = self.get_clock().now().nanoseconds
        pose = convert.xyyaw_to_pose(scan.pose, stamp_ns=stamp, frame_id=self._frame)
        laser = convert.arrays_to_laserscan(
            scan.angles, scan.ranges, range_min=scan.range_min, range_max=scan.range_max,
            stamp_ns=stamp, frame_id=f'{scan.robot}/laser')
        for pub, msg in ((self._pose_pubs[scan.robot], pose),
                         (self._scan_pubs[scan.robot], laser)):
            pub.publish(msg)
            if self._recorder is not None:
                self._recorder.write(pub.topic_name, msg, stamp)
        self._published += 1
        self._last_index = scan.index
        self._next += 1
        if self._next == len(self._scans):
            self._next = 0
            if not self._loop:
                self._done = True
                self.get_logger().info(f'all {len(self._scans)} scans published')
        self._publish_status()

    def close(self) -> None:
        """Finish the bag of ``record_bag`` (at shutdown)."""
        if self._recorder is not None:
            self._recorder.close()
            self.get_logger().info(f'wrote {self._recorder.written} messages to '
                                   f'{self._recorder.path}')

    def _publish_status(self) -> None:
        status = {'published': self._published, 'total_scans': len(self._scans),
                  'done': self._done, 'started': self._started,
                  'loop': self._loop, 'last_index': self._last_index,
                  'time_scale': self._time_scale}
        self._status_pub.publish(String(data=json.dumps(status, sort_keys=True)))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator node until Ctrl-C; ROS arguments (``--ros-args ...``) pass through."""
    return spin_node(SimulatorNode, name='simulator', argv=argv,
                     config_errors=(ValueError, OSError), error_prefix='')


if __name__ == '__main__':
    sys.exit(main())
