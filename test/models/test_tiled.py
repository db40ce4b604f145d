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

"""The baselines: the counting grid and the plain tiled GP."""

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams
from imgp_mapping.gp.kernels import Matern32
from imgp_mapping.models.tiled import counting_grid, discretise_beams, tiled_gp_map, TiledGP
import numpy as np
import pytest
from scipy.stats import norm


def _fan(n: int = 90, wall_x: float = 4.0) -> Beams:
    """Beams from (0.5, 2) to a wall at ``x = wall_x``, fanned over +-40 degrees."""
    angles = np.linspace(-0.7, 0.7, n)
    origin = np.array([0.5, 2.0])
    reach = (wall_x - origin[0]) / np.cos(angles)
    ends = origin + reach[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    return Beams(origins=np.broadcast_to(origin, ends.shape).copy(), endpoints=ends,
                 hit=np.ones(n, dtype=bool))


def test_the_counting_grid_is_hits_over_visits():
    grid = GridSpec(0.0, 0.0, 1.0, 4, 1)
    beams = Beams(origins=np.array([[0.5, 0.5], [0.5, 0.5]]),
                  endpoints=np.array([[2.5, 0.5], [3.5, 0.5]]), hit=np.array([True, True]))
    prob, var, seen = counting_grid(grid, beams)
    # cell 0: passed twice; cell 1: twice; cell 2: hit once, passed once; cell 3: hit once
    np.testing.assert_allclose(prob[0], [0.0, 0.0, 0.5, 1.0])
    assert seen.all()
    # Beta(hits + 1, passes + 1): cell 0 is Beta(1, 3), cell 3 Beta(2, 1)
    assert var[0, 0] == pytest.approx(1 * 3 / (4 ** 2 * 5))
    assert var[0, 3] == pytest.approx(2 * 1 / (3 ** 2 * 4))
    prob, var, seen = counting_grid(GridSpec(10.0, 10.0, 1.0, 2, 2), beams)
    assert not seen.any() and (prob == 0.5).all() and np.allclose(var, 1 / 12)


def test_one_tile_over_the_whole_map_is_the_exact_gp():
    beams = _fan(30)
    grid = GridSpec(0.0, 0.0, 0.25, 18, 16)
    config = TiledGP(tile=10.0, padding=1.0)  # one tile holds every cell and every point
    prob, var, predicted, extra = tiled_gp_map(beams, grid, config)
    assert predicted.all() and extra['tiles'] == 1 and extra['thinned_tiles'] == 0
    x, y = discretise_beams(beams, spacing=1.0)
    assert extra['points'] == x.shape[0]
    kernel = Matern32(length_scale=0.4, signal_var=1.0)
    k = kernel(x) + 0.1 * np.eye(x.shape[0])
    ks = kernel(grid.cell_centers(), x)
    mean = ks @ np.linalg.solve(k, y)
    v = 1.0 - np.einsum('ij,ji->i', ks, np.linalg.solve(k, ks.T))
    np.testing.assert_allclose(var.ravel(), v, atol=1e-9)
    np.testing.assert_allclose(prob.ravel(), norm.cdf(mean / np.sqrt(1 + v)), atol=1e-9)


def test_tiles_map_a_wall_and_free_space_and_leave_the_rest_unknown():
    beams = _fan(120)
    grid = GridSpec(0.0, 0.0, 0.1, 80, 40)
    prob, var, predicted, extra = tiled_gp_map(beams, grid)
    assert extra['tiles'] > 4
    rows, cols = grid.world_to_index(np.array([[4.0, 2.0], [2.0, 2.0], [7.5, 2.0]]))
    wall, free, beyond = prob[rows, cols]
    assert wall > 0.6 and free < 0.4
    # 8 x 4 m: the tiles beyond x = 6 hold no point within their padding
    assert beyond == 0.5 and not predicted[rows[2], cols[2]] and var[rows[2], cols[2]] == 1.0
    # a cap on a tile's points thins the dense tiles and still maps the wall
    capped, _, _, few = tiled_gp_map(beams, grid, TiledGP(max_points=20))
    assert few['thinned_tiles'] > 0 and capped[rows[0], cols[0]] > 0.5


def test_bad_settings_are_refused():
    for bad in ({'tile': 0.0}, {'noise_var': -1.0}, {'padding': 3.0}, {'max_points': 0},
                {'length_scale': float('nan')}):
        with pytest.raises(ValueError):
            TiledGP(**bad)
    with pytest.raises(ValueError, match='spacing'):
        discretise_beams(_fan(), spacing=0.0)
