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

"""Brier score, log-likelihood, reliability table, calibration error, variance bins."""

import math

from hypothesis import given, settings, strategies as st
from imgp_mapping.eval.calibration import calibration, CLIP, variance_error, wall_distance_bands
import numpy as np
import pytest


def test_a_calibrated_forecaster_has_a_small_calibration_error():
    rng = np.random.default_rng(0)
    p = rng.uniform(0.0, 1.0, 200_000)
    y = rng.uniform(0.0, 1.0, p.shape) < p  # occupied with the stated probability
    got = calibration(p, y)
    assert got['ece'] < 0.01
    for row in got['reliability']:
        assert row['count'] > 15_000
        assert row['lo'] <= row['mean_predicted'] <= row['hi']
        assert abs(row['observed'] - row['mean_predicted']) < 0.02
    assert got['brier'] == pytest.approx(1 / 6, abs=0.005)  # E[p(1-p)] for uniform p


def test_an_overconfident_forecaster_is_caught():
    rng = np.random.default_rng(1)
    truth = rng.uniform(0.2, 0.8, 100_000)
    y = rng.uniform(0.0, 1.0, truth.shape) < truth
    honest = calibration(truth, y)
    loud = calibration(np.where(truth > 0.5, 0.99, 0.01), y)  # clamped log-odds, say
    assert loud['ece'] > 0.2 > honest['ece']
    assert loud['nll'] > honest['nll'] and loud['brier'] > honest['brier']
    top = loud['reliability'][-1]
    assert top['mean_predicted'] == pytest.approx(0.99) and top['observed'] < 0.75


def test_the_figures_by_hand():
    got = calibration(np.array([0.0, 0.05, 0.5, 1.0]), np.array([False, True, True, True]))
    assert got['brier'] == pytest.approx((0.0 + 0.95 ** 2 + 0.25 + 0.0) / 4)
    nll = -(math.log1p(-CLIP) + math.log(0.05) + math.log(0.5) + math.log(1 - CLIP)) / 4
    assert got['nll'] == pytest.approx(nll)
    rows = got['reliability']
    assert [r['count'] for r in rows] == [2, 0, 0, 0, 0, 1, 0, 0, 0, 1]  # 1.0 in the last
    assert rows[0]['mean_predicted'] == pytest.approx(0.025) and rows[0]['observed'] == 0.5
    assert rows[1]['mean_predicted'] is None and rows[1]['observed'] is None
    assert got['ece'] == pytest.approx((2 * 0.475 + 0.5 + 0.0) / 4)


def test_no_points_and_bad_input():
    got = calibration(np.zeros(0), np.zeros(0, dtype=bool))
    assert (got['brier'], got['nll'], got['ece']) == (None, None, None)
    assert sum(r['count'] for r in got['reliability']) == 0
    with pytest.raises(ValueError, match='labels'):
        calibration(np.zeros(3), np.zeros(2, dtype=bool))
    with pytest.raises(ValueError, match=r'\[0, 1\]'):
        calibration(np.array([0.5, np.nan]), np.zeros(2, dtype=bool))
    with pytest.raises(ValueError, match='bins'):
        calibration(np.zeros(1), np.zeros(1, dtype=bool), bins=0)
    assert variance_error(np.full(2, np.nan), np.zeros(2), np.zeros(2, dtype=bool)) == []


def test_error_rises_along_the_variance_bins_when_the_variance_means_it():
    rng = np.random.default_rng(2)
    var = rng.uniform(0.0, 1.0, 50_000)
    y = rng.uniform(0.0, 1.0, var.shape) < 0.5
    # the map is sure where the variance is small and guesses where it is large
    p = np.where(rng.uniform(0.0, 1.0, var.shape) < var, 0.5, np.where(y, 0.9, 0.1))
    var[:100] = np.nan  # no variance: left out
    rows = variance_error(var, p, y)
    assert len(rows) == 10 and sum(r['count'] for r in rows) == 49_900
    brier = [r['brier'] for r in rows]
    assert brier == sorted(brier) and brier[-1] > 10 * brier[0]
    assert all(r['lo'] <= r['mean_variance'] <= r['hi'] for r in rows)
    # an uninformative variance: flat
    flat = variance_error(rng.permutation(var), p, y)
    assert max(r['brier'] for r in flat) - min(r['brier'] for r in flat) < 0.02


def test_tied_variances_share_a_bin():
    rows = variance_error(np.array([1.0, 1.0, 1.0, 2.0]), np.full(4, 0.5),
                          np.array([True, False, True, False]))
    assert [r['count'] for r in rows] == [3, 1]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 1.0), st.booleans()), min_size=1, max_size=60))
def test_counts_add_up_and_scores_stay_in_range(pairs):
    p = np.array([a for a, _ in pairs])
    y = np.array([b for _, b in pairs])
    got = calibration(p, y)
    assert sum(r['count'] for r in got['reliability']) == len(pairs)
    assert 0.0 <= got['brier'] <= 1.0 and 0.0 <= got['ece'] <= 1.0
    assert 0.0 <= got['nll'] <= -math.log(CLIP) + 1e-9


def test_wall_bands_show_where_a_thick_wall_loses():
    # a wall at x = 0 seen by beams along +x... end points on it, free points before it
    rng = np.random.default_rng(3)
    occ = np.column_stack([np.zeros(200), rng.uniform(0, 10, 200)])
    free = np.column_stack([-rng.uniform(0.0, 3.0, 2000), rng.uniform(0, 10, 2000)])
    points = np.concatenate([occ, free])
    labels = np.concatenate([np.ones(200, dtype=bool), np.zeros(2000, dtype=bool)])
    # a thick wall: free space within 0.3 m reads as occupied as the wall
    prob = np.where(labels, 0.8, np.where(np.abs(points[:, 0]) < 0.3, 0.8, 0.1))
    rows = wall_distance_bands(points, prob, labels)
    assert sum(r['count'] for r in rows) == 2000
    near = [r for r in rows if r['hi'] <= 0.3 and r['count']]
    far = [r for r in rows if r['lo'] >= 0.5 and r['count']]
    assert near and all(r['auc'] == pytest.approx(0.5) for r in near)  # ties throughout
    assert far and all(r['auc'] == 1.0 and r['mean_probability'] == pytest.approx(0.1)
                       for r in far)
    assert rows[-1]['hi'] == math.inf
    with pytest.raises(ValueError, match='points'):
        wall_distance_bands(points[:5], prob, labels)
