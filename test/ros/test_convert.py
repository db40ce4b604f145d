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

"""Tests of the message <-> numpy converters (messages only, no DDS)."""

import math

from geometry_msgs.msg import PoseStamped
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.ros import convert
from nav_msgs.msg import OccupancyGrid
import numpy as np
import pytest
from sensor_msgs.msg import LaserScan


def make_scan(n=17, span=math.pi, ranges=None):
    msg = LaserScan()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 12, 500
    msg.header.frame_id = 'robot1/laser'
    msg.angle_min, msg.angle_max = -0.5 * span, 0.5 * span
    msg.angle_increment = span / (n - 1)
    msg.range_min, msg.range_max = 0.1, 8.0
    msg.ranges = np.linspace(1.0, 7.0, n).astype(np.float32) if ranges is None else ranges
    return msg


def test_stamp_round_trip():
    for ns in (0, 1, 999_999_999, 1_700_000_000_123_456_789):
        assert convert.stamp_to_ns(convert.ns_to_stamp(ns)) == ns


def test_scan_angles_follow_laser_geometry():
    scan = convert.laserscan_to_arrays(make_scan())
    np.testing.assert_allclose(scan.angles, np.linspace(-math.pi / 2, math.pi / 2, 17),
                               atol=1e-6)
    assert scan.stamp_ns == 12_000_000_500 and scan.frame_id == 'robot1/laser'
    assert (scan.range_min, scan.range_max) == (pytest.approx(0.1), 8.0)


def test_scan_keeps_rep117_values_for_the_core():
    ranges = np.array([np.inf, -np.inf, np.nan, 2.0, 9.0], dtype=np.float32)
    scan = convert.laserscan_to_arrays(make_scan(n=5, ranges=ranges))
    assert np.isposinf(scan.ranges[0]) and np.isneginf(scan.ranges[1])
    assert np.isnan(scan.ranges[2]) and scan.ranges[3] == 2.0


@pytest.mark.parametrize('field, value, match', [
    ('angle_increment', 0.0, 'angle_increment'),
    ('angle_increment', -0.1, 'angle_increment'),
    ('angle_increment', math.nan, 'angle_increment'),
    ('angle_min', math.inf, 'angle_min'),
    ('range_max', 0.05, 'range_min < range_max'),
    ('range_max', math.inf, 'range_min < range_max'),
])
def test_malformed_scan_fields_are_refused(field, value, match):
    msg = make_scan()
    setattr(msg, field, value)
    with pytest.raises(convert.ConversionError, match=match):
        convert.laserscan_to_arrays(msg)


def test_wrong_lengths_and_absurd_sizes_are_refused():
    msg = make_scan()
    msg.ranges = np.ones(30, dtype=np.float32)
    with pytest.raises(convert.ConversionError, match='30 values'):
        convert.laserscan_to_arrays(msg)
    msg = make_scan()
    msg.intensities = [1.0, 2.0]
    with pytest.raises(convert.ConversionError, match='intensities'):
        convert.laserscan_to_arrays(msg)
    with pytest.raises(convert.ConversionError, match='beams'):
        convert.laserscan_to_arrays(make_scan(), max_beams=10)
    msg = make_scan()
    msg.ranges = []
    with pytest.raises(convert.ConversionError, match='beams'):
        convert.laserscan_to_arrays(msg)


def test_arrays_to_laserscan_round_trip():
    angles = np.linspace(-math.pi / 2, math.pi / 2, 17)
    ranges = np.where(np.arange(17) % 3 == 0, np.inf, np.linspace(0.5, 7.5, 17))
    msg = convert.arrays_to_laserscan(angles, ranges, range_min=0.1, range_max=8.0,
                                      stamp_ns=5_000_000_001, frame_id='robot2/laser')
    back = convert.laserscan_to_arrays(msg)
    np.testing.assert_allclose(back.angles, angles, atol=1e-6)
    np.testing.assert_allclose(back.ranges, ranges, rtol=1e-6)
    assert back.stamp_ns == 5_000_000_001
    with pytest.raises(convert.ConversionError, match='evenly spaced'):
        convert.arrays_to_laserscan(angles ** 3, ranges, range_min=0.1, range_max=8.0,
                                    stamp_ns=1, frame_id='x')


@pytest.mark.parametrize('yaw', [0.0, 0.3, -2.9, math.pi - 1e-9, 3.0])
def test_pose_round_trip(yaw):
    msg = convert.xyyaw_to_pose((1.5, -2.0, yaw), stamp_ns=42, frame_id='map')
    stamp, (x, y, yaw2) = convert.pose_to_xyyaw(msg)
    assert stamp == 42 and (x, y) == (1.5, -2.0)
    assert math.isclose(math.cos(yaw2), math.cos(yaw), abs_tol=1e-9)
    assert math.isclose(math.sin(yaw2), math.sin(yaw), abs_tol=1e-9)


def test_pose_quaternion_is_normalised_and_checked():
    msg = PoseStamped()
    msg.pose.orientation.z, msg.pose.orientation.w = 2.0, 2.0  # 90 degrees, not unit
    assert convert.pose_to_xyyaw(msg)[1][2] == pytest.approx(math.pi / 2)
    msg.pose.orientation.z, msg.pose.orientation.w = 0.0, 0.0
    with pytest.raises(convert.ConversionError, match='quaternion'):
        convert.pose_to_xyyaw(msg)
    msg.pose.orientation.w = math.nan
    with pytest.raises(convert.ConversionError, match='quaternion'):
        convert.pose_to_xyyaw(msg)
    msg.pose.orientation.w = 1.0
    msg.pose.position.x = math.inf
    with pytest.raises(convert.ConversionError, match='position'):
        convert.pose_to_xyyaw(msg)


def test_occupancy_grid_layout_matches_the_message():
    grid = GridSpec(-2.0, 1.0, 0.5, width=3, height=2)
    values = np.array([[0, 1, 2], [3, 4, -1]], dtype=np.int8)
    msg = convert.grid_to_occupancy(grid, values, stamp_ns=7, frame_id='map')
    assert (msg.info.width, msg.info.height) == (3, 2)
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (-2.0, 1.0)
    assert msg.info.origin.orientation.w == 1.0
    # Row-major with row 0 at the origin: data[row * width + col].
    assert list(msg.data) == [0, 1, 2, 3, 4, -1]
    grid2, values2 = convert.occupancy_to_grid(msg)
    assert grid2 == grid
    np.testing.assert_array_equal(values2, values)


def test_occupancy_grid_checks():
    grid = GridSpec(0.0, 0.0, 1.0, width=2, height=2)
    with pytest.raises(convert.ConversionError, match='do not match'):
        convert.grid_to_occupancy(grid, np.zeros((3, 2), dtype=np.int8), stamp_ns=0,
                                  frame_id='map')
    msg = OccupancyGrid()
    msg.info.width, msg.info.height, msg.info.resolution = 2, 2, 1.0
    msg.info.origin.orientation.w = 1.0
    msg.data = [0, 0, 0]
    with pytest.raises(convert.ConversionError, match='3 cells'):
        convert.occupancy_to_grid(msg)


def test_variance_scale_is_linear_and_clipped():
    var = np.array([[0.0, 0.25, 0.5], [1.0, 3.0, np.nan]])
    np.testing.assert_array_equal(convert.variance_values(var, var_max=0.5),
                                  [[0, 50, 100], [100, 100, 100]])
