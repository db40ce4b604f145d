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

The expert keeps the Cholesky factor of ``K + sn2 I`` over its observations, learns its
hyperparameters ``(l, sf2, sn2)`` by minimising the negative log marginal likelihood with
L-BFGS-B in log space (analytic gradients, bounds, warm start), predicts the latent function at
points in blocks, gives closed-form leave-one-out moments and accepts observations joining or
leaving with incremental updates of the factor (what the Gibbs sampler of the mixture needs).

Quadrature nodes are derived from a reference length-scale (the length-scale when the nodes were
made) and fixed during an optimisation (with ``length_knot_ratio=None`` the node distance
matrix is then computed once per fit and reused at every step). If the learned length-scale
ends more than ``renode_ratio`` away from the reference, the nodes are re-derived at the new
length-scale and the optimisation continues from there (at most eight times per fit).

Only the length-scale needs node kernels: ``sf2`` scales the covariance and ``sn2`` adds to its
diagonal. A fit therefore evaluates the unit-``sf2`` covariance and its ``d/dlog l`` exactly at
knots of a grid in ``log l`` (ratio ``length_knot_ratio``, 1.2) and interpolates between them by
cubic Hermite; every optimiser step then costs one Cholesky of the ``n x n`` matrix. The
optimiser first fits ``sf2`` and ``sn2`` at the starting ``l`` and then moves in a window of
+-1 knot that follows the solution (widening while the solution keeps reaching its edge), so it
does not probe ``l`` far away for nothing. On the two-robot scenario (696 observations, 9120
nodes) a fit from ``l = 1`` evaluates 2 knots and reaches the exact optimiser's NLML to 1e-9
relative; the final factor is exact.

Costs on large experts (OM_GP; with free segments split into 2 m pieces the two-robot scenario
has 1653 observations and 11,541 nodes): a step's gradient takes ``tr(K^-1 M)`` from the lower
triangle LAPACK ``potri`` leaves, for each knot matrix ``M`` of the interpolation, without
forming ``dK`` or symmetrising ``K^-1``; the first fit of ``sf2`` and ``sn2`` runs on one
tridiagonal reduction of the unit covariance (O(n) per step, from ``_EIGEN_PRESOLVE_MIN``
observations on); L-BFGS-B's repeated evaluation of each new start is served from memory; and
predicting many points multiplies by ``L^-1`` (``trmm``) instead of solving with ``L``. On that
scenario (a busy two-core machine, old and new run alternately) learning took 10.0-13.0 s
before these changes and 5.7-7.1 s after (1.6-2.1x), prediction of the 10,304 cells 1.5-2.2 s
and 1.2-1.8 s, at the same AUC (0.9545734) and ``l`` to 1e-12.

The expert's dense linear algebra runs on one BLAS thread (through ``threadpoolctl`` where it is
installed; it comes with scikit-learn). Its matrices have hundreds of rows, where one thread is
as fast as two, and a multi-threaded OpenBLAS on a busy two-core machine was seen to stall for
seconds per Cholesky after its threads had idled through the element-wise kernel work.

"""

from __future__ import annotations

from dataclasses import dataclass, replace
import functools
import math
import threading
from typing import Any, Callable, TypeVar

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.kernels import (cross_covariance, expand_observations, Matern32,
                                     node_cross_covariance, node_distance_blocks, NodeSet,
                                     observation_covariance, self_covariance, unit_covariance)
from imgp_mapping.gp.quadrature import QuadratureConfig
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import (blas, cho_solve, cholesky, lapack, LinAlgError, qr_delete,
                          solve_triangular)
from scipy.optimize import minimize

__all__ = ['GPError', 'GPExpert', 'HyperBounds', 'Hyperparameters', 'QuadratureConfig',
           'cap_length_scale', 'cholesky_jitter']

try:
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - threadpoolctl ships with scikit-learn
    ThreadpoolController = None

_LOG_2PI = math.log(2.0 * math.pi)
_F = TypeVar('_F', bound=Callable[..., Any])


@functools.lru_cache(maxsize=1)
def _blas_libraries() -> tuple[Any, ...]:
    if ThreadpoolController is None:
        return ()
    return tuple(lc for lc in ThreadpoolController().lib_controllers if lc.user_api == 'blas')


_DEPTH = threading.local()


def _one_blas_thread(func: _F) -> _F:
    """Run ``func`` with BLAS limited to one thread (see the module docstring)."""
    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        depth = getattr(_DEPTH, 'value', 0)
        if depth:
            return func(*args, **kwargs)
        # Direct calls to the libraries' setters: about 10 us per outermost call, where
        # threadpoolctl's context manager takes 60 us (the Gibbs sweep calls in here often).
        libs = _blas_libraries()
        saved = [lc.num_threads for lc in libs]
        for lc, n in zip(libs, saved):
            if n != 1:
                lc.set_num_threads(1)
        _DEPTH.value = 1
        try:
            return func(*args, **kwargs)
        finally:
            _DEPTH.value = 0
            for lc, n in zip(libs, saved):
                if n != 1:
                    lc.set_num_threads(n)
    return wrapper  # type: ignore[return-value]


# Node pairs whose distances a fit keeps (about 0.5 GB); beyond, each knot recomputes them.
_MAX_CACHED_DISTANCES = 64_000_000
# Times a fit may re-derive the quadrature nodes.
_MAX_RENODES = 8
# Unit of log l seen by the optimiser, and the half-width of its moving window in log l.
_LOG_L_STEP = 0.2
_WINDOW = 0.4
# Returned by the NLML where K + sn2 I cannot be factorised, so L-BFGS-B backs off.
_BAD_NLML = 1e25
# From this many observations on, the first fit of sf2 and sn2 at a fixed l runs on one
# tridiagonal reduction of the unit covariance (each step then costs O(n)) instead of a
# Cholesky and an inverse per step; below, the reduction costs more than the steps it saves.
_EIGEN_PRESOLVE_MIN = 256

# From this many observations on, predicting many points multiplies by an inverse factor.
_INVERSE_PREDICT_MIN = 256

# Rows per block when an optimiser step forms K and its trace terms on one triangle.
_TERM_ROWS = 256

# A linear combination of symmetric matrices: (coefficient in K1, coefficient in dK1, matrix).
_Terms = list[tuple[float, float, NDArray[np.float64]]]


class GPError(ValueError):
    """Invalid GP settings or a factorisation that failed beyond repair."""


@dataclass(frozen=True)
class Hyperparameters:
    """
    Hyperparameters theta of one expert (Eq. 6 and Section 2.4).

    Attributes
    ----------
    length_scale
        Matern length-scale ``l`` [m].
    signal_var
        signal variance ``sf2`` (1 in the paper).
    noise_var
        noise variance ``sn2``.

    """

    length_scale: float = 1.0
    signal_var: float = 1.0
    noise_var: float = 0.1

    def __post_init__(self) -> None:
        for name in ('length_scale', 'signal_var', 'noise_var'):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                msg = f'{name} must be finite and > 0, got {v!r}'
                raise GPError(msg)

    def to_log(self) -> NDArray[np.float64]:
        """Return ``(3,)`` ``(log l, log sf2, log sn2)``."""
        return np.log([self.length_scale, self.signal_var, self.noise_var])

    @staticmethod
    def from_log(v: NDArray[np.float64]) -> Hyperparameters:
        """Return the hyperparameters of ``(3,)`` ``(log l, log sf2, log sn2)``."""
        e = np.exp(np.asarray(v, dtype=float))
        return Hyperparameters(float(e[0]), float(e[1]), float(e[2]))

    @property
    def kernel(self) -> Matern32:
        """Return the point kernel."""
        return Matern32(self.length_scale, self.signal_var)


@dataclass(frozen=True)
class HyperBounds:
    """Bounds of the hyperparameters (linear scale) for L-BFGS-B."""

    length_scale: tuple[float, float] = (0.05, 20.0)
    signal_var: tuple[float, float] = (1e-2, 1e2)
    noise_var: tuple[float, float] = (1e-4, 10.0)

    def log_bounds(self) -> NDArray[np.float64]:
        """Return ``(3, 2)`` bounds of ``(log l, log sf2, log sn2)``."""
        b = np.log(np.array([self.length_scale, self.signal_var, self.noise_var], dtype=float))
        if not np.all(np.isfinite(b)) or np.any(b[:, 0] > b[:, 1]):
            msg = f'bounds must be positive and ordered, got {self!r}'
            raise GPError(msg)
        return b


def cap_length_scale(bounds: HyperBounds, hyper: Hyperparameters, top: float
                     ) -> tuple[HyperBounds, Hyperparameters]:
    """
    Return ``bounds`` and ``hyper`` with the length-scale at most ``top`` [m].

    The lower bound drops to ``top / 2`` if it was higher, and the initial length-scale is
    capped to ``top``.

    """
    low = min(bounds.length_scale[0], 0.5 * top)
    return (replace(bounds, length_scale=(low, top)),
            replace(hyper, length_scale=min(hyper.length_scale, top)))


def cholesky_jitter(a: NDArray[np.float64], *, max_tries: int = 6
                    ) -> tuple[NDArray[np.float64], float]:
    """
    Return the lower Cholesky factor of ``a``, adding diagonal jitter only if needed.

    Parameters
    ----------
    a
        ``(n, n)`` symmetric positive (semi-)definite matrix.
    max_tries
        jitter tries, from ``1e-10`` times the mean diagonal up by factors of 10.

    Returns
    -------
    L, jitter
        ``(n, n)`` lower factor of ``a + jitter I``, and the jitter added.

    Raises
    ------
    LinAlgError
        if ``a`` stays indefinite.

    """
    if a.shape[0] == 0:
        return np.zeros((0, 0)), 0.0
    try:
        return cholesky(a, lower=True, check_finite=False), 0.0
    except LinAlgError:
        pass
    scale = float(np.mean(np.diag(a)))
    if not np.isfinite(scale) or scale <= 0:
        msg = f'matrix diagonal is not positive (mean {scale!r})'
        raise LinAlgError(msg)
    jitter = 1e-10 * scale
    for _ in range(max_tries):
        try:
            return (cholesky(a + jitter * np.eye(a.shape[0]), lower=True, check_finite=False),
                    jitter)
        except LinAlgError:
            jitter *= 10.0
    msg = f'matrix not positive definite even with jitter {jitter / 10.0!r}'
    raise LinAlgError(msg)


def _delete_rows(lower: NDArray[np.float64], index: NDArray[np.intp]) -> NDArray[np.float64]:
    """
    Return the factor of ``L L^T`` without the rows and columns ``index`` (sorted, unique).

    With ``R = L^T``, ``L L^T = R^T R`` is the Gram matrix of ``R``'s columns, so dropping
    observation ``p`` is dropping column ``p`` of ``R`` and re-triangularising by Givens
    rotations: LAPACK-backed :func:`scipy.linalg.qr_delete` (``Q = I``), O(n^2) per row instead
    of a rank-one update in Python.

    """
    r = lower.T
    for count, p in enumerate(index[::-1].tolist()):
        m = r.shape[0]
        if m == 1:
            return np.zeros((0, 0))
        # The caller's factor is never overwritten, only the copies made here.
        _, r = qr_delete(np.eye(m), r, p, 1, which='col', overwrite_qr=count > 0,
                         check_finite=False)
        r = r[:m - 1]
    # Rows of R may come back with negative diagonals; flipping a row keeps R^T R.
    sign = np.where(np.diag(r) < 0.0, -1.0, 1.0)
    return np.ascontiguousarray((r * sign[:, None]).T)


class _LengthKnots:
    """
    Unit-``sf2`` observation covariance as a function of ``t = log l``, by cubic Hermite.

    Knots sit at ``t0 + j h``; each is computed exactly (value and ``d/dt``) when first needed.

    """

    def __init__(self, expert: GPExpert, distances: list[NDArray[np.float64]], t0: float,
                 h: float) -> None:
        self._expert = expert
        self._distances = distances
        self._t0 = t0
        self._h = h
        self._cache: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}

    def knot(self, j: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the exact ``K1`` and ``dK1/dt`` at knot ``j`` (do not modify them)."""
        return self._knot(j)

    def _knot(self, j: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if j not in self._cache:
            k, dk = unit_covariance(math.exp(self._t0 + j * self._h), self._expert.nodes,
                                    distances=self._distances, eval_gradient=True)
            assert dk is not None
            self._cache[j] = (k, dk)
        return self._cache[j]

    @property
    def t0(self) -> float:
        """Return the log length-scale of knot 0."""
        return self._t0

    @property
    def h(self) -> float:
        """Return the knot spacing in log length-scale."""
        return self._h

    def has_knot(self, j: int) -> bool:
        """Whether knot ``j`` has been evaluated."""
        return j in self._cache

    @property
    def evaluations(self) -> int:
        """Return the number of exact node-kernel evaluations so far."""
        return len(self._cache)

    def terms(self, t: float) -> _Terms:
        """
        Return ``K1(t)`` and ``dK1/dt`` as combinations of the exact knot matrices.

        Returns
        -------
        terms
            ``(a, b, M)`` triples: ``K1 = sum a M`` and ``dK1/dt = sum b M`` (the cubic Hermite
            basis on the two knots around ``t``, or the knot itself).

        """
        u = (t - self._t0) / self._h
        j = math.floor(u)
        s = u - j
        if s < 1e-12:
            k0, d0 = self._knot(j)
            return [(1.0, 0.0, k0), (0.0, 1.0, d0)]
        (k0, d0), (k1, d1) = self._knot(j), self._knot(j + 1)
        h = self._h
        s2, s3 = s * s, s * s * s
        return [(2 * s3 - 3 * s2 + 1, (6 * s2 - 6 * s) / h, k0),
                ((s3 - 2 * s2 + s) * h, 3 * s2 - 4 * s + 1, d0),
                (-2 * s3 + 3 * s2, (-6 * s2 + 6 * s) / h, k1),
                ((s3 - s2) * h, 3 * s2 - 2 * s, d1)]

    def __call__(self, t: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return ``K1(t)`` and ``dK1/dt``, both ``(n, n)``."""
        terms = self.terms(t)
        k = sum(a * m for a, _, m in terms)
        d = sum(b * m for _, b, m in terms)
        return k, d  # type: ignore[return-value]


class GPExpert:
    """
    A GP regression expert on hit points and segments (Eqs. 3-7).

    Parameters
    ----------
    obs
        its training observations.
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

    def __init__(self, obs: Observations, *, hyper: Hyperparameters = Hyperparameters(),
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

    # -- state ---------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def n(self) -> int:
        """Return the number of observations."""
        return len(self.obs)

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

    @_one_blas_thread
    def _factorise(self, distances: list[NDArray[np.float64]] | None = None) -> None:
        """Factorise ``K + sn2 I`` at the current hyperparameters (Alg. 2.1, line 2)."""
        k = observation_covariance(self.hyper.kernel, self._nodes, distances=distances)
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

    # -- marginal likelihood -------------------------------------------------------------------

    def nlml(self) -> float:
        """Return the negative log marginal likelihood at ``self.hyper`` (GPML Eq. 2.30)."""
        if self.n == 0:
            return 0.0
        return float(0.5 * self.obs.y @ self._alpha + np.log(np.diag(self._chol)).sum()
                     + 0.5 * self.n * _LOG_2PI)

    @_one_blas_thread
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
        k1, d1 = unit_covariance(float(np.exp(log_theta[0])), self._nodes, distances=distances,
                                 eval_gradient=True)
        assert d1 is not None
        return self._nlml_from_unit(k1, d1, log_theta)

    def _nlml_from_unit(self, k1: NDArray[np.float64], d1: NDArray[np.float64],
                        log_theta: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        """NLML and gradient from the unit-``sf2`` covariance ``k1`` and its ``d/dlog l``."""
        return self._nlml_from_terms([(1.0, 0.0, k1), (0.0, 1.0, d1)], log_theta)

    def _nlml_from_terms(self, terms: _Terms, log_theta: NDArray[np.float64],
                         buffer: NDArray[np.float64] | None = None
                         ) -> tuple[float, NDArray[np.float64]]:
        """
        Return the NLML and gradient with ``K1 = sum a M`` and ``dK1/dlog l = sum b M``.

        ``buffer`` (``(n, n)``, C order) receives ``K`` and then its factor and inverse; the
        matrices ``M`` are only read.
        """
        sf2, sn2 = float(np.exp(log_theta[1])), float(np.exp(log_theta[2]))
        n = self.n
        if buffer is None:
            buffer = np.empty((n, n))
        # Only the upper triangle (C order) of K is formed, in row blocks: it is the lower
        # triangle of the Fortran-order transpose that LAPACK factorises in place (potrf then
        # zeroes the other triangle).
        blocks = [(r0, min(r0 + _TERM_ROWS, n)) for r0 in range(0, n, _TERM_ROWS)]
        scratch = None
        for r0, r1 in blocks:
            dst = buffer[r0:r1, r0:]
            np.multiply(terms[0][2][r0:r1, r0:], sf2 * terms[0][0], out=dst)
            for a, _, m in terms[1:]:
                if a != 0.0:
                    if scratch is None:
                        scratch = np.empty(min(n, _TERM_ROWS) * n)
                    part = scratch[:dst.size].reshape(dst.shape)
                    dst += np.multiply(m[r0:r1, r0:], sf2 * a, out=part)
        buffer.flat[::n + 1] += sn2
        try:
            chol = cholesky(buffer.T, lower=True, overwrite_a=True, check_finite=False)
        except LinAlgError:
            return _BAD_NLML, np.zeros(3)
        y = self.obs.y
        alpha = cho_solve((chol, True), y, check_finite=False)
        value = 0.5 * y @ alpha + np.log(np.diag(chol)).sum() + 0.5 * n * _LOG_2PI
        # dNLML/dtheta = 0.5 tr((K^-1 - alpha alpha^T) dK/dtheta) (GPML Eq. 5.9), with K^-1
        # from the factor by LAPACK potri: in the upper triangle of the C-order view, the
        # lower one zero. For a symmetric M,
        # tr(K^-1 M) = 2 <triu(K^-1), triu(M)> - <diag K^-1, diag M>.
        kinv, info = lapack.dpotri(chol, lower=1, overwrite_c=1)
        if info != 0:
            return _BAD_NLML, np.zeros(3)
        upper = kinv.T
        kinv_diag = np.diag(upper).copy()
        grad = np.zeros(3)
        for a, b, m in terms:
            dot = sum(np.einsum('ij,ij->', upper[r0:r1, r0:], m[r0:r1, r0:])
                      for r0, r1 in blocks)
            inner = 2.0 * dot - kinv_diag @ np.diag(m) - alpha @ (m @ alpha)
            grad[0] += b * inner
            grad[1] += a * inner
        grad[0] *= 0.5 * sf2
        grad[1] *= 0.5 * sf2
        grad[2] = 0.5 * sn2 * (kinv_diag.sum() - alpha @ alpha)
        return float(value), grad

    @_one_blas_thread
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
        for rounds_left in range(_MAX_RENODES, -1, -1):
            start = self.hyper.to_log()
            # Exact steps reuse the node distances; knots are few, and each computes its
            # distances tile by tile in cache, cheaper than storing and reading them back.
            big = self._nodes.n_nodes * (self._nodes.n_nodes + 1) // 2 > _MAX_CACHED_DISTANCES
            distances = (node_distance_blocks(self._nodes)
                         if self.length_knot_ratio is None and not big else None)
            knots = (None if self.length_knot_ratio is None else
                     _LengthKnots(self, distances, start[0], math.log(self.length_knot_ratio)))
            buffer = np.empty((self.n, self.n))
            # L-BFGS-B evaluates each new start (after a window move) once more: keep the
            # last values.
            seen: dict[bytes, tuple[float, NDArray[np.float64]]] = {}

            def objective(v: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
                full = start.copy()
                full[free] = v / scale
                key = full.tobytes()
                if key in seen:
                    value, grad = seen[key]
                elif knots is None:
                    value, grad = self.nlml_and_gradient(full, distances=distances)
                else:
                    value, grad = self._nlml_from_terms(knots.terms(full[0]), full, buffer)
                if len(seen) > 8:
                    seen.clear()
                seen[key] = (value, grad)
                if self.length_prior is not None and value < _BAD_NLML:
                    # MAP: a log-normal prior on l adds 0.5 ((log l - log m) / s)^2.
                    z = (full[0] - math.log(self.length_prior[0])) / self.length_prior[1]
                    value += 0.5 * z * z
                    grad = grad.copy()
                    grad[0] += z / self.length_prior[1]
                return value, grad[free] / scale

            start = np.clip(start, self._log_bounds[:, 0], self._log_bounds[:, 1])
            if knots is not None:
                start = self._presolve_scales(knots, start, free, max_iter)
            # Log l in units of _LOG_L_STEP, and a window of +-_WINDOW units around the
            # current l that moves with the solution: the optimiser's first steps and line
            # searches then stay near the start instead of probing l at its bounds, where
            # every new knot costs node kernels.
            scale = np.array([1.0 / _LOG_L_STEP, 1.0, 1.0])[free]
            glob = self._log_bounds[free] * scale[:, None]
            x = start[free] * scale
            used = 0
            width = 1
            while True:
                box = glob.copy()
                window = self._window(x[0] * _LOG_L_STEP, knots, width) / _LOG_L_STEP
                box[0] = np.clip(window, glob[0, 0], glob[0, 1])
                res = minimize(objective, x, jac=True, method='L-BFGS-B', bounds=box,
                               options={'maxiter': int(max_iter) - used})
                x = res.x
                used += max(int(res.nit), 1)
                at_edge = ((x[0] <= box[0, 0] + 1e-6 and box[0, 0] > glob[0, 0])
                           or (x[0] >= box[0, 1] - 1e-6 and box[0, 1] < glob[0, 1]))
                # Far from the nodes' length-scale: re-derive them before walking on.
                moved = abs(x[0] * _LOG_L_STEP - math.log(self._reference_length))
                if (res.fun >= _BAD_NLML or not at_edge or used >= max_iter
                        or (rounds_left and moved > math.log(self.renode_ratio))):
                    break
                width = min(2 * width, 8)
            best = start.copy()
            best[free] = x / scale
            if res.fun >= _BAD_NLML:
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

    def _factorise_at_knot(self, knots: _LengthKnots | None) -> bool:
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

    @staticmethod
    def _window(t: float, knots: _LengthKnots | None, width: int) -> NDArray[np.float64]:
        """Return the ``(2,)`` window of ``log l`` around ``t``, on knots where there are."""
        if knots is None:
            return np.array([t - width * _WINDOW, t + width * _WINDOW])
        j = round((t - knots.t0) / knots.h)
        return knots.t0 + knots.h * np.array([j - width, j + width])

    def _presolve_scales(self, knots: _LengthKnots, start: NDArray[np.float64],
                         free: NDArray[np.bool_], max_iter: int) -> NDArray[np.float64]:
        """
        Optimise ``sf2`` and ``sn2`` at the starting ``l`` first (one knot, no node kernels).

        A start far from the noise and signal optimum sends L-BFGS-B's first step to the
        bounds of ``l`` as well, which costs node-kernel knots there for nothing.
        """
        sub = free.copy()
        sub[0] = False
        if not sub.any():
            return start
        terms = knots.terms(float(start[0]))
        if self.n >= _EIGEN_PRESOLVE_MIN:
            # On a knot K1 is that knot's matrix itself (no weighted sum to form).
            k1 = (terms[0][2] if terms[0][0] == 1.0 and all(a == 0.0 for a, _, _ in terms[1:])
                  else sum(a * m for a, _, m in terms))
            spectral = self._spectral_nlml(k1)

            def objective(v: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
                full = start.copy()
                full[sub] = v
                value, grad = spectral(full)
                return value, grad[sub]
        else:
            def objective(v: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
                full = start.copy()
                full[sub] = v
                value, grad = self._nlml_from_terms(terms, full)
                return value, grad[sub]

        res = minimize(objective, start[sub], jac=True, method='L-BFGS-B',
                       bounds=self._log_bounds[sub], options={'maxiter': int(max_iter)})
        out = start.copy()
        if res.fun < _BAD_NLML:
            out[sub] = res.x
        return out

    def _spectral_nlml(self, k1: NDArray[np.float64]
                       ) -> Callable[[NDArray[np.float64]], tuple[float, NDArray[np.float64]]]:
        """
        Return the NLML and its ``sf2``, ``sn2`` gradient at a fixed ``l``, in O(n) a step.

        LAPACK ``sytrd`` reduces ``K1 = Q T Q^T`` to a tridiagonal ``T`` (no eigenvectors: 0.6 s
        where an eigendecomposition took 1.2 s, at n = 1653); then
        ``K = Q (sf2 T + sn2 I) Q^T = Q A Q^T``, so with ``z = Q^T y`` the data term is a
        tridiagonal solve, the log determinant and traces come from the eigenvalues of ``T``
        (``sterf``), and ``d/dsf2 z^T A^-1 z = -u^T T u`` for ``u = A^-1 z`` (GPML Eqs. 2.30,
        5.9). The ``l`` entry of the gradient is zero (not computed).

        Parameters
        ----------
        k1
            ``(n, n)`` symmetric unit-``sf2`` covariance at the fixed ``l``.

        Returns
        -------
        nlml
            function of ``(3,)`` log hyperparameters returning the value and ``(3,)`` gradient.

        """
        n = self.n
        lwork = int(lapack.dsytrd_lwork(n, lower=1)[0])
        # The transpose is the Fortran-order view of the symmetric k1 (no copy of the input).
        c, diag, off, tau, info = lapack.dsytrd(k1.T, lower=1, lwork=max(lwork, 1))
        if info != 0:
            msg = f'tridiagonal reduction failed (sytrd info {info!r})'
            raise GPError(msg)
        # z = Q^T y = H(n-1) ... H(1) y, with H(i) = I - tau_i v v^T, v = (0.., 1, c[i+2:, i]).
        z = np.array(self.obs.y, dtype=float)
        for i in range(n - 1):
            tail = z[i + 1:]
            dot = tail[0] + c[i + 2:, i] @ tail[1:]
            f = tau[i] * dot
            tail[0] -= f
            tail[1:] -= f * c[i + 2:, i]
        lam = lapack.dsterf(diag.copy(), off.copy())[0]
        const = 0.5 * n * _LOG_2PI

        def nlml(log_theta: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            sf2, sn2 = float(np.exp(log_theta[1])), float(np.exp(log_theta[2]))
            ev = sf2 * lam + sn2
            if ev.min() <= 0.0:
                return _BAD_NLML, np.zeros(3)
            *_, u, info = lapack.dptsv(sf2 * diag + sn2, sf2 * off, z)
            if info != 0:
                return _BAD_NLML, np.zeros(3)
            tu = diag * u
            tu[:-1] += off * u[1:]
            tu[1:] += off * u[:-1]
            inv = 1.0 / ev
            value = 0.5 * (z @ u) + 0.5 * np.log(ev).sum() + const
            return float(value), np.array([0.0, 0.5 * sf2 * (lam @ inv - u @ tu),
                                           0.5 * sn2 * (inv.sum() - u @ u)])
        return nlml

    @_one_blas_thread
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
        self._reference_length = self.hyper.length_scale
        self._nodes = expand_observations(self.obs, length_scale=self._reference_length,
                                          quadrature=self.quadrature)

    # -- prediction ------------------------------------------------------------------------------

    @_one_blas_thread
    def predict(self, x: NDArray[np.float64], *, block: int = 4096
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return the predictive mean and variance of the latent ``f`` at points (Eq. 5).

        Parameters
        ----------
        x
            ``(m, 2)`` test points [m].
        block
            points per block (bounds memory to about ``block * N`` floats).

        Returns
        -------
        mean, var
            ``(m,)`` latent mean and variance (no noise).

        """
        x = np.asarray(x, dtype=float).reshape(-1, 2)
        m = x.shape[0]
        kern = self.hyper.kernel
        if self.n == 0:
            return np.zeros(m), kern.diag(x)
        mean = np.empty(m)
        var = np.empty(m)
        # A large expert and many points: multiply by L^-1 (BLAS trmm, made once per factor)
        # instead of solving with L (trsm) for every block; the same flops, but trmm runs
        # about 1.4 times faster.
        if self.n < _INVERSE_PREDICT_MIN or m < self.n // 2:
            for j in range(0, m, max(int(block), 1)):
                ks = cross_covariance(kern, x[j:j + block], self._nodes)
                mean[j:j + block] = ks @ self._alpha
                v = solve_triangular(self._chol, ks.T, lower=True, check_finite=False)
                var[j:j + block] = kern.signal_var - np.einsum('ij,ij->j', v, v)
            return mean, np.maximum(var, 0.0)
        inverse = self._inverse_factor()
        for j in range(0, m, max(int(block), 1)):
            kt = cross_covariance(kern, x[j:j + block], self._nodes, transpose=True)
            mean[j:j + block] = self._alpha @ kt
            v = blas.dtrmm(1.0, inverse, kt, lower=1)
            var[j:j + block] = kern.signal_var - np.einsum('ij,ij->j', v, v)
        return mean, np.maximum(var, 0.0)

    def _inverse_factor(self) -> NDArray[np.float64]:
        """Return ``(n, n)`` ``L^-1`` of the current factor (cached while it is current)."""
        chol = self._chol
        cached = self._inverse
        if cached is not None and cached[0] is chol:
            return cached[1]
        inverse, info = lapack.dtrtri(chol, lower=1)
        if info != 0:
            msg = f'singular Cholesky factor (trtri info {info!r})'
            raise GPError(msg)
        self._inverse = (chol, inverse)
        return inverse

    @_one_blas_thread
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
        kern = self.hyper.kernel
        ns = expand_observations(obs, length_scale=self._reference_length,
                                 quadrature=self.quadrature)
        prior = self_covariance(kern, ns)
        if self.n == 0:
            return np.zeros(len(obs)), prior
        ks = node_cross_covariance(kern, ns, self._nodes)
        mean = ks @ self._alpha
        v = solve_triangular(self._chol, ks.T, lower=True, check_finite=False)
        return mean, np.maximum(prior - np.einsum('ij,ij->j', v, v), 0.0)

    @_one_blas_thread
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

    @_one_blas_thread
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
        kern = self.hyper.kernel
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

    @_one_blas_thread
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
        if self._factor is None:
            self.obs = self.obs.subset(keep)
            self._nodes = self._nodes.subset(keep)
            return
        self._chol = _delete_rows(self._chol, index)
        self.obs = self.obs.subset(keep)
        self._nodes = self._nodes.subset(keep)
        self._solve_alpha()
