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
Hyperparameter learning of a GP expert (Alg. 1, lines 4 and 7): its marginal likelihood.

:class:`HyperparameterLearning` is the half of :class:`~imgp_mapping.gp.expert.GPExpert` that
learns ``(l, sf2, sn2)``: the NLML and its gradient, :meth:`~HyperparameterLearning.fit` (the
optimisers and knots of :mod:`imgp_mapping.gp.fitting`, re-deriving the quadrature nodes when
the length-scale moved far) and :meth:`~HyperparameterLearning.set_hyper`. The expert keeps
its observations, nodes and factor; this class reads and replaces them through the members
it declares.

"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.covariances import (expand_observations, node_distance_blocks, NodeSet,
                                         unit_covariance, unit_covariance_rows)
from imgp_mapping.gp.fitting import (_BAD_NLML, LengthKnots, minimise_in_window,
                                     nlml_from_factor, nlml_from_terms, objective_with_prior,
                                     presolve_scales)
from imgp_mapping.gp.hyper import Hyperparameters
from imgp_mapping.gp.kernels import Kernel
from imgp_mapping.gp.linalg import cholesky_jitter, single_blas
from imgp_mapping.gp.quadrature import QuadratureConfig
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import LinAlgError

__all__ = ['HyperparameterLearning']

# Node pairs whose distances a fit keeps (about 0.5 GB); beyond, each knot recomputes them.
_MAX_CACHED_DISTANCES = 64_000_000
# Times a fit may re-derive the quadrature nodes.
_MAX_RENODES = 8
#: Whether an expert keeps its unit covariances between fits and extends them to the
#: observations that joined (:meth:`HyperparameterLearning._unit_covariance`). The result is
#: the same bit for bit; False recomputes every pair, only to measure the gain side by side.
REUSE_COVARIANCES = True
# Length-scales whose unit covariances an expert keeps (the most recent ones).
_MEMO_ENTRIES = 2


class HyperparameterLearning(ABC):
    """The marginal likelihood and hyperparameter learning of a GP expert."""

    obs: Observations
    hyper: Hyperparameters
    quadrature: QuadratureConfig
    learn_signal_var: bool
    renode_ratio: float
    length_knot_ratio: float | None
    length_prior: tuple[float, float] | None
    _log_bounds: NDArray[np.float64]
    _reference_length: float
    _nodes: NodeSet
    _factor: NDArray[np.float64] | None
    _jitter: float
    # length-scale -> (m, K1, dK1) over the first m observations (see _unit_covariance)
    _unit_memo: dict[float, tuple[int, NDArray[np.float64], NDArray[np.float64]]]

    @property
    @abstractmethod
    def n(self) -> int:
        """Return the number of observations."""

    @property
    @abstractmethod
    def _chol(self) -> NDArray[np.float64]:
        """``(n, n)`` lower Cholesky factor of ``K + (sn2 + jitter) I``."""

    @property
    @abstractmethod
    def _alpha(self) -> NDArray[np.float64]:
        """``(n,)`` ``(K + sn2 I)^-1 y``."""

    @abstractmethod
    def _kernel_of(self, length_scale: float, signal_var: float) -> Kernel:
        """Return the expert's point kernel at a length-scale [m] and signal variance."""

    @abstractmethod
    def _factorise(self, distances: list[NDArray[np.float64]] | None = None) -> None:
        """Factorise ``K + sn2 I`` at the current hyperparameters."""

    @abstractmethod
    def _solve_alpha(self) -> None:
        """Solve ``(K + sn2 I) alpha = y`` with the current factor."""

    # -- marginal likelihood -------------------------------------------------------------------

    def nlml(self) -> float:
        """Return the negative log marginal likelihood at ``self.hyper`` (GPML Eq. 2.30)."""
        if self.n == 0:
            return 0.0
        return nlml_from_factor(self.obs.y, self._chol, self._alpha)

    @single_blas
    def nlml_and_gradient(self, log_theta: NDArray[np.float64], *,
                          distances: list[NDArray[np.float64]] | None = None
                          ) -> tuple[float, NDArray[np.float64]]:
        """
        Return the NLML and its gradient at log hyperparameters (GPML Eqs. 2.30, 5.9).

        The nodes stay those of the expert; ``self`` is not changed.

        Parameters
        ----------
        log_theta
            ``(3,)`` ``(log l, log sf2, log sn2)``.
        distances
            node distances to reuse (:func:`imgp_mapping.gp.kernels.node_distance_blocks`).

        Returns
        -------
        nlml, grad
            the value, and ``(3,)`` its gradient; a large value and zero gradient where the
            covariance cannot be factorised.

        """
        if self.n == 0:
            return 0.0, np.zeros(3)
        log_theta = np.asarray(log_theta, dtype=float)
        k1, d1 = unit_covariance(self._kernel_of(float(np.exp(log_theta[0])), 1.0),
                                 self._nodes, distances=distances, eval_gradient=True)
        assert d1 is not None
        return nlml_from_terms(self.obs.y, [(1.0, 0.0, k1), (0.0, 1.0, d1)], log_theta)

    @single_blas
    def fit(self, *, max_iter: int = 50) -> float:
        """
        Learn the hyperparameters by L-BFGS-B on the NLML in log space (Alg. 1, lines 4, 7).

        Warm-starts from ``self.hyper``; updates ``self.hyper`` and the factor.

        Parameters
        ----------
        max_iter
            L-BFGS-B iterations per optimisation (all window moves together).

        Returns
        -------
        nlml
            the final negative log marginal likelihood.

        """
        if self.n == 0 or max_iter <= 0:
            return self.nlml()
        free = np.array([True, self.learn_signal_var, True])
        y = self.obs.y
        for rounds_left in range(_MAX_RENODES, -1, -1):
            start = self.hyper.to_log()
            # Exact steps reuse the node distances; knots are few, and each computes its
            # distances tile by tile in cache, cheaper than storing and reading them back.
            big = self._nodes.n_nodes * (self._nodes.n_nodes + 1) // 2 > _MAX_CACHED_DISTANCES
            distances = (node_distance_blocks(self._nodes)
                         if self.length_knot_ratio is None and not big else None)
            if self.length_knot_ratio is None:
                knots = None
                objective = objective_with_prior(
                    lambda v: self.nlml_and_gradient(v, distances=distances), self.length_prior)
            else:
                knots = grid = LengthKnots(self._unit_covariance, start[0],
                                           math.log(self.length_knot_ratio))
                buffer = np.empty((self.n, self.n))
                objective = objective_with_prior(
                    lambda v: nlml_from_terms(y, grid.terms(v[0]), v, buffer), self.length_prior)
            start = np.clip(start, self._log_bounds[:, 0], self._log_bounds[:, 1])
            if knots is not None:
                start = presolve_scales(y, knots, start, free, self._log_bounds, max_iter)
            best, value = minimise_in_window(
                objective, start, free, self._log_bounds, knots, max_iter=max_iter,
                reference_length=self._reference_length,
                renode_ratio=self.renode_ratio if rounds_left else None)
            if value >= _BAD_NLML:
                break
            self.hyper = Hyperparameters.from_log(best)
            ratio = self.hyper.length_scale / self._reference_length
            if max(ratio, 1.0 / ratio) <= self.renode_ratio or not rounds_left:
                break
            self._renode()
            distances = None
        if not self._factorise_at_knot(knots):
            self._factorise(distances)
        return self.nlml()

    def _unit_covariance(self, length_scale: float
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the unit-``sf2`` covariance and its ``d/dlog l`` at ``length_scale`` [m].

        The expert keeps the last ``_MEMO_ENTRIES`` of them (do not modify them). Observations
        that left are cut out of the kept matrices (:meth:`_forget_rows`) and those that
        joined since are added as new rows (:func:`unit_covariance_rows`), so a fit after a
        sweep that moved a few units costs the node pairs of those units only. The matrices
        equal a full recomputation bit for bit: the nodes are the same until they are
        re-derived (which clears the memo) and every entry is summed in the same order.

        """
        kern = self._kernel_of(length_scale, 1.0)
        memo = self._unit_memo
        hit = memo.pop(length_scale, None) if REUSE_COVARIANCES else None
        n = self.n
        if hit is not None and 0 < hit[0] <= n:
            m, k_old, dk_old = hit
            if m == n:
                k, dk = k_old, dk_old
            else:
                rows, d_rows = unit_covariance_rows(kern, self._nodes, m, eval_gradient=True)
                tail, d_tail = unit_covariance(kern, self._nodes.subset(np.arange(m, n)),
                                               eval_gradient=True)
                assert d_rows is not None and d_tail is not None
                k = _assemble(k_old, rows, tail)
                dk = _assemble(dk_old, d_rows, d_tail)
        else:
            k_new, dk_new = unit_covariance(kern, self._nodes, eval_gradient=True)
            assert dk_new is not None
            k, dk = k_new, dk_new
        if REUSE_COVARIANCES:
            memo[length_scale] = (n, k, dk)
            while len(memo) > _MEMO_ENTRIES:
                memo.pop(next(iter(memo)))
        return k, dk

    def _forget_rows(self, index: NDArray[np.intp]) -> None:
        """Cut the sorted observation positions ``index`` out of the kept covariances."""
        for key, (m, k, dk) in list(self._unit_memo.items()):
            keep = kept_prefix(index, m)
            if keep is not None:
                cut = np.ix_(keep, keep)
                self._unit_memo[key] = (int(keep.size), k[cut], dk[cut])

    def _factorise_at_knot(self, knots: LengthKnots | None) -> bool:
        """
        Factorise from an exact knot when the learned ``l`` sits on one (e.g. at a bound).

        Returns whether it did; the factor is then exact without new node kernels.

        """
        if knots is None:
            return False
        u = (math.log(self.hyper.length_scale) - knots.t0) / knots.h
        j = round(u)
        if abs(u - j) > 1e-9 or not knots.has_knot(j):
            return False
        k = self.hyper.signal_var * knots.knot(j)[0]
        k[np.diag_indices_from(k)] += self.hyper.noise_var
        try:
            self._factor, self._jitter = cholesky_jitter(k)
        except LinAlgError:
            return False
        self._solve_alpha()
        return True

    @single_blas
    def set_hyper(self, hyper: Hyperparameters) -> None:
        """
        Set the hyperparameters and refactorise (the shared-theta learning of the mixture).

        The quadrature nodes are re-derived when ``l`` moved more than ``renode_ratio`` from
        the length-scale they were made for.

        Parameters
        ----------
        hyper
            the new hyperparameters.

        """
        self.hyper = hyper
        ratio = hyper.length_scale / self._reference_length
        if max(ratio, 1.0 / ratio) > self.renode_ratio:
            self._renode()
        self._factor = None
        if self.n:
            self._factorise()

    def _renode(self) -> None:
        self._unit_memo.clear()  # new nodes, new covariances
        self._reference_length = self.hyper.length_scale
        self._nodes = expand_observations(self.obs, length_scale=self._reference_length,
                                          quadrature=self.quadrature)


def kept_prefix(index: NDArray[np.intp], m: int) -> NDArray[np.intp] | None:
    """
    Return the positions among the first ``m`` that survive removing ``index``.

    ``None`` when none of ``index`` is below ``m`` (a memo of the first ``m`` observations is
    then unchanged by the removal).

    """
    gone = index[index < m]
    return np.setdiff1d(np.arange(m), gone) if gone.size else None


def _assemble(old: NDArray[np.float64], rows: NDArray[np.float64],
              tail: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the symmetric ``[[old, rows^T], [rows, tail]]``."""
    m = old.shape[0]
    n = m + tail.shape[0]
    out = np.empty((n, n))
    out[:m, :m] = old
    out[m:, :m] = rows
    out[:m, m:] = rows.T
    out[m:, m:] = tail
    return out
