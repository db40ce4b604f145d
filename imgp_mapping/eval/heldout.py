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
Held-out accuracy of a map on a real log, in the protocol of the Hilbert-maps public code.

The protocol (Ramos & Ott, RSS 2015, and the GP / Hilbert-map literature that uses their
code), so that figures stand beside published ones:

1. Beam ``i`` of an ``n``-beam scan points at ``theta - pi/2 + i * pi / n``
   (the ``'half_open'`` convention of :mod:`imgp_mapping.files.logs.carmen`,
   :data:`PROTOCOL_ANGLES`), whatever convention the map itself was trained with. The split
   takes each scan's own angles, so read a CARMEN log in that convention for it; a format that
   logs its angles (a rosbag2 ``LaserScan``) is used as it is.
2. Readings over ``max_range`` = 40 m are dropped (so are the no-return readings, ``+inf``).
3. ``floor(0.1 * scans / 40)`` non-overlapping blocks of 40 consecutive scans are held out;
   the seed picks them uniformly among all non-overlapping placements. The map is trained on
   the other scans.
4. Test points: every kept beam of a held-out scan gives its endpoint, labelled occupied,
   and ``max(1, floor(r / 2))`` free points at distances drawn uniformly from
   ``[0, r - 0.1)`` along the beam.
5. The score is the AUC (:func:`imgp_mapping.eval.roc.auc`, ties counted as one half) of the
   map's occupancy probability at the test points. A grid map is
   read at a point by bilinear interpolation between cell centres (default) or by the value of
   the cell containing it (``'nearest'``); a point outside the map reads 0.5 (unknown).

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Literal, Sequence

from imgp_mapping.eval.roc import auc
from imgp_mapping.files.logs.base import LogScan
from imgp_mapping.geometry.grid import GridSpec
import numpy as np
from numpy.typing import NDArray

__all__ = ['HeldoutConfig', 'HeldoutError', 'HeldoutSplit', 'Lookup', 'choose_blocks',
           'heldout_split', 'lookup', 'PROTOCOL_ANGLES', 'score_map']

Lookup = Literal['bilinear', 'nearest']
LOOKUPS: tuple[str, ...] = ('bilinear', 'nearest')
#: the CARMEN beam-angle convention of step 1 (reader option ``convention``)
PROTOCOL_ANGLES = 'half_open'


class HeldoutError(ValueError):
    """Invalid held-out protocol options or data."""


@dataclass(frozen=True)
class HeldoutConfig:
    """
    Parameters of the protocol (defaults: the Hilbert-maps code).

    Attributes
    ----------
    block
        scans per held-out block.
    fraction
        ``floor(fraction * scans / block)`` blocks are held out.
    max_range
        readings over this are dropped from the test set [m].
    free_spacing
        one free test point per this many metres of range (at least one) [m].
    stop_short
        free test points are drawn from ``[0, r - stop_short)`` [m].

    """

    block: int = 40
    fraction: float = 0.1
    max_range: float = 40.0
    free_spacing: float = 2.0
    stop_short: float = 0.1

    def __post_init__(self) -> None:
        if self.block < 1:
            msg = f'block must be >= 1, got {self.block!r}'
            raise HeldoutError(msg)
        if not (0 < self.fraction < 1):
            msg = f'fraction must be in (0, 1), got {self.fraction!r}'
            raise HeldoutError(msg)
        if not (self.max_range > 0 and self.free_spacing > 0 and self.stop_short >= 0):
            msg = (f'need max_range > 0, free_spacing > 0, stop_short >= 0, got '
                   f'{(self.max_range, self.free_spacing, self.stop_short)!r}')
            raise HeldoutError(msg)

    def n_blocks(self, n_scans: int) -> int:
        """Return ``floor(fraction * n_scans / block)``."""
        return int(math.floor(self.fraction * n_scans / self.block + 1e-12))


@dataclass(frozen=True)
class HeldoutSplit:
    """
    Held-out scans and their test points.

    Attributes
    ----------
    blocks
        inclusive ``(first, last)`` scan index of each held-out block, sorted.
    heldout
        ``(k,)`` held-out scan indices, sorted.
    points
        ``(m, 2)`` test points [m].
    occupied
        ``(m,)`` True for beam endpoints, False for free points.

    """

    blocks: tuple[tuple[int, int], ...]
    heldout: NDArray[np.intp]
    points: NDArray[np.float64]
    occupied: NDArray[np.bool_]

    @property
    def n_points(self) -> int:
        """Return the number of test points."""
        return int(self.occupied.shape[0])

    def is_heldout(self, n_scans: int) -> NDArray[np.bool_]:
        """``(n_scans,)`` mask of the held-out scans."""
        mask = np.zeros(n_scans, dtype=bool)
        mask[self.heldout] = True
        return mask


def choose_blocks(n_scans: int, n_blocks: int, block: int,
                  rng: np.random.Generator) -> tuple[tuple[int, int], ...]:
    """
    Choose non-overlapping blocks of consecutive scans, uniformly among all placements.

    Stars and bars: ``n_blocks`` sorted distinct slots ``s_j`` in
    ``range(n_scans - n_blocks * (block - 1))`` give the starts ``s_j + j * (block - 1)``.
    """
    free = n_scans - n_blocks * (block - 1)
    if n_blocks < 0 or (n_blocks > 0 and free < n_blocks):
        msg = f'cannot place {n_blocks!r} blocks of {block!r} scans in {n_scans!r} scans'
        raise HeldoutError(msg)
    slots: list[int] = (np.sort(rng.choice(free, size=n_blocks, replace=False)).tolist()
                        if n_blocks else [])
    return tuple((int(s) + j * (block - 1), int(s) + j * (block - 1) + block - 1)
                 for j, s in enumerate(slots))


def heldout_split(scans: Sequence[LogScan], *, rng: np.random.Generator,
                  config: HeldoutConfig = HeldoutConfig()) -> HeldoutSplit:
    """
    Hold out blocks of scans and draw their test points (steps 1-4 of the protocol).

    Parameters
    ----------
    scans
        every scan of the log, in order (``scans[i].index == i`` is not required; blocks are
        positions in this sequence), with the protocol's beam angles (step 1).
    rng
        picks the blocks, then the free points' distances.
    config
        the protocol's parameters.

    """
    n = len(scans)
    blocks = choose_blocks(n, config.n_blocks(n), config.block, rng)
    held = np.concatenate([np.arange(a, b + 1) for a, b in blocks]).astype(np.intp) \
        if blocks else np.zeros(0, dtype=np.intp)
    pts: list[NDArray[np.float64]] = []
    occ: list[NDArray[np.bool_]] = []
    for i in held:
        scan = scans[int(i)]
        r = np.asarray(scan.ranges, dtype=float)
        angles = scan.pose[2] + np.asarray(scan.angles, dtype=float)
        keep = np.isfinite(r) & (r <= config.max_range)
        r, angles = r[keep], angles[keep]
        direction = np.column_stack([np.cos(angles), np.sin(angles)])
        origin = np.array(scan.pose[:2], dtype=float)
        counts = np.maximum(1, np.floor(r / config.free_spacing)).astype(np.intp)
        beam = np.repeat(np.arange(r.shape[0]), counts)
        upper = np.maximum(r[beam] - config.stop_short, 0.0)
        dist = rng.uniform(0.0, 1.0, size=beam.shape[0]) * upper
        pts += [origin + r[:, None] * direction, origin + dist[:, None] * direction[beam]]
        occ += [np.ones(r.shape[0], dtype=bool), np.zeros(beam.shape[0], dtype=bool)]
    points = np.concatenate(pts).reshape(-1, 2) if pts else np.zeros((0, 2))
    occupied = np.concatenate(occ).astype(bool) if occ else np.zeros(0, dtype=bool)
    return HeldoutSplit(blocks, held, points, occupied)


def lookup(grid: GridSpec, values: NDArray[np.float64], points: NDArray[np.float64], *,
           method: Lookup = 'bilinear', outside: float = 0.5) -> NDArray[np.float64]:
    """
    Read a ``(H, W)`` grid map at ``(m, 2)`` points [m]; return ``(m,)`` values.

    ``'bilinear'`` interpolates between the four surrounding cell centres (clamped at the
    border); ``'nearest'`` takes the containing cell. Points outside the grid read ``outside``.
    """
    values = np.asarray(values, dtype=float)
    if values.shape != grid.shape:
        msg = f'map shape {values.shape!r} does not match grid {grid.shape!r}'
        raise HeldoutError(msg)
    if method not in LOOKUPS:
        msg = f'lookup must be one of {LOOKUPS}, got {method!r}'
        raise HeldoutError(msg)
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    rows, cols = grid.world_to_index(points)
    inside = grid.contains(rows, cols)
    out = np.full(points.shape[0], float(outside))
    if method == 'nearest':
        out[inside] = values[rows[inside], cols[inside]]
        return out
    # continuous cell coordinates with cell centres at integers
    u = (points[inside, 0] - grid.origin_x) / grid.resolution - 0.5
    v = (points[inside, 1] - grid.origin_y) / grid.resolution - 0.5
    u = np.clip(u, 0.0, grid.width - 1.0)
    v = np.clip(v, 0.0, grid.height - 1.0)
    c0 = np.minimum(np.floor(u).astype(np.intp), max(grid.width - 2, 0))
    r0 = np.minimum(np.floor(v).astype(np.intp), max(grid.height - 2, 0))
    c1 = np.minimum(c0 + 1, grid.width - 1)
    r1 = np.minimum(r0 + 1, grid.height - 1)
    fu, fv = u - c0, v - r0
    out[inside] = ((1 - fv) * ((1 - fu) * values[r0, c0] + fu * values[r0, c1])
                   + fv * ((1 - fu) * values[r1, c0] + fu * values[r1, c1]))
    return out


def score_map(split: HeldoutSplit, grid: GridSpec, probability: NDArray[np.float64], *,
              method: Lookup = 'bilinear') -> float:
    """Return the held-out AUC of a ``(H, W)`` probability map (step 5 of the protocol)."""
    return auc(lookup(grid, probability, split.points, method=method), split.occupied)
