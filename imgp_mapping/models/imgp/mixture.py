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
OM_IMGP: occupancy maps with an infinite mixture of Gaussian-process experts (Alg. 1).

Every training observation carries an indicator ``c_i`` naming its expert; each expert is a
:class:`~imgp_mapping.gp.expert.GPExpert` on its own observations with its own hyperparameters.

- Line 3: the first batch is partitioned by k-means on the units' end points.
- Line 6: a Gibbs sweep resamples every indicator from Eq. 17,
  ``p(c_i = k | ...) ~ N(y_i; mu_k(x_i), var_k(x_i) + sn2_k) n_-i,k(X, phi) / (n - 1 + alpha)``,
  with the gate of :mod:`imgp_mapping.models.imgp.gates.graph`; an observation's own expert
  contributes its
  closed-form leave-one-out moments, a new expert the prior predictive under the default
  hyperparameters with weight ``alpha / (n - 1 + alpha)``. A move updates the two experts'
  factorisations incrementally (``append`` / ``remove``); an emptied expert is dropped.
- Line 7: experts with at least ``min_expert_size`` observations take ``learn_iters``
  warm-started optimiser steps on their marginal likelihood; smaller ones keep the defaults.
- Lines 8-9: test indicators are drawn from the gate (Eq. 16) per cell and each cell is
  predicted by its expert through Eq. 8 (``prediction='median'``, the paper's way), or the
  experts' probabilities are mixed with the gate's weights (``prediction='mixture'``).
- Lines 10-11: :class:`MedianMap` keeps the element-wise median after a burn-in and tests
  convergence.

Choices beyond the paper (each an option of :class:`IMGPConfig`, measured on the two-robot
scenario at 0.2 m, seeds 0 and 1, up to 30 iterations; OM_GP scores 0.934 there):

- Indicator units (``units``). Per observation, Eq. 17 can sort the data by class: an expert
  of hits alone (a constant +1) or of free segments alone explains its labels almost exactly,
  and a cell gated to a hits-only expert reads occupied. With unbounded expert learning and a
  k-means start on midpoints this took the AUC to 0.69-0.80. A beam's hit and free segment
  therefore share one indicator and are resampled together (a blocked Gibbs step with their
  joint predictive density); beams without return are units of one segment. With the default
  bounds the per-observation sampler does almost as well (AUC 0.928-0.929 against
  0.930-0.934).
- Segment location in the gate (``gate_location``): the average of ``K_phi`` over nodes along
  the segment (AUC 0.930-0.934) rather than its midpoint (0.919-0.925, but a third cheaper).
- Initial partition (``initial_partition``): k-means on segment end points, so each expert
  starts with a stretch of obstacle and the beams that see it.
- Squashing (``plsc``): one PLSC fitted to the pooled leave-one-out moments of all experts, so
  the sampled experts share one decision threshold.
- At scale: an expert that grows past ``max_expert_size`` after a sweep is split in two at the
  median of its units' locations along its principal axis, both halves keeping its
  hyperparameters, so the cost per iteration stays near linear in the number of observations.

"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
import functools
import math
import time
from typing import Any, Iterable, Iterator

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.expert import GPExpert, Hyperparameters
from imgp_mapping.gp.kernels import (expand_observations, node_cross_covariance,
                                     node_distance_blocks, NodeSet)
from imgp_mapping.gp.plsc import fit_plsc, loo_class_moments, PLSC, plsc_from_expert
from imgp_mapping.models.imgp.config import IMGPConfig, IMGPError, PREDICTION_MODES, PredictionMode
from imgp_mapping.models.imgp.gates.field import FieldGate
from imgp_mapping.models.imgp.gates.graph import DirichletGate
import numpy as np
from numpy.typing import NDArray
from scipy.cluster.vq import kmeans2
from scipy.linalg import cho_solve
from scipy.linalg.lapack import dpotri, dtrtrs
from scipy.optimize import minimize
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

try:
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
    ThreadpoolController = None

__all__ = ['beam_units', 'IMGPConfig', 'IMGPError', 'IMGPMap', 'IMGPResult', 'IterationStats',
           'MedianMap', 'run_imgp']

_LOG_2PI = math.log(2.0 * math.pi)


@functools.lru_cache(maxsize=1)
def _controller() -> Any:
    return None if ThreadpoolController is None else ThreadpoolController()


@contextlib.contextmanager
def _one_blas_thread() -> Iterator[None]:
    """Limit BLAS to one thread: the experts' matrices are small (:mod:`~.gp.expert`)."""
    ctl = _controller()
    if ctl is None:
        yield
        return
    with ctl.limit(limits=1, user_api='blas'):
        yield


def _single_blas(func: Any) -> Any:
    """Run a method under :func:`_one_blas_thread`."""
    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with _one_blas_thread():
            return func(*args, **kwargs)
    return wrapper


def _factor(expert: GPExpert) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return an expert's cached Cholesky factor and ``K^-1 y``."""
    return expert.chol, expert.alpha


def _small_cross(kern: Any, a: NodeSet, b: NodeSet) -> NDArray[np.float64]:
    """
    Return ``W_a^T K(nodes_a, nodes_b) W_b`` for a small ``a`` (one Gibbs unit).

    The same sum as :func:`imgp_mapping.gp.kernels.node_cross_covariance`, without the block
    machinery that pays off only for large ``a``.

    """
    k = kern.from_distance(cdist(a.nodes, b.nodes))
    k = np.add.reduceat(k * b.weights[None, :], b.starts, axis=1) if len(b) else k[:, :0]
    return np.add.reduceat(k * a.weights[:, None], a.starts, axis=0)


def _lower_solve(chol: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve ``L x = b`` with LAPACK, without copying a C-ordered ``L`` (as scipy does)."""
    if chol.flags.c_contiguous:
        x, _ = dtrtrs(chol.T, b, lower=0, trans=1)
    else:
        x, _ = dtrtrs(chol, b, lower=1)
    return x


@dataclass(frozen=True)
class IterationStats:
    """
    What one Gibbs iteration (Alg. 1, lines 6-7) did.

    Attributes
    ----------
    timings
        ``{'clustering', 'learning'}`` seconds of the sweep and of expert training.
    n_experts
        experts after the iteration.
    moves
        observations that changed expert.
    created
        experts opened by the sweep (Eq. 16's new expert).
    removed
        experts emptied by the sweep.
    splits
        experts split for exceeding ``max_expert_size``.
    updated
        units the sweep visited (all of them unless ``sweep_fraction`` < 1).

    """

    timings: dict[str, float]
    n_experts: int
    moves: int
    created: int
    removed: int
    splits: int
    updated: int = 0


class IMGPMap:
    """
    The infinite mixture of GP experts over a growing set of observations (Alg. 1).

    Parameters
    ----------
    config
        mixture parameters.
    rng
        the only source of randomness: the same seed gives the same map.

    """

    def __init__(self, config: IMGPConfig = IMGPConfig(), *, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._gate = DirichletGate(config.gate_config())
        self._fgate: FieldGate | None = None
        if config.gate_backend == 'field':
            self._fgate = FieldGate(config.gate_config(), spacing=config.gate_spacing)
        self._obs: Observations | None = None
        self._labels = np.zeros(0, dtype=np.intp)
        self._pos = np.zeros(0, dtype=np.intp)
        # Indicator units: a beam's hit and free segment share one indicator (units='beam').
        self._unit_of = np.zeros(0, dtype=np.intp)
        self._units: list[NDArray[np.intp]] = []
        # (units, 2) observations of every unit (-1: a one-observation unit's second).
        self._unit_pair = np.zeros((0, 2), dtype=np.intp)
        self._prior_cov: dict[int, NDArray[np.float64]] = {}
        self._experts: dict[int, GPExpert] = {}
        self._members: dict[int, NDArray[np.intp]] = {}
        self._plsc: dict[int, PLSC] = {}
        self._pooled = PLSC()
        self._next_id = 0
        self._n_assigned = 0
        self._point_cache: tuple[int, bytes, object] | None = None
        self._node_cache: dict[float, NodeSet] = {}
        self._unit_nodes: dict[tuple[float, int, int], NodeSet] = {}
        self._unit_gate: dict[int, tuple[NDArray[np.intp], NDArray[np.float64]]] = {}
        self._prior_self: dict[tuple[int, float, float], NDArray[np.float64]] = {}
        self._shared_hyper: Hyperparameters | None = None
        # Experts whose observations changed since their last training, and the leave-one-out
        # moments of the others (learn='changed').
        self._dirty: set[int] = set()
        self._loo_cache: dict[int, tuple[NDArray[np.float64], ...]] = {}
        self._fresh_units: list[int] = []
        self.iterations = 0

    # -- state -------------------------------------------------------------------------------

    @property
    def n_experts(self) -> int:
        """Return the number of experts."""
        return len(self._experts)

    @property
    def n_observations(self) -> int:
        """Return the number of training observations."""
        return int(self._labels.shape[0])

    @property
    def n_units(self) -> int:
        """Return the number of indicator units (beams, or observations)."""
        return len(self._units)

    @property
    def observations(self) -> Observations:
        """All training observations, in the order added."""
        if self._obs is None:
            return Observations.empty()
        return self._obs

    @property
    def labels(self) -> NDArray[np.intp]:
        """``(n,)`` expert id of every observation (ids are not contiguous)."""
        return self._labels.copy()

    @property
    def experts(self) -> dict[int, GPExpert]:
        """Return the experts by id (do not modify)."""
        return dict(self._experts)

    @property
    def gate(self) -> DirichletGate | FieldGate:
        """Return the gate over the training observations (its backend's class)."""
        return self._gate if self._fgate is None else self._fgate

    def expert_sizes(self) -> NDArray[np.intp]:
        """``(K,)`` observations per expert, in id order."""
        return np.array([self._members[k].shape[0] for k in sorted(self._members)],
                        dtype=np.intp)

    def members(self, k: int) -> NDArray[np.intp]:
        """Return the observations of expert ``k``, in the expert's order."""
        return self._members[k].copy()

    # -- building ----------------------------------------------------------------------------

    def _new_expert(self, members: NDArray[np.intp], hyper: Hyperparameters) -> int:
        assert self._obs is not None
        cfg = self.config
        k = self._next_id
        self._next_id += 1
        members = np.asarray(members, dtype=np.intp)
        self._experts[k] = GPExpert(self._obs.subset(members), hyper=hyper,
                                    quadrature=cfg.quadrature, bounds=cfg.bounds,
                                    learn_signal_var=cfg.learn_signal_var,
                                    length_prior=cfg.length_prior)
        self._members[k] = members
        self._labels[members] = k
        self._pos[members] = np.arange(members.shape[0])
        if self._fgate is not None:
            self._fgate.set_expert(k, np.unique(self._unit_of[members]))
        self._dirty.add(k)
        return k

    def _drop_expert(self, k: int) -> None:
        del self._experts[k]
        del self._members[k]
        self._plsc.pop(k, None)
        self._dirty.discard(k)
        self._loo_cache.pop(k, None)
        if self._fgate is not None:
            self._fgate.drop_expert(k)

    @_single_blas
    def add(self, obs: Observations) -> None:
        """
        Add training observations (Alg. 1, lines 3-4 on the first call).

        The first batch is partitioned by k-means and its experts are trained. Later batches
        join the existing mixture one unit at a time by the Gibbs conditional (Eq. 17) and
        are swept with the rest by :meth:`iterate`.

        Parameters
        ----------
        obs
            new observations, in the segment form of earlier batches. With
            ``units='beam'`` a hit and the free segment of the same beam (found by
            :func:`beam_units`) share one indicator.

        """
        if len(obs) == 0:
            return
        first = self._obs is None or len(self._obs) == 0
        if not first:
            assert self._obs is not None
            if obs.segment_form != self._obs.segment_form:
                msg = (f'segment form {obs.segment_form!r} differs from the map form '
                       f'{self._obs.segment_form!r}')
                raise IMGPError(msg)
        n_old = self.n_observations
        u_old = self.n_units
        self._obs = obs if first else Observations.concat([self.observations, obs])
        if self._fgate is None:
            self._gate.add(obs)
        self._point_cache = None
        # Old observations keep their nodes; the gate rows near the new ones change.
        for level, ns in self._node_cache.items():
            self._node_cache[level] = NodeSet.concat(ns, expand_observations(
                obs, length_scale=level, quadrature=self.config.sweep_quadrature))
        if self._fgate is None:
            # Only units with an observation whose gate row changed need new neighbour lists.
            for u in np.unique(self._unit_of[self._gate.changed]).tolist():
                self._unit_gate.pop(u, None)
        if self.config.units == 'beam':
            groups = beam_units(obs)
        else:
            groups = [np.array([i], dtype=np.intp) for i in range(len(obs))]
        if self._fgate is not None:
            self._fgate.add_units(obs, groups)
        unit_of = np.empty(len(obs), dtype=np.intp)
        pair = np.full((len(groups), 2), -1, dtype=np.intp)
        for g, members in enumerate(groups):
            unit_of[members] = u_old + g
            self._units.append(members + n_old)
            if members.shape[0] <= 2:
                pair[g, :members.shape[0]] = members + n_old
        self._unit_of = np.concatenate([self._unit_of, unit_of])
        self._unit_pair = np.concatenate([self._unit_pair, pair])
        self._labels = np.concatenate([self._labels, np.full(len(obs), -1, dtype=np.intp)])
        self._pos = np.concatenate([self._pos, np.full(len(obs), -1, dtype=np.intp)])
        if first:
            self._initial_partition()
            return
        if self.config.sampler == 'parallel':
            self._parallel_gibbs(np.arange(u_old, self.n_units))
        else:
            for u in range(u_old, self.n_units):
                self._gibbs_step(u)
        self._fresh_units.extend(range(u_old, self.n_units))

    def _initial_partition(self) -> None:
        """K-means on locations (Alg. 1, line 3), then train the experts (line 4)."""
        cfg = self.config
        self._partition(np.arange(self.n_units), cfg.hyper)
        self._train(cfg.initial_learn_iters)

    def _partition(self, units: NDArray[np.intp], hyper: Hyperparameters) -> None:
        """
        K-means ``units`` into new experts of about ``initial_expert_size`` observations.

        Alg. 1, line 3 for the first batch; :meth:`_parallel_gibbs` partitions the new units
        that drew a new expert the same way.

        """
        assert self._obs is not None
        cfg = self.config
        points = self._obs.end if cfg.initial_partition == 'endpoints' else self._obs.midpoints
        members = [self._units[u] for u in units.tolist()]
        n = sum(m.shape[0] for m in members)
        k = max(1, min(units.shape[0], math.ceil(n / cfg.initial_expert_size)))
        groups = np.zeros(units.shape[0], dtype=np.intp)
        if k > 1:
            groups = _kmeans(np.array([points[m].mean(axis=0) for m in members]), k, self._rng)
        order = np.argsort(groups, kind='stable')
        for part in np.split(order, np.flatnonzero(np.diff(groups[order])) + 1):
            idx = np.sort(np.concatenate([members[i] for i in part.tolist()]))
            self._new_expert(idx, hyper)
            self._n_assigned += idx.shape[0]

    # -- Gibbs sampling (Eq. 17) -------------------------------------------------------------

    def _nodes_of(self, idx: NDArray[np.intp], reference: float) -> NodeSet:
        """Quadrature nodes of observations ``idx`` at least as fine as for ``reference``."""
        assert self._obs is not None
        # Half-octave levels rounded down: never coarser than the expert's own nodes.
        level = 2.0 ** (math.floor(2.0 * math.log2(reference)) / 2.0)
        key = (level, int(idx[0]), int(idx.shape[0]))
        sub = self._unit_nodes.get(key)
        if sub is not None:
            return sub
        sub = self._sweep_nodes(reference).subset(idx)
        self._unit_nodes[key] = sub
        return sub

    def _sweep_nodes(self, reference: float) -> NodeSet:
        """Return the sweep's quadrature nodes of every observation for ``reference``."""
        assert self._obs is not None
        level = 2.0 ** (math.floor(2.0 * math.log2(reference)) / 2.0)
        ns = self._node_cache.get(level)
        if ns is None:
            ns = expand_observations(self._obs, length_scale=level,
                                     quadrature=self.config.sweep_quadrature)
            self._node_cache[level] = ns
        return ns

    def _unit_neighbours(self, u: int) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Gate neighbours of unit ``u``'s observations outside the unit, and weights."""
        cached = self._unit_gate.get(u)
        if cached is not None:
            return cached
        members = self._units[u]
        if members.shape[0] == 1:
            idx, w = self._gate.neighbours(int(members[0]))
        else:
            parts = [self._gate.neighbours(int(i)) for i in members]
            idx = np.concatenate([p[0] for p in parts])
            w = np.concatenate([p[1] for p in parts])
            keep = self._unit_of[idx] != u
            idx, w = idx[keep], w[keep]
        self._unit_gate[u] = (idx, w)
        return idx, w

    def _prior_moments(self, u: int) -> NDArray[np.float64]:
        """Prior covariance of unit ``u``'s labels under the default hyperparameters."""
        cov = self._prior_cov.get(u)
        if cov is None:
            hyper = self.config.hyper
            ns = self._nodes_of(self._units[u], hyper.length_scale)
            cov = _small_cross(hyper.kernel, ns, ns)
            cov.flat[::cov.shape[0] + 1] += hyper.noise_var
            self._prior_cov[u] = cov
        return cov

    def _moments_other(self, k: int, idx: NDArray[np.intp]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Predictive mean and covariance (noise included) of ``y_idx`` under expert ``k``."""
        expert = self._experts[k]
        chol, alpha = _factor(expert)
        kern = expert.hyper.kernel
        ns = self._nodes_of(idx, expert.reference_length)
        ks = _small_cross(kern, ns, expert.nodes)
        pkey = (id(ns), kern.length_scale, kern.signal_var)
        prior = self._prior_self.get(pkey)
        if prior is None:
            prior = _small_cross(kern, ns, ns)
            self._prior_self[pkey] = prior
        v = _lower_solve(chol, ks.T)
        cov = prior - v.T @ v
        cov.flat[::cov.shape[0] + 1] += expert.hyper.noise_var
        return ks @ alpha, cov

    def _moments_own(self, k: int, idx: NDArray[np.intp]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Closed-form leave-block-out moments of ``y_idx`` in their own expert (GPML 5.12)."""
        assert self._obs is not None
        chol, alpha = _factor(self._experts[k])
        pos = self._pos[idx]
        p0 = int(pos.min())
        unit = np.zeros((chol.shape[0] - p0, idx.shape[0]))
        unit[pos - p0, np.arange(idx.shape[0])] = 1.0
        z = _lower_solve(chol[p0:, p0:], unit)
        cov = np.linalg.inv(z.T @ z)
        return self._obs.y[idx] - cov @ alpha[pos], cov

    def _gibbs_step(self, u: int) -> tuple[bool, bool, bool]:
        """
        Resample the indicator of unit ``u`` (Eq. 17).

        Returns
        -------
        moved, created, removed
            whether the unit changed expert, opened a new one, emptied its old one.

        """
        candidates, logp = self._conditional(u)
        lp = np.asarray(logp)
        prob = np.cumsum(np.exp(lp - lp.max()))
        pick = int(np.searchsorted(prob, self._rng.random() * prob[-1], side='right'))
        k0 = int(self._labels[self._units[u][0]])
        return self._apply(u, k0, candidates[min(pick, len(candidates) - 1)])

    def _conditional(self, u: int) -> tuple[list[int], list[float]]:
        """Return Eq. 17's candidate experts of unit ``u`` (-1: new) and log weights."""
        assert self._obs is not None
        labels = self._labels
        members = self._units[u]
        m = members.shape[0]
        k0 = int(labels[members[0]])
        n_other = self._n_assigned - (m if k0 >= 0 else 0)
        y = self._obs.y[members]
        candidates: list[int] = []
        logp: list[float] = []
        experts, prior, p_new = self._gate_prior(u, k0, n_other)
        if np.any(prior > 0):
            floor = self.config.prior_floor * float(prior.max())
            for k, pk in zip(experts, prior.tolist()):
                if pk <= floor:
                    continue
                if k == k0:
                    mu, cov = self._moments_own(k, members)
                else:
                    mu, cov = self._moments_other(k, members)
                candidates.append(k)
                logp.append(math.log(pk) + _log_mvn(y, mu, cov))
        p_new = p_new if candidates else 1.0
        candidates.append(-1)
        logp.append(math.log(p_new) + _log_mvn(y, np.zeros(m), self._prior_moments(u)))
        return candidates, logp

    def _metropolis_step(self, u: int) -> tuple[bool, bool, bool]:
        """
        Update the indicator of unit ``u`` by Metropolis-Hastings with the gate as proposal.

        The target is Eq. 17's conditional. The proposal is the gate prior (Eqs. 15-16, the
        new expert included) without the current expert, so the step costs the predictive
        density of one other expert instead of every candidate's; the acceptance probability
        ``min(1, L(c*) (1 - p(c)) / (L(c) (1 - p(c*))))`` keeps Eq. 17 invariant (Liu's
        Metropolised Gibbs sampler). New units (no expert yet) take a Gibbs step.

        Returns
        -------
        moved, created, removed
            as :meth:`_gibbs_step`.

        """
        assert self._obs is not None
        members = self._units[u]
        m = members.shape[0]
        k0 = int(self._labels[members[0]])
        if k0 < 0:
            return self._gibbs_step(u)
        n_other = self._n_assigned - m
        lone = self._members[k0].shape[0] == m
        experts, existing, p_new = self._gate_prior(u, k0, n_other)
        cands = list(experts) + [-1]
        prior = np.append(existing, p_new)
        current = -1 if lone else k0
        ic = cands.index(current) if current in cands else -1
        p_cur = float(prior[ic]) if ic >= 0 else 0.0
        q = prior.copy()
        if ic >= 0:
            q[ic] = 0.0
        q_sum = float(q.sum())
        if q_sum <= 0:
            return False, False, False
        j = int(np.searchsorted(np.cumsum(q), self._rng.random() * q_sum, side='right'))
        j = min(j, len(cands) - 1)
        proposal = cands[j]
        y = self._obs.y[members]
        if lone:
            mu_c, cov_c = np.zeros(m), self._prior_moments(u)
        else:
            mu_c, cov_c = self._moments_own(k0, members)
        if proposal == -1:
            mu_p, cov_p = np.zeros(m), self._prior_moments(u)
        else:
            mu_p, cov_p = self._moments_other(proposal, members)
        log_acc = (_log_mvn(y, mu_p, cov_p) - _log_mvn(y, mu_c, cov_c)
                   + math.log1p(-min(p_cur, 1.0 - 1e-15))
                   - math.log1p(-min(float(prior[j]), 1.0 - 1e-15)))
        if log_acc < 0 and math.log(max(self._rng.random(), 1e-300)) >= log_acc:
            return False, False, False
        return self._apply(u, k0, proposal)

    def _apply(self, u: int, k0: int, choice: int) -> tuple[bool, bool, bool]:
        """Move unit ``u`` from expert ``k0`` to ``choice`` (-1: a new expert)."""
        members = self._units[u]
        m = members.shape[0]
        if choice == k0 and k0 >= 0:
            return False, False, False
        if choice == -1 and k0 >= 0 and self._members[k0].shape[0] == m:
            return False, False, False  # a lone unit's "new expert" is the one it has
        removed = self._leave(members) if k0 >= 0 else False
        if choice == -1:
            self._new_expert(members, self._shared_hyper or self.config.hyper)
            self._n_assigned += m
            return True, True, removed
        self._join(members, choice)
        return True, False, removed

    def _gate_prior(self, u: int, k0: int, n_other: int
                    ) -> tuple[list[int], NDArray[np.float64], float]:
        """
        Return Eqs. 15-16's prior of unit ``u`` joining each expert near it, or a new one.

        Returns
        -------
        experts, prior, p_new
            the assigned experts near ``u``, ``(K,)`` their priors
            ``n_-i,k(X, phi) / (n - 1 + alpha)`` (a unit's weights summed), and the new
            expert's ``alpha / (n - 1 + alpha)``; with no weight near ``u``, zeros and 1.

        """
        alpha = self.config.alpha
        experts, share = self._gate_shares(u, k0)
        if not (share.size and share.sum() > 0):
            return experts, np.zeros(len(experts)), 1.0
        prior = share * (n_other / (share.sum() * (n_other + alpha)))
        return experts, prior, alpha / (n_other + alpha)

    def _gate_shares(self, u: int, k0: int) -> tuple[list[int], NDArray[np.float64]]:
        """Return the assigned experts near unit ``u`` and their Eq. 15 shares."""
        labels = self._labels
        if self._fgate is not None:
            experts, share = self._fgate.shares(u, k0)
            if not experts or share.sum() <= 0:
                # No other observation inside the cut-off: the nearest one decides (Eq. 15's
                # limit as the kernel vanishes).
                v = self._fgate.nearest_unit(u)
                k = int(labels[self._units[v][0]]) if v >= 0 else -1
                return ([k], np.ones(1)) if k >= 0 else ([], np.zeros(0))
            return experts, share
        idx, w = self._unit_neighbours(u)
        lab = labels[idx]
        assigned = lab >= 0
        if not np.any(assigned):
            return [], np.zeros(0)
        experts_a, inv = np.unique(lab[assigned], return_inverse=True)
        return experts_a.tolist(), np.bincount(inv, weights=w[assigned])

    def _leave(self, idx: NDArray[np.intp]) -> bool:
        k = int(self._labels[idx[0]])
        members = self._members[k]
        self._labels[idx] = -1
        pos = self._pos[idx]
        self._pos[idx] = -1
        self._n_assigned -= idx.shape[0]
        if members.shape[0] == idx.shape[0]:
            self._drop_expert(k)
            return True
        self._experts[k].remove(np.sort(pos))
        self._dirty.add(k)
        if self._fgate is not None:
            self._fgate.move(int(self._unit_of[idx[0]]), k, -1)
        members = np.delete(members, pos)
        self._pos[members] = np.arange(members.shape[0])
        self._members[k] = members
        return False

    def _join(self, idx: NDArray[np.intp], k: int) -> None:
        assert self._obs is not None
        self._experts[k].append(self._obs.subset(idx))
        self._dirty.add(k)
        n_k = self._members[k].shape[0]
        self._pos[idx] = n_k + np.arange(idx.shape[0])
        self._members[k] = np.concatenate([self._members[k], idx])
        self._labels[idx] = k
        self._n_assigned += idx.shape[0]
        if self._fgate is not None:
            self._fgate.move(int(self._unit_of[idx[0]]), -1, k)

    # -- parallel Metropolis-Hastings (sampler='parallel') -----------------------------------

    def _parallel_sweep(self, order: NDArray[np.intp]) -> tuple[int, int, int]:
        """
        Update the units ``order`` in ``parallel_batches`` batches (``sampler='parallel'``).

        Units without an expert yet are assigned first (:meth:`_parallel_gibbs`).

        Returns
        -------
        moves, created, removed
            totals over the batches.

        """
        totals = np.zeros(3, dtype=np.int64)
        if order.size == 0:
            return 0, 0, 0
        new = self._labels[self._unit_pair[order, 0]] < 0
        if np.any(new):
            self._parallel_gibbs(order[new])
        rest = order[~new]
        for batch in np.array_split(rest, min(self.config.parallel_batches, max(1, rest.size))):
            if batch.size:
                totals += self._parallel_batch(batch)
        return int(totals[0]), int(totals[1]), int(totals[2])

    def _shares_many(self, units: NDArray[np.intp], own: NDArray[np.intp]
                     ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """Return :meth:`_gate_shares` of many units as (row, expert, share) triplets."""
        if self._fgate is not None:
            row, expert, share = self._fgate.shares_many(units, own)
            total = np.bincount(row, weights=share, minlength=units.shape[0])
            lonely = np.flatnonzero(total <= 0)
        else:
            row = np.zeros(0, dtype=np.intp)
            expert = np.zeros(0, dtype=np.intp)
            share = np.zeros(0)
            lonely = np.arange(units.shape[0])
        if lonely.size == 0:
            return row, expert, share
        # Units with no share inside the cut-off (or the graph backend): one at a time.
        keep = np.isin(row, lonely, invert=True)
        rows, experts, shares = [row[keep]], [expert[keep]], [share[keep]]
        for r in lonely.tolist():
            ks, sh = self._gate_shares(int(units[r]), int(own[r]))
            rows.append(np.full(len(ks), r, dtype=np.intp))
            experts.append(np.asarray(ks, dtype=np.intp))
            shares.append(np.asarray(sh, dtype=float))
        row, expert, share = (np.concatenate(rows), np.concatenate(experts),
                              np.concatenate(shares))
        order = np.argsort(row, kind='stable')
        return row[order], expert[order], share[order]

    def _gate_prior_many(self, units: NDArray[np.intp], own: NDArray[np.intp],
                         n_other: NDArray[np.float64]
                         ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64],
                                    NDArray[np.float64]]:
        """
        Return :meth:`_gate_prior` of many units: (row, expert, prior) triplets and p_new.

        ``n_other`` is each unit's count of assigned observations besides its own.

        """
        alpha = self.config.alpha
        row, expert, share = self._shares_many(units, own)
        total = np.bincount(row, weights=share, minlength=units.shape[0])
        has = total > 0
        scale = np.where(has, n_other / (np.where(has, total, 1.0) * (n_other + alpha)), 0.0)
        return row, expert, share * scale[row], np.where(has, alpha / (n_other + alpha), 1.0)

    def _parallel_batch(self, units: NDArray[np.intp], *, chunk: int | None = None
                        ) -> NDArray[np.int64]:
        """
        One Metropolis-Hastings step of every unit in ``units`` against the same mixture.

        The proposal and acceptance are :meth:`_metropolis_step`'s; the likelihoods are
        evaluated expert by expert for ``chunk`` units at a time (which bounds the memory of
        their candidate lists), and the accepted moves of all of them are applied together
        (:meth:`_apply_many`). By default a chunk is 8,192 units under the shares proposal and
        32,768 under the lattice proposal: a lattice unit has one candidate, so bigger chunks
        cost little memory and give each expert's likelihood call more units (on Intel at
        every second scan, 125k units, the proposals took 11.7 s per sweep instead of 17.0 s,
        and peak memory rose from 744 to 765 MB; under the shares proposal the chunk's size
        changes the time little and the whole batch at once needed 4 GB).

        """
        if chunk is None:
            chunk = 32768 if self.config.proposal == 'lattice' else 8192
        # Each expert's (K + sn2 I)^-1, once for the batch, which does not change the experts.
        inverses: dict[int, NDArray[np.float64]] = {}
        parts = [self._propose_chunk(units[s:s + chunk], inverses)
                 for s in range(0, units.shape[0], chunk)]
        moved = np.concatenate([p[0] for p in parts])
        return self._apply_many(moved, np.concatenate([p[1] for p in parts]),
                                np.concatenate([p[2] for p in parts]))

    def _propose_chunk(self, units: NDArray[np.intp], inverses: dict[int, NDArray[np.float64]]
                       ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """Return the accepted units of a chunk, their current and their new experts."""
        assert self._obs is not None
        n_u = units.shape[0]
        pair = self._unit_pair[units]
        size = 1 + (pair[:, 1] >= 0)
        k0 = self._labels[pair[:, 0]]
        n_other = (self._n_assigned - size).astype(float)
        count = np.fromiter((self._members[k].shape[0] for k in k0.tolist()), dtype=np.intp,
                            count=n_u)
        lone = count == size
        current = np.where(lone, -1, k0)
        if self.config.proposal == 'lattice':  # validated: the field gate is there
            proposal, log_q, valid = self._lattice_proposal(units, k0, current, n_other)
        else:
            proposal, log_q, valid = self._gate_proposal(units, k0, current, n_other)
        # Log likelihoods of the current and the proposed expert (a lone unit's current one,
        # and a proposed new one, are the prior).
        need = lone | (valid & (proposal == -1))
        lp_prior = np.zeros(n_u)
        if np.any(need):
            lp_prior[need] = self._prior_logp(pair[need])
        lp_cur = np.where(lone, lp_prior, 0.0)
        lp_prop = np.where(proposal == -1, lp_prior, 0.0)
        own = np.flatnonzero(~lone & valid)
        for k, rows in _group_by(k0[own], own):
            lp_cur[rows] = self._own_logp(k, pair[rows], inverses)
        other = np.flatnonzero(valid & (proposal >= 0))
        for k, rows in _group_by(proposal[other], other):
            lp_prop[rows] = self._other_logp(k, pair[rows])
        log_acc = lp_prop - lp_cur + log_q
        draw = np.log(np.maximum(self._rng.random(n_u), 1e-300))
        accept = valid & ((log_acc >= 0) | (draw < log_acc))
        return units[accept], k0[accept], proposal[accept]

    def _gate_proposal(self, units: NDArray[np.intp], k0: NDArray[np.intp],
                       current: NDArray[np.intp], n_other: NDArray[np.float64]
                       ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
        """
        Propose from the gate prior without the current expert (:meth:`_metropolis_step`'s).

        Returns
        -------
        proposal, log_q, valid
            per unit: the proposed expert (-1: new), the log of the prior and proposal terms
            of the acceptance ratio, ``log((1 - p(c)) / (1 - p(c*)))``, and whether there was
            anything to propose.

        """
        n_u = units.shape[0]
        row, expert, prior, p_new = self._gate_prior_many(units, k0, n_other)
        # Candidates: the experts near each unit, then a new expert (-1).
        c_row = np.concatenate([row, np.arange(n_u)])
        c_k = np.concatenate([expert, np.full(n_u, -1, dtype=np.intp)])
        c_p = np.concatenate([prior, p_new])
        order = np.argsort(c_row, kind='stable')
        c_row, c_k, c_p = c_row[order], c_k[order], c_p[order]
        is_cur = c_k == current[c_row]
        p_cur = np.bincount(c_row, weights=np.where(is_cur, c_p, 0.0), minlength=n_u)
        q = np.where(is_cur, 0.0, c_p)
        q_sum = np.bincount(c_row, weights=q, minlength=n_u)
        start = np.searchsorted(c_row, np.arange(n_u), side='left')
        end = np.searchsorted(c_row, np.arange(n_u), side='right') - 1
        cum = np.cumsum(q)
        target = cum[start] - q[start] + self._rng.random(n_u) * q_sum
        pick = np.clip(np.searchsorted(cum, target, side='right'), start, end)
        p_prop = c_p[pick]
        log_q = (np.log1p(-np.minimum(p_cur, 1.0 - 1e-15))
                 - np.log1p(-np.minimum(p_prop, 1.0 - 1e-15)))
        return c_k[pick], log_q, q_sum > 0

    def _lattice_proposal(self, units: NDArray[np.intp], k0: NDArray[np.intp],
                          current: NDArray[np.intp], n_other: NDArray[np.float64]
                          ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
        """
        Propose from the gate prior by one ancestral draw per unit (``proposal='lattice'``).

        With probability ``p_new = alpha / (n - 1 + alpha)`` (Eq. 16) the proposal is a new
        expert; otherwise expert ``k`` with probability ``A_k(u) / T(u)``, the field gate's
        share with the unit's own stamp ``S_u`` left in (:meth:`FieldGate.draw_experts`), so
        that drawing the current expert means staying. Between existing experts the prior
        and proposal terms of the acceptance ratio cancel exactly, leaving the likelihood
        ratio; to and from a new expert they leave ``(T(u) - S_u) / T(u)``. No candidate's
        share is computed. (The cancellation needs the current expert's share to be positive;
        a unit whose own expert does not reach it, which the simultaneous moves of a batch
        can leave, is moved by the likelihood ratio alone as well, its current state having
        no prior weight.) Units that no other field reaches take :meth:`_gate_proposal`
        (whose nearest-unit rule covers them); which units those are does not depend on
        the unit's own expert.

        Returns
        -------
        proposal, log_q, valid
            as :meth:`_gate_proposal`.

        """
        assert self._fgate is not None
        alpha = self.config.alpha
        n_u = units.shape[0]
        lone = current < 0  # the units of a batch all have an expert
        drawn, t_u = self._fgate.draw_experts(units, self._rng)
        s_u = self._fgate.self_shares(units)
        others = t_u - s_u
        isolated = ~(others > 1e-6 * s_u)
        go_new = self._rng.random(n_u) < alpha / (n_other + alpha)
        proposal = np.where(go_new, -1, drawn)
        log_q = np.zeros(n_u)
        ratio = np.log(np.where(isolated, 1.0, others) / np.where(t_u > 0, t_u, 1.0))
        # Joining a new expert from a shared one, and joining an expert from being alone.
        log_q[go_new & ~lone] = ratio[go_new & ~lone]
        log_q[~go_new & lone] = -ratio[~go_new & lone]
        valid = np.where(go_new, ~lone, (drawn >= 0) & (drawn != k0))
        if np.any(isolated):
            rows = np.flatnonzero(isolated)
            proposal[rows], log_q[rows], valid[rows] = self._gate_proposal(
                units[rows], k0[rows], current[rows], n_other[rows])
        return proposal, log_q, valid

    def _parallel_gibbs(self, units: NDArray[np.intp], *, chunk: int = 8192) -> None:
        """
        Assign new units by Eq. 17, all against the mixture as it stands (``'parallel'``).

        The vectorised form of :meth:`_gibbs_step` for units without an expert: each draws
        from :meth:`_conditional_many`, and the draws are applied together. Units that draw
        a new expert do not see each other, so instead of one expert each they are
        partitioned like the first batch (k-means, ``initial_expert_size``).

        """
        assert self._obs is not None
        for s in range(0, units.shape[0], chunk):
            part = units[s:s + chunk]
            row, cand, logp = self._conditional_many(part)
            # Gumbel-max: one draw per unit from its candidates' normalised weights.
            score = logp - np.log(-np.log(np.maximum(self._rng.random(row.shape[0]), 1e-300)))
            order = np.lexsort((-score, row))
            first = np.ones(order.shape[0], dtype=bool)
            first[1:] = row[order][1:] != row[order][:-1]
            pick = order[first]
            chosen, target = part[row[pick]], cand[pick]
            joins = target >= 0
            self._apply_many(chosen[joins], np.full(int(joins.sum()), -1, dtype=np.intp),
                             target[joins])
            fresh = chosen[~joins]
            if fresh.size:
                self._partition(fresh, self._shared_hyper or self.config.hyper)

    def _conditional_many(self, units: NDArray[np.intp]
                          ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """
        Return :meth:`_conditional` of units without an expert, vectorised.

        Returns
        -------
        row, candidate, logp
            per candidate (an expert, or -1: new) of each unit (its position in ``units``):
            Eq. 17's log weight; by row.

        """
        assert self._obs is not None
        cfg = self.config
        n_u = units.shape[0]
        pair = self._unit_pair[units]
        row, expert, prior, p_new = self._gate_prior_many(
            units, np.full(n_u, -1, dtype=np.intp), np.full(n_u, float(self._n_assigned)))
        top = np.zeros(n_u)
        np.maximum.at(top, row, prior)
        keep = (prior > 0) & (prior > cfg.prior_floor * top[row])
        row, expert, prior = row[keep], expert[keep], prior[keep]
        logp = np.log(prior)
        for k, rows in _group_by(expert, np.arange(row.shape[0])):
            logp[rows] += self._other_logp(k, pair[row[rows]])
        # A new expert: the prior predictive under the default hyperparameters.
        p_new = np.where(np.isin(np.arange(n_u), row), p_new, 1.0)
        lp_new = np.log(p_new) + self._prior_logp(pair)
        row = np.concatenate([row, np.arange(n_u)])
        cand = np.concatenate([expert, np.full(n_u, -1, dtype=np.intp)])
        logp = np.concatenate([logp, lp_new])
        order = np.argsort(row, kind='stable')
        return row[order], cand[order], logp[order]

    def _own_logp(self, k: int, pair: NDArray[np.intp],
                  inverses: dict[int, NDArray[np.float64]] | None = None
                  ) -> NDArray[np.float64]:
        """
        Leave-unit-out log densities of units ``pair`` (``(B, 2)``) in their expert ``k``.

        ``inverses`` caches each expert's ``(K + sn2 I)^-1`` (lower triangle) across calls.

        """
        assert self._obs is not None
        chol, alpha = _factor(self._experts[k])
        inverses = {} if inverses is None else inverses
        inv = inverses.get(k)
        if inv is None:
            inv, info = dpotri(chol, lower=1)
            if info != 0:
                inv = cho_solve((chol, True), np.eye(chol.shape[0]), check_finite=False)
            inverses[k] = inv
        two = pair[:, 1] >= 0
        p0 = self._pos[pair[:, 0]]
        p1 = np.where(two, self._pos[np.maximum(pair[:, 1], 0)], p0)
        lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
        # Block of (K + sn2 I)^-1 over the unit; its inverse is the leave-out covariance.
        a = inv[p0, p0]
        d = np.where(two, inv[p1, p1], 1.0)
        b = np.where(two, inv[hi, lo], 0.0)
        det = a * d - b * b
        cov_a, cov_b, cov_d = d / det, -b / det, a / det
        w0 = alpha[p0]
        w1 = np.where(two, alpha[p1], 0.0)
        # y - mu = cov @ alpha_block (GPML 5.12).
        r0 = cov_a * w0 + cov_b * w1
        r1 = cov_b * w0 + cov_d * w1
        return _log_mvn_pairs(r0, r1, cov_a, cov_b, np.where(two, cov_d, 1.0), two)

    def _other_logp(self, k: int, pair: NDArray[np.intp], **blocks: int
                    ) -> NDArray[np.float64]:
        """Predictive log densities of units ``pair`` (``(B, 2)``) under expert ``k``."""
        expert = self._experts[k]
        return self._predictive_logp(pair, expert.hyper, expert.reference_length, expert,
                                     **blocks)

    def _prior_logp(self, pair: NDArray[np.intp]) -> NDArray[np.float64]:
        """Log densities of units ``pair`` under a new expert (the default prior)."""
        hyper = self.config.hyper
        return self._predictive_logp(pair, hyper, hyper.length_scale, None)

    def _predictive_logp(self, pair: NDArray[np.intp], hyper: Hyperparameters,
                         reference: float, expert: GPExpert | None, *, block: int = 256,
                         max_entries: int = 4_000_000) -> NDArray[np.float64]:
        """
        Predictive log densities of units ``pair`` under ``expert`` (None: the prior).

        Units are taken ``block`` at a time, fewer where their node-by-node cross matrix with
        the expert, or the node pairs within the units, would pass ``max_entries``.

        """
        assert self._obs is not None
        kern = hyper.kernel
        sn2 = hyper.noise_var
        level_nodes = self._sweep_nodes(reference)
        counts = level_nodes.counts
        c0 = counts[pair[:, 0]]
        c1 = np.where(pair[:, 1] >= 0, counts[np.maximum(pair[:, 1], 0)], 0)
        # Entries per unit: its nodes' row of the cross matrix, and its node pairs.
        width = max(1, expert.nodes.n_nodes if expert is not None else 0)
        cost = np.maximum((c0 + c1) * width, c0 * c0 + c1 * c1 + c0 * c1)
        cum = np.cumsum(cost)
        out = np.empty(pair.shape[0])
        s = 0
        while s < pair.shape[0]:
            base = cum[s - 1] if s else 0
            e = int(np.searchsorted(cum, base + max_entries, side='right'))
            e = min(max(e, s + 1), s + block)
            pr = pair[s:e]
            two = pr[:, 1] >= 0
            idx = np.concatenate([pr[:, 0], pr[two, 1]])
            ns = level_nodes.subset(idx)
            nb = pr.shape[0]
            second = nb + np.cumsum(two) - 1  # column of each unit's second observation
            j2 = second[two]
            diag, off = _within_unit_prior(kern, ns, nb, np.flatnonzero(two), j2)
            if expert is None:
                mu, sq, cross = np.zeros(len(ns)), np.zeros(len(ns)), np.zeros(j2.shape[0])
            else:
                chol, alpha = _factor(expert)
                ks = node_cross_covariance(kern, ns, expert.nodes)
                mu = ks @ alpha
                v = _lower_solve(chol, ks.T)
                sq = np.einsum('ij,ij->j', v, v)
                cross = np.einsum('ij,ij->j', v[:, :nb][:, two], v[:, j2])
            a = diag[:nb] - sq[:nb] + sn2
            d = np.ones(nb)
            b = np.zeros(nb)
            r1 = np.zeros(nb)
            d[two] = diag[j2] - sq[j2] + sn2
            b[two] = off - cross
            r0 = self._obs.y[pr[:, 0]] - mu[:nb]
            r1[two] = self._obs.y[pr[two, 1]] - mu[j2]
            out[s:e] = _log_mvn_pairs(r0, r1, a, b, d, two)
            s = e
        return out

    def _apply_many(self, units: NDArray[np.intp], old: NDArray[np.intp],
                    new: NDArray[np.intp]) -> NDArray[np.int64]:
        """
        Move ``units`` from experts ``old`` (-1: none yet) to ``new`` (-1: a new expert each).

        Every changed expert is edited once (:meth:`GPExpert.edit`) and refactorised when it
        is next used, and emptied experts are dropped.

        """
        assert self._obs is not None
        created = removed = 0
        leaving: dict[int, list[NDArray[np.intp]]] = {}
        joining: dict[int, list[NDArray[np.intp]]] = {}
        opening: list[int] = []
        for u, a, b in zip(units.tolist(), old.tolist(), new.tolist()):
            members = self._units[u]
            if a >= 0:
                leaving.setdefault(a, []).append(members)
            else:
                self._n_assigned += members.shape[0]  # a new unit joins the mixture
            if b >= 0:
                joining.setdefault(b, []).append(members)
            else:
                opening.append(u)
            if self._fgate is not None:
                self._fgate.move(u, a, b)
        changed = sorted(set(leaving) | set(joining))
        # Positions first: the edits below renumber the experts they touch.
        drops = {k: self._pos[np.concatenate(leaving[k])] for k in leaving}
        for k in leaving:
            gone = np.concatenate(leaving[k])
            self._labels[gone] = -1
            self._pos[gone] = -1
        for k in changed:
            drop = drops.get(k, np.zeros(0, dtype=np.intp))
            came = (np.concatenate(joining[k]) if k in joining
                    else np.zeros(0, dtype=np.intp))
            kept = np.delete(self._members[k], drop)
            if kept.size + came.size == 0:
                self._drop_expert(k)
                removed += 1
                continue
            self._experts[k].edit(drop, self._obs.subset(came))
            members = np.concatenate([kept, came])
            self._members[k] = members
            self._labels[members] = k
            self._pos[members] = np.arange(members.shape[0])
            self._dirty.add(k)
        hyper = self._shared_hyper or self.config.hyper
        for u in opening:
            self._new_expert(self._units[u], hyper)
            created += 1
        return np.array([units.shape[0], created, removed], dtype=np.int64)

    def _split_large(self) -> int:
        """Split experts above ``max_expert_size`` at the median along the principal axis."""
        cap = self.config.max_expert_size
        if cap <= 0:
            return 0
        assert self._obs is not None
        splits = 0
        queue = [k for k, m in self._members.items() if m.shape[0] > cap]
        while queue:
            k = queue.pop()
            members = self._members[k]
            hyper = self._experts[k].hyper
            units = np.unique(self._unit_of[members])
            loc = np.array([self._obs.midpoints[self._units[u]].mean(axis=0) for u in units])
            centred = loc - loc.mean(axis=0)
            _, _, vt = np.linalg.svd(centred, full_matrices=False)
            order = np.argsort(centred @ vt[0], kind='stable')
            half = units.shape[0] // 2
            if half == 0:
                continue
            self._drop_expert(k)
            for part in (units[order[:half]], units[order[half:]]):
                obs_idx = np.sort(np.concatenate([self._units[u] for u in part]))
                k_new = self._new_expert(obs_idx, hyper)
                if obs_idx.shape[0] > cap:
                    queue.append(k_new)
            splits += 1
        return splits

    # -- learning (Alg. 1, lines 4 and 7) ----------------------------------------------------

    def _train(self, max_iter: int) -> None:
        """Learn the experts' hyperparameters and the squashing of Eq. 8."""
        cfg = self.config
        changed_only = cfg.learn == 'changed' and self.iterations > 0
        if cfg.hyper_sharing == 'pooled':
            self._train_pooled(max_iter)
            self._loo_cache.clear()
        else:
            for k, expert in self._experts.items():
                if changed_only and k not in self._dirty:
                    continue
                if expert.n >= max(cfg.min_expert_size, 2) and max_iter > 0:
                    expert.fit(max_iter=max_iter)
                    self._loo_cache.pop(k, None)
        self._fit_plsc()
        self._dirty.clear()

    def _train_pooled(self, max_iter: int) -> None:
        """Learn one theta for all experts on the sum of their NLMLs (Eq. 9 given ``c``)."""
        cfg = self.config
        big = [e for e in self._experts.values() if e.n >= max(cfg.min_expert_size, 2)]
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
        self._shared_hyper = hyper
        for e in self._experts.values():
            e.set_hyper(hyper)

    def _fit_plsc(self) -> None:
        cfg = self.config
        self._plsc = {}
        if cfg.plsc == 'expert':
            for k, expert in self._experts.items():
                big = expert.n >= max(cfg.min_expert_size, 2)
                self._plsc[k] = plsc_from_expert(expert) if big else PLSC()
            return
        if cfg.learn == 'changed':
            for k in self._dirty:
                self._loo_cache.pop(k, None)
            parts = []
            for k, e in self._experts.items():
                if e.n < 2:
                    continue
                if k not in self._loo_cache:
                    self._loo_cache[k] = loo_class_moments(e)
                parts.append(self._loo_cache[k])
        else:
            parts = [loo_class_moments(e) for e in self._experts.values() if e.n >= 2]
        if parts:
            mu, var, cls = (np.concatenate([p[j] for p in parts]) for j in range(3))
            self._pooled = fit_plsc(mu, var, cls, init=self._pooled)

    @_single_blas
    def iterate(self) -> IterationStats:
        """
        Run one Gibbs sweep over the training indicators and train the experts (lines 6-7).

        Returns
        -------
        stats
            timings, experts and moves of the iteration.

        """
        if self.n_observations == 0:
            msg = f'no observations to iterate over (n={self.n_observations!r})'
            raise IMGPError(msg)
        t0 = time.perf_counter()
        moves = created = removed = 0
        self._prior_self.clear()  # keyed by hyperparameters, which training changed
        order = self._sweep_order()
        if self.config.sampler == 'parallel':
            moves, created, removed = self._parallel_sweep(order)
        else:
            step = (self._metropolis_step if self.config.sampler == 'metropolis'
                    else self._gibbs_step)
            for u in order.tolist():
                mv, cr, rm = step(u)
                moves += mv
                created += cr
                removed += rm
        splits = self._split_large()
        t1 = time.perf_counter()
        self._train(self.config.learn_iters)
        t2 = time.perf_counter()
        self.iterations += 1
        return IterationStats(timings={'clustering': t1 - t0, 'learning': t2 - t1},
                              n_experts=self.n_experts, moves=moves, created=created,
                              removed=removed, splits=splits, updated=int(order.shape[0]))

    def _sweep_order(self) -> NDArray[np.intp]:
        """Return the units this iteration updates, in random order (``sweep_fraction``)."""
        n = self.n_units
        fresh = np.unique(np.asarray(self._fresh_units, dtype=np.intp))
        self._fresh_units = []
        frac = self.config.sweep_fraction
        if frac >= 1.0 or n == 0:
            return self._rng.permutation(n)
        size = min(n, max(1, math.ceil(frac * n)))
        chosen = np.union1d(self._rng.choice(n, size=size, replace=False), fresh)
        return self._rng.permutation(chosen)

    # -- prediction (Alg. 1, lines 8-9) ------------------------------------------------------

    def _point_weights(self, points: NDArray[np.float64]) -> object:
        key = points.tobytes()
        if (self._point_cache is not None and self._point_cache[0] == points.shape[0]
                and self._point_cache[1] == key):
            return self._point_cache[2]
        weights = self._gate.point_weights(points)
        self._point_cache = (points.shape[0], key, weights)
        return weights

    def _plsc_of(self, k: int) -> PLSC:
        if self.config.plsc == 'pooled':
            return self._pooled
        if k not in self._plsc:
            self._plsc[k] = PLSC()
        return self._plsc[k]

    @_single_blas
    def predict_latent(self, points: NDArray[np.float64], *, mode: PredictionMode | None = None
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                  NDArray[np.float64]]:
        """
        Return one sample of the mixture's prediction at points (Alg. 1, lines 8-9).

        Parameters
        ----------
        points
            ``(m, 2)`` test locations [m].
        mode
            ``'median'``: each point's expert is drawn from the gate (Eq. 16);
            ``'mixture'``: the experts are mixed with the gate's weights. Default: the
            config's ``prediction``.

        Returns
        -------
        mean, var, prob
            ``(m,)`` latent mean and variance of ``f`` (no noise) and the occupancy
            probability of Eq. 8.

        """
        points = np.ascontiguousarray(points, dtype=float).reshape(-1, 2)
        mode = self.config.prediction if mode is None else mode
        if mode not in PREDICTION_MODES:
            msg = f'mode must be one of {PREDICTION_MODES}, got {mode!r}'
            raise IMGPError(msg)
        if self.n_experts == 0:
            msg = f'no experts to predict with ({self.n_observations!r} observations)'
            raise IMGPError(msg)
        if self._fgate is not None:
            return self._predict_field(points, mode)
        weights = self._point_weights(points)
        if mode == 'median':
            return self._predict_chosen(points,
                                        self._gate.sample_test(weights, self._labels, self._rng))
        gate_prob, experts = self._gate.expert_probabilities(weights, self._labels)
        gate_prob = gate_prob.tocsc()
        return self._predict_mixed(points, (
            (k, gate_prob.indices[gate_prob.indptr[col]:gate_prob.indptr[col + 1]],
             gate_prob.data[gate_prob.indptr[col]:gate_prob.indptr[col + 1]])
            for col, k in enumerate(experts.tolist())))

    def _predict_chosen(self, points: NDArray[np.float64], chosen: NDArray[np.intp]
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                   NDArray[np.float64]]:
        """Predict every point by its sampled expert ``chosen`` (Alg. 1, line 9; Eq. 8)."""
        m = points.shape[0]
        mean, var, prob = np.zeros(m), np.zeros(m), np.zeros(m)
        order = np.argsort(chosen, kind='stable')
        bounds = np.flatnonzero(np.diff(chosen[order])) + 1
        for rows in np.split(order, bounds):
            k = int(chosen[rows[0]])
            mu, v = self._experts[k].predict(points[rows])
            mean[rows], var[rows] = mu, v
            prob[rows] = self._plsc_of(k).probability(mu, v)
        return mean, var, prob

    def _predict_mixed(self, points: NDArray[np.float64],
                       parts: Iterable[tuple[int, NDArray[np.intp], NDArray[np.float64]]]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                  NDArray[np.float64]]:
        """Mix the experts' predictions with gate probabilities ``(expert, rows, g)``."""
        m = points.shape[0]
        mean, prob, second, total = np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m)
        for k, rows, g in parts:
            keep = g >= self.config.mixture_threshold
            rows, g = rows[keep], g[keep]
            if rows.size == 0:
                continue
            mu, v = self._experts[k].predict(points[rows])
            total[rows] += g
            mean[rows] += g * mu
            second[rows] += g * (v + mu ** 2)
            prob[rows] += g * self._plsc_of(k).probability(mu, v)
        total = np.where(total > 0, total, 1.0)
        mean /= total
        prob /= total
        return mean, np.maximum(second / total - mean ** 2, 0.0), prob

    def _predict_field(self, points: NDArray[np.float64], mode: str
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                  NDArray[np.float64]]:
        """:meth:`predict_latent` with the field gate: fields read at the points (Eq. 16)."""
        assert self._fgate is not None
        m = points.shape[0]
        experts, rows, values, total = self._fgate.expert_weights(points)
        lonely = np.flatnonzero(total <= 0)
        if lonely.size:
            # Beyond every expert's window: the expert of the nearest gate node.
            first = np.array([self._units[v][0] for v in
                              self._fgate.nearest_units(points[lonely]).tolist()],
                             dtype=np.intp)
            near = self._labels[first]
            for k in np.unique(near).tolist():
                sel = lonely[near == k]
                if k in experts:
                    j = experts.index(k)
                    rows[j] = np.concatenate([rows[j], sel])
                    values[j] = np.concatenate([values[j], np.ones(sel.shape[0])])
                else:
                    experts.append(k)
                    rows.append(sel)
                    values.append(np.ones(sel.shape[0]))
                total[sel] = 1.0
        if mode == 'median':
            # One categorical draw per point over the experts, streamed expert by expert:
            # the running choice is replaced by expert k with probability F_k / (sum so far).
            chosen = np.full(m, -1, dtype=np.intp)
            seen = np.zeros(m)
            for k, r, v in zip(experts, rows, values):
                seen[r] += v
                take = self._rng.random(r.shape[0]) * seen[r] < v
                chosen[r[take]] = k
            return self._predict_chosen(points, chosen)
        return self._predict_mixed(points, ((k, r, v / total[r])
                                            for k, r, v in zip(experts, rows, values)))

    def predict(self, points: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                            NDArray[np.float64]]:
        """
        Return one sample of the occupancy map at points (Alg. 1, lines 8-9; Eq. 8).

        Parameters
        ----------
        points
            ``(m, 2)`` test locations [m].

        Returns
        -------
        prob, var
            ``(m,)`` occupancy probability and latent variance.

        """
        _, var, prob = self.predict_latent(points)
        return prob, var


def _log_mvn(y: NDArray[np.float64], mu: NDArray[np.float64], cov: NDArray[np.float64]
             ) -> float:
    """Return ``log N(y; mu, cov)`` of a small ``(m,)`` Gaussian."""
    r = y - mu
    if r.shape[0] == 1:
        var = max(float(cov[0, 0]), 1e-12)
        return -0.5 * (_LOG_2PI + math.log(var) + float(r[0]) ** 2 / var)
    if r.shape[0] == 2:
        a, b, c = float(cov[0, 0]), 0.5 * float(cov[0, 1] + cov[1, 0]), float(cov[1, 1])
        det = max(a * c - b * b, 1e-24)
        quad = (c * r[0] ** 2 - 2.0 * b * r[0] * r[1] + a * r[1] ** 2) / det
        return float(-0.5 * (2.0 * _LOG_2PI + math.log(det) + quad))
    sign, logdet = np.linalg.slogdet(cov)
    return float(-0.5 * (r.shape[0] * _LOG_2PI + logdet + r @ np.linalg.solve(cov, r)))


def _kmeans(points: NDArray[np.float64], k: int, rng: np.random.Generator, *,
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


def _group_by(keys: NDArray[np.intp], rows: NDArray[np.intp]
              ) -> Iterator[tuple[int, NDArray[np.intp]]]:
    """Yield every distinct key with the ``rows`` that carry it."""
    if keys.size == 0:
        return
    order = np.argsort(keys, kind='stable')
    keys, rows = keys[order], rows[order]
    cut = np.flatnonzero(np.diff(keys)) + 1
    for part_k, part_r in zip(np.split(keys, cut), np.split(rows, cut)):
        yield int(part_k[0]), part_r


def _log_mvn_pairs(r0: NDArray[np.float64], r1: NDArray[np.float64], a: NDArray[np.float64],
                   b: NDArray[np.float64], d: NDArray[np.float64], two: NDArray[np.bool_]
                   ) -> NDArray[np.float64]:
    """
    Return :func:`_log_mvn` of many one- or two-observation units at once.

    Unit ``i`` has residual ``(r0, r1)`` and covariance ``[[a, b], [b, d]]`` if ``two[i]``,
    else residual ``r0`` and variance ``a`` (``r1``, ``b``, ``d`` unused).

    """
    var = np.maximum(a, 1e-12)
    one = -0.5 * (_LOG_2PI + np.log(var) + r0 ** 2 / var)
    det = np.maximum(a * d - b * b, 1e-24)
    quad = (d * r0 ** 2 - 2.0 * b * r0 * r1 + a * r1 ** 2) / det
    both = -0.5 * (2.0 * _LOG_2PI + np.log(det) + quad)
    return np.where(two, both, one)


def _within_unit_prior(kern: Any, ns: NodeSet, n_first: int, with_second: NDArray[np.intp],
                       second: NDArray[np.intp]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Return the prior variances of ``ns``'s observations and the covariances within units.

    Observation ``i < n_first`` is the first of unit ``i``; unit ``with_second[j]`` has its
    second observation at ``second[j]``. The values are ``_small_cross`` entries, summed
    over node pairs without forming the cross matrix of all the observations.

    """
    a_obs = np.concatenate([np.arange(len(ns)), with_second])
    b_obs = np.concatenate([np.arange(len(ns)), second])
    ca, cb = ns.counts[a_obs], ns.counts[b_obs]
    n_pairs = ca * cb
    pair = np.repeat(np.arange(a_obs.shape[0]), n_pairs)
    local = np.arange(pair.shape[0]) - (np.cumsum(n_pairs) - n_pairs)[pair]
    i = ns.starts[a_obs][pair] + local // cb[pair]
    j = ns.starts[b_obs][pair] + local % cb[pair]
    dist = np.hypot(*(ns.nodes[i] - ns.nodes[j]).T)
    value = kern.from_distance(dist) * ns.weights[i] * ns.weights[j]
    total = np.bincount(pair, weights=value, minlength=a_obs.shape[0])
    return total[:len(ns)], total[len(ns):]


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


class MedianMap:
    """
    Element-wise median of maps over iterations after a burn-in (Alg. 1, lines 10-11).

    Parameters
    ----------
    shape
        shape of every map, e.g. ``(H, W)``.
    burn_in
        the first ``burn_in`` maps are not kept.
    tolerance
        converged when the median probability's mean absolute change is below this.
    min_samples
        fewest kept maps before convergence is declared.

    """

    def __init__(self, shape: tuple[int, ...], *, burn_in: int = 5, tolerance: float = 2e-3,
                 min_samples: int = 5) -> None:
        self.shape = tuple(shape)
        self.burn_in = burn_in
        self.tolerance = tolerance
        self.min_samples = max(1, min_samples)
        self._prob: list[NDArray[np.float32]] = []
        self._var: list[NDArray[np.float32]] = []
        self._latest: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._median: NDArray[np.float64] | None = None
        self._median_var: NDArray[np.float64] | None = None
        self.updates = 0
        self.change = math.inf

    @property
    def samples(self) -> int:
        """Return the number of maps in the median."""
        return len(self._prob)

    @property
    def converged(self) -> bool:
        """Whether the median map has stopped changing (Alg. 1, line 11)."""
        return self.samples >= self.min_samples and self.change < self.tolerance

    @property
    def probability(self) -> NDArray[np.float64]:
        """Return the median occupancy probability, or the latest map during the burn-in."""
        if self._median is not None:
            return self._median
        if self._latest is None:
            msg = f'no map yet (updates={self.updates!r})'
            raise IMGPError(msg)
        return self._latest[0]

    @property
    def variance(self) -> NDArray[np.float64]:
        """Return the median variance, or the latest map during the burn-in."""
        if self._median_var is not None:
            return self._median_var
        if self._latest is None:
            msg = f'no map yet (updates={self.updates!r})'
            raise IMGPError(msg)
        return self._latest[1]

    def update(self, prob: NDArray[np.float64], var: NDArray[np.float64]) -> float:
        """
        Add one iteration's map.

        Parameters
        ----------
        prob
            map of ``shape`` (probability, or any quantity to take the median of).
        var
            map of ``shape`` (its variance).

        Returns
        -------
        change
            mean absolute change of the median (``inf`` until two maps are kept).

        """
        prob = np.asarray(prob, dtype=float).reshape(self.shape)
        var = np.asarray(var, dtype=float).reshape(self.shape)
        self.updates += 1
        self._latest = (prob, var)
        if self.updates <= self.burn_in:
            return self.change
        self._prob.append(prob.astype(np.float32))
        self._var.append(var.astype(np.float32))
        median = np.median(np.stack(self._prob), axis=0).astype(float)
        self._median_var = np.median(np.stack(self._var), axis=0).astype(float)
        if self._median is not None:
            self.change = float(np.mean(np.abs(median - self._median)))
        self._median = median
        return self.change


@dataclass(frozen=True)
class IMGPResult:
    """
    Outcome of :func:`run_imgp`.

    Attributes
    ----------
    probability
        ``(H, W)`` median occupancy probability.
    variance
        ``(H, W)`` median latent variance.
    iterations
        Gibbs iterations run.
    experts
        experts at the end.
    converged
        whether the median map converged before ``max_iterations``.
    timings
        mean seconds per iteration ``{'clustering', 'learning', 'prediction', 'total'}``.
    setup_s
        seconds of the initial partition and training (Alg. 1, lines 3-4).
    history
        per iteration: experts, moves, median change.
    model
        the fitted mixture.

    """

    probability: NDArray[np.float64]
    variance: NDArray[np.float64]
    iterations: int
    experts: int
    converged: bool
    timings: dict[str, float]
    setup_s: float
    history: list[dict[str, float]]
    model: IMGPMap


def run_imgp(obs: Observations, grid: GridSpec, config: IMGPConfig = IMGPConfig(), *,
             rng: np.random.Generator) -> IMGPResult:
    """
    Build an OM_IMGP occupancy map (Alg. 1) on a grid.

    Parameters
    ----------
    obs
        training observations.
    grid
        map grid; cells are predicted at their centres.
    config
        mixture parameters.
    rng
        random generator.

    Returns
    -------
    result
        median maps, iterations, experts and mean seconds per iteration and phase.

    """
    t0 = time.perf_counter()
    model = IMGPMap(config, rng=rng)
    model.add(obs)
    setup = time.perf_counter() - t0
    cells = grid.cell_centers()
    median = MedianMap(grid.shape, burn_in=config.burn_in, tolerance=config.tolerance,
                       min_samples=config.min_samples)
    totals = {'clustering': 0.0, 'learning': 0.0, 'prediction': 0.0}
    history: list[dict[str, float]] = []
    for _ in range(config.max_iterations):
        stats = model.iterate()
        t1 = time.perf_counter()
        prob, var = model.predict(cells)
        change = median.update(prob, var)
        predict_s = time.perf_counter() - t1
        totals['clustering'] += stats.timings['clustering']
        totals['learning'] += stats.timings['learning']
        totals['prediction'] += predict_s
        history.append({'experts': float(stats.n_experts), 'moves': float(stats.moves),
                        'change': change})
        if median.converged:
            break
    iterations = len(history)
    timings = {k: v / iterations for k, v in totals.items()}
    timings['total'] = sum(timings.values())
    return IMGPResult(probability=median.probability, variance=median.variance,
                      iterations=iterations, experts=model.n_experts,
                      converged=median.converged, timings=timings, setup_s=setup,
                      history=history, model=model)
