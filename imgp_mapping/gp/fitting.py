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
Learning a GP expert's hyperparameters: the marginal likelihood and its optimisation.

The expert minimises the negative log marginal likelihood (NLML, GPML Eq. 2.30) with L-BFGS-B
in log space (analytic gradients, GPML Eq. 5.9; bounds; warm start).

Only the length-scale needs node kernels: ``sf2`` scales the covariance and ``sn2`` adds to its
diagonal. A fit therefore evaluates the unit-``sf2`` covariance and its ``d/dlog l`` exactly at
knots of a grid in ``log l`` (:class:`LengthKnots`, ratio ``length_knot_ratio``, 1.2) and
interpolates between them by cubic Hermite; every optimiser step then costs one Cholesky of the
``n x n`` matrix (:func:`nlml_from_terms`). The optimiser first fits ``sf2`` and ``sn2`` at the
starting ``l`` (:func:`presolve_scales`) and then moves in a window of +-1 knot that follows
the solution, widening while the solution keeps reaching its edge
(:func:`minimise_in_window`), so it does not probe ``l`` far away for nothing. On the
two-robot scenario a fit from ``l = 1`` evaluates a few knots and reaches the exact
optimiser's NLML (docs/results.md, "Implementation timings").

Costs on large experts (OM_GP; with free segments split into 2 m pieces the two-robot scenario
has 1653 observations and 11,541 nodes): a step's gradient takes ``tr(K^-1 M)`` from the lower
triangle LAPACK ``potri`` leaves, for each knot matrix ``M`` of the interpolation, without
forming ``dK`` or symmetrising ``K^-1``; the first fit of ``sf2`` and ``sn2`` runs on one
tridiagonal reduction of the unit covariance (:func:`spectral_nlml`, O(n) per step, from
``_EIGEN_PRESOLVE_MIN`` observations on); and L-BFGS-B's repeated evaluation of each new start
is served from memory (:func:`objective_with_prior`).

"""

from __future__ import annotations

import math
from typing import Callable, cast

from imgp_mapping.gp.hyper import GPError
import numpy as np
from numpy.typing import NDArray
from scipy.linalg import cho_solve, cholesky, lapack, LinAlgError
from scipy.optimize import minimize

__all__ = ['LengthKnots', 'Terms', 'minimise_in_window', 'nlml_from_factor', 'nlml_from_terms',
           'objective_with_prior', 'presolve_scales', 'spectral_nlml']

_LOG_2PI = math.log(2.0 * math.pi)
# Unit of log l seen by the optimiser, and the half-width of its moving window in log l.
_LOG_L_STEP = 0.2
_WINDOW = 0.4
# Returned by the NLML where K + sn2 I cannot be factorised, so L-BFGS-B backs off.
_BAD_NLML = 1e25
# From this many observations on, the first fit of sf2 and sn2 at a fixed l runs on one
# tridiagonal reduction of the unit covariance (each step then costs O(n)) instead of a
# Cholesky and an inverse per step; below, the reduction costs more than the steps it saves.
_EIGEN_PRESOLVE_MIN = 256
# Rows per block when an optimiser step forms K and its trace terms on one triangle.
_TERM_ROWS = 256

# A linear combination of symmetric matrices: (coefficient in K1, coefficient in dK1, matrix).
Terms = list[tuple[float, float, NDArray[np.float64]]]


class LengthKnots:
    """
    Unit-``sf2`` observation covariance as a function of ``t = log l``, by cubic Hermite.

    Knots sit at ``t0 + j h``; each is computed exactly (value and ``d/dt``) when first needed,
    by ``unit(l)``, which returns the unit-``sf2`` covariance and its ``d/dlog l`` at ``l``.

    """

    def __init__(self, unit: Callable[[float], tuple[NDArray[np.float64], NDArray[np.float64]]],
                 t0: float, h: float) -> None:
        self._unit = unit
        self._t0 = t0
        self._h = h
        self._cache: dict[int, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}

    def knot(self, j: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the exact ``K1`` and ``dK1/dt`` at knot ``j`` (do not modify them)."""
        return self._knot(j)

    def _knot(self, j: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        if j not in self._cache:
            self._cache[j] = self._unit(math.exp(self._t0 + j * self._h))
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

    def terms(self, t: float) -> Terms:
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
        # terms is never empty, so each sum is an array, not sum()'s start value 0.
        k = cast('NDArray[np.float64]', sum(a * m for a, _, m in terms))
        d = cast('NDArray[np.float64]', sum(b * m for _, b, m in terms))
        return k, d


def nlml_from_factor(y: NDArray[np.float64], chol: NDArray[np.float64],
                     alpha: NDArray[np.float64]) -> float:
    """Return the NLML of ``(n,)`` labels from ``L`` and ``alpha = K^-1 y`` (GPML Eq. 2.30)."""
    n = y.shape[0]
    return float(0.5 * y @ alpha + np.log(np.diag(chol)).sum() + 0.5 * n * _LOG_2PI)


def nlml_from_terms(y: NDArray[np.float64], terms: Terms, log_theta: NDArray[np.float64],
                    buffer: NDArray[np.float64] | None = None
                    ) -> tuple[float, NDArray[np.float64]]:
    """
    Return the NLML and gradient with ``K1 = sum a M`` and ``dK1/dlog l = sum b M``.

    Parameters
    ----------
    y
        ``(n,)`` labels.
    terms
        ``(a, b, M)`` triples of ``(n, n)`` symmetric matrices ``M`` (only read).
    log_theta
        ``(3,)`` ``(log l, log sf2, log sn2)``; ``l`` enters through the terms only.
    buffer
        ``(n, n)`` C-order scratch that receives ``K`` and then its factor and inverse.

    Returns
    -------
    nlml, grad
        the value (GPML Eq. 2.30) and ``(3,)`` its gradient (Eq. 5.9); ``_BAD_NLML`` and a zero
        gradient where ``K + sn2 I`` cannot be factorised.

    """
    sf2, sn2 = float(np.exp(log_theta[1])), float(np.exp(log_theta[2]))
    n = y.shape[0]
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
    alpha = cho_solve((chol, True), y, check_finite=False)
    value = nlml_from_factor(y, chol, alpha)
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


def spectral_nlml(y: NDArray[np.float64], k1: NDArray[np.float64]
                  ) -> Callable[[NDArray[np.float64]], tuple[float, NDArray[np.float64]]]:
    """
    Return the NLML and its ``sf2``, ``sn2`` gradient at a fixed ``l``, in O(n) a step.

    LAPACK ``sytrd`` reduces ``K1 = Q T Q^T`` to a tridiagonal ``T`` (no eigenvectors, so
    cheaper than an eigendecomposition: docs/results.md, "Implementation timings"); then
    ``K = Q (sf2 T + sn2 I) Q^T = Q A Q^T``, so with ``z = Q^T y`` the data term is a
    tridiagonal solve, the log determinant and traces come from the eigenvalues of ``T``
    (``sterf``), and ``d/dsf2 z^T A^-1 z = -u^T T u`` for ``u = A^-1 z`` (GPML Eqs. 2.30,
    5.9). The ``l`` entry of the gradient is zero (not computed).

    Parameters
    ----------
    y
        ``(n,)`` labels.
    k1
        ``(n, n)`` symmetric unit-``sf2`` covariance at the fixed ``l``.

    Returns
    -------
    nlml
        function of ``(3,)`` log hyperparameters returning the value and ``(3,)`` gradient.

    """
    n = y.shape[0]
    lwork = int(lapack.dsytrd_lwork(n, lower=1)[0])
    # The transpose is the Fortran-order view of the symmetric k1 (no copy of the input).
    c, diag, off, tau, info = lapack.dsytrd(k1.T, lower=1, lwork=max(lwork, 1))
    if info != 0:
        msg = f'tridiagonal reduction failed (sytrd info {info!r})'
        raise GPError(msg)
    # z = Q^T y = H(n-1) ... H(1) y, with H(i) = I - tau_i v v^T, v = (0.., 1, c[i+2:, i]).
    z = np.array(y, dtype=float)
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


def presolve_scales(y: NDArray[np.float64], knots: LengthKnots, start: NDArray[np.float64],
                    free: NDArray[np.bool_], log_bounds: NDArray[np.float64],
                    max_iter: int) -> NDArray[np.float64]:
    """
    Optimise ``sf2`` and ``sn2`` at the starting ``l`` first (one knot, no node kernels).

    A start far from the noise and signal optimum sends L-BFGS-B's first step to the
    bounds of ``l`` as well, which costs node-kernel knots there for nothing.

    Parameters
    ----------
    y
        ``(n,)`` labels.
    knots
        the covariance in ``log l``.
    start
        ``(3,)`` starting log hyperparameters.
    free
        ``(3,)`` which of them are learned.
    log_bounds
        ``(3, 2)`` their bounds.
    max_iter
        L-BFGS-B iterations.

    Returns
    -------
    start
        ``(3,)`` the start with ``sf2`` and ``sn2`` (where free) optimised.

    """
    sub = free.copy()
    sub[0] = False
    if not sub.any():
        return start
    terms = knots.terms(float(start[0]))
    if y.shape[0] >= _EIGEN_PRESOLVE_MIN:
        # On a knot K1 is that knot's matrix itself (no weighted sum to form).
        # terms is never empty, so the sum is an array, not sum()'s start value 0.
        k1 = (terms[0][2] if terms[0][0] == 1.0 and all(a == 0.0 for a, _, _ in terms[1:])
              else cast('NDArray[np.float64]', sum(a * m for a, _, m in terms)))
        spectral = spectral_nlml(y, k1)

        def objective(v: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            full = start.copy()
            full[sub] = v
            value, grad = spectral(full)
            return value, grad[sub]
    else:
        def objective(v: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
            full = start.copy()
            full[sub] = v
            value, grad = nlml_from_terms(y, terms, full)
            return value, grad[sub]

    res = minimize(objective, start[sub], jac=True, method='L-BFGS-B',
                   bounds=log_bounds[sub], options={'maxiter': int(max_iter)})
    out = start.copy()
    if res.fun < _BAD_NLML:
        out[sub] = res.x
    return out


def _window(t: float, knots: LengthKnots | None, width: int) -> NDArray[np.float64]:
    """Return the ``(2,)`` window of ``log l`` around ``t``, on knots where there are."""
    if knots is None:
        return np.array([t - width * _WINDOW, t + width * _WINDOW])
    j = round((t - knots.t0) / knots.h)
    return knots.t0 + knots.h * np.array([j - width, j + width])


def objective_with_prior(nlml: Callable[[NDArray[np.float64]], tuple[float, NDArray[np.float64]]],
                         length_prior: tuple[float, float] | None
                         ) -> Callable[[NDArray[np.float64]], tuple[float, NDArray[np.float64]]]:
    """
    Return the optimiser's objective of ``(3,)`` log hyperparameters: NLML plus the prior.

    L-BFGS-B evaluates each new start (after a window move) once more, so the last values of
    ``nlml`` are kept. With ``length_prior = (median [m], sd of log l)``, a log-normal prior on
    ``l`` adds ``0.5 ((log l - log median) / sd)^2`` (MAP).

    """
    seen: dict[bytes, tuple[float, NDArray[np.float64]]] = {}

    def objective(full: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        key = full.tobytes()
        if key in seen:
            value, grad = seen[key]
        else:
            value, grad = nlml(full)
        if len(seen) > 8:
            seen.clear()
        seen[key] = (value, grad)
        if length_prior is not None and value < _BAD_NLML:
            z = (full[0] - math.log(length_prior[0])) / length_prior[1]
            value += 0.5 * z * z
            grad = grad.copy()
            grad[0] += z / length_prior[1]
        return value, grad
    return objective


def minimise_in_window(objective: Callable[[NDArray[np.float64]],
                                           tuple[float, NDArray[np.float64]]],
                       start: NDArray[np.float64], free: NDArray[np.bool_],
                       log_bounds: NDArray[np.float64], knots: LengthKnots | None, *,
                       max_iter: int, reference_length: float,
                       renode_ratio: float | None) -> tuple[NDArray[np.float64], float]:
    """
    Minimise ``objective`` by L-BFGS-B in a window of ``log l`` that follows the solution.

    Log l is seen in units of ``_LOG_L_STEP``, and the window spans +-``_WINDOW`` units (or
    +-1 knot) around the current ``l``, widening while the solution keeps reaching its edge:
    the optimiser's first steps and line searches then stay near the start instead of probing
    ``l`` at its bounds, where every new knot costs node kernels.

    Parameters
    ----------
    objective
        function of ``(3,)`` log hyperparameters returning the value and ``(3,)`` gradient.
    start
        ``(3,)`` starting log hyperparameters (within ``log_bounds``).
    free
        ``(3,)`` which of them are learned.
    log_bounds
        ``(3, 2)`` their bounds.
    knots
        the knots the window snaps to, or ``None``.
    max_iter
        L-BFGS-B iterations, all window moves together.
    reference_length
        length-scale [m] of the quadrature nodes.
    renode_ratio
        stop early once ``l`` is more than this factor from ``reference_length`` (the caller
        then re-derives the nodes); ``None`` never.

    Returns
    -------
    best, value
        ``(3,)`` the log hyperparameters reached, and the objective there.

    """
    scale = np.array([1.0 / _LOG_L_STEP, 1.0, 1.0])[free]

    def scaled(v: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        full = start.copy()
        full[free] = v / scale
        value, grad = objective(full)
        return value, grad[free] / scale

    glob = log_bounds[free] * scale[:, None]
    x = start[free] * scale
    used = 0
    width = 1
    while True:
        box = glob.copy()
        window = _window(x[0] * _LOG_L_STEP, knots, width) / _LOG_L_STEP
        box[0] = np.clip(window, glob[0, 0], glob[0, 1])
        res = minimize(scaled, x, jac=True, method='L-BFGS-B', bounds=box,
                       options={'maxiter': int(max_iter) - used})
        x = res.x
        used += max(int(res.nit), 1)
        at_edge = ((x[0] <= box[0, 0] + 1e-6 and box[0, 0] > glob[0, 0])
                   or (x[0] >= box[0, 1] - 1e-6 and box[0, 1] < glob[0, 1]))
        # Far from the nodes' length-scale: the caller re-derives them before walking on.
        moved = abs(x[0] * _LOG_L_STEP - math.log(reference_length))
        if (res.fun >= _BAD_NLML or not at_edge or used >= max_iter
                or (renode_ratio is not None and moved > math.log(renode_ratio))):
            break
        width = min(2 * width, 8)
    best = start.copy()
    best[free] = x / scale
    return best, float(res.fun)
