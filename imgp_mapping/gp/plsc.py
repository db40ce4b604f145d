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
Probabilistic least-squares classification (Eq. 8; GPML Section 6.5).

The regression output is squashed into an occupancy probability
``p(y* = +1 | x*) = Phi((alpha mu* + beta) / sqrt(1 + alpha^2 var*))`` (the printed ``f_*`` in
front of Eq. 8 is the class label ``+1``, ``docs/design.md``, "Probabilistic least-squares
classification"). ``alpha`` and ``beta`` maximise
the leave-one-out log predictive probability ``sum_i log Phi(y_i (alpha mu_-i + beta) /
sqrt(1 + alpha^2 var_-i))`` with the closed-form LOO moments of the expert (GPML Eqs. 6.42-6.43).

``alpha`` is kept in ``[1e-3, 1e3]``: a positive lower bound because a negative ``alpha`` would
turn the map upside down (occupied where the regression says free), which the LOO criterion can
only prefer for a regression that is worse than chance; a finite upper bound because on
separable data the criterion keeps growing with ``alpha`` and the probabilities would saturate
at 0 and 1.

"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, TypedDict, Unpack

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize
from scipy.special import log_ndtr, ndtr

if TYPE_CHECKING:
    from imgp_mapping.gp.expert import GPExpert

__all__ = ['PLSC', 'class_moments', 'fit_plsc', 'loo_class_moments', 'plsc_from_expert',
           'point_class_moments']

ALPHA_BOUNDS = (1e-3, 1e3)
BETA_BOUNDS = (-1e3, 1e3)


@dataclass(frozen=True)
class PLSC:
    """
    The squashing of Eq. 8.

    Attributes
    ----------
    alpha
        slope (> 0).
    beta
        offset.

    """

    alpha: float = 1.0
    beta: float = 0.0

    def probability(self, mean: NDArray[np.float64], var: NDArray[np.float64]
                    ) -> NDArray[np.float64]:
        """
        Return the occupancy probability of latent moments (Eq. 8).

        Parameters
        ----------
        mean
            ``(m,)`` latent predictive mean.
        var
            ``(m,)`` latent predictive variance.

        Returns
        -------
        p
            ``(m,)`` ``p(y = +1)`` in [0, 1].

        """
        mean = np.asarray(mean, dtype=float)
        var = np.maximum(np.asarray(var, dtype=float), 0.0)
        p: NDArray[np.float64] = ndtr((self.alpha * mean + self.beta)
                                      / np.sqrt(1.0 + self.alpha ** 2 * var))
        return p


def _neg_loo(params: NDArray[np.float64], mu: NDArray[np.float64], var: NDArray[np.float64],
             classes: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
    alpha, beta = float(params[0]), float(params[1])
    s = np.sqrt(1.0 + alpha ** 2 * var)
    a = alpha * mu + beta
    z = classes * a / s
    logp = log_ndtr(z)
    # d log Phi(z) / dz = N(z) / Phi(z), evaluated in log space for large negative z.
    ratio = np.exp(-0.5 * z * z - 0.5 * np.log(2.0 * np.pi) - logp)
    dz_dalpha = classes * (mu / s - a * alpha * var / s ** 3)
    dz_dbeta = classes / s
    grad = np.array([-(ratio * dz_dalpha).sum(), -(ratio * dz_dbeta).sum()])
    return float(-logp.sum()), grad


def fit_plsc(loo_mu: NDArray[np.float64], loo_var: NDArray[np.float64],
             classes: NDArray[np.float64], *, init: PLSC = PLSC(),
             alpha_bounds: tuple[float, float] = ALPHA_BOUNDS,
             beta_bounds: tuple[float, float] = BETA_BOUNDS, max_iter: int = 100) -> PLSC:
    """
    Fit ``alpha`` and ``beta`` by the LOO log predictive probability (GPML Eq. 6.42).

    Parameters
    ----------
    loo_mu
        ``(n,)`` LOO means of the class-scaled labels.
    loo_var
        ``(n,)`` LOO variances.
    classes
        ``(n,)`` class labels +1 (occupied) or -1 (free).
    init
        starting point.
    alpha_bounds
        bounds of ``alpha`` (positive; see the module docstring).
    beta_bounds
        bounds of ``beta``.
    max_iter
        L-BFGS-B iterations.

    Returns
    -------
    plsc
        the fitted squashing; ``init`` when there is nothing to fit.

    """
    mu = np.asarray(loo_mu, dtype=float).ravel()
    var = np.maximum(np.asarray(loo_var, dtype=float).ravel(), 0.0)
    cls = np.asarray(classes, dtype=float).ravel()
    if not (mu.shape == var.shape == cls.shape):
        msg = f'shapes differ: mu {mu.shape}, var {var.shape}, classes {cls.shape}'
        raise ValueError(msg)
    if not np.all(np.isin(cls, (-1.0, 1.0))):
        msg = f'classes must be +1 or -1, got {np.unique(cls)!r}'
        raise ValueError(msg)
    if not 0.0 < alpha_bounds[0] <= alpha_bounds[1]:
        msg = f'alpha bounds must be positive and ordered, got {alpha_bounds!r}'
        raise ValueError(msg)
    if mu.size == 0:
        return init
    x0 = np.clip([init.alpha, init.beta], [alpha_bounds[0], beta_bounds[0]],
                 [alpha_bounds[1], beta_bounds[1]])
    res = minimize(_neg_loo, x0, args=(mu, var, cls), jac=True, method='L-BFGS-B',
                   bounds=[alpha_bounds, beta_bounds], options={'maxiter': int(max_iter)})
    return PLSC(float(res.x[0]), float(res.x[1]))


def loo_class_moments(
        expert: GPExpert) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """
    Return an expert's LOO moments on the class scale, and the classes.

    In the integral form a segment's label is ``-L`` and its LOO moments are those of the
    integral, so the mean is divided by ``L`` and the variance by ``L^2`` before the comparison
    with class -1 (``docs/design.md``, "Probabilistic least-squares classification"); a
    point's by its ``scale`` ``c`` and ``c^2`` (:class:`Observations`).

    Parameters
    ----------
    expert
        a factorised expert.

    Returns
    -------
    mu, var, classes
        ``(n,)`` each; classes +1 for positive labels (hits), -1 otherwise.

    """
    mu, var = expert.loo()
    obs = expert.obs
    if obs.segment_form == 'integral':
        length = np.where(obs.is_segment, np.maximum(obs.lengths, 1e-12), obs.scales)
        mu = mu / length
        var = var / length ** 2
    elif obs.scale is not None:
        mu, var = mu / obs.scale, var / obs.scale ** 2
    return mu, var, np.where(obs.y > 0, 1.0, -1.0)


def point_class_moments(
        expert: GPExpert, max_points: int | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """
    Return an expert's class-scale moments with its free segments read as points.

    The hits keep their LOO moments (:func:`loo_class_moments`); each free segment of length
    ``L`` is replaced by the expert's prediction at ``max(1, floor(L / 2))`` points spaced
    evenly along it (the centres of equal pieces), class -1. That is the kind of free point a
    map is read at, and the held-out protocol scores (:mod:`imgp_mapping.eval.heldout`: as many
    free points per beam, drawn along it): a segment's LOO moments are those of its mean, far
    surer than any point on it, and the squashing fitted to them misplaces its threshold for
    points (an extension, issue 17: ``plsc_free: points``).

    ``max_points``: predict at most this many of those points, every ``s``-th in order, each
    repeated as many times as the points it stands for, so that the two classes keep their
    weights in the fit; ``None``: every point. The prediction at ``m`` points costs ``m``
    solves with the expert's factor, and the mixture refits its pooled squashing to every
    expert whose data changed, every step (the online session's learning stage).

    """
    mu, var, classes = loo_class_moments(expert)
    obs = expert.obs
    seg = obs.is_segment
    if not seg.any():
        return mu, var, classes
    lengths = obs.lengths[seg]
    count = np.maximum(1, np.floor(lengths / 2.0)).astype(np.intp)
    owner = np.repeat(np.arange(count.size), count)
    first = np.repeat(np.cumsum(count) - count, count)
    frac = (np.arange(owner.size) - first + 0.5) / count[owner]
    start, end = obs.start[seg][owner], obs.end[seg][owner]
    points = start + frac[:, None] * (end - start)
    stands = None
    n, cap = points.shape[0], max(int(max_points or 0), 1)
    if max_points is not None and n > cap:
        kept = np.arange(0, n, -(-n // cap))
        stands = np.diff(np.append(kept, n))
        points = points[kept]
    p_mu, p_var = expert.predict(points)
    if stands is not None:
        p_mu, p_var = np.repeat(p_mu, stands), np.repeat(p_var, stands)
    hits = ~seg
    return (np.concatenate([mu[hits], p_mu]), np.concatenate([var[hits], p_var]),
            np.concatenate([classes[hits], -np.ones(p_mu.shape[0])]))


def class_moments(expert: GPExpert, free: str = 'segments', max_points: int | None = None
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Return the moments the squashing is fitted to: ``free`` 'segments' or 'points'."""
    if free == 'points':
        return point_class_moments(expert, max_points)
    if free != 'segments':
        msg = f"free must be 'segments' or 'points', got {free!r}"
        raise ValueError(msg)
    return loo_class_moments(expert)


class _FitKeywords(TypedDict, total=False):
    """The keyword arguments of :func:`fit_plsc`, for callers that pass them on."""

    init: PLSC
    alpha_bounds: tuple[float, float]
    beta_bounds: tuple[float, float]
    max_iter: int


def plsc_from_expert(expert: GPExpert, free: str = 'segments', max_points: int | None = None,
                     **kwargs: Unpack[_FitKeywords]) -> PLSC:
    """Fit the squashing of Eq. 8 to an expert's :func:`class_moments` (keywords: fit_plsc)."""
    mu, var, classes = class_moments(expert, free, max_points)
    return fit_plsc(mu, var, classes, **kwargs)
