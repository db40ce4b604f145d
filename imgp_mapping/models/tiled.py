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
The baselines a user gets for free: a counting grid and a plain GP solved in tiles.

Neither is in the paper; they are what an OM_IMGP map must beat to earn its cost (issue 17).

- **Counting grid**: a cell's probability is ``hits / (hits + passes)`` of the beams that
  ended in it or crossed it (the counts of :class:`~imgp_mapping.models.ogm.OccupancyGridMap`,
  without log-odds or clamping), 0.5 where no beam came; its variance is that of the
  ``Beta(hits + 1, passes + 1)`` posterior of the cell's occupancy (1/12 where unobserved).
- **Plain tiled GP** (:class:`TiledGP`): beams discretised into points (each hit +1, a free
  point every ``spacing`` metres along each free segment -1, :func:`discretise_beams`),
  GP regression with a Matern-3/2 kernel of *fixed* hyperparameters (no learning), solved
  independently in square tiles: a tile's cells are predicted from the points in the tile and
  ``padding`` metres around it. The probability is ``Phi(mu / sqrt(1 + var))`` (Eq. 8 with
  ``alpha = 1``, ``beta = 0``), as for scikit-learn's map in ``bench``. Defaults: the GP
  "anyone could write in an afternoon" of issue 17 (1 m spacing, ``l`` = 0.4 m, ``sf2`` = 1,
  ``sn2`` = 0.1, 2 m tiles with 1 m of padding). One cap of ours: a tile's window keeps at
  most ``max_points`` points (a uniform random subset, seeded), so that a solve stays bounded
  on every beam of a dense log; the report counts the tiles it thinned.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams
from imgp_mapping.gp.kernels import Matern32
from imgp_mapping.models.ogm import OccupancyGridMap
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import cho_factor, cho_solve, solve_triangular
from scipy.stats import norm

__all__ = ['TiledGP', 'counting_grid', 'discretise_beams', 'tiled_gp_map']


def discretise_beams(beams: Beams, *, spacing: float, stop_short: float = 0.1
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Discretise beams into labelled points: hits +1, free points every ``spacing`` m -1.

    Free points lie at ``spacing / 2``, ``3 spacing / 2``, ... along the free segment (which
    stops ``stop_short`` before a hit), the last at most at the segment's end.

    Returns
    -------
    x, y
        ``(m, 2)`` points [m] and ``(m,)`` labels.

    """
    if not spacing > 0:
        msg = f'spacing must be > 0, got {spacing!r}'
        raise ValueError(msg)
    delta = beams.endpoints - beams.origins
    full = np.linalg.norm(delta, axis=1)
    free = np.where(beams.hit, full - stop_short, full)
    count = np.maximum(np.floor(free / spacing).astype(np.intp) + 1, 0)
    count[free <= 0] = 0
    beam = np.repeat(np.arange(len(beams)), count)
    step = np.arange(beam.shape[0]) - np.repeat(np.cumsum(count) - count, count)
    unit = delta[beam] / np.maximum(full[beam], 1e-12)[:, None]
    dist = np.minimum((step + 0.5) * spacing, free[beam])
    free_pts = beams.origins[beam] + dist[:, None] * unit
    hits = beams.endpoints[beams.hit]
    x = np.concatenate([hits, free_pts]).reshape(-1, 2)
    y = np.concatenate([np.ones(hits.shape[0]), -np.ones(free_pts.shape[0])])
    return x, y


def counting_grid(grid: GridSpec, beams: Beams
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Return the counting grid's ``(H, W)`` probability, Beta variance and observed cells."""
    counts = OccupancyGridMap(grid)
    counts.update(beams)
    a = counts.hits.astype(float) + 1.0
    b = counts.misses.astype(float) + 1.0
    seen = counts.observed()
    n = counts.hits + counts.misses
    prob = np.where(seen, counts.hits / np.maximum(n, 1), 0.5)
    var = a * b / ((a + b) ** 2 * (a + b + 1.0))
    return prob, var, seen


@dataclass(frozen=True)
class TiledGP:
    """
    Settings of the plain tiled GP (defaults: issue 17's description).

    Attributes
    ----------
    spacing
        one free point per this many metres of free segment [m].
    length_scale, signal_var, noise_var
        the Matern-3/2 kernel's fixed ``l`` [m], ``sf2`` and the noise ``sn2``.
    tile, padding
        tile edge [m], and the margin [m] of training points around a tile.
    max_points
        most points in a tile's window (a seeded random subset beyond).
    stop_short
        free segments stop this far before a hit [m].

    """

    spacing: float = 1.0
    length_scale: float = 0.4
    signal_var: float = 1.0
    noise_var: float = 0.1
    tile: float = 2.0
    padding: float = 1.0
    max_points: int = 3000
    stop_short: float = 0.1

    def __post_init__(self) -> None:
        positive = (self.spacing, self.length_scale, self.signal_var, self.noise_var, self.tile)
        if not all(math.isfinite(v) and v > 0 for v in positive):
            msg = f'spacing, length_scale, signal_var, noise_var and tile must be > 0, ' \
                  f'got {positive!r}'
            raise ValueError(msg)
        if not (0 <= self.padding <= self.tile and self.max_points >= 1
                and self.stop_short >= 0):
            msg = f'need 0 <= padding <= tile, max_points >= 1, stop_short >= 0, got ' \
                  f'{(self.padding, self.max_points, self.stop_short)!r}'
            raise ValueError(msg)


def tiled_gp_map(beams: Beams, grid: GridSpec, config: TiledGP = TiledGP(), *,
                 rng: np.random.Generator | None = None
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_],
                            dict[str, Any]]:
    """
    Map beams with the plain tiled GP (module docstring).

    Returns
    -------
    probability, variance, predicted, extra
        ``(H, W)`` maps (0.5 and ``sf2`` in tiles without points), the predicted cells, and
        report fields: ``points``, ``tiles``, ``thinned_tiles``.

    """
    rng = np.random.default_rng(0) if rng is None else rng
    x, y = discretise_beams(beams, spacing=config.spacing, stop_short=config.stop_short)
    kernel = Matern32(length_scale=config.length_scale, signal_var=config.signal_var)
    mean = np.zeros(grid.size)
    var = np.full(grid.size, config.signal_var)
    predicted = np.zeros(grid.size, dtype=bool)
    centres = grid.cell_centers()
    t = config.tile
    lo = np.array([grid.origin_x, grid.origin_y])
    # each cell's tile, and each point's, counted from one tile outside the grid's (a point
    # there may lie in a tile's padding): a window is the 3 x 3 tiles around (padding <= tile)
    cell_tile = np.floor((centres - lo) / t).astype(np.intp) + 1
    point_tile = np.floor((x - lo) / t).astype(np.intp) + 1
    n_tx = int(cell_tile[:, 0].max()) + 2 if centres.size else 0
    n_ty = int(cell_tile[:, 1].max()) + 2 if centres.size else 0
    inside = ((point_tile >= 0) & (point_tile < [n_tx, n_ty])).all(axis=1)
    key = point_tile[inside, 1] * n_tx + point_tile[inside, 0]
    idx = np.flatnonzero(inside)[np.argsort(key, kind='stable')]
    key = np.sort(key)
    cell_key = cell_tile[:, 1] * n_tx + cell_tile[:, 0]
    cell_order = np.argsort(cell_key, kind='stable')
    cell_key_sorted = cell_key[cell_order]
    tiles = thinned = 0
    for k in np.unique(cell_key_sorted):
        tx, ty = int(k % n_tx), int(k // n_tx)
        near = [idx[np.searchsorted(key, kk):np.searchsorted(key, kk, side='right')]
                for jy in (ty - 1, ty, ty + 1) for jx in (tx - 1, tx, tx + 1)
                if 0 <= jx < n_tx and 0 <= jy < n_ty for kk in [jy * n_tx + jx]]
        window = np.concatenate(near)
        x0 = lo + np.array([tx - 1, ty - 1]) * t - config.padding
        x1 = lo + np.array([tx, ty]) * t + config.padding
        pts = x[window]
        window = window[((pts >= x0) & (pts <= x1)).all(axis=1)]
        if window.shape[0] > config.max_points:
            window = rng.choice(window, size=config.max_points, replace=False)
            thinned += 1
        if window.size == 0:
            continue
        cells = cell_order[np.searchsorted(cell_key_sorted, k):
                           np.searchsorted(cell_key_sorted, k, side='right')]
        tiles += 1
        xw, yw = x[window], y[window]
        k_xx = kernel(xw)
        k_xx[np.diag_indices_from(k_xx)] += config.noise_var
        factor = cho_factor(k_xx, lower=True, check_finite=False)
        k_sx = kernel(centres[cells], xw)
        mean[cells] = k_sx @ cho_solve(factor, yw, check_finite=False)
        v = solve_triangular(factor[0], k_sx.T, lower=True, check_finite=False)
        var[cells] = np.maximum(config.signal_var - np.einsum('ij,ij->j', v, v), 0.0)
        predicted[cells] = True
    prob = np.where(predicted, norm.cdf(mean / np.sqrt(1.0 + var)), 0.5)
    return (prob.reshape(grid.shape), var.reshape(grid.shape), predicted.reshape(grid.shape),
            {'points': int(x.shape[0]), 'tiles': tiles, 'thinned_tiles': thinned})
