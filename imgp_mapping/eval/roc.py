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
Map accuracy: ROC curves and the area under them (Section 4.2, Fig. 4).

A map's occupancy probabilities are scores, the ground truth's occupied cells the positive
class. The curve is built by one sort, with tied scores forming a single step (a diagonal
segment), as :func:`sklearn.metrics.roc_curve` does, so the area equals the Mann-Whitney
statistic with ties counted as one half. Evaluate over all cells of a map, or over a mask
(e.g. the cells some beam observed).

"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ['EvaluationError', 'auc', 'auc_points', 'roc_curve']


class EvaluationError(ValueError):
    """Scores and labels that admit no ROC curve."""


def _select(prob: NDArray[np.float64], truth: NDArray[np.bool_],
            mask: NDArray[np.bool_] | None) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    prob = np.asarray(prob, dtype=float)
    truth = np.asarray(truth)
    if prob.shape != truth.shape:
        msg = f'prob and truth differ in shape: {prob.shape!r} != {truth.shape!r}'
        raise EvaluationError(msg)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != prob.shape:
            msg = f'mask shape {mask.shape!r} differs from prob shape {prob.shape!r}'
            raise EvaluationError(msg)
        prob, truth = prob[mask], truth[mask]
    prob, truth = prob.ravel(), truth.ravel().astype(bool)
    if not np.isfinite(prob).all():
        msg = f'scores must be finite, got {int((~np.isfinite(prob)).sum())} non-finite'
        raise EvaluationError(msg)
    n_pos = int(truth.sum())
    if n_pos == 0 or n_pos == truth.size:
        msg = (f'ROC needs both classes, got {n_pos} positives among {truth.size} '
               'scores')
        raise EvaluationError(msg)
    return prob, truth


def roc_curve(prob: NDArray[np.float64], truth: NDArray[np.bool_],
              mask: NDArray[np.bool_] | None = None, *, drop_intermediate: bool = True
              ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """
    Return the ROC curve of scores against binary truth.

    Parameters
    ----------
    prob
        scores, e.g. a ``(height, width)`` occupancy probability map.
    truth
        labels of the same shape, True for occupied (positive).
    mask
        optional bool array of the same shape; only its True entries are evaluated.
    drop_intermediate
        drop points on straight segments of the curve, as scikit-learn does by default.

    Returns
    -------
    fpr, tpr
        ``(k,)`` false and true positive rates, from (0, 0) to (1, 1).
    thresholds
        ``(k,)`` score thresholds, decreasing; ``thresholds[0] = inf`` (nothing predicted
        positive), as scikit-learn >= 1.3.

    """
    score, label = _select(prob, truth, mask)
    order = np.argsort(score, kind='mergesort')[::-1]
    score, label = score[order], label[order]
    # The last index of every run of tied scores: one curve point per distinct threshold.
    last = np.r_[np.flatnonzero(np.diff(score)), score.size - 1]
    tps = np.cumsum(label)[last].astype(float)
    fps = (last + 1) - tps
    thresholds = score[last]
    if drop_intermediate and tps.size > 2:
        keep = np.r_[True, np.logical_or(np.diff(fps, 2), np.diff(tps, 2)), True]
        fps, tps, thresholds = fps[keep], tps[keep], thresholds[keep]
    fps = np.r_[0.0, fps]
    tps = np.r_[0.0, tps]
    thresholds = np.r_[np.inf, thresholds]
    return fps / fps[-1], tps / tps[-1], thresholds


def auc(prob: NDArray[np.float64], truth: NDArray[np.bool_],
        mask: NDArray[np.bool_] | None = None) -> float:
    """Return the area under the ROC curve of :func:`roc_curve` (trapezoidal, ties as 1/2)."""
    fpr, tpr, _ = roc_curve(prob, truth, mask, drop_intermediate=False)
    return float(np.trapezoid(tpr, fpr))


def auc_points(prob_at_points: NDArray[np.float64], labels: NDArray[np.float64]) -> float:
    """
    Return the AUC of probabilities at held-out test points.

    Parameters
    ----------
    prob_at_points
        ``(m,)`` predicted occupancy probabilities.
    labels
        ``(m,)`` labels: bool (True occupied) or numeric (> 0 occupied, e.g. +1 / -1).

    """
    labels = np.asarray(labels)
    positive: NDArray[np.bool_] = (labels.astype(bool) if labels.dtype == bool
                                   else np.asarray(labels > 0, dtype=bool))
    return auc(np.asarray(prob_at_points, dtype=float).ravel(), positive.ravel())
