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
Admission: a beam joins the training set only when it adds information (issue 14, point 1).

The world is cut into square *admission cells* of edge ``cell`` (independent of the map's
grid), and two sparse counters remember, per cell, how many admitted beams ended in it and how
many admitted free segments crossed it. A beam offered to :meth:`Admission.offer` is judged by
``rule``:

``'none'``
    every valid beam is admitted (the paper: the training set grows with time).
``'endpoints'``
    a beam with a return is admitted when its end point lands in a cell that holds fewer than
    ``hits`` admitted end points.
``'coverage'``
    a beam is admitted when its free segment crosses at least ``fresh_cells`` cells that fewer
    than ``crossings`` admitted segments have crossed.
``'both'``
    admitted when either test says so.

A beam without a return has no end point: under ``'endpoints'`` and ``'both'`` it is judged by
coverage alone. A beam whose origin or end point is not finite (or lies beyond 2^30 cells) is
rejected and counted in ``invalid``; it never reaches the counters.

The counters are sorted ``int64`` cell keys with their counts (:class:`CellCounts`), so memory
grows with the cells the admitted beams touched, not with the time spent; the same scan offered
again finds its cells full and adds nothing. Each offer is vectorised over its beams: the free
segments are sampled every half cell (a straight segment meets a cell in one run of samples,
so consecutive duplicates are the only ones), and within one offer the beams are judged in
order, each counting the earlier beams of the offer as if they had been admitted (exact for
``'endpoints'``; for ``'coverage'`` it errs towards rejecting a beam that only repeats its
neighbours). Offers are processed in chunks of at most :data:`CHUNK` beams, each judged after
the previous chunk's admitted beams are counted.

"""

from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Literal

from imgp_mapping.geometry.observations import Beams
from imgp_mapping.options import option, OptionGroup, validate
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['Admission', 'AdmissionOptions', 'AdmissionError', 'AdmissionRule', 'CellCounts',
           'RULES']

AdmissionRule = Literal['none', 'endpoints', 'coverage', 'both']
RULES: tuple[str, ...] = ('none', 'endpoints', 'coverage', 'both')

#: beams judged at once (bounds the memory of the segment samples)
CHUNK = 8192
#: cell indices must lie in ``(-LIMIT, LIMIT)`` to fit a key
LIMIT = 2**30


class AdmissionError(ValueError):
    """Invalid admission options or beam arrays of the wrong shape."""


@dataclass(frozen=True)
class AdmissionOptions(OptionGroup):
    """
    Options of :class:`Admission` (validated on construction).

    The defaults admit every beam (``'none'``, the paper); the ``real_laser`` profile sets the
    rule measured on the CARMEN logs (``docs/results.md``, "Admission").

    """

    rule: AdmissionRule = option(
        'none', "which beams join the training set: 'none' (every beam), 'endpoints' (end "
        "point in a cell with fewer than admission_hits), 'coverage' (free segment crosses "
        "admission_fresh_cells cells crossed fewer than admission_crossings times), 'both' "
        '(either)')
    cell: float = option(0.1, 'edge of the admission cells [m]', low=0.005, high=10.0)
    hits: int = option(1, "'endpoints': admitted end points a cell holds before it refuses "
                       'more', low=1, high=1_000_000)
    crossings: int = option(1, "'coverage': admitted free segments that cross a cell before "
                            'it is covered', low=1, high=1_000_000)
    fresh_cells: int = option(2, "'coverage': uncovered cells a free segment must cross to be "
                              'admitted', low=1, high=1_000_000)
    max_hit_weight: float = option(
        1.0, "'endpoints', 'both': each admitted hit stands for the hits its cell was offered, "
        'shared among the admitted ones, up to this many (a second point beside it, a unit of '
        "its own, carries all but one); applied by map-log's batch engine once every beam is "
        'offered, the session uses 1; 1: each hit only itself', low=1.0, high=1e6)

    def __post_init__(self) -> None:
        validate(self, AdmissionError)


#: The flat names the session, the node and map-log give the options (``--admission``).
ADMISSION_NAMES: dict[str, str] = {'rule': 'admission', 'cell': 'admission_cell',
                                   'hits': 'admission_hits',
                                   'crossings': 'admission_crossings',
                                   'fresh_cells': 'admission_fresh_cells',
                                   'max_hit_weight': 'admission_max_hit_weight'}


class CellCounts:
    """
    A sparse per-cell counter: sorted ``int64`` keys and their counts.

    Memory is 16 bytes per cell counted; a lookup is a binary search of sorted queries, an
    update an in-place increment plus a merge of the new cells.
    """

    def __init__(self) -> None:
        self.keys: NDArray[np.int64] = np.zeros(0, dtype=np.int64)
        self.counts: NDArray[np.int64] = np.zeros(0, dtype=np.int64)

    def __len__(self) -> int:
        return int(self.keys.shape[0])

    def _find(self, uniq: NDArray[np.int64]) -> tuple[NDArray[np.intp], NDArray[np.bool_]]:
        pos = np.searchsorted(self.keys, uniq)
        if self.keys.shape[0] == 0:
            return pos, np.zeros(uniq.shape, dtype=bool)
        return pos, self.keys[np.minimum(pos, self.keys.shape[0] - 1)] == uniq

    def get(self, uniq: NDArray[np.int64]) -> NDArray[np.int64]:
        """Return the counts of the sorted, distinct keys ``uniq`` (0 where never counted)."""
        pos, found = self._find(uniq)
        out = np.zeros(uniq.shape, dtype=np.int64)
        out[found] = self.counts[pos[found]]
        return out

    def add(self, uniq: NDArray[np.int64], inc: NDArray[np.int64]) -> None:
        """Add ``inc`` to the counts of the sorted, distinct keys ``uniq`` (0: no change)."""
        some = inc > 0
        uniq, inc = uniq[some], inc[some]
        if uniq.shape[0] == 0:
            return
        pos, found = self._find(uniq)
        self.counts[pos[found]] += inc[found]
        new = ~found
        if new.any():
            self.keys = np.insert(self.keys, pos[new], uniq[new])
            self.counts = np.insert(self.counts, pos[new], inc[new])


def _group(keys: NDArray[np.int64]
           ) -> tuple[NDArray[np.int64], NDArray[np.intp], NDArray[np.intp]]:
    """
    Return ``(uniq, group, rank)`` of ``keys``.

    ``uniq`` holds the distinct keys sorted, ``keys == uniq[group]``, and ``rank[i]`` counts
    the ``j < i`` with ``keys[j] == keys[i]``.
    """
    n = keys.shape[0]
    order = np.argsort(keys)
    sk = keys[order]
    first = np.ones(n, dtype=bool)
    first[1:] = sk[1:] != sk[:-1]
    starts = np.flatnonzero(first)
    group = np.empty(n, dtype=np.intp)
    group[order] = np.cumsum(first) - 1
    # a stable sort of the small group ids (a radix sort when they fit 16 bits)
    small = group.astype(np.uint16) if starts.shape[0] <= 65536 else group
    stable = np.argsort(small, kind='stable')
    rank = np.empty(n, dtype=np.intp)
    rank[stable] = np.arange(n) - starts[group[stable]]
    return sk[starts], group, rank


class Admission:
    """
    Decide which offered beams join the training set (module docstring).

    Attributes
    ----------
    offered, admitted, rejected
        beams offered, admitted and rejected since construction (``offered = admitted +
        rejected``).
    invalid
        rejected beams whose origin or end point was not finite (or out of reach of the keys).
    seconds
        time spent in :meth:`offer` [s].

    """

    def __init__(self, config: AdmissionOptions = AdmissionOptions()) -> None:
        self.config = config
        self.offered = 0
        self.admitted = 0
        self.rejected = 0
        self.invalid = 0
        self.seconds = 0.0
        self._hits = CellCounts()
        self._crossings = CellCounts()
        # every valid hit offered, per cell (kept only for max_hit_weight)
        self._offered_hits = CellCounts()

    @property
    def cells(self) -> int:
        """Return the cells held by the counters (their memory is 16 bytes each)."""
        return len(self._hits) + len(self._crossings) + len(self._offered_hits)

    @property
    def weighs_hits(self) -> bool:
        """Return whether admitted hits stand for refused ones (``max_hit_weight`` > 1)."""
        return self.config.max_hit_weight > 1.0 and self.config.rule in ('endpoints', 'both')

    def hit_weights(self, end_points: ArrayLike) -> NDArray[np.float64]:
        """
        Return each admitted hit's weight: its cell's offered hits over its admitted ones.

        ``end_points``: ``(m, 2)`` the admitted hits' end points. The weight is clipped to
        ``[1, max_hit_weight]``; 1 everywhere unless :attr:`weighs_hits`. A wall seen a
        thousand times then weighs more than one seen twice, though its cell keeps only
        ``hits`` of them (issue 17).
        """
        end = np.asarray(end_points, dtype=float).reshape(-1, 2)
        if not self.weighs_hits or end.shape[0] == 0:
            return np.ones(end.shape[0])
        uniq, group, _ = _group(self._keys(end))
        ratio = (self._offered_hits.get(uniq).astype(float)
                 / np.maximum(self._hits.get(uniq), 1))[group]
        return np.clip(ratio, 1.0, self.config.max_hit_weight)

    def offer(self, origin: ArrayLike, end_points: ArrayLike,
              hit_mask: ArrayLike) -> NDArray[np.bool_]:
        """
        Judge beams, count the admitted ones, and return the ``(n,)`` admitted mask.

        Parameters
        ----------
        origin
            ``(2,)`` sensor position of a scan, or ``(n, 2)`` one per beam [m].
        end_points
            ``(n, 2)`` hit points, or the end of the free range for no return [m].
        hit_mask
            ``(n,)`` True where the beam returned.

        """
        tic = time.perf_counter()
        end = np.asarray(end_points, dtype=float)
        if end.ndim != 2 or end.shape[1] != 2:
            msg = f'end_points must be (n, 2), got shape {end.shape}'
            raise AdmissionError(msg)
        n = end.shape[0]
        hit = np.asarray(hit_mask)
        if hit.shape != (n,):
            msg = f'hit_mask must be ({n},), got shape {hit.shape}'
            raise AdmissionError(msg)
        hit = hit.astype(bool)
        org = np.asarray(origin, dtype=float)
        if org.shape == (2,):
            org = np.broadcast_to(org, (n, 2))
        elif org.shape != (n, 2):
            msg = f'origin must be (2,) or ({n}, 2), got shape {org.shape}'
            raise AdmissionError(msg)
        cell = self.config.cell
        with np.errstate(invalid='ignore', over='ignore'):
            valid = (np.all(np.abs(org) < (LIMIT - 1) * cell, axis=1)
                     & np.all(np.abs(end) < (LIMIT - 1) * cell, axis=1))
        admitted = np.zeros(n, dtype=bool)
        if self.config.rule == 'none':
            admitted = valid
        else:
            index = np.flatnonzero(valid)
            for s in range(0, index.shape[0], CHUNK):
                part = index[s:s + CHUNK]
                admitted[part] = self._judge(org[part], end[part], hit[part])
        n_admitted = int(np.count_nonzero(admitted))
        self.offered += n
        self.admitted += n_admitted
        self.rejected += n - n_admitted
        self.invalid += n - int(np.count_nonzero(valid))
        self.seconds += time.perf_counter() - tic
        return admitted

    def admit(self, beams: Beams) -> Beams:
        """Offer ``beams`` (:meth:`offer`) and return the admitted ones."""
        keep = self.offer(beams.origins, beams.endpoints, beams.hit)
        if keep.all():
            return beams
        return Beams(beams.origins[keep], beams.endpoints[keep], beams.hit[keep])

    def _keys(self, xy: NDArray[np.float64]) -> NDArray[np.int64]:
        ij = np.floor(xy / self.config.cell).astype(np.int64) + LIMIT
        return (ij[:, 0] << 32) | ij[:, 1]

    def _judge(self, org: NDArray[np.float64], end: NDArray[np.float64],
               hit: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Return which of the (finite) beams to admit, and count them."""
        c = self.config
        n = org.shape[0]
        by_end = np.zeros(n, dtype=bool)
        e_uniq, e_group, e_rank = _group(self._keys(end[hit]))
        if c.rule in ('endpoints', 'both'):
            by_end[hit] = self._hits.get(e_uniq)[e_group] + e_rank < c.hits
        # under 'endpoints' only the no-return beams are judged by coverage, so only they and
        # the beams admitted by their end points need their cells
        judged = np.ones(n, dtype=bool) if c.rule != 'endpoints' else ~hit
        sampled = np.flatnonzero(judged | by_end)
        beam, keys = self._segment_cells(org[sampled], end[sampled], hit[sampled])
        beam = sampled[beam]
        s_uniq, s_group, s_rank = _group(keys)
        by_cover = np.zeros(n, dtype=bool)
        if judged.any():
            fresh = self._crossings.get(s_uniq)[s_group] + s_rank < c.crossings
            n_fresh = np.bincount(beam, weights=fresh & judged[beam], minlength=n)
            by_cover = judged & (n_fresh >= c.fresh_cells)
        admit = by_end | by_cover
        if self.weighs_hits:
            self._offered_hits.add(e_uniq, np.bincount(e_group, minlength=e_uniq.shape[0]))
        self._hits.add(e_uniq, np.bincount(e_group[admit[hit]], minlength=e_uniq.shape[0]))
        self._crossings.add(s_uniq, np.bincount(s_group[admit[beam]],
                                                minlength=s_uniq.shape[0]))
        return admit

    def _segment_cells(self, org: NDArray[np.float64], end: NDArray[np.float64],
                       hit: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
        """
        Return ``(beam, key)``: the cells each beam's free segment crosses, in beam order.

        A grid traversal at cell spacing (as Bresenham's line): the segment is sampled where
        its major axis crosses each column (or row) of cells, one cell per column, so no cell
        repeats along a beam (a corner the line only clips may be missed). A returned beam's
        segment stops half a cell short of its end point, so that the end point's own cell
        counts as crossed only when the segment passes through it.
        """
        cell = self.config.cell
        d = end - org
        full = np.hypot(d[:, 0], d[:, 1])
        length = np.where(hit, np.maximum(full - 0.5 * cell, 0.0), full)
        major = np.maximum(np.maximum(np.abs(d[:, 0]), np.abs(d[:, 1])), 1e-300)
        # samples at k * cell along the major axis, k = 0 .. steps - 1
        span = length * major / np.maximum(full, 1e-300)
        steps = (np.floor(span / cell) + 1).astype(np.intp)
        total = int(steps.sum())
        k = np.arange(total, dtype=np.float64)
        k -= np.repeat((np.cumsum(steps) - steps).astype(np.float64), steps)
        ix = np.floor(np.repeat(org[:, 0] / cell, steps) + k * np.repeat(d[:, 0] / major, steps))
        iy = np.floor(np.repeat(org[:, 1] / cell, steps) + k * np.repeat(d[:, 1] / major, steps))
        keys = ((ix.astype(np.int64) + LIMIT) << 32) | (iy.astype(np.int64) + LIMIT)
        return np.repeat(np.arange(org.shape[0]), steps), keys
