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
The online map in tiles: each tile keeps its own median over sampled maps (Alg. 1, 10-11).

A tile is a square of ``tile`` x ``tile`` cells anchored in the world (cell ``(i, j)`` of the
lattice of cells of side ``resolution`` with corner at the origin), so it keeps its place
when the grid grows. A step predicts only the tiles that are *due*:

- a tile within reach of new data is *restarted*: its median starts again after ``burn_in``
  maps (during the burn-in it shows the latest map, which holds the new data), as the whole
  map's median restarts on new data offline. With ``cells``, a restarted tile that shows a
  map keeps it and notes its cells within ``cells`` of the new data: the next step predicts
  those only (:meth:`TiledMaps.cells`) and keeps the rest of the tile's map, which the new
  data did not reach, until the tile's turn comes to be predicted whole;
- a tile within reach of an expert that changed (a background move, its training) is
  *reopened*: it takes maps again into a fresh window without burn-in, and shows its previous
  median until that window holds ``min_samples`` maps;
- a tile is *settled* (Alg. 1, line 11, per tile) when its window holds at least
  ``min(min_samples, window)`` maps and its median changed by at most ``tolerance`` (mean
  absolute change of the probability), or after ``max_iterations`` maps since its restart.
  A settled tile keeps only its median, so memory grows with the tiles that changed within the
  window, not with the map times the window.

Every tile that is not settled is due at every step, or with a limit the tiles new data
restarted and then those waiting longest (:meth:`TiledMaps.due`). :meth:`TiledMaps.refresh`
reopens the settled tiles that were predicted longest ago, a few per step, so that what
changes a map slowly and everywhere (the trained experts' theta) reaches every tile in time.
:meth:`TiledMaps.compose` writes the tiles that changed into whole-grid arrays, kept between
steps and re-placed when the grid grows.

"""

from __future__ import annotations

from dataclasses import dataclass
import math

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.models.base import UNOBSERVED_VARIANCE
from imgp_mapping.models.median import MedianMap
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ['TiledMaps']

Key = tuple[int, int]
# World cell names (cell_keys): row and column offset into [0, 2^31), row-major.
_KEY_OFFSET = 1 << 30
_KEY_SPAN = 1 << 31


@dataclass
class _Tile:
    median: MedianMap | None = None  # the window since the last restart or reopening
    prob: NDArray[np.float64] | None = None  # the settled median, or None
    var: NDArray[np.float64] | None = None
    since: int = 0  # maps since the last restart
    updated: int = 0  # the step of the last map
    settled: bool = False
    holding: bool = False  # reopened: shows its settled median until the window is full
    refreshed: bool = False  # reopened by refresh only (nothing near it changed)
    stale: bool = False  # restarted since its last map: it must be predicted
    near: NDArray[np.bool_] | None = None  # stale and showing a map: the cells to predict


def _shows_the_data(tile: _Tile) -> bool:
    """Return True when ``tile`` shows a map made since new data last restarted it."""
    return tile.prob is not None and not tile.stale


class TiledMaps:
    """
    Per-tile medians of the sampled maps of an online session (see the module).

    Parameters
    ----------
    resolution
        cell side [m].
    tile
        tile side [cells].
    burn_in, tolerance, min_samples, window, max_iterations
        the median and its convergence (Alg. 1, lines 10-11), per tile.

    """

    def __init__(self, resolution: float, tile: int, *, burn_in: int, tolerance: float,
                 min_samples: int, window: int, max_iterations: int) -> None:
        self.resolution = float(resolution)
        self.tile = int(tile)
        self.burn_in = int(burn_in)
        self.tolerance = float(tolerance)
        self.min_samples = max(1, int(min_samples))
        self.window = int(window)
        self.max_iterations = int(max_iterations)
        self._tiles: dict[Key, _Tile] = {}
        self._changed: set[Key] = set()
        self._step = 0
        self._grid: GridSpec | None = None
        self._prob: NDArray[np.float64] | None = None
        self._var: NDArray[np.float64] | None = None

    # -- which tiles ----------------------------------------------------------------------

    def keys_near(self, points: NDArray[np.float64], radius: float) -> set[Key]:
        """Return the tiles with a cell centre possibly within ``radius`` of ``points``."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if points.shape[0] == 0:
            return set()
        side = self.tile * self.resolution
        lo = np.floor((points - radius) / side).astype(np.int64)
        hi = np.floor((points + radius) / side).astype(np.int64)
        span = hi - lo + 1
        out: set[Key] = set()
        for s in np.unique(span, axis=0).tolist():
            rows = np.all(span == s, axis=1)
            dx, dy = np.meshgrid(np.arange(s[0]), np.arange(s[1]), indexing='ij')
            offs = np.column_stack([dx.ravel(), dy.ravel()])
            keys = np.unique((lo[rows][:, None, :] + offs[None]).reshape(-1, 2), axis=0)
            out.update((int(a), int(b)) for a, b in keys.tolist())
        return out

    def mark(self, points: NDArray[np.float64], radius: float, *, restart: bool,
             cells: float = 0.0, keep_below: float = 0.0) -> int:
        """
        Restart (new data) or reopen the tiles within ``radius`` of ``points``.

        ``cells`` > 0 (with ``restart``): a restarted tile that shows a map keeps showing it
        and notes its cells whose centre is within ``cells`` of ``points``, to be predicted
        at its next map (:meth:`cells`); 0: the whole tile is predicted. ``keep_below`` > 0:
        of those, the cells it shows below that probability are left out (a tile left with
        none is not restarted by these points).

        """
        keys = self.keys_near(points, radius)
        partial = {k for k in keys if restart and cells > 0 and k in self._tiles
                   and self._tiles[k].prob is not None}
        if partial:
            tree = cKDTree(np.asarray(points, dtype=float).reshape(-1, 2))
            order = sorted(partial)
            dist, _ = tree.query(np.concatenate([self.centres(k) for k in order]),
                                 distance_upper_bound=np.nextafter(cells, np.inf))
            near = np.isfinite(dist).reshape(len(order), self.tile, self.tile)
            for key, reached in zip(order, near):
                shown = self._tiles[key].prob
                if keep_below > 0.0 and shown is not None:
                    reached = reached & ~(shown < keep_below)
                if not reached.any():  # within the radius of no cell centre: left alone
                    keys.discard(key)
                    continue
                tile = self._tiles[key]
                # a tile restarted again before its map holds both data's cells
                tile.near = reached if tile.near is None else tile.near | reached
        for key in keys:
            tile = self._tiles.setdefault(key, _Tile())
            tile.refreshed = False
            if restart:
                tile.median = MedianMap((self.tile, self.tile), burn_in=self.burn_in,
                                        tolerance=self.tolerance,
                                        min_samples=self.min_samples, window=self.window,
                                        dtype=np.float64)
                tile.since = 0
                tile.settled = False
                tile.stale = True
                if key not in partial:  # it shows the latest map, which has the data
                    tile.prob = tile.var = tile.near = None
                tile.holding = False
            elif tile.settled:
                self._reopen(tile)
        return len(keys)

    def cells(self, key: Key) -> tuple[NDArray[np.bool_], NDArray[np.float64],
                                       NDArray[np.float64]] | None:
        """
        Return the cells tile ``key`` must predict and the map it shows, or None for all.

        A tile restarted with ``cells`` (:meth:`mark`) predicts the cells new data reached
        since its last map; its next map is the one it shows with those cells replaced.

        """
        tile = self._tiles[key]
        if not tile.stale or tile.near is None or tile.prob is None or tile.var is None:
            return None
        return tile.near.ravel(), tile.prob, tile.var

    def _reopen(self, tile: _Tile) -> None:
        """Take maps into a fresh window, showing the settled median until it is full."""
        tile.median = MedianMap((self.tile, self.tile), burn_in=0, tolerance=self.tolerance,
                                min_samples=self.min_samples, window=self.window,
                                dtype=np.float64)
        tile.settled = False
        tile.holding = tile.prob is not None

    def refresh(self, count: int) -> int:
        """Reopen up to ``count`` settled tiles, those whose last map is oldest first."""
        if count <= 0:
            return 0
        settled = [(t.updated, k) for k, t in self._tiles.items() if t.settled]
        settled.sort()
        for _, key in settled[:count]:
            self._reopen(self._tiles[key])
            self._tiles[key].refreshed = True
        return min(count, len(settled))

    def settle_all(self) -> None:
        """Settle every tile on the map it shows (the session stopped iterating)."""
        for tile in self._tiles.values():
            if not tile.settled and tile.prob is not None:
                tile.settled, tile.median, tile.holding = True, None, False

    def due(self, limit: int = 0) -> list[Key]:
        """
        Return the tiles to predict this step, sorted: every tile not settled, or ``limit``.

        With ``limit`` > 0, every tile that shows no map since new data restarted it, or shows
        one without the new data's cells (it must be predicted for the map to hold that data),
        then the other unsettled tiles whose last map is oldest, up to ``limit`` tiles'
        worth of cells in all (a tile restarted in part counts as the share of its cells
        it predicts); the others wait for a later step.

        """
        open_ = [(_shows_the_data(t), t.updated, k)
                 for k, t in self._tiles.items() if not t.settled]
        if 0 < limit < len(open_):
            open_.sort()
            must = sum(not shown for shown, _, _ in open_)
            used = sum(self._share(k) for _, _, k in open_[:must])
            open_ = open_[:must + max(int(limit - used), 0)]
        return sorted(k for _, _, k in open_)

    def restarted(self) -> list[Key]:
        """
        Return the tiles that must be predicted for the map to hold the new data, sorted.

        Those :meth:`due` always takes: restarted since their last map, or never predicted.
        """
        return sorted(k for k, t in self._tiles.items()
                      if not t.settled and not _shows_the_data(t))

    def _share(self, key: Key) -> float:
        """Return the share of tile ``key``'s cells its next map predicts."""
        tile = self._tiles[key]
        return 1.0 if not tile.stale or tile.near is None else float(tile.near.mean())

    @property
    def settled(self) -> bool:
        """
        Return True when every tile has settled, or was reopened by :meth:`refresh` only.

        A refreshed tile shows its settled median until its new window is full, so it does
        not hold convergence back: otherwise, with ``refresh`` reopening a few tiles every
        step, every tile would never be settled at once and only ``max_iterations`` would
        end the iterations.

        """
        return all(t.settled or t.refreshed for t in self._tiles.values())

    @property
    def n_tiles(self) -> int:
        """Return the number of tiles that hold a map."""
        return len(self._tiles)

    @property
    def n_windows(self) -> int:
        """Return the number of tiles keeping a window of maps (the memory that varies)."""
        return sum(t.median is not None for t in self._tiles.values())

    def centres(self, key: Key) -> NDArray[np.float64]:
        """Return the ``(tile * tile, 2)`` cell centres of tile ``key``, row by row."""
        t, r = self.tile, self.resolution
        ix = key[0] * t + np.arange(t)
        iy = key[1] * t + np.arange(t)
        xs, ys = np.meshgrid((ix + 0.5) * r, (iy + 0.5) * r)
        return np.column_stack([xs.ravel(), ys.ravel()])

    def cell_keys(self, key: Key) -> NDArray[np.int64]:
        """
        Return the ``(tile * tile,)`` world names of tile ``key``'s cells, row by row.

        A cell's name does not change as the grid grows (the tiles are anchored in the
        world), so the experts can keep its cross-covariances from one step to the next.

        """
        t = self.tile
        ix = key[0] * t + np.arange(t, dtype=np.int64)
        iy = key[1] * t + np.arange(t, dtype=np.int64)
        return ((iy[:, None] + _KEY_OFFSET) * _KEY_SPAN + (ix[None, :] + _KEY_OFFSET)).ravel()

    # -- maps -----------------------------------------------------------------------------

    def update(self, key: Key, prob: NDArray[np.float64], var: NDArray[np.float64]) -> None:
        """Add one sampled map ``(tile, tile)`` of tile ``key`` (it must be due)."""
        tile = self._tiles[key]
        tile.stale, tile.near = False, None
        if tile.median is None:  # first map of a tile marked before any restart
            tile.median = MedianMap((self.tile, self.tile), burn_in=self.burn_in,
                                    tolerance=self.tolerance, min_samples=self.min_samples,
                                    window=self.window, dtype=np.float64)
        median = tile.median
        change = median.update(prob, var)
        tile.since += 1
        self._step += 1
        tile.updated = self._step
        enough = median.samples >= min(self.min_samples, self.window)
        tile.holding = tile.holding and not enough
        if tile.holding:
            tile_prob, tile_var = tile.prob, tile.var
        else:
            tile_prob, tile_var = median.probability, median.variance
        if (enough and change <= self.tolerance) or tile.since >= self.max_iterations:
            tile.settled, tile.refreshed = True, False
            tile.median = None
        tile.prob, tile.var = tile_prob, tile_var
        self._changed.add(key)

    def compose(self, grid: GridSpec
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
        """
        Return the grid's ``prob`` and ``var`` (copies) and their mean absolute change.

        The change is that of the probability since the previous call (``inf`` on the first
        call and when the grid changed).

        """
        change = 0.0
        if self._grid != grid or self._prob is None or self._var is None:
            change = math.inf
            self._replace(grid)
        assert self._prob is not None and self._var is not None
        t = self.tile
        gx = int(round(grid.origin_x / grid.resolution))
        gy = int(round(grid.origin_y / grid.resolution))
        total = 0.0
        for key in self._changed:
            tile = self._tiles[key]
            if tile.prob is None or tile.var is None:
                continue
            c0, r0 = key[0] * t - gx, key[1] * t - gy
            cs, rs = max(c0, 0), max(r0, 0)
            ce, re = min(c0 + t, grid.width), min(r0 + t, grid.height)
            if ce <= cs or re <= rs:
                continue
            block = (slice(rs - r0, re - r0), slice(cs - c0, ce - c0))
            new = tile.prob[block]
            total += float(np.abs(new - self._prob[rs:re, cs:ce]).sum())
            self._prob[rs:re, cs:ce] = new
            self._var[rs:re, cs:ce] = tile.var[block]
        self._changed.clear()
        if math.isfinite(change):
            change = total / max(grid.size, 1)
        return self._prob.copy(), self._var.copy(), change

    def _replace(self, grid: GridSpec) -> None:
        """Place the kept arrays on ``grid`` (a grown grid keeps what the old one held)."""
        prob = np.full(grid.shape, 0.5)
        var = np.full(grid.shape, UNOBSERVED_VARIANCE)
        old, old_grid = self._prob, self._grid
        if old is not None and old_grid is not None and self._var is not None:
            r0 = int(round((old_grid.origin_y - grid.origin_y) / grid.resolution))
            c0 = int(round((old_grid.origin_x - grid.origin_x) / grid.resolution))
            rs, cs = max(r0, 0), max(c0, 0)
            re = min(r0 + old.shape[0], grid.height)
            ce = min(c0 + old.shape[1], grid.width)
            if re > rs and ce > cs:
                prob[rs:re, cs:ce] = old[rs - r0:re - r0, cs - c0:ce - c0]
                var[rs:re, cs:ce] = self._var[rs - r0:re - r0, cs - c0:ce - c0]
            # Only tiles reaching outside the old grid have cells the arrays lack.
            t = self.tile
            ox = int(round(old_grid.origin_x / old_grid.resolution))
            oy = int(round(old_grid.origin_y / old_grid.resolution))
            for key in self._tiles:
                c, r = key[0] * t - ox, key[1] * t - oy
                if c < 0 or r < 0 or c + t > old_grid.width or r + t > old_grid.height:
                    self._changed.add(key)
        else:
            self._changed.update(self._tiles)
        self._grid, self._prob, self._var = grid, prob, var
