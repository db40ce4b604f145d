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
Pure converters between ROS messages and numpy arrays (no node, no executor).

Message -> arrays converters validate what they read and raise :class:`ConversionError`
naming the offending field, so a node can drop a malformed message with one ``except``.
Beam angles follow ``sensor_msgs_py``/``laser_geometry``: ``angle_min + arange(n) *
angle_increment``.

"""

from __future__ import annotations

from dataclasses import dataclass
import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from imgp_mapping.files.maps import variance_values
from imgp_mapping.geometry.grid import GridError, GridSpec
from nav_msgs.msg import MapMetaData, OccupancyGrid, Odometry
import numpy as np
from numpy.typing import NDArray
from sensor_msgs.msg import LaserScan

__all__ = ['ConversionError', 'POSE_MESSAGES', 'ScanArrays', 'stamp_to_ns', 'ns_to_stamp',
           'laserscan_to_arrays', 'arrays_to_laserscan', 'pose_to_xyyaw', 'xyyaw_to_pose',
           'yaw_to_quaternion',
           'grid_to_metadata', 'grid_to_occupancy', 'occupancy_to_grid', 'variance_values']

#: Largest grid accepted from a message (cells).
MAX_GRID_CELLS = 100_000_000


class ConversionError(ValueError):
    """A message that cannot be converted (malformed or absurd)."""


@dataclass(frozen=True)
class ScanArrays:
    """
    The content of a ``sensor_msgs/LaserScan``.

    Attributes
    ----------
    angles
        ``(n,)`` beam angles in the laser frame [rad].
    ranges
        ``(n,)`` readings [m] (REP 117 non-finite values kept as they are).
    range_min, range_max
        valid reading interval [m].
    stamp_ns
        acquisition time [ns].
    frame_id
        the laser frame.

    """

    angles: NDArray[np.float64]
    ranges: NDArray[np.float64]
    range_min: float
    range_max: float
    stamp_ns: int
    frame_id: str


def stamp_to_ns(stamp: Time) -> int:
    """Return a ``builtin_interfaces/Time`` in nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Return nanoseconds as a ``builtin_interfaces/Time``."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def laserscan_to_arrays(msg: LaserScan, *, max_beams: int = 100_000) -> ScanArrays:
    """
    Read and validate a ``LaserScan``.

    Raises
    ------
    ConversionError
        for a non-positive or non-finite ``angle_increment``, non-finite angles or range
        limits, ``range_min >= range_max``, no beams or more than ``max_beams``, a ``ranges``
        length that disagrees with the angle fields, or ``intensities`` of another length.

    """
    ranges = np.asarray(msg.ranges, dtype=float)
    n = ranges.shape[0]
    inc, a0, a1 = float(msg.angle_increment), float(msg.angle_min), float(msg.angle_max)
    r0, r1 = float(msg.range_min), float(msg.range_max)
    if not (math.isfinite(inc) and inc > 0):
        msg_ = f'angle_increment must be finite and > 0, got {inc!r}'
        raise ConversionError(msg_)
    if not (math.isfinite(a0) and math.isfinite(a1)):
        msg_ = f'angle_min/angle_max must be finite, got {a0!r}, {a1!r}'
        raise ConversionError(msg_)
    if not (math.isfinite(r0) and math.isfinite(r1) and 0 <= r0 < r1):
        msg_ = f'need finite 0 <= range_min < range_max, got {r0!r}, {r1!r}'
        raise ConversionError(msg_)
    if not 1 <= n <= max_beams:
        msg_ = f'scan must have 1..{max_beams} beams, got {n!r}'
        raise ConversionError(msg_)
    expected = (a1 - a0) / inc + 1.0
    # Drivers round the span differently; a length off by more than one beam is an error.
    if abs(n - expected) > 1.0 + 1e-6:
        msg_ = (f'ranges has {n} values but the angles give {expected:.1f} beams '
                f'({a0!r} .. {a1!r} step {inc!r})')
        raise ConversionError(msg_)
    if len(msg.intensities) not in (0, n):
        msg_ = f'intensities has {len(msg.intensities)} values, ranges {n}'
        raise ConversionError(msg_)
    # A float arange (same values) so that numpy's stub types the angles as float64.
    angles = a0 + np.arange(n, dtype=np.float64) * inc
    return ScanArrays(angles=angles, ranges=ranges, range_min=r0, range_max=r1,
                      stamp_ns=stamp_to_ns(msg.header.stamp), frame_id=msg.header.frame_id)


def arrays_to_laserscan(angles: NDArray[np.float64], ranges: NDArray[np.float64], *,
                        range_min: float, range_max: float, stamp_ns: int, frame_id: str,
                        scan_time: float = 0.0) -> LaserScan:
    """
    Build a ``LaserScan`` from evenly spaced ``(n,)`` angles [rad] and ``(n,)`` ranges [m].

    ``+inf`` stays ``+inf`` (no return, REP 117).
    """
    angles = np.asarray(angles, dtype=float).ravel()
    ranges = np.asarray(ranges, dtype=float).ravel()
    if angles.shape != ranges.shape or angles.shape[0] < 2:
        msg = f'need >= 2 angles and as many ranges, got {angles.shape!r}, {ranges.shape!r}'
        raise ConversionError(msg)
    inc = (angles[-1] - angles[0]) / (angles.shape[0] - 1)
    if not (inc > 0 and np.allclose(np.diff(angles), inc, rtol=1e-6, atol=1e-9)):
        msg = 'angles must be evenly spaced and increasing'
        raise ConversionError(msg)
    out = LaserScan()
    out.header.stamp = ns_to_stamp(stamp_ns)
    out.header.frame_id = frame_id
    out.angle_min, out.angle_max, out.angle_increment = (float(angles[0]), float(angles[-1]),
                                                         float(inc))
    out.scan_time = float(scan_time)
    out.range_min, out.range_max = float(range_min), float(range_max)
    out.ranges = ranges.astype(np.float32)
    return out


#: the pose messages the mapper takes, by the name its ``pose_types`` parameter gives them
POSE_MESSAGES: dict[str, type] = {'PoseStamped': PoseStamped,
                                  'PoseWithCovarianceStamped': PoseWithCovarianceStamped,
                                  'Odometry': Odometry}


def pose_to_xyyaw(msg: PoseStamped | PoseWithCovarianceStamped | Odometry
                  ) -> tuple[int, tuple[float, float, float]]:
    """
    Read a pose message as ``(stamp [ns], (x [m], y [m], yaw [rad]))``.

    A ``PoseStamped`` holds a ``Pose``; a ``PoseWithCovarianceStamped`` and an ``Odometry``
    a ``PoseWithCovariance`` (the covariance and the twist are not used).

    Raises
    ------
    ConversionError
        for a non-finite position or a zero or non-finite quaternion.

    """
    pose = msg.pose if isinstance(msg, PoseStamped) else msg.pose.pose
    p, q = pose.position, pose.orientation
    xyz = (float(p.x), float(p.y), float(p.z))
    quat = np.array([q.x, q.y, q.z, q.w], dtype=float)
    if not all(map(math.isfinite, xyz)):
        msg_ = f'position must be finite, got {xyz!r}'
        raise ConversionError(msg_)
    norm = math.hypot(*quat)  # no overflow in the squares
    if not (math.isfinite(norm) and norm > 1e-6):
        msg_ = f'orientation must be a finite non-zero quaternion, got {tuple(quat)!r}'
        raise ConversionError(msg_)
    x, y, z, w = quat / norm
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return stamp_to_ns(msg.header.stamp), (xyz[0], xyz[1], yaw)


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Return the quaternion ``(x, y, z, w)`` of a rotation by ``yaw`` [rad] about z."""
    return (0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw))


def xyyaw_to_pose(pose: tuple[float, float, float], *, stamp_ns: int,
                  frame_id: str) -> PoseStamped:
    """Build a ``PoseStamped`` from ``(x [m], y [m], yaw [rad])``."""
    out = PoseStamped()
    out.header.stamp = ns_to_stamp(stamp_ns)
    out.header.frame_id = frame_id
    out.pose.position.x, out.pose.position.y = float(pose[0]), float(pose[1])
    q = out.pose.orientation
    q.x, q.y, q.z, q.w = yaw_to_quaternion(float(pose[2]))
    return out


def grid_to_metadata(grid: GridSpec, *, stamp_ns: int) -> MapMetaData:
    """Return the ``MapMetaData`` of a grid (origin = lower-left corner of cell (0, 0))."""
    info = MapMetaData()
    info.map_load_time = ns_to_stamp(stamp_ns)
    info.resolution = float(grid.resolution)
    info.width, info.height = int(grid.width), int(grid.height)
    info.origin.position.x, info.origin.position.y = float(grid.origin_x), float(grid.origin_y)
    info.origin.orientation.w = 1.0
    return info


def grid_to_occupancy(grid: GridSpec, values: NDArray[np.int8], *, stamp_ns: int,
                      frame_id: str) -> OccupancyGrid:
    """Build an ``OccupancyGrid`` from ``(H, W)`` int8 values in grid layout (row-major)."""
    values = np.asarray(values)
    if values.shape != grid.shape:
        msg = f'values {values.shape!r} do not match the grid {grid.shape!r}'
        raise ConversionError(msg)
    out = OccupancyGrid()
    out.header.stamp = ns_to_stamp(stamp_ns)
    out.header.frame_id = frame_id
    out.info = grid_to_metadata(grid, stamp_ns=stamp_ns)
    out.data = np.ascontiguousarray(values, dtype=np.int8).ravel()
    return out


def occupancy_to_grid(msg: OccupancyGrid) -> tuple[GridSpec, NDArray[np.int8]]:
    """
    Read an ``OccupancyGrid`` as a grid and ``(H, W)`` int8 values.

    Rotated map origins are refused (the package's grids are axis-aligned).
    """
    info = msg.info
    o = info.origin.orientation
    if abs(o.x) > 1e-9 or abs(o.y) > 1e-9 or abs(o.z) > 1e-9:
        msg_ = f'rotated map origins are not supported, got {(o.x, o.y, o.z, o.w)!r}'
        raise ConversionError(msg_)
    width, height = int(info.width), int(info.height)
    if width * height > MAX_GRID_CELLS:
        msg_ = f'grid of {width} x {height} cells is too large'
        raise ConversionError(msg_)
    try:
        grid = GridSpec(float(info.origin.position.x), float(info.origin.position.y),
                        float(info.resolution), width, height)
    except GridError as e:
        raise ConversionError(str(e)) from None
    data = np.asarray(msg.data, dtype=np.int8)
    if data.shape[0] != grid.size:
        msg_ = f'data has {data.shape[0]} cells, info says {width} x {height}'
        raise ConversionError(msg_)
    return grid, data.reshape(grid.shape)
