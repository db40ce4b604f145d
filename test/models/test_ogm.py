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

"""Tests of the log-odds occupancy grid map."""

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, concat_beams
from imgp_mapping.models.ogm import (logit, OccupancyGridMap, OGMError, SensorModel, traverse,
                                     traverse_blocks)
from imgp_mapping.sim.world import two_robot_scenario
import numpy as np
import pytest

GRID = GridSpec(0.0, 0.0, 1.0, 10, 5)


def beams(origins, endpoints, hit):
    return Beams(np.asarray(origins, float).reshape(-1, 2),
                 np.asarray(endpoints, float).reshape(-1, 2), np.asarray(hit, bool).ravel())


def naive_cells(grid, origin, end, step_frac=1e-3):
    """Return the cells of densely sampled points of one beam (the reference traversal)."""
    length = np.linalg.norm(end - origin)
    n = int(np.ceil(length / (grid.resolution * step_frac))) + 1
    pts = origin + np.linspace(0.0, 1.0, n)[:, None] * (end - origin)
    rows, cols = grid.world_to_index(pts)
    ok = grid.contains(rows, cols)
    return set((rows[ok] * grid.width + cols[ok]).tolist())


def test_empty_map_is_unknown():
    m = OccupancyGridMap(GRID)
    assert m.probability().shape == (5, 10)
    assert np.all(m.probability() == 0.5)
    assert np.all(m.log_odds == 0.0)
    assert not m.observed().any()
    m.update(beams(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)))
    assert not m.observed().any()


def test_one_beam_frees_its_path_and_occupies_its_end():
    m = OccupancyGridMap(GRID, p_hit=0.7, p_miss=0.4)
    m.update(beams([0.5, 2.5], [6.5, 2.5], [True]))
    p = m.probability()
    np.testing.assert_allclose(p[2, 0:6], 0.4)
    assert p[2, 6] == pytest.approx(0.7)
    assert np.all(p[2, 7:] == 0.5) and np.all(np.delete(p, 2, axis=0) == 0.5)
    assert m.observed().sum() == 7
    assert m.log_odds[2, 6] == pytest.approx(logit(0.7))


def test_no_return_frees_everything_up_to_its_end():
    m = OccupancyGridMap(GRID)
    m.update(beams([0.5, 0.5], [4.5, 4.5], [False]))
    p = m.probability()
    assert np.all(p <= 0.5)
    diagonal = [p[i, i] for i in range(5)]
    np.testing.assert_allclose(diagonal, 0.4)


def test_traversal_matches_dense_sampling_reference():
    grid = GridSpec(-1.0, -2.0, 0.3, 30, 25)
    rng = np.random.default_rng(0)
    n = 60
    o = np.column_stack([rng.uniform(-3, 9, n), rng.uniform(-4, 7, n)])
    e = o + rng.uniform(-6, 6, (n, 2))
    hit = rng.random(n) < 0.6
    for i in range(n):
        free, hits = traverse(grid, beams(o[i], e[i], hit[i]))
        ref = naive_cells(grid, o[i], e[i])
        rows, cols = grid.world_to_index(e[i:i + 1])
        end_cell = int(rows[0] * grid.width + cols[0]) if grid.contains(rows, cols)[0] else None
        if hit[i] and end_cell is not None:
            ref.discard(end_cell)
            assert hits.tolist() == [end_cell]
        else:
            assert hits.size == 0
        assert set(free.tolist()) == ref
        assert free.size == len(ref)      # each cell once per beam


def test_exact_corners_and_axis_parallel_beams():
    grid = GridSpec(0.0, 0.0, 1.0, 5, 5)
    free, hits = traverse(grid, beams([0.0, 0.0], [3.5, 3.5], [True]))
    assert sorted(free.tolist()) == [0, 6, 12]          # the diagonal, through exact corners
    assert hits.tolist() == [18]
    free, hits = traverse(grid, beams([3.5, 3.5], [0.5, 0.5], [False]))
    assert sorted(free.tolist()) == [0, 6, 12, 18]
    assert hits.size == 0
    free, hits = traverse(grid, beams([4.5, 1.0], [0.5, 1.0], [True]))   # along a grid line
    assert sorted(free.tolist()) == [6, 7, 8, 9] and hits.tolist() == [5]
    free, hits = traverse(grid, beams([2.5, 4.9], [2.5, 0.1], [True]))
    assert sorted(free.tolist()) == [7, 12, 17, 22] and hits.tolist() == [2]


def test_blocks_do_not_change_the_result():
    scenario = two_robot_scenario()
    grid = scenario.grid(0.2)
    b = scenario.beams()
    one = list(traverse_blocks(grid, b, max_pieces=10**9))
    many = list(traverse_blocks(grid, b, max_pieces=50))
    assert len(one) == 1 and len(many) > 50
    free = np.concatenate([f for f, _ in many])
    hits = np.concatenate([h for _, h in many])
    np.testing.assert_array_equal(np.sort(one[0][0]), np.sort(free))
    np.testing.assert_array_equal(np.sort(one[0][1]), np.sort(hits))


def test_incremental_updates_equal_one_batch():
    scenario = two_robot_scenario()
    grid = scenario.grid(0.2)
    batch = OccupancyGridMap(grid)
    batch.update(scenario.beams())
    inc = OccupancyGridMap(grid)
    for scan in reversed(scenario.scans):
        inc.update(scan.beams())
    np.testing.assert_array_equal(inc.hits, batch.hits)
    np.testing.assert_array_equal(inc.misses, batch.misses)
    np.testing.assert_array_equal(inc.probability(), batch.probability())
    assert inc.n_beams == batch.n_beams == 442


def test_clamping_bounds_probabilities():
    m = OccupancyGridMap(GRID, clamp=(0.2, 0.9))
    b = beams([0.5, 0.5], [3.5, 0.5], [True])
    for _ in range(30):
        m.update(b)
    p = m.probability()
    assert p[0, 3] == pytest.approx(0.9)
    np.testing.assert_allclose(p[0, :3], 0.2)
    assert p.min() >= 0.2 - 1e-12 and p.max() <= 0.9 + 1e-12
    # Hits and misses are counted exactly and combined in log-odds when read.
    m2 = OccupancyGridMap(GRID)
    m2.update(concat_beams([beams([0.5, 0.5], [3.5, 0.5], [True])] * 2))
    m2.update(concat_beams([beams([0.5, 0.5], [5.5, 0.5], [True])] * 2))
    assert m2.hits[0, 3] == 2 and m2.misses[0, 3] == 2
    expected = 1.0 / (1.0 + np.exp(-(2 * logit(0.7) + 2 * logit(0.4))))
    assert m2.probability()[0, 3] == pytest.approx(expected)


def test_beams_outside_the_grid_are_clipped():
    m = OccupancyGridMap(GRID)
    m.update(beams([[-5.0, 2.5], [20.0, 20.0]], [[3.5, 2.5], [30.0, 20.0]], [True, True]))
    p = m.probability()
    np.testing.assert_allclose(p[2, 0:3], 0.4)
    assert p[2, 3] == pytest.approx(0.7)
    assert m.observed().sum() == 4
    m.update(beams([2.5, 2.5], [25.0, 2.5], [True]))  # hit outside: only frees inside
    assert m.hits.sum() == 1


def test_scenario_map_agrees_with_ground_truth():
    scenario = two_robot_scenario()
    grid = scenario.grid(0.2)
    m = OccupancyGridMap(grid)
    m.update(scenario.beams())
    truth = scenario.world.ground_truth(grid)
    p = m.probability()
    assert np.mean(truth[p > 0.5]) > 0.95
    assert np.mean(~truth[p < 0.5]) > 0.95
    assert 0.0 < m.observed().mean() < 1.0


def test_sensor_model_validation():
    with pytest.raises(OGMError, match='p_hit'):
        SensorModel(p_hit=0.4)
    with pytest.raises(OGMError, match='p_miss'):
        SensorModel(p_miss=0.6)
    with pytest.raises(OGMError, match='clamp'):
        OccupancyGridMap(GRID, clamp=(0.6, 0.9))
    with pytest.raises(OGMError, match='finite'):
        OccupancyGridMap(GRID).update(beams([np.nan, 0.0], [1.0, 1.0], [True]))
