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


"""PLSC (Eq. 8) and its leave-one-out fit (GPML Section 6.5)."""

from gp_reference import brute_covariance
from imgp_mapping.geometry.observations import Beams, beams_to_observations
from imgp_mapping.gp.expert import GPExpert, Hyperparameters
from imgp_mapping.gp.kernels import Matern32
from imgp_mapping.gp.plsc import (_neg_loo, ALPHA_BOUNDS, class_moments, fit_plsc,
                                  loo_class_moments, PLSC, plsc_from_expert,
                                  point_class_moments)
import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.stats import norm


def synthetic(rng, alpha, beta, n=4000):
    mu = rng.normal(0.0, 1.0, n)
    var = rng.uniform(0.0, 0.5, n)
    p = norm.cdf((alpha * mu + beta) / np.sqrt(1 + alpha ** 2 * var))
    return mu, var, np.where(rng.random(n) < p, 1.0, -1.0)


def test_probability_is_eq8():
    plsc = PLSC(2.0, -0.3)
    mean, var = np.array([-1.0, 0.0, 0.4]), np.array([0.1, 1.0, 0.0])
    np.testing.assert_allclose(plsc.probability(mean, var),
                               norm.cdf((2.0 * mean - 0.3) / np.sqrt(1 + 4.0 * var)))


def test_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    mu, var, cls = synthetic(rng, 1.5, 0.2, 200)
    x = np.array([0.8, -0.4])
    _, grad = _neg_loo(x, mu, var, cls)
    h = 1e-6
    fd = [(_neg_loo(x + h * e, mu, var, cls)[0] - _neg_loo(x - h * e, mu, var, cls)[0]) / (2 * h)
          for e in np.eye(2)]
    np.testing.assert_allclose(grad, fd, rtol=1e-6)


def test_fit_recovers_the_generating_parameters():
    rng = np.random.default_rng(1)
    mu, var, cls = synthetic(rng, 2.0, 0.5)
    plsc = fit_plsc(mu, var, cls)
    assert plsc.alpha == pytest.approx(2.0, rel=0.15)
    assert plsc.beta == pytest.approx(0.5, abs=0.1)
    ref = minimize(lambda x: _neg_loo(x, mu, var, cls)[0], [1.0, 0.0], method='Nelder-Mead',
                   options={'xatol': 1e-8, 'fatol': 1e-10})
    assert _neg_loo(np.array([plsc.alpha, plsc.beta]), mu, var, cls)[0] <= ref.fun + 1e-6


def test_alpha_stays_positive_for_anticorrelated_labels():
    rng = np.random.default_rng(2)
    mu, var, cls = synthetic(rng, 2.0, 0.0, 500)
    plsc = fit_plsc(mu, var, -cls)
    assert plsc.alpha == pytest.approx(ALPHA_BOUNDS[0])
    with pytest.raises(ValueError):
        fit_plsc(mu, var, np.zeros_like(mu))
    assert fit_plsc(np.zeros(0), np.zeros(0), np.zeros(0)) == PLSC()


def wall_obs():
    """Return hits and free segments of three scans of a wall at x = 5 m."""
    origins = np.repeat(np.array([[0.0, 0.0], [1.0, 2.0], [0.5, 4.0]]), 7, axis=0)
    ang = np.tile(np.linspace(-0.8, 0.8, 7), 3)
    reach = (5.0 - origins[:, 0]) / np.cos(ang)
    ends = origins + reach[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    return beams_to_observations(Beams(origins, ends, np.ones(21, dtype=bool)), stop_short=0.1)


def test_loo_objective_equals_n_refits_leaving_one_out():
    obs = wall_obs()
    hyper = Hyperparameters(1.3, 0.8, 0.1)
    expert = GPExpert(obs, hyper=hyper)
    # The reference: the covariance by a naive loop over the nodes, and for each i a plain
    # Cholesky of the other n - 1 observations (GPML Eqs. 2.23-2.24 with the noise).
    k = brute_covariance(Matern32(hyper.length_scale, hyper.signal_var), expert.nodes)
    k += hyper.noise_var * np.eye(len(obs))
    n = len(obs)
    mu, var = np.empty(n), np.empty(n)
    for i in range(n):
        rest = np.delete(np.arange(n), i)
        chol = np.linalg.cholesky(k[np.ix_(rest, rest)])
        a = np.linalg.solve(chol, k[rest, i])
        b = np.linalg.solve(chol, obs.y[rest])
        mu[i], var[i] = a @ b, k[i, i] - a @ a
    scale = np.where(obs.is_segment, obs.lengths, 1.0)
    mu, var = mu / scale, var / scale ** 2
    classes = np.where(obs.y > 0, 1.0, -1.0)
    mu_c, var_c, cls = loo_class_moments(expert)
    np.testing.assert_allclose(mu_c, mu, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(var_c, var, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(cls, classes)
    plsc = plsc_from_expert(expert)
    for alpha, beta in [(0.7, -0.2), (3.0, 1.5), (plsc.alpha, plsc.beta)]:
        ref = -norm.logcdf(classes * (alpha * mu + beta) / np.sqrt(1 + alpha ** 2 * var)).sum()
        assert _neg_loo(np.array([alpha, beta]), mu_c, var_c, cls)[0] == pytest.approx(
            ref, rel=1e-9)


def test_expert_moments_are_divided_by_segment_length():
    obs = wall_obs()
    expert = GPExpert(obs, hyper=Hyperparameters(1.0, 1.0, 0.1))
    mu, var = expert.loo()
    mu_c, var_c, cls = loo_class_moments(expert)
    scale = np.where(obs.is_segment, obs.lengths, 1.0)
    np.testing.assert_allclose(mu_c, mu / scale)
    np.testing.assert_allclose(var_c, var / scale ** 2)
    np.testing.assert_array_equal(cls, np.where(obs.is_segment, -1.0, 1.0))
    plsc = plsc_from_expert(expert)
    assert plsc == fit_plsc(mu_c, var_c, cls)
    # A fitted squashing separates the training classes better than chance.
    p = plsc.probability(mu_c, var_c)
    assert p[cls > 0].mean() > p[cls < 0].mean()


def test_point_moments_read_each_free_segment_at_points_along_it():
    obs = wall_obs()
    expert = GPExpert(obs, hyper=Hyperparameters(1.0, 1.0, 0.1))
    mu, var, cls = point_class_moments(expert)
    hits = ~obs.is_segment
    loo_mu, loo_var, _ = loo_class_moments(expert)
    # the hits keep their LOO moments, first and in order
    n_hits = int(hits.sum())
    np.testing.assert_array_equal(mu[:n_hits], loo_mu[hits])
    np.testing.assert_array_equal(var[:n_hits], loo_var[hits])
    assert (cls[:n_hits] == 1).all() and (cls[n_hits:] == -1).all()
    # a segment of length L gives max(1, floor(L / 2)) points: the centres of equal pieces
    lengths = obs.lengths[obs.is_segment]
    count = np.maximum(1, np.floor(lengths / 2.0)).astype(int)
    assert mu.size == n_hits + count.sum()
    k = int(np.argmax(count))
    start, end = obs.start[obs.is_segment][k], obs.end[obs.is_segment][k]
    fracs = (np.arange(count[k]) + 0.5) / count[k]
    want_mu, want_var = expert.predict(start + fracs[:, None] * (end - start))
    offset = n_hits + count[:k].sum()
    np.testing.assert_allclose(mu[offset:offset + count[k]], want_mu, rtol=0, atol=1e-12)
    np.testing.assert_allclose(var[offset:offset + count[k]], want_var, rtol=0, atol=1e-12)
    # a point on free space is less sure than the segment's mean: the variance is larger
    assert np.median(var[n_hits:]) > np.median(loo_var[obs.is_segment])
    # the choice by name, and the squashing fitted to it
    named = class_moments(expert, 'points')
    assert all(np.array_equal(a, b) for a, b in zip(named, (mu, var, cls)))
    assert plsc_from_expert(expert, 'points') == fit_plsc(mu, var, cls)
    with pytest.raises(ValueError, match="'segments' or 'points'"):
        class_moments(expert, 'cells')


def test_a_cap_on_the_points_keeps_every_kth_and_the_classes_weights():
    obs = wall_obs()
    expert = GPExpert(obs, hyper=Hyperparameters(1.0, 1.0, 0.1))
    mu, var, cls = point_class_moments(expert)
    n_hits = int((~obs.is_segment).sum())
    n_free = mu.size - n_hits
    assert n_free > 8
    cap = 5
    asked = []
    predict = expert.predict

    def spy(x, **kw):
        asked.append(x.shape[0])
        return predict(x, **kw)

    expert.predict = spy
    c_mu, c_var, c_cls = point_class_moments(expert, max_points=cap)
    # one prediction, of at most `cap` points; as many entries per class as without the cap
    assert len(asked) == 1 and asked[0] <= cap
    assert c_mu.shape == mu.shape and np.array_equal(c_cls, cls)
    np.testing.assert_array_equal(c_mu[:n_hits], mu[:n_hits])
    # every s-th point, repeated for the points it stands for: the first of each run is exact
    step = -(-n_free // cap)
    kept = np.arange(0, n_free, step)
    np.testing.assert_allclose(c_mu[n_hits + kept], mu[n_hits + kept], rtol=0, atol=1e-12)
    np.testing.assert_allclose(c_var[n_hits + kept], var[n_hits + kept], rtol=0, atol=1e-12)
    runs = np.diff(np.append(kept, n_free))
    np.testing.assert_array_equal(c_mu[n_hits:], np.repeat(c_mu[n_hits + kept], runs))
    # no cap, or one above the points' count, changes nothing
    big = point_class_moments(expert, max_points=n_free)
    assert all(np.array_equal(a, b) for a, b in zip(big, (mu, var, cls)))
    assert class_moments(expert, 'points', cap)[0].shape == mu.shape
