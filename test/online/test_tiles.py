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

"""Per-tile medians: which tiles are due, when they settle, and how they make the grid."""

import math

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.online.tiles import TiledMaps
import numpy as np


def tiles(**kw):
    args = {'burn_in': 2, 'tolerance': 1e-3, 'min_samples': 3, 'window': 5, 'max_iterations': 50}
    args.update(kw)
    return TiledMaps(0.1, 8, **args)


def test_the_tiles_near_points_hold_every_cell_within_the_radius():
    t = tiles()
    rng = np.random.default_rng(1)
    pts = rng.uniform(-3, 3, size=(5, 2))
    keys = t.keys_near(pts, 0.75)
    for kx in range(-6, 6):
        for ky in range(-6, 6):
            c = t.centres((kx, ky))
            d = np.linalg.norm(c[:, None, :] - pts[None], axis=2).min()
            if d <= 0.75:
                assert (kx, ky) in keys
            if d > 0.75 + 0.8 * math.sqrt(2):
                assert (kx, ky) not in keys


def test_a_restarted_tile_shows_its_latest_map_then_its_median_and_settles():
    t = tiles()
    assert t.mark(np.array([[0.05, 0.05]]), 0.01, restart=True) == 1
    assert t.due() == [(0, 0)]
    grid = GridSpec(0.0, 0.0, 0.1, 8, 8)
    for value in (0.9, 0.8):  # the burn-in: each map shown as it is
        t.update((0, 0), np.full((8, 8), value), np.full((8, 8), 0.1))
        prob, var, _ = t.compose(grid)
        assert np.allclose(prob, value)
    for value in (0.2, 0.3, 0.3):
        t.update((0, 0), np.full((8, 8), value), np.full((8, 8), 0.1))
    prob, _, _ = t.compose(grid)
    assert np.allclose(prob, 0.3)  # median of 0.2, 0.3, 0.3
    assert not t.settled and t.n_windows == 1
    t.update((0, 0), np.full((8, 8), 0.3), np.full((8, 8), 0.1))
    assert t.settled and t.due() == [] and t.n_windows == 0  # only its median is kept
    prob, _, change = t.compose(grid)
    assert np.allclose(prob, 0.3) and change == 0.0


def test_a_reopened_tile_keeps_its_median_until_its_new_window_is_full():
    t = tiles(burn_in=0, min_samples=2, window=2)
    grid = GridSpec(0.0, 0.0, 0.1, 8, 8)
    t.mark(np.array([[0.05, 0.05]]), 0.01, restart=True)
    for _ in range(3):
        t.update((0, 0), np.full((8, 8), 0.7), np.full((8, 8), 0.1))
    assert t.settled
    t.mark(np.array([[0.05, 0.05]]), 0.01, restart=False)  # an expert nearby changed
    assert t.due() == [(0, 0)]
    t.update((0, 0), np.full((8, 8), 0.1), np.full((8, 8), 0.1))
    assert np.allclose(t.compose(grid)[0], 0.7)
    t.update((0, 0), np.full((8, 8), 0.1), np.full((8, 8), 0.1))
    assert np.allclose(t.compose(grid)[0], 0.1)


def test_a_limit_predicts_every_restarted_tile_then_those_waiting_longest():
    t = tiles(burn_in=0, min_samples=5, window=5)
    centre = 0.4  # tile side 0.8 m: tile (i, 0) holds x = 0.8 i + centre
    t.mark(np.array([[0.8 * i + centre, centre] for i in range(4)]), 0.01, restart=True)
    assert t.due(limit=2) == t.due() == [(i, 0) for i in range(4)]  # none shows a map yet
    for i, key in enumerate(t.due()):
        for _ in range(i + 1):  # tile (i, 0) last updated later the larger i
            t.update(key, np.full((8, 8), 0.5), np.full((8, 8), 0.1))
    assert t.due(limit=2) == [(0, 0), (1, 0)]
    t.mark(np.array([[0.8 * 3 + centre, centre]]), 0.01, restart=True)  # new data on (3, 0)
    assert t.due(limit=2) == [(0, 0), (3, 0)]
    assert t.due(limit=1) == [(3, 0)]
    assert t.due(limit=0) == [(i, 0) for i in range(4)]


def test_a_tile_reopened_by_refresh_only_does_not_hold_convergence_back():
    t = tiles(burn_in=0, min_samples=2, window=2)
    t.mark(np.array([[0.05, 0.05]]), 0.01, restart=True)
    for _ in range(3):
        t.update((0, 0), np.full((8, 8), 0.7), np.full((8, 8), 0.1))
    assert t.settled and t.refresh(5) == 1
    assert t.due() == [(0, 0)] and t.settled  # predicted again, showing its median
    t.update((0, 0), np.full((8, 8), 0.7), np.full((8, 8), 0.1))
    t.mark(np.array([[0.05, 0.05]]), 0.01, restart=False)  # now an expert nearby changed
    assert not t.settled


def test_a_tile_settles_after_max_iterations():
    t = tiles(burn_in=0, max_iterations=4, tolerance=0.0)
    t.mark(np.array([[0.05, 0.05]]), 0.01, restart=True)
    rng = np.random.default_rng(0)
    for i in range(4):
        assert not t.settled
        t.update((0, 0), rng.uniform(size=(8, 8)), np.full((8, 8), 0.1))
    assert t.settled


def test_compose_puts_each_tile_on_its_cells_and_keeps_them_when_the_grid_grows():
    t = tiles(burn_in=0, min_samples=1, window=1)
    pts = np.array([[0.35, 0.35], [1.25, -0.45]])
    t.mark(pts, 0.01, restart=True)
    values = {}
    for i, key in enumerate(t.due()):
        values[key] = 0.1 * (i + 1)
        t.update(key, np.full((8, 8), values[key]), np.full((8, 8), 0.05))
    grid = GridSpec.covering(-0.5, -1.0, 2.0, 1.0, 0.1)
    prob, var, change = t.compose(grid)
    assert math.isinf(change)
    for key, v in values.items():
        c = t.centres(key)
        inside = ((c[:, 0] > grid.origin_x) & (c[:, 0] < grid.origin_x + grid.width * 0.1)
                  & (c[:, 1] > grid.origin_y) & (c[:, 1] < grid.origin_y + grid.height * 0.1))
        cols = np.floor((c[inside, 0] - grid.origin_x) / 0.1).astype(int)
        rows = np.floor((c[inside, 1] - grid.origin_y) / 0.1).astype(int)
        assert np.allclose(prob[rows, cols], v) and np.allclose(var[rows, cols], 0.05)
    assert np.isclose(prob.sum(), 0.5 * (grid.size - 2 * 64) + 64 * sum(values.values()))
    bigger = grid.grown_to(-3.0, -3.0, 3.0, 3.0)
    prob2, _, _ = t.compose(bigger)
    r0 = int(round((grid.origin_y - bigger.origin_y) / 0.1))
    c0 = int(round((grid.origin_x - bigger.origin_x) / 0.1))
    assert np.allclose(prob2[r0:r0 + grid.height, c0:c0 + grid.width], prob)
    # the part of a tile the smaller grid cut off is there now
    assert np.isclose(prob2.sum(), 0.5 * (bigger.size - 2 * 64) + 64 * sum(values.values()))


def test_cell_names_are_world_cells_row_by_row_and_distinct():
    t = tiles()
    names = {}
    for key in [(-2, -1), (-1, -1), (0, 0), (3, -5)]:
        keys, centres = t.cell_keys(key), t.centres(key)
        assert keys.dtype == np.int64 and keys.shape == (64,)
        for name, c in zip(keys, centres):
            cell = (int(math.floor(c[0] / 0.1)), int(math.floor(c[1] / 0.1)))
            assert names.setdefault(int(name), cell) == cell
    assert len(names) == 4 * 64


def test_new_data_restart_the_tiles_within_the_radius_and_reopen_the_rest_of_the_reach():
    t = tiles(burn_in=0, min_samples=1, window=1)
    keys = [(kx, ky) for kx in range(-2, 3) for ky in range(-2, 3)]  # 5 x 5 tiles of 0.8 m
    for key in keys:
        t.mark(t.centres(key)[:1], 0.01, restart=True)
    for value in (0.7, 0.7):  # the second map shows no change: every tile settles
        for key in t.due():
            t.update(key, np.full((8, 8), value), np.full((8, 8), 0.1))
    assert t.settled and t.due() == []
    point = np.array([[0.4, 0.4]])  # the middle of tile (0, 0)
    # as the session marks them: restart within the radius, then reopen the gate's reach
    assert t.mark(point, 0.3, restart=True) == 1  # (0, 0)
    assert t.mark(point, 1.0, restart=False) == 9  # and the ring around it within 1 m
    assert t.due() == sorted((kx, ky) for kx in (-1, 0, 1) for ky in (-1, 0, 1))
    grid = GridSpec(-1.6, -1.6, 0.1, 40, 40)
    t.update((0, 0), np.full((8, 8), 0.2), np.full((8, 8), 0.1))
    t.update((1, 0), np.full((8, 8), 0.2), np.full((8, 8), 0.1))
    prob = t.compose(grid)[0]
    assert np.allclose(prob[16:24, 16:24], 0.2)  # restarted: its new map at once
    # reopened: its new window's median once that is full (one map here), the old median
    # until then; the outer ring is untouched
    assert np.allclose(prob[16:24, 24:32], 0.2) and np.allclose(prob[16:24, 8:16], 0.7)
    assert np.allclose(prob[:8], 0.7) and np.allclose(prob[:, 32:], 0.7)
    # a radius as long as the reach (the session's cap) restarts all nine, as before
    assert tiles().mark(point, 1.0, restart=True) == 9


def test_a_restart_with_cells_keeps_the_map_and_asks_for_the_cells_the_data_reached():
    t = tiles(burn_in=0, min_samples=1, window=1)
    t.mark(np.array([[0.4, 0.4]]), 0.01, restart=True)
    assert t.cells((0, 0)) is None  # a new tile is predicted whole
    for _ in range(2):  # the second map shows no change: the tile settles
        t.update((0, 0), np.full((8, 8), 0.7), np.full((8, 8), 0.1))
    assert t.settled and t.due() == []
    point = np.array([[0.25, 0.25]])  # within the tile, 0.25 m from its border
    t.mark(point, 0.2, restart=True, cells=0.2)
    assert not t.settled and t.due(limit=1) == [(0, 0)]
    near, prob, var = t.cells((0, 0))
    d = np.linalg.norm(t.centres((0, 0)) - point, axis=1)
    assert np.array_equal(near, d <= 0.2) and 0 < near.sum() < 64
    grid = GridSpec(0.0, 0.0, 0.1, 8, 8)
    assert np.allclose(t.compose(grid)[0], 0.7)  # it shows its map until predicted
    # restarted again before its map: the cells of both data are asked for
    far = np.array([[0.55, 0.55]])
    t.mark(far, 0.2, restart=True, cells=0.2)
    near2, _, _ = t.cells((0, 0))
    assert np.array_equal(near2, (d <= 0.2) | (np.linalg.norm(t.centres((0, 0)) - far,
                                                              axis=1) <= 0.2))
    assert near2.sum() > near.sum()
    new = np.where(near2, 0.2, prob.ravel()).reshape(8, 8)
    t.update((0, 0), new, var)
    assert t.cells((0, 0)) is None
    shown = t.compose(grid)[0]
    assert np.allclose(shown.ravel()[near2], 0.2) and np.allclose(shown.ravel()[~near2], 0.7)
    # without cells, a restart forgets the map shown: the whole tile is due
    t.mark(point, 0.2, restart=True)
    assert t.cells((0, 0)) is None and t.due(limit=1) == [(0, 0)]


def test_keep_below_leaves_the_cells_a_restart_reaches_that_the_map_shows_free():
    t = tiles(burn_in=0, min_samples=1, window=1)
    t.mark(np.array([[0.4, 0.4]]), 0.01, restart=True)
    shown = np.full((8, 8), 0.7)
    shown[:, :4] = 0.05  # the tile's left half reads free
    for _ in range(2):
        t.update((0, 0), shown, np.full((8, 8), 0.1))
    assert t.settled
    point = np.array([[0.4, 0.4]])  # the tile's centre: both halves within 0.25 m
    t.mark(point, 0.25, restart=True, cells=0.25, keep_below=0.1)
    near, _, _ = t.cells((0, 0))
    reached = np.linalg.norm(t.centres((0, 0)) - point, axis=1) <= 0.25
    assert np.array_equal(near, reached & (shown.ravel() >= 0.1))
    assert near.any() and (reached & ~near).any()
    # a tile whose reached cells all read free is not restarted by these points
    t2 = tiles(burn_in=0, min_samples=1, window=1)
    t2.mark(point, 0.01, restart=True)
    for _ in range(2):
        t2.update((0, 0), np.full((8, 8), 0.05), np.full((8, 8), 0.1))
    assert t2.mark(point, 0.25, restart=True, cells=0.25, keep_below=0.1) == 0
    assert t2.settled and t2.due() == []


def test_a_tile_restarted_in_part_counts_as_its_share_of_the_limit():
    t = tiles(burn_in=0, min_samples=1, window=1)
    centre = 0.4  # tile (i, 0) holds x = 0.8 i + centre
    t.mark(np.array([[0.8 * i + centre, centre] for i in range(3)]), 0.01, restart=True)
    for _ in range(2):
        for key in t.due():
            t.update(key, np.full((8, 8), 0.7), np.full((8, 8), 0.1))
    assert t.settled
    t.mark(np.array([[1.2, 0.4], [2.0, 0.4]]), 0.01, restart=False)  # (1, 0), (2, 0) reopen
    point = np.array([[0.25, 0.25]])
    t.mark(point, 0.2, restart=True, cells=0.2)  # a few cells of (0, 0)
    assert t.cells((0, 0))[0].sum() < 64 // 2
    # the restarted tile costs less than half a tile: one waiting tile fits in a limit of 2
    assert t.due(limit=2) == [(0, 0), (1, 0)]
    t.mark(point, 0.2, restart=True)  # whole: it takes the limit's first tile
    assert t.due(limit=1) == [(0, 0)]
    assert t.due(limit=2) == [(0, 0), (1, 0)]
