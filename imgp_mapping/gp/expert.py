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
A Gaussian-process expert over hit points and beam segments (Section 2.1, Eqs. 3-7).

The expert takes its point kernel as an argument (Matern-3/2 by default, Eq. 6), keeps the
Cholesky factor of ``K + sn2 I`` over its observations, learns its hyperparameters
``(l, sf2, sn2)`` (the half in :mod:`imgp_mapping.gp.learning`, with the optimisers of
:mod:`imgp_mapping.gp.fitting`), predicts the latent function at points in
blocks, gives closed-form leave-one-out moments and accepts observations joining or leaving with
incremental updates of the factor (what the Gibbs sampler of the mixture needs).

Quadrature nodes are derived from a reference length-scale (the length-scale when the nodes were
made) and fixed during an optimisation (with ``length_knot_ratio=None`` the node distance
matrix is then computed once per fit and reused at every step). If the learned length-scale
ends more than ``renode_ratio`` away from the reference, the nodes are re-derived at the new
length-scale and the optimisation continues from there (at most eight times per fit). The
final factor is exact.

Predicting many points multiplies by ``L^-1`` (``trmm``) instead of solving with ``L``. With
the changes of :mod:`~imgp_mapping.gp.fitting`, this makes learning and prediction on large
experts faster at the same AUC and learned ``l`` (docs/results.md, "Implementation timings").
Every public method runs on one BLAS thread (:func:`~imgp_mapping.gp.linalg.one_blas_thread`).

``GPError``, ``Hyperparameters``, ``HyperBounds``, ``cap_length_scale``, ``floor_noise_var``,
``cholesky_jitter`` and ``QuadratureConfig`` are re-exported here for the modules that import
them from this one.

"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp import learning
from imgp_mapping.gp.covariances import (cross_covariance, expand_observations,
                                         node_cross_covariance, NodeSet,
                                         observation_covariance, self_covariance)
from imgp_mapping.gp.hyper import (cap_length_scale, floor_noise_var, GPError, HyperBounds,
                                   Hyperparameters)
from imgp_mapping.gp.kernels import Kernel, Matern32
from imgp_mapping.gp.learning import HyperparameterLearning, kept_prefix
from imgp_mapping.gp.linalg import cholesky_jitter, delete_factor_rows, single_blas
from imgp_mapping.gp.quadrature import QuadratureConfig
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas, cho_solve, cholesky, lapack, LinAlgError, solve_triangular

__all__ = ['GPError', 'GPExpert', 'HyperBounds', 'Hyperparameters', 'KernelFactory',
           'QuadratureConfig', 'cap_length_scale', 'cholesky_jitter', 'floor_noise_var']

# A kernel family: builds the point kernel of a length-scale [m] and a signal variance, e.g.
# a Kernel subclass itself.
KernelFactory = Callable[[float, float], Kernel]

# From this many observations on, predicting many points multiplies by an inverse factor.
_INVERSE_PREDICT_MIN = 256
# Entries (observations x points, 8 bytes each) of the cross-covariances an expert keeps for
# prediction: 16 MB, about 7,000 cells of an expert of 300 observations.
_PREDICT_MEMO_ENTRIES = 1 << 21
# A kept point not asked for in this many calls is forgotten before the observations that
# joined are added to the memo (the median's draw sends a cell to one of its experts a step).
_MEMO_IDLE_CALLS = 2


@dataclass
class _PredictionMemo:
    """
    Unit-``sf2`` cross-covariances of named points and an expert's first observations.

    The online session predicts the same cells (tiles) step after step while the experts near
    them gain and lose a few observations; the expert keeps them and adds rows for the
    observations that joined and columns for new points only. Every entry is computed as
    :func:`~imgp_mapping.gp.covariances.cross_covariance` computes it (one observation's nodes
    summed in order), so the prediction is the same bit for bit.

    The entries live in a buffer with room for more rows and columns (``buf``): a point has a
    column (its *slot*) for as long as it is kept, a forgotten point's slot is free for the
    next new point, and rows for joining observations are written in place, so that a call
    costs the entries it adds, not a copy of everything kept.

    It also keeps the predictive ``mean`` and ``var`` of the points predicted with the current
    factor (``have``): an expert whose observations and hyperparameters did not change since
    (the same factor object) answers them without solving again. Only the arithmetic's
    grouping differs (which points share a BLAS call), by rounding at most.

    """

    length_scale: float
    rows: int                        # leading observations covered
    buf: NDArray[np.float64]         # (row room, slots); [:rows, s] for each kept slot s
    slot_key: NDArray[np.int64]      # (slots,) each slot's point name, -1 where free
    points: NDArray[np.float64]      # (slots, 2) their locations [m]
    used: NDArray[np.int64]          # (slots,) the call that last asked for each point
    mean: NDArray[np.float64]        # (slots,) predictive mean with ``factor``, where ``have``
    var: NDArray[np.float64]         # (slots,) predictive variance with ``factor``
    have: NDArray[np.bool_]          # (slots,) mean and var are current
    keys: NDArray[np.int64]          # (C,) the kept names, sorted
    slots: NDArray[np.intp]          # (C,) the slot of each
    factor: object = None            # the factor they were predicted with
    calls: int = 0                   # calls so far
    idle: int = 0                    # prediction rounds since the expert was last asked

    @classmethod
    def empty(cls, length_scale: float, rows: int) -> _PredictionMemo:
        """Return a memo of no points for ``rows`` observations."""
        return cls(length_scale, rows, np.zeros((rows, 0)), np.zeros(0, dtype=np.int64),
                   np.zeros((0, 2)), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0),
                   np.zeros(0, dtype=bool), np.zeros(0, dtype=np.int64),
                   np.zeros(0, dtype=np.intp))

    @property
    def u(self) -> NDArray[np.float64]:
        """Return the ``(rows, C)`` kept entries, the points in the order of their names."""
        return self.gather(self.slots, self.rows)

    @property
    def entries(self) -> int:
        """Return how many entries the buffer holds, free slots and spare room included."""
        return int(self.buf.size)

    def gather(self, slots: NDArray[np.intp], n: int) -> NDArray[np.float64]:
        """Return the ``(n, len(slots))`` entries of ``slots`` (C order, a copy)."""
        return np.take(self.buf[:n], slots, axis=1)

    def lookup(self, keys: NDArray[np.int64]) -> NDArray[np.intp]:
        """Return the slot of each of ``keys``, -1 where not kept."""
        if self.keys.shape[0] == 0:
            return np.full(keys.shape[0], -1, dtype=np.intp)
        pos = np.minimum(np.searchsorted(self.keys, keys), self.keys.shape[0] - 1)
        return np.where(self.keys[pos] == keys, self.slots[pos], -1)

    def forget(self, slots: NDArray[np.intp]) -> None:
        """Free ``slots`` (their entries stay in the buffer, unused)."""
        self.slot_key[slots] = -1
        self.have[slots] = False
        self._index()

    def add_rows(self, new: NDArray[np.float64], live: NDArray[np.intp]) -> None:
        """Write the ``(r, len(live))`` rows of joining observations for slots ``live``."""
        end = self.rows + new.shape[0]
        if end > self.buf.shape[0]:
            self._grow(end, self.buf.shape[1])
        self.buf[self.rows:end, live] = new
        self.rows = end

    def add_points(self, keys: NDArray[np.int64], points: NDArray[np.float64],
                   columns: NDArray[np.float64]) -> None:
        """Keep new points, with their ``(rows, len(keys))`` entries, in free slots first."""
        add = keys.shape[0]
        free = np.flatnonzero(self.slot_key < 0)[:add]
        total = self.slot_key.shape[0]
        if free.shape[0] < add:
            more = add - free.shape[0]
            self._grow(self.buf.shape[0], total + more)
            free = np.concatenate([free, np.arange(total, total + more)])
        self.buf[:self.rows, free] = columns
        self.slot_key[free] = keys
        self.points[free] = points
        self.used[free] = 0
        self.have[free] = False
        self._index()

    def compacted(self) -> _PredictionMemo:
        """Return the memo of the kept points only, in as little room as they need."""
        out = _PredictionMemo.empty(self.length_scale, self.rows)
        slots, kept = self.slots, self.slots.shape[0]
        out.add_points(self.keys, self.points[slots], self.gather(slots, self.rows))
        out.used[:kept], out.have[:kept] = self.used[slots], self.have[slots]
        out.mean[:kept], out.var[:kept] = self.mean[slots], self.var[slots]
        out.factor, out.calls, out.idle = self.factor, self.calls, self.idle
        return out

    def predicted_with(self, factor: object) -> None:
        """Forget the kept predictions unless they were made with ``factor``."""
        if self.factor is not factor:
            self.have[:] = False
            self.factor = factor

    def forget_rows(self, index: NDArray[np.intp]) -> None:
        """Cut the sorted observation positions ``index`` out of the kept rows."""
        keep = kept_prefix(index, self.rows)
        if keep is not None:
            first = int(index[0])  # the rows before it stay where they are
            self.buf[first:keep.size] = self.buf[keep[first:]]
            self.rows = int(keep.size)

    def _grow(self, rows: int, slots: int) -> None:
        """Make room for ``rows`` rows and ``slots`` slots (a quarter more than asked)."""
        old_rows, old_slots = self.buf.shape
        room = (max(rows, old_rows + (old_rows + 3) // 4) if rows > old_rows else old_rows,
                max(slots, old_slots + (old_slots + 3) // 4) if slots > old_slots else old_slots)
        buf = np.empty(room, dtype=self.buf.dtype)
        buf[:self.rows, :old_slots] = self.buf[:self.rows]
        self.buf = buf
        extra = room[1] - old_slots
        if extra:
            def pad(a: NDArray[Any], fill: object = 0) -> NDArray[Any]:
                return np.concatenate([a, np.full((extra, *a.shape[1:]), fill, dtype=a.dtype)])

            self.slot_key = pad(self.slot_key, -1)  # the new slots are free
            self.points, self.used = pad(self.points), pad(self.used)
            self.mean, self.var, self.have = pad(self.mean), pad(self.var), pad(self.have)

    def _index(self) -> None:
        live = np.flatnonzero(self.slot_key >= 0)
        order = np.argsort(self.slot_key[live], kind='stable')
        self.slots = live[order]
        self.keys = self.slot_key[self.slots]


class GPExpert(HyperparameterLearning):
    """
    A GP regression expert on hit points and segments (Eqs. 3-7).

    Parameters
    ----------
    obs
        its training observations.
    kernel
        the point kernel family (GPflow's ``GPR(data, kernel)``): called as
        ``kernel(length_scale, signal_var)`` with the expert's current ``l`` and ``sf2``; a
        :class:`~imgp_mapping.gp.kernels.Kernel` subclass such as ``Matern32`` (Eq. 6).
    hyper
        initial hyperparameters.
    quadrature
        quadrature node rule for segments.
    bounds
        hyperparameter bounds for :meth:`fit`.
    learn_signal_var
        learn ``sf2`` too (the paper keeps it at 1).
    renode_ratio
        re-derive the quadrature nodes in :meth:`fit` when the length-scale moved by more
        than this factor from the one they were made for.
    length_prior
        ``(median [m], sd of log l)`` of a log-normal prior on ``l``: :meth:`fit` then
        minimises the NLML plus its negative log density (MAP); ``None``: maximum likelihood.
    length_knot_ratio
        during :meth:`fit`, interpolate the covariance in ``log l`` between knots this factor
        apart (cubic Hermite on exact values and derivatives); ``None`` evaluates it exactly at
        every step. ``sf2`` scales the covariance and ``sn2`` adds to its diagonal, so only
        ``l`` needs the node kernels: the optimiser's steps then cost a Cholesky each, and the
        node kernels are evaluated once per knot visited. The final factor is exact.

    """

    def __init__(self, obs: Observations, *, kernel: KernelFactory = Matern32,
                 hyper: Hyperparameters = Hyperparameters(),
                 quadrature: QuadratureConfig = QuadratureConfig(),
                 bounds: HyperBounds = HyperBounds(), learn_signal_var: bool = True,
                 renode_ratio: float = 1.5, length_knot_ratio: float | None = 1.2,
                 length_prior: tuple[float, float] | None = None) -> None:
        if length_prior is not None and not (length_prior[0] > 0 and length_prior[1] > 0):
            msg = f'length_prior must be (median > 0, log sd > 0), got {length_prior!r}'
            raise GPError(msg)
        self.length_prior = length_prior
        if renode_ratio <= 1.0:
            msg = f'renode_ratio must be > 1, got {renode_ratio!r}'
            raise GPError(msg)
        if length_knot_ratio is not None and length_knot_ratio <= 1.0:
            msg = f'length_knot_ratio must be > 1 or None, got {length_knot_ratio!r}'
            raise GPError(msg)
        self.length_knot_ratio = length_knot_ratio
        self.obs = obs
        self._kernel_factory = kernel
        self.hyper = hyper
        self.quadrature = quadrature
        self.bounds = bounds
        self.learn_signal_var = learn_signal_var
        self.renode_ratio = float(renode_ratio)
        self._log_bounds = bounds.log_bounds()
        self._reference_length = hyper.length_scale
        self._nodes = expand_observations(obs, length_scale=hyper.length_scale,
                                          quadrature=quadrature)
        # The factor is made when first needed, so a fit right after construction does not
        # pay for a factorisation at the initial hyperparameters.
        self._factor: NDArray[np.float64] | None = None
        self._weights: NDArray[np.float64] = np.zeros(0)
        self._jitter = 0.0
        # (factor, its inverse) of the last prediction that used the inverse.
        self._inverse: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._unit_memo = {}
        self._predict_memo: _PredictionMemo | None = None

    # -- state ---------------------------------------------------------------------------------

    def __getstate__(self) -> dict[str, object]:
        """
        Return the expert's state without its caches (for a state file).

        The kept covariances and predictions are rebuilt when next needed; they change the
        cost of the next steps, not their numbers (beyond rounding, see :class:`_PredictionMemo`).
        """
        state = dict(vars(self))
        state.update(_inverse=None, _unit_memo={}, _predict_memo=None)
        return state

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def n(self) -> int:
        """Return the number of observations."""
        return len(self.obs)

    @property
    def kernel(self) -> Kernel:
        """Return the point kernel at the current ``l`` and ``sf2``."""
        return self._kernel_of(self.hyper.length_scale, self.hyper.signal_var)

    def _kernel_of(self, length_scale: float, signal_var: float) -> Kernel:
        """Return the point kernel at a length-scale [m] and signal variance."""
        return self._kernel_factory(length_scale, signal_var)

    @property
    def nodes(self) -> NodeSet:
        """Return the quadrature nodes of the observations."""
        return self._nodes

    @property
    def jitter(self) -> float:
        """Return the diagonal jitter in the current factor (0 unless it was needed)."""
        if self._factor is None:
            self._factorise()
        return self._jitter

    @property
    def factorised(self) -> bool:
        """Return whether the factor is current (an edit drops it until it is next used)."""
        return self._factor is not None

    @property
    def chol(self) -> NDArray[np.float64]:
        """``(n, n)`` lower Cholesky factor of ``K + (sn2 + jitter) I`` (read-only)."""
        return self._chol

    @property
    def alpha(self) -> NDArray[np.float64]:
        """``(n,)`` ``(K + sn2 I)^-1 y`` at the current hyperparameters (read-only)."""
        return self._alpha

    @property
    def reference_length(self) -> float:
        """Return the length-scale [m] the quadrature nodes were made for."""
        return float(self._reference_length)

    @property
    def _chol(self) -> NDArray[np.float64]:
        """``(n, n)`` lower Cholesky factor of ``K + (sn2 + jitter) I``."""
        if self._factor is None:
            self._factorise()
        assert self._factor is not None
        return self._factor

    @_chol.setter
    def _chol(self, value: NDArray[np.float64]) -> None:
        self._factor = value

    @property
    def _alpha(self) -> NDArray[np.float64]:
        """``(n,)`` ``(K + sn2 I)^-1 y``."""
        if self._factor is None:
            self._factorise()
        return self._weights

    @_alpha.setter
    def _alpha(self, value: NDArray[np.float64]) -> None:
        self._weights = value

    @single_blas
    def _factorise(self, distances: list[NDArray[np.float64]] | None = None) -> None:
        """Factorise ``K + sn2 I`` at the current hyperparameters (Alg. 2.1, line 2)."""
        if distances is None and learning.REUSE_COVARIANCES:
            # The unit covariance kept at this l (made and kept if missing): after the next
            # sweep moves units, refactorising costs the joined units' node pairs only (the
            # same K bit for bit).
            k = self.hyper.signal_var * self._unit_covariance(self.hyper.length_scale)[0]
        else:
            k = observation_covariance(self.kernel, self._nodes, distances=distances)
        k[np.diag_indices_from(k)] += self.hyper.noise_var
        try:
            self._factor, self._jitter = cholesky_jitter(k)
        except LinAlgError as err:
            msg = f'cannot factorise the covariance at {self.hyper!r}: {err}'
            raise GPError(msg) from None
        self._solve_alpha()

    def _solve_alpha(self) -> None:
        if self.n == 0:
            self._alpha = np.zeros(0)
            return
        self._alpha = cho_solve((self._chol, True), self.obs.y, check_finite=False)

    # -- prediction ------------------------------------------------------------------------------

    @single_blas
    def predict(self, x: NDArray[np.float64], *, block: int = 4096,
                keys: NDArray[np.int64] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the predictive mean and variance of the latent ``f`` at points (Eq. 5).

        Parameters
        ----------
        x
            ``(m, 2)`` test points [m].
        block
            points per block (bounds memory to about ``block * N`` floats).
        keys
            ``(m,)`` distinct integer names of the points (e.g. world cell indices), so that
            their cross-covariances are kept for the next call (:class:`_PredictionMemo`);
            the same point must always have the same key. ``None``: nothing is kept.

        Returns
        -------
        mean, var
            ``(m,)`` latent mean and variance (no noise).

        """
        x = np.asarray(x, dtype=float).reshape(-1, 2)
        m = x.shape[0]
        kern = self.kernel
        if self.n == 0:
            return np.zeros(m), kern.diag(x)
        cols = (self._memo_columns(x, np.asarray(keys, dtype=np.int64))
                if keys is not None and learning.REUSE_COVARIANCES else None)
        memo = self._predict_memo
        if cols is not None and memo is not None:
            # the points predicted with this very factor are answered from the memo
            memo.predicted_with(self._chol)
            need = ~memo.have[cols]
            if need.any():
                mu, v = self._predict_block(x[need], block, cols[need], memo, m)
                memo.mean[cols[need]], memo.var[cols[need]] = mu, v
                memo.have[cols[need]] = True
            return memo.mean[cols], memo.var[cols]
        return self._predict_block(x, block, None, None, m)

    def _predict_block(self, x: NDArray[np.float64], block: int,
                       cols: NDArray[np.intp] | None, memo: _PredictionMemo | None,
                       size: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Predict points ``x`` in blocks, from the memo's columns ``cols`` when given.

        ``size``: the points of the whole call, which chooses between solving with ``L`` and
        multiplying by ``L^-1``, so that a point's arithmetic does not depend on how many of
        the call's points the memo answered.

        """
        kern = self.kernel
        m = x.shape[0]
        mean = np.empty(m)
        var = np.empty(m)

        def cross(j: int, transpose: bool = False) -> NDArray[np.float64]:
            if cols is None or memo is None:
                return cross_covariance(kern, x[j:j + block], self._nodes, transpose=transpose)
            # The kept unit-sf2 entries scaled as cross_covariance scales its own: the same
            # numbers in the same (n, points) C-order array, so the same prediction.
            out = memo.gather(cols[j:j + block], self.n)
            out *= kern.signal_var
            return out if transpose else out.T

        # A large expert and many points: multiply by L^-1 (BLAS trmm, made once per factor)
        # instead of solving with L (trsm) for every block; the same flops, but trmm ran
        # faster (docs/results.md, "Implementation timings").
        if self.n < _INVERSE_PREDICT_MIN or size < self.n // 2:
            for j in range(0, m, max(int(block), 1)):
                ks = cross(j)
                mean[j:j + block] = ks @ self._alpha
                v = solve_triangular(self._chol, ks.T, lower=True, check_finite=False)
                var[j:j + block] = kern.signal_var - np.einsum('ij,ij->j', v, v)
            return mean, np.maximum(var, 0.0)
        inverse = self._inverse_factor()
        for j in range(0, m, max(int(block), 1)):
            kt = cross(j, transpose=True)
            mean[j:j + block] = self._alpha @ kt
            v = blas.dtrmm(1.0, inverse, kt, lower=1)
            var[j:j + block] = kern.signal_var - np.einsum('ij,ij->j', v, v)
        return mean, np.maximum(var, 0.0)

    def _memo_columns(self, x: NDArray[np.float64], keys: NDArray[np.int64]
                      ) -> NDArray[np.intp] | None:
        """
        Bring the kept cross-covariances up to date and return the columns of ``keys``.

        The points not asked for in the last ``_MEMO_IDLE_CALLS`` calls are forgotten first,
        then rows are added for the observations that joined since the last call and
        columns for the points not kept; ``None`` (compute directly) when this call's points
        alone exceed ``_PREDICT_MEMO_ENTRIES``.

        """
        n, length_scale = self.n, self.hyper.length_scale
        if keys.shape != (x.shape[0],) or n * x.shape[0] > _PREDICT_MEMO_ENTRIES:
            self._predict_memo = None
            return None
        kern1 = self._kernel_of(length_scale, 1.0)
        memo = self._predict_memo
        if memo is None or memo.length_scale != length_scale or memo.rows == 0:
            memo = _PredictionMemo.empty(length_scale, n)
        idle = (memo.slot_key >= 0) & (memo.used < memo.calls - _MEMO_IDLE_CALLS)
        if idle.any():
            memo.forget(np.flatnonzero(idle))
        if max(memo.entries, n * memo.buf.shape[1]) > 2 * _PREDICT_MEMO_ENTRIES:
            memo = memo.compacted()  # forgotten points' slots would hold too much room
        if memo.rows < n:
            live = memo.slots
            new = cross_covariance(kern1, memo.points[live],
                                   self._nodes.subset(np.arange(memo.rows, n)), transpose=True)
            memo.add_rows(new, live)
        cols = memo.lookup(keys)
        missing = cols < 0
        if missing.any():
            add = int(missing.sum())
            if n * (memo.keys.shape[0] + add) > _PREDICT_MEMO_ENTRIES:
                # Over the bound: keep this call's points only.
                memo = _PredictionMemo.empty(length_scale, n)
                missing = np.ones(keys.shape[0], dtype=bool)
            fresh = cross_covariance(kern1, x[missing], self._nodes, transpose=True)
            memo.add_points(keys[missing], x[missing], fresh)
            cols = memo.lookup(keys)
        memo.used[cols] = memo.calls
        memo.calls += 1
        memo.idle = 0
        self._predict_memo = memo
        return cols

    def idle_prediction(self, limit: int = 3) -> None:
        """Count a prediction round this expert was not asked; drop its memo after ``limit``."""
        memo = self._predict_memo
        if memo is not None:
            memo.idle += 1
            if memo.idle >= limit:
                self._predict_memo = None

    def _renode(self) -> None:
        super()._renode()
        self._predict_memo = None  # new nodes, new cross-covariances

    def _inverse_factor(self) -> NDArray[np.float64]:
        """Return ``(n, n)`` ``L^-1`` of the current factor (cached while it is current)."""
        chol = self._chol
        cached = self._inverse
        if cached is not None and cached[0] is chol:
            return cached[1]
        inverse: NDArray[np.float64]
        inverse, info = lapack.dtrtri(chol, lower=1)
        if info != 0:
            msg = f'singular Cholesky factor (trtri info {info!r})'
            raise GPError(msg)
        self._inverse = (chol, inverse)
        return inverse

    @single_blas
    def predict_obs(self, obs: Observations) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the predictive mean and variance of observations' labels (noise not included).

        Segments are predicted in ``obs.segment_form``: their integral (times the length) or
        their mean over the segment.

        Parameters
        ----------
        obs
            the observations to predict.

        Returns
        -------
        mean, var
            ``(k,)`` mean and variance of the noise-free label; add ``hyper.noise_var`` for
            the label itself.

        """
        kern = self.kernel
        ns = expand_observations(obs, length_scale=self._reference_length,
                                 quadrature=self.quadrature)
        prior = self_covariance(kern, ns)
        if self.n == 0:
            return np.zeros(len(obs)), prior
        ks = node_cross_covariance(kern, ns, self._nodes)
        mean = ks @ self._alpha
        v = solve_triangular(self._chol, ks.T, lower=True, check_finite=False)
        return mean, np.maximum(prior - np.einsum('ij,ij->j', v, v), 0.0)

    @single_blas
    def loo(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the closed-form leave-one-out moments of the labels (GPML Eqs. 5.10-5.12).

        Returns
        -------
        mu, var
            ``(n,)`` ``mu_i = y_i - [K^-1 y]_i / [K^-1]_ii`` and ``var_i = 1 / [K^-1]_ii``
            (noise included).

        """
        if self.n == 0:
            return np.zeros(0), np.zeros(0)
        # L^-1 by LAPACK trtri (a third of the work of solving against the identity).
        inv_chol, info = lapack.dtrtri(self._chol, lower=1)
        if info != 0:
            msg = f'singular Cholesky factor (trtri info {info!r})'
            raise GPError(msg)
        kinv_diag = np.einsum('ij,ij->j', inv_chol, inv_chol)
        return self.obs.y - self._alpha / kinv_diag, 1.0 / kinv_diag

    # -- incremental updates ---------------------------------------------------------------------

    @single_blas
    def append(self, obs: Observations) -> None:
        """
        Add observations and extend the factor by one block (O(n^2 k)).

        Parameters
        ----------
        obs
            the new observations (same segment form); hyperparameters are unchanged.

        """
        if len(obs) == 0:
            return
        self._check_form(obs)
        if self._factor is None:
            new = expand_observations(obs, length_scale=self._reference_length,
                                      quadrature=self.quadrature)
            self.obs = Observations.concat([self.obs, obs]) if self.n else obs
            self._nodes = NodeSet.concat(self._nodes, new) if len(self._nodes) else new
            return
        kern = self.kernel
        new = expand_observations(obs, length_scale=self._reference_length,
                                  quadrature=self.quadrature)
        k_bb = observation_covariance(kern, new)
        k_bb[np.diag_indices_from(k_bb)] += self.hyper.noise_var + self._jitter
        n = self.n
        old_nodes = self._nodes
        self.obs = Observations.concat([self.obs, obs]) if n else obs
        self._nodes = NodeSet.concat(self._nodes, new) if n else new
        if n == 0:
            self._factorise()
            return
        k_ab = node_cross_covariance(kern, old_nodes, new)
        l21 = solve_triangular(self._chol, k_ab, lower=True, check_finite=False).T
        try:
            l22 = cholesky(k_bb - l21 @ l21.T, lower=True, check_finite=False)
        except LinAlgError:
            self._factorise()
            return
        k = len(obs)
        chol = np.zeros((n + k, n + k))
        chol[:n, :n] = self._chol
        chol[n:, :n] = l21
        chol[n:, n:] = l22
        self._chol = chol
        self._solve_alpha()

    def _check_form(self, obs: Observations) -> None:
        """Raise unless ``obs`` has this expert's segment form (any, while it is empty)."""
        if self.n and obs.segment_form != self.obs.segment_form:
            msg = f'segment form {obs.segment_form!r} differs from {self.obs.segment_form!r}'
            raise GPError(msg)

    def edit(self, remove: NDArray[np.intp], obs: Observations) -> None:
        """
        Drop observations by position and append others, and drop the factor.

        For many changes at once, when the factor is refactorised anyway before it is next
        used (the mixture's parallel sweep trains every changed expert next): the edits cost
        no kernel evaluations, and the factor is rebuilt when first needed.

        Parameters
        ----------
        remove
            positions of the observations to drop.
        obs
            observations to append after the kept ones (same segment form).

        """
        if len(obs):
            self._check_form(obs)  # before anything changes
        # Without a factor, remove and append only edit the observations and their nodes.
        self._factor = None
        self._inverse = None
        self.remove(remove)
        self.append(obs)

    @single_blas
    def remove(self, index: NDArray[np.intp]) -> None:
        """
        Drop observations by position and downdate the factor (no refactorisation).

        Removing row and column ``p`` leaves the factor of the trailing block as that of
        ``L33 L33^T + l32 l32^T``, a rank-one update (O((n - p)^2) each).

        Parameters
        ----------
        index
            positions of the observations to drop.

        """
        index = np.unique(np.asarray(index, dtype=np.intp).ravel())
        if index.size == 0:
            return
        if index[0] < 0 or index[-1] >= self.n:
            msg = f'remove index out of range for {self.n} observations: {index!r}'
            raise GPError(msg)
        keep = np.setdiff1d(np.arange(self.n), index)
        self._forget_rows(index)
        if self._predict_memo is not None:
            self._predict_memo.forget_rows(index)
        if self._factor is None:
            self.obs = self.obs.subset(keep)
            self._nodes = self._nodes.subset(keep)
            return
        self._chol = delete_factor_rows(self._chol, index)
        self.obs = self.obs.subset(keep)
        self._nodes = self._nodes.subset(keep)
        self._solve_alpha()
