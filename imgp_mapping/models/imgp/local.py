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
Local iterations of OM_IMGP: a step's work follows what changed, not the size of the map.

One :meth:`LocalSteps.step` is Alg. 1's lines 6-7 on a part of the mixture:

- the sweep visits the units within the gate's reach (``gate_cutoff * phi``) of the units
  added recently, each in ``settle`` sweeps (new data needs a few sweeps to settle in, as
  Alg. 1's burn-in does offline), and a bounded ``background`` of the others drawn at random,
  so that the whole partition keeps mixing at a constant cost per step. With ``limit``, a step
  sweeps at most that many of the units near new data, those swept least first (ties at
  random); the others wait, their sweeps still owed. Without it, while data arrive every step
  the units of the last ``settle`` batches are all swept, which with large batches is the
  whole map: slow steps make large batches and large batches make slow steps. Moves do not
  spread the sweep: at equilibrium the sampler keeps moving units on the experts' borders
  everywhere, and following those moves would sweep the whole map again;
- only the experts whose observations changed are trained (``learn='changed'``), with
  ``train_limit`` at most that many a step, those waiting longest first (the others keep
  their theta a little longer: their factors hold their new data already);
- the step returns the *changed region*: points on the units added and on the units near
  new data that moved (the background's moves are left to the session's slow refresh: they
  are few per step, anywhere, and each would reopen a gate's reach of map). A cell's
  prediction depends only on the experts with a unit within the gate's reach of it (the
  gate gives the others no weight, Eq. 16); of those, what changes it is the data
  near it (the experts' length-scales are a fraction of the reach) and their theta, which the
  trained experts move by a little. So the cells within :attr:`LocalSteps.reach` of the region
  are the ones to predict again; the rest of a changed expert's area changes by its theta's
  drift only, which the online session's tiles take up by a slow refresh
  (:mod:`imgp_mapping.online.tiles`). ``changed_region='experts'`` returns the points of
  every changed expert instead (exact, and as wide as the experts).

What is global still: the pooled squashing of Eq. 8 (``plsc='pooled'``) is refitted to every
expert's cached leave-one-out moments each step (two parameters, whose change a few units
barely move); one pooled theta (``hyper_sharing='pooled'``) changes every expert, which the
``'experts'`` region takes as every expert changed. Units are found near points through a
:class:`~imgp_mapping.geometry.spatial_hash.SpatialHash` of the units' segments, built on the
first step and extended as units arrive.

"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from imgp_mapping.geometry.spatial_hash import segment_points, SpatialHash
from imgp_mapping.models.imgp.mixture import IMGPMap, IterationStats
import numpy as np
from numpy.typing import NDArray

__all__ = ['LocalStep', 'LocalSteps']


@dataclass(frozen=True)
class LocalStep:
    """
    What one local step did.

    Attributes
    ----------
    stats
        the iteration's counts and timings (``updated``: units swept); None for
        :meth:`LocalSteps.take_fresh`, which sweeps nothing.
    region
        ``(m, 2)`` points [m] whose surroundings within :attr:`LocalSteps.reach` may have
        changed their prediction.
    fresh
        ``(f, 2)`` points on the units added since the last step (part of ``region``).
    fresh_start, fresh_end
        ``(s, 2)`` each: the segments of those units' observations (a point where equal).

    """

    stats: IterationStats | None
    region: NDArray[np.float64]
    fresh: NDArray[np.float64]
    fresh_start: NDArray[np.float64]
    fresh_end: NDArray[np.float64]

    def joined(self, fresh: LocalStep) -> LocalStep:
        """Return this sweep (:meth:`LocalSteps.sweep`) with what ``fresh`` took added."""
        return LocalStep(stats=self.stats,
                         region=np.concatenate([self.region, fresh.region, fresh.fresh]),
                         fresh=fresh.fresh, fresh_start=fresh.fresh_start,
                         fresh_end=fresh.fresh_end)


class LocalSteps:
    """
    Runs :class:`IMGPMap` iterations on the units near what changed (see the module).

    Parameters
    ----------
    model
        the mixture, with data or without.
    background
        units of the rest swept per step, drawn at random.
    settle
        sweeps owed to a unit near new data.
    limit
        most units near new data swept per step (0: all of them).
    nearby
        sweeps owed to a unit within reach of new data that is not new itself (0: ``settle``,
        as the new ones).
    train_limit
        most experts trained per step, those whose data changed longest ago first (0: every
        expert whose data changed).
    plsc_limit
        most experts whose moments of the pooled squashing are recomputed per step, those
        out of date longest first (0: every expert whose data or theta changed).
    changed_region
        ``'units'``: the region is the units added and moved; ``'experts'``: every unit of
        the experts that changed.

    """

    def __init__(self, model: IMGPMap, *, background: int, settle: int = 15, limit: int = 0,
                 nearby: int = 0, train_limit: int = 0, plsc_limit: int = 0,
                 changed_region: Literal['units', 'experts'] = 'units') -> None:
        self.model = model
        cfg = model.config
        #: the gate's reach [m]: a unit farther from a point gives it no gate weight
        self.reach = float(cfg.gate_cutoff * cfg.phi)
        self.spacing = self.reach / 2.0
        self.background = int(background)
        self._index = SpatialHash(self.reach)
        self._indexed = 0
        self.settle = max(1, int(settle))
        self.limit = max(0, int(limit))
        self.nearby = self.settle if nearby <= 0 else min(int(nearby), self.settle)
        self.train_limit = max(0, int(train_limit))
        self.plsc_limit = max(0, int(plsc_limit))
        self.changed_region = changed_region
        # units near recent data and the sweeps they are still owed
        self._active = np.zeros(0, dtype=np.intp)
        self._left = np.zeros(0, dtype=np.intp)

    def _points(self, obs_idx: NDArray[np.intp]) -> tuple[NDArray[np.float64],
                                                          NDArray[np.intp]]:
        """Return points on observations ``obs_idx`` and the observation of each."""
        obs = self.model.book.obs
        if obs is None or obs_idx.shape[0] == 0:
            return np.zeros((0, 2)), np.zeros(0, dtype=np.intp)
        points, seg = segment_points(obs.start[obs_idx], obs.end[obs_idx], self.spacing)
        return points, obs_idx[seg]

    def _unit_obs(self, units: NDArray[np.intp]) -> NDArray[np.intp]:
        book = self.model.book
        if units.shape[0] == 0:
            return np.zeros(0, dtype=np.intp)
        return np.concatenate([book.units[u] for u in units.tolist()])

    def _index_new_units(self) -> None:
        book = self.model.book
        n = book.n_units
        if n == self._indexed:
            return
        points, obs_idx = self._points(self._unit_obs(np.arange(self._indexed, n)))
        self._index.add(book.unit_of[obs_idx], points)
        self._indexed = n

    def _experts_of(self, units: NDArray[np.intp]) -> NDArray[np.intp]:
        book = self.model.book
        first = np.fromiter((book.units[u][0] for u in units.tolist()), dtype=np.intp,
                            count=units.shape[0])
        return book.labels[first]

    def _owed(self) -> NDArray[np.intp] | slice:
        """Return which of the units near new data this step sweeps (``limit``)."""
        n = self._active.shape[0]
        if self.limit == 0 or n <= self.limit:
            return slice(None)
        tie = self.model.rng.random(n)
        return np.lexsort((tie, -self._left))[:self.limit]

    @property
    def owed(self) -> int:
        """Units near new data still owed a sweep."""
        return int(self._active.shape[0])

    def step(self) -> LocalStep:
        """Sweep the units near what changed plus a background share; train what changed."""
        fresh = self.take_fresh()
        return self.sweep().joined(fresh)

    def take_fresh(self) -> LocalStep:
        """
        Take the units added since the last call: index them and owe them their sweeps.

        The first half of :meth:`step`, without a sweep (``stats`` is None). Its ``region``
        is the fresh units' observations at the spacing of the changed region (``fresh``
        samples them along the units, at the same spacing, for the restarts).

        """
        model, book = self.model, self.model.book
        model.take_fresh_units()  # the units added since the last step, the first batch too:
        fresh = np.arange(self._indexed, book.n_units, dtype=np.intp)
        self._index_new_units()
        fresh_obs = self._unit_obs(fresh)
        fresh_points, _ = self._points(fresh_obs)
        if fresh.shape[0]:
            near = np.union1d(self._index.query(fresh_points, self.reach), fresh)
            owed = np.where(np.isin(near, fresh), self.settle, self.nearby)
            # a unit already owed more sweeps keeps them
            had = np.isin(self._active, near)
            if had.any():
                pos = np.searchsorted(near, self._active[had])
                owed[pos] = np.maximum(owed[pos], self._left[had])
            self._active = np.concatenate([self._active[~had], near])
            self._left = np.concatenate([self._left[~had], owed.astype(np.intp)])
        region, _ = self._points(np.unique(fresh_obs))
        obs = book.obs
        segments = ((obs.start[fresh_obs], obs.end[fresh_obs]) if obs is not None
                    else (np.zeros((0, 2)), np.zeros((0, 2))))
        return LocalStep(stats=None, region=region, fresh=fresh_points,
                         fresh_start=segments[0], fresh_end=segments[1])

    def _changed_experts_obs(self) -> list[NDArray[np.intp]]:
        """Return the observations of the experts that changed (``changed_region='experts'``)."""
        if self.changed_region != 'experts':
            return []
        model, book = self.model, self.model.book
        changed = (book.experts.keys() if model.config.hyper_sharing == 'pooled'
                   else model.changed)  # one pooled theta: every expert changed
        return [book.members[k] for k in sorted(changed)]

    def sweep(self, phase: Literal['both', 'sweep', 'train'] = 'both') -> LocalStep:
        """
        Sweep the units owed sweeps (at most ``limit``) and a background share, then train.

        The second half of :meth:`step`: its ``region`` holds the points of the units near
        new data that moved, and ``fresh`` nothing. ``phase`` ``'sweep'`` or ``'train'``:
        one of the two halves (:meth:`IMGPMap.iterate`), the sweep's first.

        """
        model, book = self.model, self.model.book
        none = np.zeros((0, 2))
        if phase == 'train':
            stats = model.iterate(None, changed_only=True, train_limit=self.train_limit,
                                  plsc_limit=self.plsc_limit, phase='train')
            region, _ = self._points(np.unique(np.concatenate(
                [np.zeros(0, dtype=np.intp), *self._changed_experts_obs()])))
            return LocalStep(stats=stats, region=region, fresh=none, fresh_start=none,
                             fresh_end=none)
        n = book.n_units
        chosen = self._owed()
        active = local = np.sort(self._active[chosen])
        self._left[chosen] -= 1
        self._active, self._left = self._active[self._left > 0], self._left[self._left > 0]
        spare = n - local.shape[0]
        if spare > 0 and self.background > 0:
            draw = model.rng.choice(n, size=min(n, self.background + local.shape[0]),
                                    replace=False)
            others = draw[~np.isin(draw, local)][:self.background]
            local = np.union1d(local, others)
        order = model.rng.permutation(local)
        before = self._experts_of(order)
        stats = model.iterate(order, changed_only=True, train_limit=self.train_limit,
                              plsc_limit=self.plsc_limit, phase=phase)
        moved = order[self._experts_of(order) != before]
        changed_obs = [self._unit_obs(moved[np.isin(moved, active)]),
                       *self._changed_experts_obs()]
        region, _ = self._points(np.unique(np.concatenate(changed_obs)))
        return LocalStep(stats=stats, region=region, fresh=none, fresh_start=none,
                         fresh_end=none)
