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
with no ground truth; ``max_scans`` keeps only the first scans. With ``wait_for_subscribers``
replay starts once every scan and pose topic has a subscriber (then ``start_delay`` more
seconds), so a mapper started at the same time misses nothing.

"""

from __future__ import annotations

from dataclasses import dataclass
import json
import sys
import time
from typing import Any, Sequence

from geometry_msgs.msg import PoseStamped
from imgp_mapping.nodes import convert
from nav_msgs.msg import OccupancyGrid
import numpy as np
from numpy.typing import NDArray
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String

__all__ = ['ReplayScan', 'SimulatorNode', 'load_scenario', 'load_log', 'main']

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

    """

    robot: str
    pose: tuple[float, float, float]
    angles: NDArray[np.float64]
    ranges: NDArray[np.float64]
    range_min: float
    range_max: float


def load_scenario(*, noise_std: float = 0.0, seed: int = 0,
                  resolution: float = 0.2) -> tuple[list[ReplayScan], Any, NDArray[np.int8]]:
    """
    Return the two-robot scenario's scans, its grid and the ``(H, W)`` ground truth (0/100).

    Robot ``k`` of :func:`imgp_mapping.world.two_robot_scenario` is published as
    ``robot{k + 1}``.
    """
    from imgp_mapping import world

    rng = np.random.default_rng(seed) if noise_std > 0 else None
    scenario = world.two_robot_scenario(noise_std=noise_std, rng=rng)
    scans = [ReplayScan(robot=f'robot{int(s.robot) + 1}', pose=_pose(s.pose), angles=s.angles,
                        ranges=s.ranges, range_min=s.range_min, range_max=s.range_max)
             for s in scenario.scans]
    grid = scenario.grid(resolution)
    truth = np.where(scenario.world.ground_truth(grid), 100, 0).astype(np.int8)
    return scans, grid, truth


def load_log(path: str) -> list[ReplayScan]:
    """Return the scans of a CARMEN log as ``robot1``; capped readings are no returns."""
    from imgp_mapping.carmen import read_carmen

    log = read_carmen(path)
    range_max = float(log.cap) if log.cap is not None else max(float(log.max_return), 1.0)
    return [ReplayScan(robot='robot1', pose=_pose(s.pose), angles=s.angles, ranges=s.ranges,
                       range_min=0.0, range_max=range_max) for s in log.scans]


def _pose(pose: Sequence[float]) -> tuple[float, float, float]:
    return (float(pose[0]), float(pose[1]), float(pose[2]))


class SimulatorNode(Node):
    """Publish recorded or simulated scans and poses at a fixed rate."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('simulator', **kwargs)
        d = self._declare
        rate = d('rate', 10.0, 'scans published per second', (1e-3, 1e4))
        self._loop = bool(d('loop', False, 'start again after the last scan'))
        log_path = str(d('log_path', '', 'CARMEN log to stream as robot1 (empty: the two-robot '
                                         'scenario)'))
        noise_std = float(d('noise_std', 0.0, 'range noise of the scenario [m]', (0.0, 10.0)))
        seed = int(d('seed', 0, 'seed of the range noise'))
        resolution = float(d('ground_truth_resolution', 0.2, 'ground_truth_map cell [m]',
                             (0.005, 10.0)))
        self._frame = str(d('map_frame', 'map', 'frame of poses and the ground truth'))
        self._wait = bool(d('wait_for_subscribers', True,
                            'start once every scan and pose topic has a subscriber'))
        self._start_delay = float(d('start_delay', 1.0, 'seconds between the subscribers '
                                    'matching and the first scan', (0.0, 3600.0)))
        max_scans = int(d('max_scans', 0, 'publish at most the first max_scans scans (0: all)'))
        if max_scans < 0:
            msg = f'max_scans must be >= 0, got {max_scans!r}'
            raise ValueError(msg)
        self._matched_at: float | None = None
        self._scans = load_log(log_path) if log_path else []
        truth_msg = None
        if not log_path:
            self._scans, grid, truth = load_scenario(noise_std=noise_std, seed=seed,
                                                     resolution=resolution)
            truth_msg = convert.grid_to_occupancy(grid, truth,
                                                  stamp_ns=self.get_clock().now().nanoseconds,
                                                  frame_id=self._frame)
        if max_scans:
            self._scans = self._scans[:max_scans]
        robots = sorted({s.robot for s in self._scans})
        self._scan_pubs = {r: self.create_publisher(LaserScan, f'{r}/scan', STREAM_QOS)
                           for r in robots}
        self._pose_pubs = {r: self.create_publisher(PoseStamped, f'{r}/pose', STREAM_QOS)
                           for r in robots}
        self._truth_pub = self.create_publisher(OccupancyGrid, 'ground_truth_map', LATCHED_QOS)
        self._status_pub = self.create_publisher(String, '~/status', LATCHED_QOS)
        if truth_msg is not None:
            self._truth_pub.publish(truth_msg)
        self._next = 0
        self._published = 0
        self._started = not self._wait
        self._done = False
        self.create_timer(1.0 / rate, self._tick)
        self._publish_status()
        self.get_logger().info(
            f'replaying {len(self._scans)} scans of {robots} at {rate} Hz'
            + (' in a loop' if self._loop else '')
            + (' once every topic has a subscriber' if self._wait else ''))

    def _declare(self, name: str, default: Any, description: str,
                 bounds: tuple[float, float] | None = None) -> Any:
        desc = ParameterDescriptor(description=description, read_only=True)
        if bounds is not None:
            desc.floating_point_range = [FloatingPointRange(from_value=bounds[0],
                                                            to_value=bounds[1], step=0.0)]
        return self.declare_parameter(name, default, desc).value

    def _tick(self) -> None:
        if self._done or not self._scans:
            return
        if not self._started:
            pubs = [*self._scan_pubs.values(), *self._pose_pubs.values()]
            if any(p.get_subscription_count() == 0 for p in pubs):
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
        scan = self._scans[self._next]
        stamp = self.get_clock().now().nanoseconds
        self._pose_pubs[scan.robot].publish(
            convert.xyyaw_to_pose(scan.pose, stamp_ns=stamp, frame_id=self._frame))
        self._scan_pubs[scan.robot].publish(convert.arrays_to_laserscan(
            scan.angles, scan.ranges, range_min=scan.range_min, range_max=scan.range_max,
            stamp_ns=stamp, frame_id=f'{scan.robot}/laser'))
        self._published += 1
        self._next += 1
        if self._next == len(self._scans):
            self._next = 0
            if not self._loop:
                self._done = True
                self.get_logger().info(f'all {len(self._scans)} scans published')
        self._publish_status()

    def _publish_status(self) -> None:
        status = {'published': self._published, 'total_scans': len(self._scans),
                  'done': self._done, 'started': self._started,
                  'loop': self._loop}
        self._status_pub.publish(String(data=json.dumps(status, sort_keys=True)))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator node until Ctrl-C; ROS arguments (``--ros-args ...``) pass through."""
    args = [sys.argv[0], *(sys.argv[1:] if argv is None else argv)]
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = SimulatorNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # Ctrl-C shuts the context down under the executor, which may then fail to take a
        # message it was already taking: that is the shutdown, not an error.
        if rclpy.ok():
            raise
    except (ValueError, OSError, ParameterException) as e:
        print(f'simulator: {e}', file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
