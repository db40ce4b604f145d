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
Expert training (Alg. 1, lines 4 and 7).

The hyperparameters, pooled or per expert, the PLSC squashing of Eq. 8, and the split of
experts that grew too large.

"""

from __future__ import annotations

from imgp_mapping.gp.expert import Hyperparameters
from imgp_mapping.gp.kernels import node_distance_blocks
from imgp_mapping.gp.plsc import class_moments, fit_plsc, PLSC, plsc_from_expert
from imgp_mapping.models.imgp.config import IMGPConfig
from imgp_mapping.models.imgp.units import UnitBook
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

__all__ = ['PLSC_POINTS', 'split_large', 'Trainer']

# With ``plsc_free='points'``: the free points along an expert's segments the squashing is
# fitted to, at most (each stands for those it replaces). The mixture refits the pooled
# squashing to every expert whose data changed, every step; all of an expert's points
# (one per 2 m of segment, about as many as its segments) cost the online step about as much
# as the sweep (issue 14), and the two parameters' fit needs far fewer.
PLSC_POINTS = 32


class Trainer:
    """
    Trains the experts of ``book`` and keeps the squashing of their predictions (Eq. 8).

    Parameters
    ----------
    config
        mixture parameters (``learn``, ``hyper_sharing``, ``plsc``, bounds).
    book
        the experts.

    """

    def __init__(self, config: IMGPConfig, book: UnitBook) -> None:
        self.config = config
        self._book = book
        self.plsc: dict[int, PLSC] = {}
        self.pooled = PLSC()
        # The leave-one-out moments of the experts unchanged since they were computed.
        self._loo_cache: dict[int, tuple[NDArray[np.float64], ...]] = {}
        # Experts whose data changed and that a limited training left for later: the
        # training round in which each first waited.
        self._owed: dict[int, int] = {}
        self._round = 0
        # With a limit on the moments recomputed per call: the experts whose cached moments
        # are out of date, and the training round in which each went out of date.
        self._stale: dict[int, int] = {}

    def __setstate__(self, state: dict[str, object]) -> None:
        """Restore a pickled trainer; one saved before the training limit owes nothing."""
        self.__dict__.update({'_owed': {}, '_round': 0, '_stale': {}, **state})

    def plsc_of(self, k: int) -> PLSC:
        """Return the squashing of expert ``k``'s predictions (Eq. 8)."""
        if self.config.plsc == 'pooled':
            return self.pooled
        if k not in self.plsc:
            self.plsc[k] = PLSC()
        return self.plsc[k]

    def train(self, max_iter: int, *, all_experts: bool, changed_only: bool | None = None,
              limit: int = 0, plsc_limit: int = 0) -> None:
        """
        Learn the experts' hyperparameters and the squashing of Eq. 8 (Alg. 1, lines 4, 7).

        ``all_experts``: train every expert, even with ``learn='changed'`` (the initial
        training and the first iteration). ``changed_only``: train only the experts whose
        observations changed (None: as ``learn`` says; the online session's local steps).
        ``limit`` (with ``changed_only``): train at most that many of them, those waiting
        longest first; the others keep their theta (their factors already hold their data)
        and wait for a later call (0: no limit). ``plsc_limit`` (with ``changed_only`` and
        ``plsc='pooled'``): recompute the squashing's moments of at most that many experts,
        those out of date longest first (new experts before any); the others' last moments
        stay in the pooled fit until their turn (0: every expert whose data or theta changed).

        """
        cfg = self.config
        book = self._book
        if changed_only is None:
            changed_only = cfg.learn == 'changed'
        changed_only = changed_only and not all_experts
        self._round += 1
        lagged = changed_only and plsc_limit > 0 and cfg.plsc == 'pooled'
        if cfg.hyper_sharing == 'pooled':
            self._train_pooled(max_iter)
            self._loo_cache.clear()
            self._owed.clear()
        else:
            small = max(cfg.min_expert_size, 2)
            for k in book.dirty:
                self._owed.setdefault(k, self._round)
            chosen: set[int] | None = None
            waiting: list[tuple[int, int]] = []
            if changed_only and limit > 0:
                # experts too small to train keep the defaults: they take no turn
                alive = sorted((r, k) for k, r in self._owed.items()
                               if k in book.experts and book.experts[k].n >= small)
                chosen = {k for _, k in alive[:limit]}
                waiting = alive[limit:]
            for k, expert in book.experts.items():
                if changed_only and k not in (book.dirty if chosen is None else chosen):
                    continue
                if expert.n >= small and max_iter > 0:
                    expert.fit(max_iter=max_iter)
                    self._outdate(k, lagged)
            self._owed = {k: r for r, k in waiting}
        self._fit_plsc(changed_only, plsc_limit if lagged else 0)
        book.dirty.clear()

    def _outdate(self, k: int, lagged: bool) -> None:
        """Mark expert ``k``'s cached moments out of date (dropped, or kept while lagged)."""
        if lagged and k in self._loo_cache:
            self._stale.setdefault(k, self._round)
        else:
            self._loo_cache.pop(k, None)

    def _train_pooled(self, max_iter: int) -> None:
        """Learn one theta for all experts on the sum of their NLMLs (Eq. 9 given ``c``)."""
        cfg = self.config
        book = self._book
        big = [e for e in book.experts.values() if e.n >= max(cfg.min_expert_size, 2)]
        if not big or max_iter <= 0:
            return
        start = big[0].hyper.to_log()
        bounds = cfg.bounds.log_bounds()
        start = np.clip(start, bounds[:, 0], bounds[:, 1])
        free = np.array([True, cfg.learn_signal_var, True])
        dist = [node_distance_blocks(e.nodes) for e in big]

        def objective(v: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            full = start.copy()
            full[free] = v
            total, grad = 0.0, np.zeros(3)
            for e, d in zip(big, dist):
                value, g = e.nlml_and_gradient(full, distances=d)
                total += value
                grad += g
            return total, grad[free]

        res = minimize(objective, start[free], jac=True, method='L-BFGS-B',
                       bounds=bounds[free], options={'maxiter': int(max_iter)})
        best = start.copy()
        best[free] = res.x
        hyper = Hyperparameters.from_log(best)
        book.shared_hyper = hyper
        for e in book.experts.values():
            e.set_hyper(hyper)

    def _fit_plsc(self, changed_only: bool = False, limit: int = 0) -> None:
        cfg = self.config
        book = self._book
        if cfg.plsc == 'expert':
            old = self.plsc if changed_only else {}
            self.plsc = {}
            for k, expert in book.experts.items():
                if k in old and k not in book.dirty and k in self._loo_cache:
                    self.plsc[k] = old[k]  # neither its data nor its theta changed
                    continue
                big = expert.n >= max(cfg.min_expert_size, 2)
                self.plsc[k] = (plsc_from_expert(expert, cfg.plsc_free, PLSC_POINTS) if big
                                else PLSC())
                # Here the cache only marks the experts whose squashing is up to date
                # (training drops the mark, as it drops the pooled path's moments).
                self._loo_cache.setdefault(k, ())
            return
        # The leave-one-out moments of an expert whose data and theta did not change since
        # they were computed are taken from the cache (training drops an expert's entry).
        # With ``limit``, at most that many are recomputed (the new ones first, then those
        # out of date longest) and the others' last moments stand in for theirs.
        for k in self._loo_cache.keys() - book.experts.keys():
            self._loo_cache.pop(k, None)
        for k in self._stale.keys() - book.experts.keys():
            self._stale.pop(k)
        for k in book.dirty:
            self._outdate(k, limit > 0)
        turn: set[int] | None = None
        if limit > 0:
            due = sorted((self._stale.get(k, -1), k) for k, e in book.experts.items()
                         if e.n >= 2 and (k in self._stale or k not in self._loo_cache))
            turn = {k for _, k in due[:limit]}
            for k in turn:
                self._loo_cache.pop(k, None)
                self._stale.pop(k, None)
        else:
            self._stale.clear()
        parts = []
        for k, e in book.experts.items():
            if e.n < 2:
                continue
            if k not in self._loo_cache:
                if turn is not None and k not in turn:
                    continue  # a new expert waiting for its turn
                self._loo_cache[k] = class_moments(e, cfg.plsc_free, PLSC_POINTS)
            parts.append(self._loo_cache[k])
        if parts:
            mu, var, cls = (np.concatenate([p[j] for p in parts]) for j in range(3))
            self.pooled = fit_plsc(mu, var, cls, init=self.pooled)


def split_large(book: UnitBook) -> int:
    """Split experts above ``max_expert_size`` at the median along the principal axis."""
    cap = book.config.max_expert_size
    if cap <= 0:
        return 0
    assert book.obs is not None
    splits = 0
    queue = [k for k, m in book.members.items() if m.shape[0] > cap]
    while queue:
        k = queue.pop()
        members = book.members[k]
        hyper = book.experts[k].hyper
        units = np.unique(book.unit_of[members])
        loc = np.array([book.obs.midpoints[book.units[u]].mean(axis=0) for u in units])
        centred = loc - loc.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        order = np.argsort(centred @ vt[0], kind='stable')
        half = units.shape[0] // 2
        if half == 0:
            continue
        book.drop_expert(k)
        for part in (units[order[:half]], units[order[half:]]):
            obs_idx = np.sort(np.concatenate([book.units[u] for u in part]))
            k_new = book.new_expert(obs_idx, hyper)
            if obs_idx.shape[0] > cap:
                queue.append(k_new)
        splits += 1
    return splits

# -- learning (Alg. 1, lines 4 and 7) ----------------------------------------------------
