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

"""Tests of ROC curves and AUC against scikit-learn."""

from imgp_mapping.eval.roc import auc, auc_points, EvaluationError, roc_curve
import numpy as np
import pytest
from sklearn import metrics


@pytest.mark.parametrize('seed', range(5))
@pytest.mark.parametrize('levels', [3, 11, None])
def test_roc_and_auc_match_sklearn_with_ties(seed, levels):
    rng = np.random.default_rng(seed)
    truth = rng.random((30, 40)) < 0.3
    prob = np.clip(0.3 * truth + rng.random((30, 40)) * 0.8, 0, 1)
    if levels is not None:
        prob = np.round(prob * (levels - 1)) / (levels - 1)     # many ties
    for drop in (True, False):
        fpr, tpr, thr = roc_curve(prob, truth, drop_intermediate=drop)
        rf, rt, rthr = metrics.roc_curve(truth.ravel(), prob.ravel(), drop_intermediate=drop)
        np.testing.assert_allclose(fpr, rf)
        np.testing.assert_allclose(tpr, rt)
        np.testing.assert_array_equal(thr, rthr)
    assert auc(prob, truth) == pytest.approx(metrics.roc_auc_score(truth.ravel(), prob.ravel()),
                                             abs=1e-12)


def test_auc_of_scores_with_ties_matches_sklearn():
    # held-out test points: one flat vector of scores, rounded so that many tie
    rng = np.random.default_rng(5)
    labels = rng.uniform(size=500) < 0.3
    scores = np.round(rng.uniform(size=500) + 0.5 * labels, 1)
    assert np.unique(scores).size < 30
    assert auc(scores, labels) == pytest.approx(metrics.roc_auc_score(labels, scores),
                                                abs=1e-12)
    with pytest.raises(EvaluationError, match='both classes'):
        auc(scores, np.ones(500, dtype=bool))


def test_mask_selects_cells():
    rng = np.random.default_rng(1)
    truth = rng.random((20, 20)) < 0.4
    prob = np.where(rng.random((20, 20)) < 0.5, 0.5, rng.random((20, 20)))
    mask = rng.random((20, 20)) < 0.3
    ref = metrics.roc_auc_score(truth[mask], prob[mask])
    assert auc(prob, truth, mask) == pytest.approx(ref, abs=1e-12)
    assert auc(prob, truth, mask) != pytest.approx(auc(prob, truth), abs=1e-6)


def test_perfect_constant_and_inverted_scores():
    truth = np.array([[True, False], [False, True]])
    assert auc(truth.astype(float), truth) == 1.0
    assert auc(1.0 - truth, truth) == 0.0
    assert auc(np.full((2, 2), 0.5), truth) == 0.5
    fpr, tpr, thr = roc_curve(np.full((2, 2), 0.5), truth)
    np.testing.assert_array_equal(fpr, [0, 1])
    np.testing.assert_array_equal(tpr, [0, 1])
    assert np.isposinf(thr[0])


def test_auc_points_accepts_pm_one_and_bool_labels():
    rng = np.random.default_rng(2)
    labels = np.where(rng.random(200) < 0.5, 1.0, -1.0)
    prob = np.clip(0.5 + 0.3 * labels * rng.random(200) + 0.2 * rng.standard_normal(200), 0, 1)
    ref = metrics.roc_auc_score(labels > 0, prob)
    assert auc_points(prob, labels) == pytest.approx(ref, abs=1e-12)
    assert auc_points(prob, labels > 0) == pytest.approx(ref, abs=1e-12)


def test_errors_name_the_problem():
    with pytest.raises(EvaluationError, match='both classes'):
        auc(np.random.default_rng(0).random(5), np.ones(5, bool))
    with pytest.raises(EvaluationError, match='shape'):
        auc(np.zeros(3), np.zeros(4, bool))
    with pytest.raises(EvaluationError, match='mask shape'):
        auc(np.zeros(3), np.array([True, False, True]), np.ones(2, bool))
    with pytest.raises(EvaluationError, match='non-finite'):
        auc(np.array([0.1, np.nan]), np.array([True, False]))
