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
The log-odds occupancy grid map (OGM), the paper's baseline (Section 4.2, Fig. 3b).

Inverse sensor model (Thrun, Burgard and Fox, *Probabilistic Robotics*, Table 9.1/9.2): every
cell a beam passes through before its end gets ``logit(p_miss)``, the cell holding a hit point
gets ``logit(p_hit)``, and a beam with no return frees every cell up to its free range. The
prior is 0.5 (log-odds 0), which is also the value of a cell that no beam touched.

Beam traversal is exact and vectorised over all beams at once (no per-beam or per-cell Python
loop): a beam's cells are its start cell and the cell it enters at each crossing of a vertical
or horizontal grid line, as in the Amanatides-Woo walk, generated for all crossings of all
beams with ``np.repeat``. Each cell is updated at most once per beam (keys
``beam * n_cells + cell`` are deduplicated), a beam's hit cell is never also freed by the same
beam, and cells outside the grid are dropped. Beams are processed in blocks to bound memory;
counts are accumulated with ``np.bincount``.

The map stores how often each cell was hit and freed and applies the clamping bounds when it
is read. Updates are therefore exact sums that commute: several ``update`` calls give the same
map as one call with all beams, and the two robots' scans may arrive in any order.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Iterator

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams
import numpy as np
from numpy.typing import NDArray

__all__ = ['OccupancyGridMap', 'OGMError', 'SensorModel', 'logit', 'traverse', 'traverse_blocks']


class OGMError(ValueError):
    """An invalid inverse sensor model or map update."""


def logit(p: float) -> float:
    """Return the log-odds ``log(p / (1 - p))`` of a probability."""
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class SensorModel:
    """
    Inverse sensor model and clamping bounds.

    Attributes
    ----------
    p_hit
        occupancy probability given to the cell holding a hit point (> 0.5).
    p_miss
        occupancy probability given to a cell a beam passes through (< 0.5).
    clamp
        ``(p_min, p_max)`` bounds of a cell's occupancy probability (the defaults are
            OctoMap's, 0.12 and 0.97).

    """

    p_hit: float = 0.7
    p_miss: float = 0.4
    clamp: tuple[float, float] = (0.12, 0.97)

    def __post_init__(self) -> None:
        if not (0.5 < self.p_hit < 1.0):
            msg = f'p_hit must be in (0.5, 1), got {self.p_hit!r}'
            raise OGMError(msg)
        if not (0.0 < self.p_miss < 0.5):
            msg = f'p_miss must be in (0, 0.5), got {self.p_miss!r}'
            raise OGMError(msg)
        lo, hi = self.clamp
        if not (0.0 < lo < 0.5 < hi < 1.0):
            msg = f'clamp must satisfy 0 < p_min < 0.5 < p_max < 1, got {self.clamp!r}'
            raise OGMError(msg)


def traverse_blocks(grid: GridSpec, beams: Beams, *, max_pieces: int = 1_000_000
                    ) -> Iterator[tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """
    Yield the cells blocks of beams free and hit (exact traversal, vectorised over beams).

    Parameters
    ----------
    grid
        the grid.
    beams
        the beams.
    max_pieces
        bound on the beam pieces (cell visits) processed at once, bounding memory.

    Yields
    ------
    free_cells
        flat row-major indices of the cells each beam of the block passes through before its
        end, once per beam, excluding the beam's own hit cell; cells inside the grid only.
    hit_cells
        flat indices of the block's hit cells inside the grid (one per returned beam).

    """
    n = len(beams)
    ncells = grid.size
    offset = np.array([grid.origin_x, grid.origin_y])
    p0 = (beams.origins - offset) / grid.resolution                  # (n, 2) in cell units
    p1 = (beams.endpoints - offset) / grid.resolution
    c0 = np.floor(p0).astype(np.int64)
    c1 = np.floor(p1).astype(np.int64)
    crossings = np.abs(c1 - c0)                                      # (n, 2) lines crossed
    pieces = crossings.sum(axis=1) + 1                               # cells entered per beam

    def flat(cell: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        inside = ((cell[:, 0] >= 0) & (cell[:, 0] < grid.width)
                  & (cell[:, 1] >= 0) & (cell[:, 1] < grid.height))
        return cell[:, 1] * grid.width + cell[:, 0], inside

    # Blocks of consecutive beams with about ``max_pieces`` pieces each.
    block_id = (np.cumsum(pieces) - 1) // max(int(max_pieces), 1)
    starts = np.flatnonzero(np.diff(block_id, prepend=-1))
    for a, b in zip(starts, np.append(starts[1:], n)):
        idx = np.arange(a, b)
        hit_flat, hit_in = flat(c1[a:b])
        hit_ok = beams.hit[a:b] & hit_in
        # The start cell, then the cell entered at every crossing of a grid line: a straight
        # beam enters each cell once, so these are its cells (Amanatides-Woo, all at once).
        cols, rows, owners = [c0[a:b, 0]], [c0[a:b, 1]], [idx]
        for axis in (0, 1):
            k = crossings[a:b, axis]
            total = int(k.sum())
            if total == 0:
                continue
            owner = np.repeat(idx, k)
            j = np.arange(total) - np.repeat(np.cumsum(k) - k, k)     # 0..k-1 within a beam
            step = np.sign(p1[owner, axis] - p0[owner, axis]).astype(np.int64)
            line = np.minimum(c0[owner, axis], c1[owner, axis]) + 1 + j
            t = (line - p0[owner, axis]) / (p1[owner, axis] - p0[owner, axis])
            other = 1 - axis
            q = p0[owner, other] + t * (p1[owner, other] - p0[owner, other])
            # On the other axis, the cell the beam is in just after the crossing (a beam through
            # an exact corner enters the diagonal cell).
            down = p1[owner, other] < p0[owner, other]
            across = np.where(down, np.ceil(q) - 1, np.floor(q)).astype(np.int64)
            lo = np.minimum(c0[owner, other], c1[owner, other])
            hi = np.maximum(c0[owner, other], c1[owner, other])
            across = np.clip(across, lo, hi)
            along = np.where(step > 0, line, line - 1)
            cols.append(along if axis == 0 else across)
            rows.append(across if axis == 0 else along)
            owners.append(owner)
        cell_xy = np.column_stack([np.concatenate(cols), np.concatenate(rows)])
        own = np.concatenate(owners)
        cell, inside = flat(cell_xy)
        # A beam's hit cell is occupied, not freed, by that beam.
        inside &= ~(beams.hit[own] & (cell_xy == c1[own]).all(axis=1))
        # Corner crossings name a cell twice: count each cell once per beam.
        # (A sort, not np.unique, which is hash-based and much slower on numpy >= 2.3.)
        key = np.sort(own[inside] * ncells + cell[inside])
        key = key[np.r_[True, key[1:] != key[:-1]]] if key.size else key
        yield (key % ncells).astype(np.intp), hit_flat[hit_ok].astype(np.intp)


def traverse(grid: GridSpec, beams: Beams) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Return all of :func:`traverse_blocks`'s ``(free_cells, hit_cells)``, concatenated."""
    parts = list(traverse_blocks(grid, beams))
    if not parts:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    return (np.concatenate([f for f, _ in parts]), np.concatenate([h for _, h in parts]))


class OccupancyGridMap:
    """
    Log-odds occupancy grid map.

    Parameters
    ----------
    grid
        the map's grid.
    p_hit, p_miss, clamp
        inverse sensor model, see :class:`SensorModel`.

    """

    def __init__(self, grid: GridSpec, *, p_hit: float = 0.7, p_miss: float = 0.4,
                 clamp: tuple[float, float] = (0.12, 0.97)) -> None:
        self.grid = grid
        self.model = SensorModel(p_hit=p_hit, p_miss=p_miss, clamp=clamp)
        self.hits = np.zeros(grid.shape, dtype=np.int64)
        self.misses = np.zeros(grid.shape, dtype=np.int64)
        self.n_beams = 0

    def update(self, beams: Beams) -> None:
        """Integrate beams (Probabilistic Robotics, Table 9.1, with the sensor model above)."""
        if len(beams) == 0:
            return
        if not (np.isfinite(beams.origins).all() and np.isfinite(beams.endpoints).all()):
            msg = 'beam origins and endpoints must be finite'
            raise OGMError(msg)
        size = self.grid.size
        for free_cells, hit_cells in traverse_blocks(self.grid, beams):
            self.misses += np.bincount(free_cells, minlength=size).reshape(self.grid.shape)
            self.hits += np.bincount(hit_cells, minlength=size).reshape(self.grid.shape)
        self.n_beams += len(beams)

    @property
    def log_odds(self) -> NDArray[np.float64]:
        """``(height, width)`` clamped log-odds of occupancy (0 = unknown)."""
        m = self.model
        raw = self.hits * logit(m.p_hit) + self.misses * logit(m.p_miss)
        return np.clip(raw, logit(m.clamp[0]), logit(m.clamp[1]))

    def probability(self) -> NDArray[np.float64]:
        """``(height, width)`` occupancy probability in [0, 1]; 0.5 where unobserved."""
        return 1.0 / (1.0 + np.exp(-self.log_odds))

    def observed(self) -> NDArray[np.bool_]:
        """``(height, width)`` True for cells that at least one beam hit or passed through."""
        return (self.hits + self.misses) > 0
