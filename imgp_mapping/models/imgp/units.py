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
Indicator units and who is in which expert (the state Alg. 1's sampler changes).

A unit is what shares one indicator ``c``: a beam's hit and its free segment
(:func:`beam_units`), or one observation. :class:`UnitBook` keeps the units, every
observation's expert and position in it, the experts and their members, and applies the moves
of a batch of units (:meth:`UnitBook.apply`, one edit per changed expert; a sequential step is
a batch of one). The gate is told of every change.

"""

from __future__ import annotations

import math
from typing import Protocol

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.expert import GPExpert, Hyperparameters
from imgp_mapping.gp.kernels import kernel_factory
from imgp_mapping.models.imgp.config import IMGPConfig
import numpy as np
from numpy.typing import NDArray
from scipy.cluster.vq import kmeans2
from scipy.spatial import cKDTree

__all__ = ['beam_units', 'ExpertListener', 'UnitBook']

# An expert whose change is at most this share of the observations it keeps is updated
# incrementally (O(n^2) per row) rather than refactorised (O(n^3) and every kernel entry).
_INCREMENTAL_SHARE = 0.125


class ExpertListener(Protocol):
    """What follows the experts' membership (the gate's fields)."""

    def set_expert(self, k: int, units: NDArray[np.intp]) -> None:
        """Follow expert ``k``, which now holds exactly ``units``."""

    def drop_expert(self, k: int) -> None:
        """Forget expert ``k``."""

    def move(self, u: int, old: int, new: int) -> None:
        """Follow unit ``u`` from expert ``old`` (-1: none) to ``new`` (-1: a new one)."""


class UnitBook:
    """
    Indicator units, the experts and the assignment of units to experts.

    Parameters
    ----------
    config
        mixture parameters (units, expert construction, partition).
    listener
        told of every change of an expert's members.

    """

    def __init__(self, config: IMGPConfig, listener: ExpertListener) -> None:
        self.config = config
        self.listener = listener
        self.obs: Observations | None = None
        self.labels = np.zeros(0, dtype=np.intp)
        self.pos = np.zeros(0, dtype=np.intp)
        self.unit_of = np.zeros(0, dtype=np.intp)
        self.units: list[NDArray[np.intp]] = []
        # (units, 2) observations of every unit (-1: a one-observation unit's second).
        self.unit_pair = np.zeros((0, 2), dtype=np.intp)
        self.experts: dict[int, GPExpert] = {}
        self.members: dict[int, NDArray[np.intp]] = {}
        self.next_id = 0
        self.n_assigned = 0
        # Experts whose observations changed since their last training (learn='changed').
        self.dirty: set[int] = set()
        # Pooled hyperparameters (hyper_sharing='pooled'), which new experts start from.
        self.shared_hyper: Hyperparameters | None = None

    @property
    def n_units(self) -> int:
        """Return the number of indicator units."""
        return len(self.units)

    @property
    def new_hyper(self) -> Hyperparameters:
        """Return the hyperparameters a new expert starts with."""
        return self.shared_hyper or self.config.hyper

    def expert_of(self, u: int) -> int:
        """Return the expert of unit ``u`` (-1: none yet)."""
        return int(self.labels[self.units[u][0]])

    def add(self, obs: Observations, groups: list[NDArray[np.intp]]) -> None:
        """Append observations ``obs``, grouped into new units ``groups`` (no expert yet)."""
        n_old = self.labels.shape[0]
        u_old = self.n_units
        self.obs = obs if self.obs is None else Observations.concat([self.obs, obs])
        unit_of = np.empty(len(obs), dtype=np.intp)
        pair = np.full((len(groups), 2), -1, dtype=np.intp)
        for g, members in enumerate(groups):
            unit_of[members] = u_old + g
            self.units.append(members + n_old)
            if members.shape[0] <= 2:
                pair[g, :members.shape[0]] = members + n_old
        self.unit_of = np.concatenate([self.unit_of, unit_of])
        self.unit_pair = np.concatenate([self.unit_pair, pair])
        self.labels = np.concatenate([self.labels, np.full(len(obs), -1, dtype=np.intp)])
        self.pos = np.concatenate([self.pos, np.full(len(obs), -1, dtype=np.intp)])

    # -- experts -----------------------------------------------------------------------------

    def new_expert(self, members: NDArray[np.intp], hyper: Hyperparameters) -> int:
        """Open an expert on observations ``members``; return its id."""
        assert self.obs is not None
        cfg = self.config
        k = self.next_id
        self.next_id += 1
        members = np.asarray(members, dtype=np.intp)
        self.experts[k] = GPExpert(self.obs.subset(members), hyper=hyper,
                                   kernel=kernel_factory(cfg.cross_precision),
                                   quadrature=cfg.quadrature, bounds=cfg.bounds,
                                   learn_signal_var=cfg.learn_signal_var,
                                   length_prior=cfg.length_prior)
        self.members[k] = members
        self.labels[members] = k
        self.pos[members] = np.arange(members.shape[0])
        self.listener.set_expert(k, np.unique(self.unit_of[members]))
        self.dirty.add(k)
        return k

    def drop_expert(self, k: int) -> None:
        """Forget expert ``k`` (its observations' labels are the caller's)."""
        del self.experts[k]
        del self.members[k]
        self.dirty.discard(k)
        self.listener.drop_expert(k)

    def partition(self, units: NDArray[np.intp], hyper: Hyperparameters,
                  rng: np.random.Generator) -> None:
        """
        K-means ``units`` into new experts of about ``initial_expert_size`` observations.

        Alg. 1, line 3 for the first batch; the parallel sampler partitions the new units
        that drew a new expert the same way.

        """
        assert self.obs is not None
        cfg = self.config
        points = self.obs.end if cfg.initial_partition == 'endpoints' else self.obs.midpoints
        members = [self.units[u] for u in units.tolist()]
        n = sum(m.shape[0] for m in members)
        k = max(1, min(units.shape[0], math.ceil(n / cfg.initial_expert_size)))
        groups = np.zeros(units.shape[0], dtype=np.intp)
        if k > 1:
            groups = kmeans(np.array([points[m].mean(axis=0) for m in members]), k, rng)
        order = np.argsort(groups, kind='stable')
        for part in np.split(order, np.flatnonzero(np.diff(groups[order])) + 1):
            idx = np.sort(np.concatenate([members[i] for i in part.tolist()]))
            self.new_expert(idx, hyper)
            self.n_assigned += idx.shape[0]

    # -- moves -------------------------------------------------------------------------------

    def apply(self, units: NDArray[np.intp], old: NDArray[np.intp], new: NDArray[np.intp]
              ) -> NDArray[np.int64]:
        """
        Move ``units`` from experts ``old`` (-1: none yet) to ``new`` (-1: a new expert each).

        A move to the expert a unit has, or of a lone unit to a new expert (the one it has),
        is no move. Every changed expert is edited once: by the incremental updates of its
        factor (:meth:`GPExpert.remove`, :meth:`GPExpert.append`) when it has a factor and
        few of its observations change (a sequential step moves one unit, whose next step
        reads the factors at once), otherwise by :meth:`GPExpert.edit`, which drops the
        factor to be rebuilt when it is next used (a batch changes many observations, and
        the changed experts are trained next). Emptied experts are dropped.

        Returns
        -------
        counts
            ``(3,)`` units moved, experts created, experts removed.

        """
        assert self.obs is not None
        size = np.fromiter((self.units[u].shape[0] for u in units.tolist()), dtype=np.intp,
                           count=units.shape[0])
        held = np.fromiter((self.members[a].shape[0] if a >= 0 else 0 for a in old.tolist()),
                           dtype=np.intp, count=units.shape[0])
        moves = (new != old) | (old < 0)
        moves &= ~((new < 0) & (old >= 0) & (held == size))
        units, old, new = units[moves], old[moves], new[moves]
        created = removed = 0
        leaving: dict[int, list[NDArray[np.intp]]] = {}
        joining: dict[int, list[NDArray[np.intp]]] = {}
        opening: list[int] = []
        for u, a, b in zip(units.tolist(), old.tolist(), new.tolist()):
            members = self.units[u]
            if a >= 0:
                leaving.setdefault(a, []).append(members)
            else:
                self.n_assigned += members.shape[0]  # a new unit joins the mixture
            if b >= 0:
                joining.setdefault(b, []).append(members)
            else:
                opening.append(u)
            self.listener.move(u, a, b)
        changed = sorted(set(leaving) | set(joining))
        # Positions first: the edits below renumber the experts they touch.
        drops = {k: self.pos[np.concatenate(leaving[k])] for k in leaving}
        for k in leaving:
            gone = np.concatenate(leaving[k])
            self.labels[gone] = -1
            self.pos[gone] = -1
        for k in changed:
            drop = drops.get(k, np.zeros(0, dtype=np.intp))
            came = (np.concatenate(joining[k]) if k in joining
                    else np.zeros(0, dtype=np.intp))
            kept = np.delete(self.members[k], drop)
            if kept.size + came.size == 0:
                self.drop_expert(k)
                removed += 1
                continue
            expert = self.experts[k]
            if expert.factorised and drop.size + came.size <= _INCREMENTAL_SHARE * kept.size:
                expert.remove(drop)
                expert.append(self.obs.subset(came))
            else:
                expert.edit(drop, self.obs.subset(came))
            members = np.concatenate([kept, came])
            self.members[k] = members
            self.labels[members] = k
            self.pos[members] = np.arange(members.shape[0])
            self.dirty.add(k)
        hyper = self.new_hyper
        for u in opening:
            self.new_expert(self.units[u], hyper)
            created += 1
        return np.array([units.shape[0], created, removed], dtype=np.int64)


def kmeans(points: NDArray[np.float64], k: int, rng: np.random.Generator, *,
           max_seeding: float = 2e9, iterations: int = 10) -> NDArray[np.intp]:
    """
    Return k-means labels of ``points`` (Alg. 1, line 3), seeded by k-means++.

    scipy's ``kmeans2`` seeds in O(k^2 n), hours for a whole log's 3,000 experts; beyond
    ``max_seeding`` operations the seeding keeps each point's distance to its nearest seed
    (O(k n)) and Lloyd's steps assign points through a k-d tree of the centroids.

    """
    seed = int(rng.integers(2 ** 31 - 1))
    n = points.shape[0]
    if float(k) * k * n <= max_seeding:
        _, labels = kmeans2(points, k, minit='++', seed=seed)
        return np.asarray(labels, dtype=np.intp)
    gen = np.random.default_rng(seed)
    centres = np.empty((k, points.shape[1]))
    centres[0] = points[gen.integers(n)]
    d2 = ((points - centres[0]) ** 2).sum(axis=1)
    for i in range(1, k):
        total = float(d2.sum())
        j = (int(np.searchsorted(np.cumsum(d2), gen.random() * total)) if total > 0
             else int(gen.integers(n)))
        centres[i] = points[min(j, n - 1)]
        np.minimum(d2, ((points - centres[i]) ** 2).sum(axis=1), out=d2)
    labels = np.zeros(n, dtype=np.intp)
    for _ in range(iterations):
        _, labels = cKDTree(centres).query(points, k=1)
        labels = np.asarray(labels, dtype=np.intp)
        counts = np.bincount(labels, minlength=k)
        used = counts > 0
        for dim in range(points.shape[1]):
            sums = np.bincount(labels, weights=points[:, dim], minlength=k)
            centres[used, dim] = sums[used] / counts[used]
    # Number the non-empty clusters 0..K-1, as kmeans2's labels may skip none.
    _, labels = np.unique(labels, return_inverse=True)
    return labels.astype(np.intp)


def beam_units(obs: Observations, *, max_gap: float = 1.0, tolerance: float = 1e-6
               ) -> list[NDArray[np.intp]]:
    """
    Group each hit point with the free segment of the same beam.

    The segment of a returned beam ends a little short of its hit, on the same ray
    (:func:`~imgp_mapping.geometry.observations.beams_to_observations`); a segment whose end lies
    within
    ``max_gap`` of a hit, pointing at it, is that hit's segment.

    Parameters
    ----------
    obs
        observations.
    max_gap
        longest gap between a segment's end and its hit [m].
    tolerance
        largest sine of the angle between the segment and the segment-end-to-hit direction.

    Returns
    -------
    units
        index arrays of 1 or 2 observations (hit first), covering every observation once.

    """
    n = len(obs)
    pts = np.flatnonzero(~obs.is_segment)
    seg = np.flatnonzero(obs.is_segment)
    partner = np.full(n, -1, dtype=np.intp)
    if pts.size and seg.size:
        tree = cKDTree(obs.start[pts])
        kq = min(4, pts.size)
        dist, j = tree.query(obs.end[seg], k=kq, distance_upper_bound=max_gap)
        dist, j = dist.reshape(seg.size, kq), j.reshape(seg.size, kq)
        d = obs.end[seg] - obs.start[seg]
        for c in range(kq):
            ok = np.isfinite(dist[:, c])
            s_idx, h_idx = seg[ok], pts[j[ok, c]]
            g = obs.start[h_idx] - obs.end[s_idx]
            dd = d[ok]
            nd = np.linalg.norm(dd, axis=1) * np.maximum(np.linalg.norm(g, axis=1), 1e-12)
            cross = np.abs(dd[:, 0] * g[:, 1] - dd[:, 1] * g[:, 0])
            good = (cross <= tolerance * nd) & ((dd * g).sum(axis=1) >= 0)
            for s_i, h_i in zip(s_idx[good].tolist(), h_idx[good].tolist()):
                if partner[h_i] < 0 and partner[s_i] < 0:
                    partner[h_i] = s_i
                    partner[s_i] = h_i
    units: list[NDArray[np.intp]] = []
    for i in range(n):
        p = int(partner[i])
        if p < 0:
            units.append(np.array([i], dtype=np.intp))
        elif p > i:
            units.append(np.array([i, p], dtype=np.intp))
    return units
