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
Prediction of test points by the mixture (Alg. 1, lines 8-9; Eq. 8).

``'median'`` (the paper's way): each point's expert is drawn from the gate (Eq. 16) and the
point is predicted by it; ``'mixture'``: the experts' predictions are mixed with the gate's
weights.

"""

from __future__ import annotations

from typing import Any, Iterable, TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['mixture_floor', 'predict_chosen', 'predict_mixed', 'predict_points']

Prediction = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def predict_points(model: IMGPMap, points: NDArray[np.float64], mode: str,
                   keys: NDArray[np.int64] | None = None) -> Prediction:
    """
    Return one sample of ``model``'s prediction at ``(m, 2)`` points by ``mode``.

    ``keys``: distinct names of the points, so that the experts keep their cross-covariances
    for the next call (:meth:`~imgp_mapping.gp.expert.GPExpert.predict`).

    Returns
    -------
    mean, var, prob
        ``(m,)`` latent mean and variance of ``f`` (no noise) and the occupancy probability
        of Eq. 8.

    """
    if mode == 'median':
        return predict_chosen(model, points,
                              model.gating.sample_experts(points, model.book, model.rng), keys)
    return predict_mixed(model, points, model.gating.mixing_weights(points, model.book), keys)


def predict_chosen(model: IMGPMap, points: NDArray[np.float64], chosen: NDArray[np.intp],
                   keys: NDArray[np.int64] | None = None) -> Prediction:
    """Predict every point by its sampled expert ``chosen`` (Alg. 1, line 9; Eq. 8)."""
    experts = model.book.experts
    m = points.shape[0]
    mean, var, prob = np.zeros(m), np.zeros(m), np.zeros(m)
    order = np.argsort(chosen, kind='stable')
    bounds = np.flatnonzero(np.diff(chosen[order])) + 1
    asked = set()
    for rows in np.split(order, bounds):
        if rows.size == 0:
            continue
        k = int(chosen[rows[0]])
        asked.add(k)
        mu, v = experts[k].predict(points[rows], keys=None if keys is None else keys[rows])
        mean[rows], var[rows] = mu, v
        prob[rows] = model.trainer.plsc_of(k).probability(mu, v)
    _count_idle(experts, asked, keys)
    return mean, var, prob


def _next_weight(parts: list[tuple[int, NDArray[np.intp], NDArray[np.float64]]], m: int,
                 k: int) -> NDArray[np.float64]:
    """Return each of ``m`` points' ``k+1``-th largest weight in ``parts`` (0 with fewer)."""
    rows = np.concatenate([r for _, r, _ in parts])
    g = np.concatenate([w for _, _, w in parts])
    order = np.lexsort((-g, rows))
    rows, g = rows[order], g[order]
    first = np.searchsorted(rows, np.arange(m))
    count = np.bincount(rows, minlength=m)
    out = np.zeros(m)
    over = np.flatnonzero(count > k)
    out[over] = g[first[over] + k]
    return out


def _count_idle(experts: dict[int, Any], asked: set[int], keys: NDArray[np.int64] | None
                ) -> None:
    """Count a prediction round for the experts not ``asked`` (their memos age)."""
    if keys is not None:
        for k, expert in experts.items():
            if k not in asked:
                expert.idle_prediction()


def mixture_floor(model: IMGPMap,
                  parts: list[tuple[int, NDArray[np.intp], NDArray[np.float64]]],
                  m: int) -> NDArray[np.float64]:
    """
    Return the floor of :func:`predict_mixed` at each of ``m`` points (experts above it stay).

    ``mixture_threshold`` times the point's largest weight in ``parts``, and with
    ``mixture_experts`` ``K`` at least the point's ``K+1``-th largest.
    """
    top = np.zeros(m)
    for _, rows, g in parts:
        np.maximum.at(top, rows, g)
    floor = model.config.mixture_threshold * top
    if model.config.mixture_experts > 0 and parts:
        np.maximum(floor, _next_weight(parts, m, model.config.mixture_experts), out=floor)
    return floor


def predict_mixed(model: IMGPMap, points: NDArray[np.float64],
                  parts: Iterable[tuple[int, NDArray[np.intp], NDArray[np.float64]]],
                  keys: NDArray[np.int64] | None = None) -> Prediction:
    """
    Mix the experts' predictions with gate probabilities ``(expert, rows, g)``.

    An expert whose weight at a point is below ``mixture_threshold`` times the point's largest
    weight is left out there, and every weight is lowered by that much before they are
    normalised: an expert's share falls to zero as its weight reaches the threshold, so the
    map has no step where it crosses it (no seam at the experts' borders), and the point's
    first expert always stays. With ``mixture_experts`` ``K``, the floor is at least the
    point's ``K+1``-th largest weight: at most ``K`` experts stay, and the one that drops out
    had its share fall to zero first.
    """
    experts = model.book.experts
    m = points.shape[0]
    mean, prob, second, total = np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m)
    parts = list(parts)
    floor = mixture_floor(model, parts, m)
    asked = set()
    for k, rows, g in parts:
        g = g - floor[rows]
        keep = g > 0
        rows, g = rows[keep], g[keep]
        if rows.size == 0:
            continue
        asked.add(k)
        mu, v = experts[k].predict(points[rows], keys=None if keys is None else keys[rows])
        total[rows] += g
        mean[rows] += g * mu
        second[rows] += g * (v + mu ** 2)
        prob[rows] += g * model.trainer.plsc_of(k).probability(mu, v)
    _count_idle(experts, asked, keys)
    total = np.where(total > 0, total, 1.0)
    mean /= total
    prob /= total
    return mean, np.maximum(second / total - mean ** 2, 0.0), prob
