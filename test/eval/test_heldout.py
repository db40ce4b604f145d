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

"""Tests of the Hilbert-maps held-out protocol."""

from __future__ import annotations

import math

from imgp_mapping.eval.heldout import (choose_blocks, heldout_split, HeldoutConfig,
                                       HeldoutError, lookup, score_map)
from imgp_mapping.files.logs.base import LogScan
from imgp_mapping.files.logs.carmen import beam_angles
from imgp_mapping.geometry.grid import GridSpec
import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator


def _scan(i: int, ranges: list[float], pose: tuple[float, float, float] = (1.0, 2.0, 0.3)
          ) -> LogScan:
    r = np.array(ranges, dtype=float)
    return LogScan(index=i, stamp=float(i), pose=pose,
                   angles=beam_angles(r.shape[0], convention='half_open'), ranges=r)


def test_block_count_and_layout() -> None:
    cfg = HeldoutConfig()
    assert [cfg.n_blocks(n) for n in (910, 440, 4791, 399, 400)] == [2, 1, 11, 0, 1]
    rng = np.random.default_rng(0)
    starts = []
    for _ in range(300):
        blocks = choose_blocks(910, 2, 40, rng)
        assert len(blocks) == 2
        (a0, b0), (a1, b1) = blocks
        assert b0 - a0 == 39 and b1 - a1 == 39 and b0 < a1 and a0 >= 0 and b1 <= 909
        starts.append(a0)
    # every placement is possible: the first block starts anywhere in [0, 830]
    assert min(starts) < 50 and max(starts) > 600
    tight = choose_blocks(80, 2, 40, rng)
    assert tight == ((0, 39), (40, 79))
    with pytest.raises(HeldoutError):
        choose_blocks(79, 2, 40, rng)


def test_same_seed_same_split() -> None:
    scans = [_scan(i, [3.0, 5.0, 7.0]) for i in range(800)]
    a = heldout_split(scans, rng=np.random.default_rng(7))
    b = heldout_split(scans, rng=np.random.default_rng(7))
    c = heldout_split(scans, rng=np.random.default_rng(8))
    assert a.blocks == b.blocks
    np.testing.assert_array_equal(a.points, b.points)
    assert a.blocks != c.blocks
    assert len(a.blocks) == 2 and a.heldout.shape == (80,)
    assert a.is_heldout(800).sum() == 80


def test_test_points_follow_the_protocol() -> None:
    # 4 beams: 5 m, 41 m (dropped), no return (dropped), 0.5 m
    ranges = [5.0, 41.0, math.inf, 0.5]
    pose = (1.0, 2.0, 0.3)
    scans = [_scan(i, ranges, pose) for i in range(400)]
    split = heldout_split(scans, rng=np.random.default_rng(1))
    assert split.blocks and split.heldout.shape == (40,)
    # per scan: 2 endpoints, floor(5/2) = 2 free points + max(1, 0) = 1 free point
    assert split.n_points == 40 * 5
    assert int(split.occupied.sum()) == 80
    origin = np.array(pose[:2])
    d = split.points - origin
    dist = np.linalg.norm(d, axis=1)
    bearing = np.arctan2(d[:, 1], d[:, 0]) - pose[2]
    # beam i at theta - pi/2 + i pi / n (n = 4): beams 0 and 3
    beam0, beam3 = -math.pi / 2, -math.pi / 2 + 3 * math.pi / 4
    occ = split.occupied
    on0 = np.isclose(bearing, beam0) | (dist < 1e-12)
    on3 = np.isclose(bearing, beam3) | (dist < 1e-12)
    assert np.all(on0 | on3)
    np.testing.assert_allclose(np.sort(dist[occ])[::40], [0.5, 5.0])
    free0 = ~occ & on0 & ~on3
    free3 = ~occ & on3 & ~on0
    assert np.all(dist[free0] < 4.9) and np.all(dist[free3] < 0.4)
    assert np.count_nonzero(~occ) == 120
    assert dist[~occ].max() > 3.0  # uniform on [0, 4.9), 80 draws


def test_lookup_matches_scipy() -> None:
    grid = GridSpec(-1.0, 2.0, 0.5, 7, 5)
    rng = np.random.default_rng(3)
    values = rng.uniform(size=grid.shape)
    xs = grid.origin_x + (np.arange(grid.width) + 0.5) * grid.resolution
    ys = grid.origin_y + (np.arange(grid.height) + 0.5) * grid.resolution
    ref = RegularGridInterpolator((ys, xs), values)
    pts = np.column_stack([rng.uniform(xs[0], xs[-1], 200), rng.uniform(ys[0], ys[-1], 200)])
    np.testing.assert_allclose(lookup(grid, values, pts), ref(pts[:, ::-1]), atol=1e-12)
    centres = grid.cell_centers()
    np.testing.assert_allclose(lookup(grid, values, centres), values.ravel())
    np.testing.assert_allclose(lookup(grid, values, centres + 0.2, method='nearest'),
                               values.ravel())
    outside = np.array([[-5.0, 0.0], [100.0, 3.0]])
    np.testing.assert_array_equal(lookup(grid, values, outside), [0.5, 0.5])
    # border band (between the edge and the outer cell centre) is clamped, not extrapolated
    edge = np.array([[grid.origin_x + 0.01, ys[2]]])
    assert lookup(grid, values, edge)[0] == pytest.approx(values[2, 0])
    with pytest.raises(HeldoutError):
        lookup(grid, values[:, :3], pts)
    with pytest.raises(HeldoutError, match="lookup must be one of .*'bilinear'.*got 'cubic'"):
        lookup(grid, values, pts, method='cubic')


def test_score_map_perfect_and_unknown() -> None:
    scans = [_scan(i, [3.0] * 8, (0.0, 0.0, 0.0)) for i in range(400)]
    split = heldout_split(scans, rng=np.random.default_rng(0))
    grid = GridSpec.covering(-4, -4, 4, 4, 0.05)
    centres = grid.cell_centers()
    ring = np.abs(np.linalg.norm(centres, axis=1) - 3.0) < 0.05
    prob = np.where(ring, 0.9, 0.1).reshape(grid.shape)
    assert score_map(split, grid, prob, method='nearest') == pytest.approx(1.0)
    assert score_map(split, grid, np.full(grid.shape, 0.5)) == pytest.approx(0.5)


def test_split_reads_each_scans_own_angles() -> None:
    # a fan that is no CARMEN convention: one beam straight ahead, one to the left
    scans = [LogScan(index=i, stamp=float(i), pose=(1.0, 2.0, 0.0),
                     angles=np.array([0.0, np.pi / 2]), ranges=np.array([3.0, 1.0]))
             for i in range(400)]
    split = heldout_split(scans, rng=np.random.default_rng(0))
    ends = np.unique(np.round(split.points[split.occupied], 9), axis=0)
    np.testing.assert_allclose(ends, [[1.0, 3.0], [4.0, 2.0]])


@pytest.mark.parametrize('field, value, message', [
    ('block', 0, 'block must be >= 1, got 0'),
    ('fraction', 0.0, r'fraction must be in \(0, 1\), got 0.0'),
    ('fraction', 1.0, r'fraction must be in \(0, 1\), got 1.0'),
    ('max_range', 0.0, r'need max_range > 0, .* got \(0.0, 2.0, 0.1\)'),
    ('free_spacing', -1.0, r'need .*free_spacing > 0, .* got \(40.0, -1.0, 0.1\)'),
    ('stop_short', -0.01, r'need .*stop_short >= 0, got \(40.0, 2.0, -0.01\)'),
    ('max_range', math.nan, 'need max_range > 0'),
])
def test_config_refuses_what_the_protocol_cannot_use(field: str, value: float,
                                                     message: str) -> None:
    with pytest.raises(HeldoutError, match=message):
        HeldoutConfig(**{field: value})


def test_config_accepts_its_edges() -> None:
    # The closed ends of the ranges are usable: one-scan blocks, points up to the endpoint.
    scans = [_scan(i, [3.0, 5.0]) for i in range(20)]
    cfg = HeldoutConfig(block=1, fraction=0.5, max_range=4.0, free_spacing=1.0, stop_short=0.0)
    split = heldout_split(scans, rng=np.random.default_rng(0), config=cfg)
    assert len(split.blocks) == 10 and all(a == b for a, b in split.blocks)
    # per scan: the 3 m beam only (5 m is over max_range), its endpoint and 3 free points
    assert split.n_points == 10 * 4 and int(split.occupied.sum()) == 10
