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
The predictive densities of Eq. 17 and their caches.

A unit's labels ``y_u`` are scored under its own expert by the closed-form leave-unit-out
moments (GPML 5.12, :meth:`Likelihoods.own_logp`), under any other expert by its predictive
moments (:meth:`Likelihoods.other_logp`), and under a new expert by the prior under the default
hyperparameters (:meth:`Likelihoods.prior_logp`). Each takes a batch of one- or
two-observation units; a sequential sampler's unit is a batch of one, for which each picks the
cheaper form inside (a solve instead of the whole inverse, one dense cross-covariance instead
of the block machinery).

"""

from __future__ import annotations

import math
from typing import cast

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.expert import GPExpert, Hyperparameters
from imgp_mapping.gp.kernels import expand_observations, Kernel, node_cross_covariance, NodeSet
from imgp_mapping.models.imgp.config import IMGPConfig
from imgp_mapping.models.imgp.units import UnitBook
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import cho_solve
from scipy.linalg.lapack import dpotri, dtrtrs
from scipy.spatial.distance import cdist

__all__ = ['factor', 'Likelihoods', 'log_mvn_pairs']

_LOG_2PI = math.log(2.0 * math.pi)
# Up to this many quadrature nodes, a cross-covariance is one dense distance matrix.
_FEW_NODES = 64


def factor(expert: GPExpert) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return an expert's cached Cholesky factor and ``K^-1 y``."""
    return expert.chol, expert.alpha


def small_cross(kern: Kernel, a: NodeSet, b: NodeSet) -> NDArray[np.float64]:
    """
    Return ``W_a^T K(nodes_a, nodes_b) W_b`` for a small ``a`` (one Gibbs unit).

    The same sum as :func:`imgp_mapping.gp.kernels.node_cross_covariance`, without the block
    machinery that pays off only for large ``a``.

    """
    k = kern.from_distance(cdist(a.nodes, b.nodes))
    k = np.add.reduceat(k * b.weights[None, :], b.starts, axis=1) if len(b) else k[:, :0]
    cross: NDArray[np.float64] = np.add.reduceat(k * a.weights[:, None], a.starts, axis=0)
    return cross


def lower_solve(chol: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve ``L x = b`` with LAPACK, without copying a C-ordered ``L`` (as scipy does)."""
    x: NDArray[np.float64]
    if chol.flags.c_contiguous:
        x, _ = dtrtrs(chol.T, b, lower=0, trans=1)
    else:
        x, _ = dtrtrs(chol, b, lower=1)
    return x


class Likelihoods:
    """
    Eq. 17's predictive densities of the units of ``book``, with their node caches.

    Parameters
    ----------
    config
        mixture parameters (default hyperparameters, sweep quadrature).
    book
        the units and experts.

    """

    def __init__(self, config: IMGPConfig, book: UnitBook) -> None:
        self.config = config
        self._book = book
        self._node_cache: dict[float, NodeSet] = {}
        # A lone unit's nodes and within-unit prior (a sequential step's batch of one), by
        # (reference, first observation) and (reference, first observation, l, sf2).
        self._unit_nodes: dict[tuple[float, int], NodeSet] = {}
        self._unit_prior: dict[tuple[float, int, float, float],
                               tuple[NDArray[np.float64], NDArray[np.float64]]] = {}
        # Every unit's log density under a new expert (NaN: not computed yet).
        self._prior_lp = np.zeros(0)

    def add(self, obs: Observations) -> None:
        """Extend the node caches by new observations (old ones keep their nodes)."""
        for level, ns in self._node_cache.items():
            self._node_cache[level] = NodeSet.concat(ns, expand_observations(
                obs, length_scale=level, quadrature=self.config.sweep_quadrature))

    def sweep_nodes(self, reference: float) -> NodeSet:
        """Return the sweep's quadrature nodes of every observation for ``reference``."""
        assert self._book.obs is not None
        level = _level(reference)
        ns = self._node_cache.get(level)
        if ns is None:
            ns = expand_observations(self._book.obs, length_scale=level,
                                     quadrature=self.config.sweep_quadrature)
            self._node_cache[level] = ns
        return ns

    def own_logp(self, k: int, pair: NDArray[np.intp],
                 inverses: dict[int, NDArray[np.float64]] | None = None
                 ) -> NDArray[np.float64]:
        """
        Leave-unit-out log densities of units ``pair`` (``(B, 2)``) in their expert ``k``.

        The closed form of GPML 5.12 needs each unit's block of ``(K + sn2 I)^-1``. For many
        units of the expert it comes from the whole inverse (``dpotri``), which ``inverses``
        caches per expert across calls; for a few (fewer than a third of the expert's
        observations, e.g. one unit of a sequential step) from ``L^-1`` applied to their
        columns of the identity, which costs ``O(n^2)`` per column instead of ``O(n^3)``.

        """
        assert self._book.obs is not None
        chol, alpha = factor(self._book.experts[k])
        n = chol.shape[0]
        two = pair[:, 1] >= 0
        p0 = self._book.pos[pair[:, 0]]
        p1 = np.where(two, self._book.pos[np.maximum(pair[:, 1], 0)], p0)
        lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
        inv = None if inverses is None else inverses.get(k)
        if inv is None and 3 * pair.shape[0] >= n:
            inv, info = dpotri(chol, lower=1)
            if info != 0:
                inv = cho_solve((chol, True), np.eye(n), check_finite=False)
            if inverses is not None:
                inverses[k] = inv
        # Block of (K + sn2 I)^-1 over the unit; its inverse is the leave-out covariance.
        if inv is not None:
            a, d, b = inv[p0, p0], np.where(two, inv[p1, p1], 1.0), np.where(two, inv[hi, lo], 0.0)
        else:
            # Column j of L^-1 is zero above j: solve on the trailing block only.
            first = int(lo.min())
            cols = np.concatenate([p0, p1[two]])
            unit = np.zeros((n - first, cols.shape[0]))
            unit[cols - first, np.arange(cols.shape[0])] = 1.0
            z = lower_solve(chol[first:, first:], unit)
            z0, z1 = z[:, :pair.shape[0]], np.zeros_like(z[:, :pair.shape[0]])
            z1[:, two] = z[:, pair.shape[0]:]
            a = np.einsum('ij,ij->j', z0, z0)
            d = np.where(two, np.einsum('ij,ij->j', z1, z1), 1.0)
            b = np.where(two, np.einsum('ij,ij->j', z0, z1), 0.0)
        det = a * d - b * b
        cov_a, cov_b, cov_d = d / det, -b / det, a / det
        w0 = alpha[p0]
        w1 = np.where(two, alpha[p1], 0.0)
        # y - mu = cov @ alpha_block (GPML 5.12).
        r0 = cov_a * w0 + cov_b * w1
        r1 = cov_b * w0 + cov_d * w1
        return log_mvn_pairs(r0, r1, cov_a, cov_b, np.where(two, cov_d, 1.0), two)

    def other_logp(self, k: int, pair: NDArray[np.intp], **blocks: int
                   ) -> NDArray[np.float64]:
        """Predictive log densities of units ``pair`` (``(B, 2)``) under expert ``k``."""
        expert = self._book.experts[k]
        return self._predictive_logp(pair, expert.hyper, expert.reference_length, expert,
                                     **blocks)

    def prior_logp(self, pair: NDArray[np.intp]) -> NDArray[np.float64]:
        """
        Log densities of units ``pair`` under a new expert (the default prior).

        The default hyperparameters never change, so each unit's density is computed once.

        """
        assert self._book.obs is not None
        units = self._book.unit_of[pair[:, 0]]
        if self._prior_lp.shape[0] < self._book.n_units:
            grown = np.full(self._book.n_units, np.nan)
            grown[:self._prior_lp.shape[0]] = self._prior_lp
            self._prior_lp = grown
        need = np.isnan(self._prior_lp[units])
        if np.any(need):
            hyper = self.config.hyper
            first = np.unique(units[need], return_index=True)[1]
            rows = np.flatnonzero(need)[first]
            self._prior_lp[units[rows]] = self._predictive_logp(
                pair[rows], hyper, hyper.length_scale, None)
        return self._prior_lp[units]

    def _unit_blocks(self, level_nodes: NodeSet, reference: float, kern: Kernel,
                     pr: NDArray[np.intp], two: NDArray[np.bool_], j2: NDArray[np.intp]
                     ) -> tuple[NodeSet, NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the nodes of units ``pr`` and their prior variances and within-unit covariances.

        A batch of one unit is kept per unit (and kernel), since a sequential sampler scores
        every unit against several experts each sweep.

        """
        key = (_level(reference), int(pr[0, 0]))
        if pr.shape[0] == 1:
            ns = self._unit_nodes.get(key)
            if ns is None:
                ns = level_nodes.subset(pr[0, :1 + int(two[0])])
                self._unit_nodes[key] = ns
            pkey = (*key, kern.length_scale, kern.signal_var)
            cached = self._unit_prior.get(pkey)
            if cached is not None:
                return ns, cached[0], cached[1]
        else:
            ns = level_nodes.subset(np.concatenate([pr[:, 0], pr[two, 1]]))
        if ns.n_nodes <= _FEW_NODES:
            # A few nodes: every node pair at once, then the units' entries.
            block_prior = small_cross(kern, ns, ns)
            diag, off = np.diagonal(block_prior), block_prior[np.flatnonzero(two), j2]
        else:
            diag, off = _within_unit_prior(kern, ns, pr.shape[0], np.flatnonzero(two), j2)
        if pr.shape[0] == 1:
            if len(self._unit_prior) > 8 * self._book.n_units:
                self._unit_prior.clear()  # stale kernels of earlier sweeps
            self._unit_prior[pkey] = (diag, off)
        return ns, diag, off

    def _predictive_logp(self, pair: NDArray[np.intp], hyper: Hyperparameters,
                         reference: float, expert: GPExpert | None, *, block: int = 256,
                         max_entries: int = 4_000_000) -> NDArray[np.float64]:
        """
        Predictive log densities of units ``pair`` under ``expert`` (None: the prior).

        Units are taken ``block`` at a time, fewer where their node-by-node cross matrix with
        the expert, or the node pairs within the units, would pass ``max_entries``.

        """
        assert self._book.obs is not None
        kern = hyper.kernel
        sn2 = hyper.noise_var
        level_nodes = self.sweep_nodes(reference)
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
            if pair.shape[0] - s <= block and cum[-1] - base <= max_entries:
                e = pair.shape[0]  # the rest fits in one block (a sequential step's unit)
            else:
                e = int(np.searchsorted(cum, base + max_entries, side='right'))
                e = min(max(e, s + 1), s + block)
            pr = pair[s:e]
            two = pr[:, 1] >= 0
            nb = pr.shape[0]
            second = nb + np.cumsum(two) - 1  # column of each unit's second observation
            j2 = second[two]
            ns, diag, off = self._unit_blocks(level_nodes, reference, kern, pr, two, j2)
            if expert is None:
                mu, sq, cross = np.zeros(len(ns)), np.zeros(len(ns)), np.zeros(j2.shape[0])
            else:
                chol, alpha = factor(expert)
                # The block machinery pays off over many nodes; a few (a sequential step's
                # unit) are cheaper as one dense distance matrix.
                ks = (small_cross(kern, ns, expert.nodes) if ns.n_nodes <= _FEW_NODES
                      else node_cross_covariance(kern, ns, expert.nodes))
                mu = ks @ alpha
                v = lower_solve(chol, ks.T)
                sq = np.einsum('ij,ij->j', v, v)
                cross = np.einsum('ij,ij->j', v[:, :nb][:, two], v[:, j2])
            a = diag[:nb] - sq[:nb] + sn2
            d = np.ones(nb)
            b = np.zeros(nb)
            r1 = np.zeros(nb)
            d[two] = diag[j2] - sq[j2] + sn2
            b[two] = off - cross
            r0 = self._book.obs.y[pr[:, 0]] - mu[:nb]
            r1[two] = self._book.obs.y[pr[two, 1]] - mu[j2]
            out[s:e] = log_mvn_pairs(r0, r1, a, b, d, two)
            s = e
        return out


def _level(reference: float) -> float:
    """Return the half-octave level at or below ``reference`` (never coarser nodes)."""
    return float(2.0 ** (math.floor(2.0 * math.log2(reference)) / 2.0))


def log_mvn_pairs(r0: NDArray[np.float64], r1: NDArray[np.float64], a: NDArray[np.float64],
                  b: NDArray[np.float64], d: NDArray[np.float64], two: NDArray[np.bool_]
                  ) -> NDArray[np.float64]:
    """
    Return ``log N(r; 0, cov)`` of many one- or two-observation units at once.

    Unit ``i`` has residual ``(r0, r1)`` and covariance ``[[a, b], [b, d]]`` if ``two[i]``,
    else residual ``r0`` and variance ``a`` (``r1``, ``b``, ``d`` unused).

    """
    var = np.maximum(a, 1e-12)
    one = -0.5 * (_LOG_2PI + np.log(var) + r0 ** 2 / var)
    det = np.maximum(a * d - b * b, 1e-24)
    quad = (d * r0 ** 2 - 2.0 * b * r0 * r1 + a * r1 ** 2) / det
    both = -0.5 * (2.0 * _LOG_2PI + np.log(det) + quad)
    return np.where(two, both, one)


def _within_unit_prior(kern: Kernel, ns: NodeSet, n_first: int, with_second: NDArray[np.intp],
                       second: NDArray[np.intp]
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Return the prior variances of ``ns``'s observations and the covariances within units.

    Observation ``i < n_first`` is the first of unit ``i``; unit ``with_second[j]`` has its
    second observation at ``second[j]``. The values are ``small_cross`` entries, summed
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
    # numpy's stub types every bincount as intp; with float weights it is float64.
    total = cast('NDArray[np.float64]',
                 np.bincount(pair, weights=value, minlength=a_obs.shape[0]))
    return total[:len(ns)], total[len(ns):]
