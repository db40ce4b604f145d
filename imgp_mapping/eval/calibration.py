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
Whether a map's probabilities mean what they say, and whether its variance tells where it errs.

Scored on labelled test points (the held-out points of :mod:`imgp_mapping.eval.heldout`: beam
end points occupied, points along the beams free), beside the AUC, which ranks and ignores
the probabilities' values:

- the **Brier score**, the mean of ``(p - y)^2``, and the **negative log-likelihood**, the
  mean of ``-log p`` over occupied points and ``-log(1 - p)`` over free ones, with ``p``
  clipped to ``[1e-6, 1 - 1e-6]`` so that one confident mistake costs about 13.8 nats and
  not infinity; a point the map does not cover reads 0.5 (``log 2``);
- the **reliability table**: the predicted probabilities in ten bins of width 0.1, each bin's
  count, mean prediction and observed frequency of occupied points; and the **expected
  calibration error**, the count-weighted mean of ``|observed - mean prediction|`` over the
  bins (the usual definition, Guo et al., ICML 2017);
- **error against predicted variance**: the points in ten bins of predicted variance by
  quantile (points without a finite variance left out), each bin's variance range, mean
  variance and Brier score. A variance that means something has the error rise along the bins;
- **free points by distance to a wall**: the free test points in bands of their distance to
  the nearest occupied test point (a held-out beam's end, so a wall), each band's count, mean
  probability and the AUC of every occupied point against that band's free points alone.
  Where a map loses AUC shows here: thick walls lose the near bands, speckles the far ones.

"""

from __future__ import annotations

import math
from typing import Any, Sequence

from imgp_mapping.eval.roc import auc
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ['CLIP', 'WALL_BANDS', 'calibration', 'variance_error', 'wall_distance_bands']

#: band edges [m] of :func:`wall_distance_bands`
WALL_BANDS: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5, 1.0, math.inf)

#: probabilities are clipped to ``[CLIP, 1 - CLIP]`` for the log-likelihood
CLIP = 1e-6


def _check(prob: NDArray[np.float64], occupied: NDArray[np.bool_]
           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    p = np.asarray(prob, dtype=float).ravel()
    y = np.asarray(occupied, dtype=bool).ravel()
    if p.shape != y.shape:
        msg = f'{p.shape[0]} probabilities for {y.shape[0]} labels'
        raise ValueError(msg)
    if not np.all((p >= 0.0) & (p <= 1.0)):
        msg = 'probabilities must lie in [0, 1] (NaN is not a probability)'
        raise ValueError(msg)
    return p, y.astype(float)


def calibration(prob: NDArray[np.float64], occupied: NDArray[np.bool_], *,
                bins: int = 10) -> dict[str, Any]:
    """
    Return the Brier score, NLL, reliability table and expected calibration error.

    Parameters
    ----------
    prob
        ``(m,)`` predicted occupancy probabilities at the test points.
    occupied
        ``(m,)`` the test points' labels.
    bins
        equal-width bins of the reliability table.

    Returns
    -------
    dict
        ``brier``, ``nll``, ``ece`` (None without points) and ``reliability``: one row per
        bin, ``lo``, ``hi``, ``count``, ``mean_predicted`` and ``observed`` (None when empty).

    """
    p, y = _check(prob, occupied)
    if bins < 1:
        msg = f'bins must be >= 1, got {bins!r}'
        raise ValueError(msg)
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.minimum(np.searchsorted(edges, p, side='right') - 1, bins - 1)
    count = np.bincount(which, minlength=bins)
    sum_p = np.bincount(which, weights=p, minlength=bins)
    sum_y = np.bincount(which, weights=y, minlength=bins)
    rows = []
    for b in range(bins):
        n = int(count[b])
        rows.append({'lo': float(edges[b]), 'hi': float(edges[b + 1]), 'count': n,
                     'mean_predicted': float(sum_p[b] / n) if n else None,
                     'observed': float(sum_y[b] / n) if n else None})
    m = p.shape[0]
    if m == 0:
        return {'brier': None, 'nll': None, 'ece': None, 'reliability': rows}
    pc = np.clip(p, CLIP, 1.0 - CLIP)
    nll = -np.mean(y * np.log(pc) + (1.0 - y) * np.log1p(-pc))
    ece = float(np.sum(np.abs(sum_y - sum_p)) / m)  # sum_b n_b/m * |obs_b - pred_b|
    return {'brier': float(np.mean((p - y) ** 2)), 'nll': float(nll), 'ece': ece,
            'reliability': rows}


def variance_error(variance: NDArray[np.float64], prob: NDArray[np.float64],
                   occupied: NDArray[np.bool_], *, bins: int = 10) -> list[dict[str, Any]]:
    """
    Return the Brier score of the test points in bins of their predicted variance.

    The bins hold equal numbers of points (quantiles of the finite variances); tied
    variances stay in one bin, so there may be fewer bins than asked. Each row: ``lo``,
    ``hi`` (the variances it spans), ``count``, ``mean_variance`` and ``brier``.
    """
    p, y = _check(prob, occupied)
    v = np.asarray(variance, dtype=float).ravel()
    if v.shape != p.shape:
        msg = f'{v.shape[0]} variances for {p.shape[0]} probabilities'
        raise ValueError(msg)
    keep = np.isfinite(v)
    v, p, y = v[keep], p[keep], y[keep]
    if v.shape[0] == 0:
        return []
    edges = np.unique(np.quantile(v, np.linspace(0.0, 1.0, max(int(bins), 1) + 1)))
    which = np.clip(np.searchsorted(edges, v, side='right') - 1, 0, max(len(edges) - 2, 0))
    rows = []
    for b in range(max(len(edges) - 1, 1)):
        sel = which == b
        n = int(sel.sum())
        if not n:
            continue
        rows.append({'lo': float(v[sel].min()), 'hi': float(v[sel].max()), 'count': n,
                     'mean_variance': float(v[sel].mean()),
                     'brier': float(np.mean((p[sel] - y[sel]) ** 2))})
    return rows


def wall_distance_bands(points: NDArray[np.float64], prob: NDArray[np.float64],
                        occupied: NDArray[np.bool_], *,
                        edges: Sequence[float] = WALL_BANDS) -> list[dict[str, Any]]:
    """
    Return the free test points' scores in bands of distance to the nearest occupied one.

    Each row: ``lo``, ``hi`` [m], ``count``, ``mean_probability`` and ``auc`` (every occupied
    point against this band's free points; None for an empty band or no occupied point).
    """
    p, y = _check(prob, occupied)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if pts.shape[0] != p.shape[0]:
        msg = f'{pts.shape[0]} points for {p.shape[0]} probabilities'
        raise ValueError(msg)
    occ, free = y > 0.5, y < 0.5
    dist = (cKDTree(pts[occ]).query(pts[free])[0] if occ.any()
            else np.full(int(free.sum()), math.inf))
    p_occ, p_free = p[occ], p[free]
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (dist >= lo) & (dist < hi)
        n = int(sel.sum())
        score = None
        if n and p_occ.size:
            labels = np.concatenate([np.ones(p_occ.size, dtype=bool), np.zeros(n, dtype=bool)])
            score = auc(np.concatenate([p_occ, p_free[sel]]), labels)
        rows.append({'lo': float(lo), 'hi': float(hi), 'count': n,
                     'mean_probability': float(p_free[sel].mean()) if n else None,
                     'auc': score})
    return rows
