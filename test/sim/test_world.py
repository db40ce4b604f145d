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

"""Tests of the simulated world, ray casting and the two-robot scenario."""

import math

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.sim.world import (Box, LASER_ANGLES, raycast, simulate_scan, two_robot_scenario,
                                    wall, World, WorldError)
import numpy as np
import pytest


def naive_raycast(world, origins, angles, max_range):
    """Per-ray, per-edge reference: intersect each ray with the four edges of every box."""
    out = []
    for (ox, oy), a in zip(origins, angles):
        dx, dy = math.cos(a), math.sin(a)
        best = math.inf
        for b in world.boxes:
            if b.xmin <= ox <= b.xmax and b.ymin <= oy <= b.ymax:
                best = 0.0
                continue
            corners = [(b.xmin, b.ymin), (b.xmax, b.ymin), (b.xmax, b.ymax), (b.xmin, b.ymax)]
            for (ax, ay), (bx, by) in zip(corners, corners[1:] + corners[:1]):
                ex, ey = bx - ax, by - ay
                den = dx * ey - dy * ex
                if abs(den) < 1e-15:
                    continue
                t = ((ax - ox) * ey - (ay - oy) * ex) / den
                s = ((ax - ox) * dy - (ay - oy) * dx) / den
                if t >= 0 and -1e-12 <= s <= 1 + 1e-12:
                    best = min(best, t)
        out.append(best if best <= max_range else math.inf)
    return np.array(out)


def test_paper_counts_exactly():
    scenario = two_robot_scenario()
    beams = scenario.beams()
    assert len(scenario.scans) == 26
    assert len(beams) == 26 * 17 == 442
    assert beams.returns == 254
    assert beams.no_returns == 188


def test_two_robots_thirteen_poses_each_and_laser_geometry():
    scenario = two_robot_scenario()
    robots = [s.robot for s in scenario.scans]
    assert sorted(set(robots)) == [0, 1]
    assert robots.count(0) == robots.count(1) == 13
    for scan in scenario.scans:
        assert scan.angles.shape == scan.ranges.shape == (17,)
        np.testing.assert_allclose(scan.angles[[0, -1]], [-math.pi / 2, math.pi / 2])
        assert scan.range_max == 8.0
        finite = np.isfinite(scan.ranges)
        assert np.all(scan.ranges[finite] <= 8.0)
        assert np.all(scan.ranges[finite] >= scan.range_min)
        assert np.all(np.isposinf(scan.ranges[~finite]))
    stamps = [(s.stamp, s.robot) for s in scenario.scans]
    assert stamps == sorted(stamps)
    assert scenario.poses.shape == (26, 3)


def test_robots_stand_in_free_space_inside_the_building():
    scenario = two_robot_scenario()
    world = scenario.world
    assert not world.occupied(scenario.poses[:, :2]).any()
    x0, y0, x1, y1 = world.bounds
    assert np.all((scenario.poses[:, 0] > x0) & (scenario.poses[:, 0] < x1))
    assert np.all((scenario.poses[:, 1] > y0) & (scenario.poses[:, 1] < y1))
    width, height = scenario.extent_m
    assert 21.0 < width < 23.0 and 17.0 < height < 19.0


def test_counts_survive_tiny_pose_changes():
    """No beam grazes a corner or ends near 8 m, so the counts are not a rounding accident."""
    scenario = two_robot_scenario()
    rng = np.random.default_rng(3)
    base = np.concatenate([np.isfinite(s.ranges) for s in scenario.scans])
    poses = scenario.poses
    origins = np.repeat(poses[:, :2], 17, axis=0)
    angles = (poses[:, 2:3] + LASER_ANGLES[None]).ravel()
    nearest = raycast(scenario.world, origins, angles, 1e6)
    assert np.all(np.abs(nearest - 8.0) > 0.05)
    for _ in range(5):
        jitter = poses + np.column_stack([rng.uniform(-0.005, 0.005, (26, 2)),
                                          rng.uniform(-0.001, 0.001, 26)])
        origins = np.repeat(jitter[:, :2], 17, axis=0)
        angles = (jitter[:, 2:3] + LASER_ANGLES[None]).ravel()
        np.testing.assert_array_equal(np.isfinite(raycast(scenario.world, origins, angles, 8.0)),
                                      base)


def test_hit_points_lie_on_obstacle_surfaces():
    scenario = two_robot_scenario()
    beams = scenario.beams()
    hits = beams.endpoints[beams.hit]
    d = hits - beams.origins[beams.hit]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert scenario.world.occupied(hits + 1e-6 * d).all()
    assert not scenario.world.occupied(hits - 1e-6 * d).any()


def test_ground_truth_walls_occupied_and_interior_mostly_free():
    scenario = two_robot_scenario()
    for res in (0.1, 0.2, 0.25):
        grid = scenario.grid(res)
        truth = scenario.world.ground_truth(grid)
        assert truth.shape == grid.shape
        # Every wall and the box are visible at this resolution.
        for box in scenario.world.boxes:
            c = np.array([[0.5 * (box.xmin + box.xmax), 0.5 * (box.ymin + box.ymax)]])
            rows, cols = grid.world_to_index(c)
            assert truth[rows[0], cols[0]]
        interior = GridSpec.covering(1.0, 1.0, 21.0, 17.0, res)
        x0 = round((interior.origin_x - grid.origin_x) / res)
        y0 = round((interior.origin_y - grid.origin_y) / res)
        inner = truth[y0:y0 + interior.height, x0:x0 + interior.width]
        assert 0.0 < inner.mean() < 0.15        # L-shaped wall and box, but mostly free
        # Robots' cells are free.
        rows, cols = grid.world_to_index(scenario.poses[:, :2])
        assert not truth[rows, cols].any()


def test_hit_cells_are_occupied_in_the_overlap_rule():
    scenario = two_robot_scenario()
    beams = scenario.beams()
    for res in (0.05, 0.1, 0.2):
        grid = scenario.grid(res)
        truth = scenario.world.ground_truth(grid)
        rows, cols = grid.world_to_index(beams.endpoints[beams.hit])
        assert truth[rows, cols].all()


def test_centre_rule_is_a_subset_of_overlap_and_matches_point_test():
    world = two_robot_scenario().world
    grid = world.grid(0.2)
    centre = world.ground_truth(grid, rule='centre')
    overlap = world.ground_truth(grid, rule='overlap')
    assert centre.sum() > 0 and np.all(overlap[centre])
    np.testing.assert_array_equal(centre.ravel(), world.occupied(grid.cell_centers()))
    with pytest.raises(WorldError, match='rule'):
        world.ground_truth(grid, rule='nearest')


def test_ground_truth_of_a_small_box_by_hand():
    world = World(boxes=(Box(0.2, 0.2, 0.7, 0.55),))
    grid = GridSpec(0.0, 0.0, 0.5, 2, 2)
    np.testing.assert_array_equal(world.ground_truth(grid), [[True, True], [True, True]])
    np.testing.assert_array_equal(world.ground_truth(grid, rule='centre'),
                                  [[True, False], [False, False]])


def test_raycast_matches_naive_reference():
    world = two_robot_scenario().world
    rng = np.random.default_rng(0)
    origins = np.column_stack([rng.uniform(-1, 23, 400), rng.uniform(-1, 19, 400)])
    angles = rng.uniform(-math.pi, math.pi, 400)
    # Axis-parallel rays exercise the slab test's parallel case.
    angles[:40] = rng.choice([0.0, math.pi / 2, math.pi, -math.pi / 2], 40)
    for max_range in (8.0, 30.0):
        fast = raycast(world, origins, angles, max_range, block=64)
        ref = naive_raycast(world, origins, angles, max_range)
        np.testing.assert_array_equal(np.isfinite(fast), np.isfinite(ref))
        np.testing.assert_allclose(fast[np.isfinite(fast)], ref[np.isfinite(ref)], atol=1e-9)
    assert np.isinf(fast).sum() < 400 and np.isfinite(fast).sum() > 0


def test_raycast_simple_cases():
    world = World(boxes=(Box(2.0, -1.0, 3.0, 1.0),))
    r = raycast(world, np.zeros(2), np.array([0.0, math.pi, math.pi / 2, 0.3]), 5.0)
    assert r[0] == pytest.approx(2.0)
    assert np.isposinf(r[1]) and np.isposinf(r[2])
    assert r[3] == pytest.approx(2.0 / math.cos(0.3))
    assert np.isposinf(raycast(world, np.zeros(2), np.zeros(1), 1.5)[0])
    assert raycast(world, np.array([2.5, 0.0]), np.zeros(1), 5.0)[0] == 0.0
    assert world.raycast(np.zeros((1, 2)), np.zeros(1), 5.0)[0] == pytest.approx(2.0)
    with pytest.raises(WorldError, match='max_range'):
        raycast(world, np.zeros(2), np.zeros(1), 0.0)


def test_noise_is_seeded_and_keeps_counts():
    a = two_robot_scenario(noise_std=0.05, rng=np.random.default_rng(7))
    b = two_robot_scenario(noise_std=0.05, rng=np.random.default_rng(7))
    c = two_robot_scenario(noise_std=0.05, rng=np.random.default_rng(8))
    clean = two_robot_scenario()
    ra = np.concatenate([s.ranges for s in a.scans])
    rb = np.concatenate([s.ranges for s in b.scans])
    rc = np.concatenate([s.ranges for s in c.scans])
    r0 = np.concatenate([s.ranges for s in clean.scans])
    np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(ra, rc)
    finite = np.isfinite(r0)
    np.testing.assert_array_equal(np.isfinite(ra), finite)
    err = ra[finite] - r0[finite]
    assert 0.02 < err.std() < 0.08
    assert a.beams().returns == 254 and a.beams().no_returns == 188
    with pytest.raises(WorldError, match='rng'):
        two_robot_scenario(noise_std=0.1)


def test_simulate_scan_and_records_are_frozen():
    world = two_robot_scenario().world
    scan = simulate_scan(world, (11.0, 9.0, 0.0), np.linspace(-1, 1, 5), range_max=30.0)
    assert np.isfinite(scan.ranges).all()
    with pytest.raises(ValueError):
        scan.ranges[0] = 1.0
    with pytest.raises(AttributeError):
        scan.stamp = 3.0


def test_wall_and_box_validation():
    w = wall(0.0, 0.0, 4.0, 0.0, 0.2)
    assert (w.xmin, w.ymin, w.xmax, w.ymax) == pytest.approx((-0.1, -0.1, 4.1, 0.1))
    with pytest.raises(WorldError, match='horizontal or vertical'):
        wall(0.0, 0.0, 1.0, 1.0)
    with pytest.raises(WorldError, match='xmin < xmax'):
        Box(1.0, 0.0, 1.0, 2.0)
    with pytest.raises(WorldError, match='at least one box'):
        World(boxes=())
