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


"""GPExpert against scikit-learn, finite differences and a freshly built expert."""

from dataclasses import dataclass
import functools
import re

from gp_reference import SquaredExponential
from imgp_mapping.geometry.observations import (Beams, beams_to_observations, ObservationError,
                                                Observations)
from imgp_mapping.gp import learning
from imgp_mapping.gp.covariances import unit_covariance
from imgp_mapping.gp.expert import GPError, GPExpert, HyperBounds, Hyperparameters
from imgp_mapping.gp.kernels import Kernel, Matern32
from imgp_mapping.gp.linalg import cholesky_jitter
import numpy as np
import pytest
from scipy.linalg import LinAlgError
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, RBF, WhiteKernel


def point_obs(rng, n=40):
    x = rng.uniform(0.0, 5.0, (n, 2))
    y = np.sin(x[:, 0]) + 0.3 * np.cos(2.0 * x[:, 1]) + 0.1 * rng.standard_normal(n)
    return Observations(x, x.copy(), y, np.zeros(n, dtype=bool))


def beam_obs(rng, form='integral', scans=3, per_scan=5):
    origins = np.repeat(rng.uniform(0.0, 6.0, (scans, 2)), per_scan, axis=0)
    angle = rng.uniform(0.0, 2.0 * np.pi, scans * per_scan)
    rng_ = rng.uniform(0.5, 5.0, scans * per_scan)
    hit = rng.random(scans * per_scan) < 0.6
    rng_[~hit] = 5.0
    ends = origins + rng_[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    return beams_to_observations(Beams(origins, ends, hit), segment_form=form)


def sklearn_gp(hyper, x, y, base=None):
    base = Matern(hyper.length_scale, 'fixed', nu=1.5) if base is None else base
    kernel = (ConstantKernel(hyper.signal_var, 'fixed') * base
              + WhiteKernel(hyper.noise_var, 'fixed'))
    return GaussianProcessRegressor(kernel, alpha=0.0, optimizer=None).fit(x, y)


@pytest.mark.parametrize('hyper', [Hyperparameters(0.8, 1.7, 0.05),
                                   Hyperparameters(2.5, 0.4, 0.3)])
def test_matches_sklearn_on_points(hyper):
    rng = np.random.default_rng(0)
    obs = point_obs(rng)
    expert = GPExpert(obs, hyper=hyper)
    ref = sklearn_gp(hyper, obs.start, obs.y)
    assert expert.nlml() == pytest.approx(-ref.log_marginal_likelihood_value_, abs=1e-6)
    xs = rng.uniform(-1.0, 6.0, (50, 2))
    mean, var = expert.predict(xs, block=7)
    ref_mean, ref_std = ref.predict(xs, return_std=True)
    np.testing.assert_allclose(mean, ref_mean, atol=1e-6)
    # sklearn's WhiteKernel adds the noise to the predictive variance; ours is latent.
    np.testing.assert_allclose(var, ref_std ** 2 - hyper.noise_var, atol=1e-6)


@pytest.mark.parametrize('form', ['integral', 'mean'])
def test_gradient_matches_finite_differences(form):
    rng = np.random.default_rng(1)
    obs = Observations.concat([beam_obs(rng, form)])
    expert = GPExpert(obs, hyper=Hyperparameters(1.2, 0.9, 0.2))
    v = expert.hyper.to_log()
    value, grad = expert.nlml_and_gradient(v)
    assert value == pytest.approx(expert.nlml(), rel=1e-10)
    h = 1e-5
    fd = [(expert.nlml_and_gradient(v + h * e)[0] - expert.nlml_and_gradient(v - h * e)[0])
          / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)


def test_loo_matches_refitting():
    rng = np.random.default_rng(2)
    obs = beam_obs(rng)
    hyper = Hyperparameters(1.0, 1.0, 0.1)
    expert = GPExpert(obs, hyper=hyper)
    mu, var = expert.loo()
    for i in (0, 3, len(obs) - 1):
        rest = GPExpert(obs.subset(np.delete(np.arange(len(obs)), i)), hyper=hyper)
        m, v = rest.predict_obs(obs.subset(np.array([i])))
        assert mu[i] == pytest.approx(m[0], rel=1e-8, abs=1e-9)
        assert var[i] == pytest.approx(v[0] + hyper.noise_var, rel=1e-8)


def test_append_and_remove_equal_a_fresh_expert():
    rng = np.random.default_rng(3)
    obs = beam_obs(rng, scans=4)
    hyper = Hyperparameters(0.7, 1.3, 0.05)
    full = GPExpert(obs, hyper=hyper)
    grown = GPExpert(obs.subset(np.arange(10)), hyper=hyper)
    grown.append(obs.subset(np.arange(10, len(obs))))
    np.testing.assert_allclose(grown._chol, full._chol, atol=1e-10)
    assert grown.nlml() == pytest.approx(full.nlml(), rel=1e-10)
    drop = np.array([0, 4, 5, len(obs) - 1])
    full.remove(drop)
    fresh = GPExpert(obs.subset(np.setdiff1d(np.arange(len(obs)), drop)), hyper=hyper)
    np.testing.assert_allclose(full._chol, fresh._chol, atol=1e-10)
    np.testing.assert_allclose(full.loo(), fresh.loo(), atol=1e-9)
    xs = rng.uniform(0.0, 6.0, (20, 2))
    np.testing.assert_allclose(full.predict(xs), fresh.predict(xs), atol=1e-10)
    with pytest.raises(GPError):
        full.remove(np.array([len(obs)]))


def test_edit_equals_a_fresh_expert_on_the_kept_and_added_observations():
    rng = np.random.default_rng(5)
    obs = beam_obs(rng, scans=4)
    hyper = Hyperparameters(0.7, 1.3, 0.05)
    n = len(obs)
    expert = GPExpert(obs.subset(np.arange(n - 6)), hyper=hyper)
    expert.nlml()  # factorised before the edit
    drop = np.array([1, 3, 8])
    expert.edit(drop, obs.subset(np.arange(n - 6, n)))
    keep = np.concatenate([np.setdiff1d(np.arange(n - 6), drop), np.arange(n - 6, n)])
    fresh = GPExpert(obs.subset(keep), hyper=hyper)
    np.testing.assert_array_equal(expert.obs.y, fresh.obs.y)
    np.testing.assert_allclose(expert._chol, fresh._chol, atol=1e-10)
    assert expert.nlml() == pytest.approx(fresh.nlml(), rel=1e-10)
    xs = rng.uniform(0.0, 6.0, (20, 2))
    np.testing.assert_allclose(expert.predict(xs), fresh.predict(xs), atol=1e-10)
    # Every observation out, others in; and nothing at all.
    expert.edit(np.arange(expert.n), obs.subset(np.arange(4)))
    np.testing.assert_array_equal(expert.obs.y, obs.y[:4])
    expert.edit(np.zeros(0, dtype=np.intp), Observations.empty())
    assert expert.n == 4
    with pytest.raises(GPError):
        expert.edit(np.array([4]), Observations.empty())


def test_empty_expert_gives_the_prior():
    hyper = Hyperparameters(1.0, 2.0, 0.1)
    expert = GPExpert(Observations.empty(), hyper=hyper)
    assert expert.n == 0 and expert.nlml() == 0.0
    mean, var = expert.predict(np.zeros((3, 2)))
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_array_equal(var, 2.0)
    assert expert.fit() == 0.0
    rng = np.random.default_rng(4)
    obs = point_obs(rng, 5)
    expert.append(obs)
    fresh = GPExpert(obs, hyper=hyper)
    assert expert.nlml() == pytest.approx(fresh.nlml(), rel=1e-12)
    expert.remove(np.arange(5))
    assert expert.n == 0 and expert.loo()[0].shape == (0,)


def test_fit_lowers_nlml_and_respects_bounds():
    rng = np.random.default_rng(5)
    obs = beam_obs(rng, scans=4)
    expert = GPExpert(obs, hyper=Hyperparameters(3.0, 1.0, 1.0), learn_signal_var=False)
    before = expert.nlml()
    after = expert.fit(max_iter=30)
    assert after < before
    assert expert.hyper.signal_var == 1.0
    lo, hi = expert.bounds.length_scale
    assert lo <= expert.hyper.length_scale <= hi
    assert after == pytest.approx(GPExpert(obs, hyper=expert.hyper).nlml(), rel=1e-3)


def test_rejects_bad_hyperparameters():
    with pytest.raises(GPError):
        Hyperparameters(length_scale=-1.0)
    np.testing.assert_allclose(Hyperparameters.from_log(Hyperparameters(2.0, 3.0, 0.5)
                                                        .to_log()).to_log(),
                               np.log([2.0, 3.0, 0.5]))


def test_interpolated_fit_reaches_the_exact_optimum():
    rng = np.random.default_rng(6)
    obs = beam_obs(rng, scans=4)
    start = Hyperparameters(1.0, 1.0, 0.1)
    exact = GPExpert(obs, hyper=start, length_knot_ratio=None)
    fast = GPExpert(obs, hyper=start)
    assert fast.fit(max_iter=50) == pytest.approx(exact.fit(max_iter=50), rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(fast.hyper.to_log(), exact.hyper.to_log(), atol=1e-3)


def test_updates_before_the_first_factorisation():
    rng = np.random.default_rng(7)
    obs = beam_obs(rng)
    hyper = Hyperparameters(0.9, 1.0, 0.1)
    lazy = GPExpert(obs.subset(np.arange(8)), hyper=hyper)
    lazy.append(obs.subset(np.arange(8, len(obs))))
    lazy.remove(np.array([1, 2]))
    fresh = GPExpert(obs.subset(np.delete(np.arange(len(obs)), [1, 2])), hyper=hyper)
    assert lazy.nlml() == pytest.approx(fresh.nlml(), rel=1e-12)
    assert lazy.jitter == 0.0


def test_public_factor_properties():
    rng = np.random.default_rng(7)
    x = rng.uniform(0.0, 5.0, (30, 2))
    y = np.sin(x[:, 0]) + 0.1 * rng.standard_normal(30)
    hyper = Hyperparameters(0.8, 1.7, 0.05)
    expert = GPExpert(Observations(x, x.copy(), y, np.zeros(30, dtype=bool)), hyper=hyper)
    ref = sklearn_gp(hyper, x, y)
    cov = ref.kernel_(x)
    np.testing.assert_allclose(expert.chol @ expert.chol.T, cov, atol=1e-10)
    np.testing.assert_allclose(expert.alpha, np.linalg.solve(cov, y), rtol=1e-8, atol=1e-8)
    assert np.allclose(np.triu(expert.chol, 1), 0.0)
    assert expert.reference_length == 0.8


def test_length_prior_pulls_the_fit_towards_its_median():
    rng = np.random.default_rng(8)
    obs = point_obs(rng, 60)
    ml = GPExpert(obs, hyper=Hyperparameters(1.0, 1.0, 0.1))
    ml.fit(max_iter=100)
    median = 0.3 * ml.hyper.length_scale
    strong = GPExpert(obs, hyper=Hyperparameters(1.0, 1.0, 0.1), length_prior=(median, 0.05))
    strong.fit(max_iter=100)
    weak = GPExpert(obs, hyper=Hyperparameters(1.0, 1.0, 0.1), length_prior=(median, 5.0))
    weak.fit(max_iter=100)
    assert median < strong.hyper.length_scale < 1.3 * median
    assert weak.hyper.length_scale == pytest.approx(ml.hyper.length_scale, rel=0.05)
    with pytest.raises(GPError):
        GPExpert(obs, length_prior=(0.0, 1.0))


def large_obs(rng):
    # more than 256 observations: the eigendecomposition presolve and trmm prediction paths
    return Observations.concat([point_obs(rng, n=200), beam_obs(rng, scans=10, per_scan=10)])


def test_large_expert_matches_sklearn_on_points_with_many_test_points():
    rng = np.random.default_rng(7)
    obs = point_obs(rng, n=300)
    hyper = Hyperparameters(0.7, 1.3, 0.05)
    expert = GPExpert(obs, hyper=hyper)
    ref = sklearn_gp(hyper, obs.start, obs.y)
    xs = rng.uniform(-1.0, 6.0, (400, 2))
    mean, var = expert.predict(xs, block=150)
    ref_mean, ref_std = ref.predict(xs, return_std=True)
    np.testing.assert_allclose(mean, ref_mean, atol=1e-6)
    np.testing.assert_allclose(var, ref_std ** 2 - hyper.noise_var, atol=1e-6)


def test_inverse_factor_prediction_equals_triangular_solves():
    rng = np.random.default_rng(8)
    expert = GPExpert(large_obs(rng), hyper=Hyperparameters(0.9, 1.1, 0.1))
    assert expert.n >= 256
    xs = rng.uniform(-1.0, 7.0, (expert.n, 2))
    mean, var = expert.predict(xs, block=97)
    # fewer points than n / 2 per call take the triangular-solve path
    chunks = [expert.predict(xs[s:s + 50]) for s in range(0, xs.shape[0], 50)]
    np.testing.assert_allclose(mean, np.concatenate([c[0] for c in chunks]), rtol=1e-10,
                               atol=1e-12)
    np.testing.assert_allclose(var, np.concatenate([c[1] for c in chunks]), rtol=1e-9,
                               atol=1e-12)
    # a new factor invalidates the cached inverse
    expert.remove(np.arange(10))
    fresh = GPExpert(expert.obs, hyper=expert.hyper)
    np.testing.assert_allclose(expert.predict(xs)[1], fresh.predict(xs)[1], rtol=1e-8,
                               atol=1e-10)


def test_spectral_presolve_equals_the_cholesky_nlml(monkeypatch):
    import imgp_mapping.gp.fitting as fitting
    from imgp_mapping.gp.kernels import Matern32, unit_covariance

    rng = np.random.default_rng(9)
    obs = large_obs(rng)
    expert = GPExpert(obs, hyper=Hyperparameters(0.9, 1.1, 0.1))
    k1, _ = unit_covariance(Matern32(0.9), expert.nodes, eval_gradient=True)
    spectral = fitting.spectral_nlml(obs.y, k1)
    for v in ([np.log(0.9), 0.3, -2.0], [np.log(0.9), -1.0, 0.5]):
        v = np.array(v)
        value, grad = spectral(v)
        ref_value, ref_grad = expert.nlml_and_gradient(v)
        assert value == pytest.approx(ref_value, rel=1e-10)
        np.testing.assert_allclose(grad[1:], ref_grad[1:], rtol=1e-8, atol=1e-8)
    fitted = GPExpert(obs, hyper=Hyperparameters(0.9, 1.1, 0.1))
    fitted.fit()
    monkeypatch.setattr(fitting, '_EIGEN_PRESOLVE_MIN', 10 ** 9)
    plain = GPExpert(obs, hyper=Hyperparameters(0.9, 1.1, 0.1))
    plain.fit()
    np.testing.assert_allclose(fitted.hyper.to_log(), plain.hyper.to_log(), atol=1e-6)
    assert fitted.nlml() == pytest.approx(plain.nlml(), abs=1e-8)


def test_a_second_kernel_plugs_into_the_expert():
    # The squared exponential of gp_reference against scikit-learn's RBF: the expert takes
    # its kernel as an argument, for prediction, the NLML and its gradient, and the fit.
    rng = np.random.default_rng(10)
    obs = point_obs(rng)
    hyper = Hyperparameters(0.9, 1.4, 0.05)
    expert = GPExpert(obs, kernel=SquaredExponential, hyper=hyper)
    assert expert.kernel == SquaredExponential(0.9, 1.4)
    ref = sklearn_gp(hyper, obs.start, obs.y, RBF(hyper.length_scale, 'fixed'))
    assert expert.nlml() == pytest.approx(-ref.log_marginal_likelihood_value_, abs=1e-6)
    xs = rng.uniform(-1.0, 6.0, (30, 2))
    mean, var = expert.predict(xs)
    ref_mean, ref_std = ref.predict(xs, return_std=True)
    np.testing.assert_allclose(mean, ref_mean, atol=1e-6)
    np.testing.assert_allclose(var, ref_std ** 2 - hyper.noise_var, atol=1e-6)
    beams = GPExpert(beam_obs(rng), kernel=SquaredExponential, hyper=hyper)
    v = hyper.to_log()
    _, grad = beams.nlml_and_gradient(v)
    h = 1e-5
    fd = [(beams.nlml_and_gradient(v + h * e)[0] - beams.nlml_and_gradient(v - h * e)[0])
          / (2 * h) for e in np.eye(3)]
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)
    assert not np.allclose(beams.nlml(), GPExpert(beams.obs, hyper=hyper).nlml())
    exact = GPExpert(beams.obs, kernel=SquaredExponential, hyper=hyper, length_knot_ratio=None)
    assert beams.fit(max_iter=50) == pytest.approx(exact.fit(max_iter=50), rel=1e-6, abs=1e-6)
    assert beams.nlml() < GPExpert(beams.obs, kernel=SquaredExponential, hyper=hyper).nlml()


@pytest.mark.parametrize('kwargs, message', [
    ({'renode_ratio': 1.0}, 'renode_ratio must be > 1, got 1.0'),
    ({'renode_ratio': 0.5}, 'renode_ratio must be > 1, got 0.5'),
    ({'length_knot_ratio': 1.0}, 'length_knot_ratio must be > 1 or None, got 1.0'),
    ({'length_knot_ratio': 0.9}, 'length_knot_ratio must be > 1 or None, got 0.9'),
])
def test_rejects_ratios_that_are_not_above_one(kwargs, message):
    with pytest.raises(GPError, match=message):
        GPExpert(Observations.empty(), **kwargs)


def test_len_and_jitter_of_a_factor_not_yet_made():
    # Two copies of one point and almost no noise: singular without jitter.
    x = np.array([[1.0, 2.0], [1.0, 2.0], [3.0, 0.0]])
    expert = GPExpert(Observations(x, x.copy(), np.ones(3), np.zeros(3, dtype=bool)),
                      hyper=Hyperparameters(1.0, 1.0, 1e-300))
    assert len(expert) == 3
    assert expert.jitter > 0.0
    gram = expert.chol @ expert.chol.T
    np.testing.assert_allclose(np.diag(gram), 1.0 + expert.jitter, rtol=1e-12)


@dataclass(frozen=True)
class Indefinite(Kernel):
    """A Matern-3/2 negated for ``l > above``: there its covariance has a negative diagonal."""

    length_scale: float = 1.0
    signal_var: float = 1.0
    above: float = 0.0

    def evaluate_unit(self, r, *, out, scratch, d_length=None):
        Matern32(self.length_scale).evaluate_unit(r, out=out, scratch=scratch,
                                                  d_length=d_length)
        if self.length_scale <= self.above:
            return out
        np.negative(out, out=out)
        if d_length is not None:
            np.negative(d_length, out=d_length)
        return out


@pytest.mark.parametrize('knot_ratio', [1.2, None])
def test_a_covariance_that_cannot_be_factorised_is_a_gp_error(knot_ratio):
    rng = np.random.default_rng(11)
    hyper = Hyperparameters(1.0, 1.0, 0.1)
    # With sf2 fixed at 1 and sn2 at most 0.5 no hyperparameter in the bounds helps.
    expert = GPExpert(point_obs(rng, 10), kernel=Indefinite, hyper=hyper,
                      learn_signal_var=False, length_knot_ratio=knot_ratio,
                      bounds=HyperBounds(noise_var=(1e-4, 0.5)))
    message = re.escape(f'cannot factorise the covariance at {hyper!r}')
    with pytest.raises(GPError, match=message):
        expert.nlml()
    with pytest.raises(GPError, match='cannot factorise the covariance'):
        expert.fit(max_iter=5)
    # The failed fit keeps the starting hyperparameters.
    assert expert.hyper == hyper


def test_nlml_and_gradient_of_an_empty_expert_are_zero():
    value, grad = GPExpert(Observations.empty()).nlml_and_gradient(np.zeros(3))
    assert value == 0.0
    np.testing.assert_array_equal(grad, np.zeros(3))


def _on_the_upper_length_bound():
    # A nearly linear function asks for a length-scale far above the bound of 1 m, so the
    # fit ends on the bound, which is the first knot (the start).
    rng = np.random.default_rng(12)
    x = rng.uniform(0.0, 5.0, (40, 2))
    obs = Observations(x, x.copy(), 0.3 * x[:, 0] + 0.01 * rng.standard_normal(40),
                       np.zeros(40, dtype=bool))
    return GPExpert(obs, hyper=Hyperparameters(1.0, 1.0, 0.1),
                    bounds=HyperBounds(length_scale=(0.05, 1.0)))


def test_fit_ending_on_a_knot_gives_the_exact_factor():
    expert = _on_the_upper_length_bound()
    value = expert.fit(max_iter=30)
    assert expert.hyper.length_scale == pytest.approx(1.0, rel=1e-12)
    fresh = GPExpert(expert.obs, hyper=expert.hyper)
    np.testing.assert_allclose(expert.chol, fresh.chol, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(expert.alpha, fresh.alpha, rtol=1e-9, atol=1e-10)
    assert value == pytest.approx(fresh.nlml(), rel=1e-10)


def test_fit_falls_back_to_an_exact_factor_when_the_knot_factor_fails(monkeypatch):
    import imgp_mapping.gp.expert as expert_module
    import imgp_mapping.gp.learning as learning_module

    calls = []

    def fail_once(a):
        calls.append(a.shape)
        if len(calls) == 1:
            raise LinAlgError('refused once by the test')
        return cholesky_jitter(a)

    expert = _on_the_upper_length_bound()
    # A factor at the starting hyperparameters, which the fit must not leave in place.
    expert.nlml()
    # The knot's factor is the learning half's, the exact fallback the expert's own.
    monkeypatch.setattr(learning_module, 'cholesky_jitter', fail_once)
    monkeypatch.setattr(expert_module, 'cholesky_jitter', fail_once)
    value = expert.fit(max_iter=30)
    assert len(calls) == 2
    fresh = GPExpert(expert.obs, hyper=expert.hyper)
    np.testing.assert_allclose(expert.chol, fresh.chol, rtol=1e-10, atol=1e-12)
    assert value == pytest.approx(fresh.nlml(), rel=1e-10)


def test_set_hyper_refactorises_and_renodes_only_past_the_ratio():
    rng = np.random.default_rng(13)
    obs = beam_obs(rng, scans=4)
    start = Hyperparameters(1.0, 1.0, 0.1)
    near, far = Hyperparameters(1.3, 0.8, 0.2), Hyperparameters(3.0, 0.8, 0.2)
    expert = GPExpert(obs, hyper=start)
    expert.nlml()
    expert.set_hyper(near)
    # Within renode_ratio (1.5) the nodes stay those made for l = 1.
    assert expert.hyper == near and expert.reference_length == 1.0
    same_nodes = GPExpert(obs, hyper=start).nlml_and_gradient(near.to_log())[0]
    assert expert.nlml() == pytest.approx(same_nodes, rel=1e-10)
    expert.set_hyper(far)
    assert expert.reference_length == 3.0
    fresh = GPExpert(obs, hyper=far)
    np.testing.assert_allclose(expert.chol, fresh.chol, rtol=1e-10, atol=1e-12)
    assert expert.nlml() == pytest.approx(fresh.nlml(), rel=1e-10)
    empty = GPExpert(Observations.empty())
    empty.set_hyper(far)
    assert empty.hyper == far and empty.nlml() == 0.0


def test_a_failed_set_hyper_leaves_no_stale_factor():
    rng = np.random.default_rng(20)
    expert = GPExpert(point_obs(rng, 10), kernel=functools.partial(Indefinite, above=2.0),
                      hyper=Hyperparameters(1.0, 1.0, 0.1))
    before = expert.nlml()
    assert np.isfinite(before)
    with pytest.raises(GPError, match='cannot factorise'):
        expert.set_hyper(Hyperparameters(3.0, 1.0, 0.1))
    with pytest.raises(GPError, match='cannot factorise'):
        expert.nlml()


def test_the_inverse_factor_is_made_once_per_factor(monkeypatch):
    import imgp_mapping.gp.expert as expert_module

    rng = np.random.default_rng(14)
    expert = GPExpert(large_obs(rng), hyper=Hyperparameters(0.9, 1.1, 0.1))
    xs = rng.uniform(-1.0, 7.0, (expert.n, 2))
    calls = []
    dtrtri = expert_module.lapack.dtrtri

    def counted(*args, **kwargs):
        calls.append(1)
        return dtrtri(*args, **kwargs)

    monkeypatch.setattr(expert_module.lapack, 'dtrtri', counted)
    first = expert.predict(xs)
    second = expert.predict(xs)
    assert len(calls) == 1
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])


def test_a_singular_triangular_inverse_is_a_gp_error(monkeypatch):
    import imgp_mapping.gp.expert as expert_module

    rng = np.random.default_rng(15)
    expert = GPExpert(large_obs(rng), hyper=Hyperparameters(0.9, 1.1, 0.1))
    monkeypatch.setattr(expert_module.lapack, 'dtrtri', lambda c, lower: (c, 3))
    with pytest.raises(GPError, match=r'singular Cholesky factor \(trtri info 3\)'):
        expert.loo()
    with pytest.raises(GPError, match=r'singular Cholesky factor \(trtri info 3\)'):
        expert.predict(rng.uniform(0.0, 5.0, (expert.n, 2)))


def test_predict_obs_of_an_empty_expert_is_the_prior():
    rng = np.random.default_rng(16)
    obs = beam_obs(rng)
    hyper = Hyperparameters(0.8, 1.7, 0.1)
    mean, var = GPExpert(Observations.empty(), hyper=hyper).predict_obs(obs)
    np.testing.assert_array_equal(mean, 0.0)
    # An expert whose data lie a kilometre away predicts the prior as well.
    far = obs.subset(np.arange(4))
    far = Observations(far.start + 1e3, far.end + 1e3, far.y, far.is_segment)
    ref_mean, ref_var = GPExpert(far, hyper=hyper).predict_obs(obs)
    np.testing.assert_allclose(ref_mean, 0.0, atol=1e-12)
    np.testing.assert_allclose(var, ref_var, rtol=1e-12)
    np.testing.assert_allclose(var[~obs.is_segment], 1.7)


def test_append_to_a_factorised_expert_extends_the_factor():
    rng = np.random.default_rng(17)
    obs = beam_obs(rng, scans=4)
    hyper = Hyperparameters(0.7, 1.3, 0.05)
    grown = GPExpert(obs.subset(np.arange(10)), hyper=hyper)
    grown.nlml()
    grown.append(obs.subset(np.arange(10, len(obs))))
    fresh = GPExpert(obs, hyper=hyper)
    np.testing.assert_allclose(grown.chol, fresh.chol, atol=1e-10)
    np.testing.assert_allclose(grown.alpha, fresh.alpha, rtol=1e-8, atol=1e-10)
    # An empty expert that was factorised (an empty factor) factorises on its first data.
    empty = GPExpert(Observations.empty(), hyper=hyper)
    assert empty.jitter == 0.0
    empty.append(obs)
    np.testing.assert_allclose(empty.chol, fresh.chol, atol=1e-10)


def test_append_refactorises_when_the_block_update_fails(monkeypatch):
    import imgp_mapping.gp.expert as expert_module

    rng = np.random.default_rng(18)
    obs = beam_obs(rng, scans=4)
    hyper = Hyperparameters(0.7, 1.3, 0.05)
    grown = GPExpert(obs.subset(np.arange(10)), hyper=hyper)
    grown.nlml()

    def refuse(*args, **kwargs):
        raise LinAlgError('Schur complement refused by the test')

    monkeypatch.setattr(expert_module, 'cholesky', refuse)
    grown.append(obs.subset(np.arange(10, len(obs))))
    fresh = GPExpert(obs, hyper=hyper)
    np.testing.assert_allclose(grown.chol, fresh.chol, atol=1e-10)
    assert grown.nlml() == pytest.approx(fresh.nlml(), rel=1e-10)


def test_append_refuses_another_segment_form():
    rng = np.random.default_rng(19)
    expert = GPExpert(beam_obs(rng, 'integral'))
    with pytest.raises(GPError, match="segment form 'mean' differs from 'integral'"):
        expert.append(beam_obs(rng, 'mean'))
    empty = GPExpert(Observations.empty())
    empty.append(beam_obs(rng, 'mean'))
    assert empty.obs.segment_form == 'mean'


def _edited_twins(rng):
    """Two experts on the same beams, one reusing its covariances, after fits and edits."""
    obs = beam_obs(rng, scans=6, per_scan=8)
    n = len(obs)
    bounds = HyperBounds(length_scale=(0.05, 0.3))
    xs = rng.uniform(0.0, 6.0, (30, 2))
    twins = []
    for reuse in (False, True):
        learning.REUSE_COVARIANCES = reuse
        try:
            e = GPExpert(obs.subset(np.arange(n - 12)), hyper=Hyperparameters(0.3, 1.0, 0.1),
                         bounds=bounds)
            e.fit(max_iter=5)
            e.remove(np.array([0, 7, 8, 20]))          # with a factor: a downdate
            e.append(obs.subset(np.arange(n - 12, n - 6)))
            e.fit(max_iter=5)
            e.edit(np.array([2, 3, e.n - 1]), obs.subset(np.arange(n - 6, n)))  # no factor
            e.fit(max_iter=5)
            twins.append((e, e.predict(xs)))
        finally:
            learning.REUSE_COVARIANCES = True
    return twins


def test_reused_covariances_equal_recomputed_ones_bit_for_bit():
    # The memo is cut where observations left and grown where they joined; every matrix a fit
    # sees, and so the learned hyperparameters, the factor and the prediction, are the same
    # numbers as without it.
    (plain, pred_plain), (reused, pred_reused) = _edited_twins(np.random.default_rng(21))
    assert reused._unit_memo, 'the expert kept no covariances'
    for length_scale, (m, k1, dk1) in reused._unit_memo.items():
        assert m == reused.n
        fresh, d_fresh = unit_covariance(Matern32(length_scale, 1.0), reused.nodes,
                                         eval_gradient=True)
        np.testing.assert_array_equal(k1, fresh)
        np.testing.assert_array_equal(dk1, d_fresh)
    np.testing.assert_array_equal(plain.hyper.to_log(), reused.hyper.to_log())
    np.testing.assert_array_equal(plain.chol, reused.chol)
    np.testing.assert_array_equal(pred_plain, pred_reused)
    assert not plain._unit_memo


def test_new_nodes_clear_the_kept_covariances():
    expert = _on_the_upper_length_bound()
    expert.fit(max_iter=3)
    assert expert._unit_memo
    before = set(expert._unit_memo)
    expert.set_hyper(Hyperparameters(0.1, 1.0, 0.1))  # 10x below the nodes' length-scale
    # the old nodes' covariances are gone; the factor at 0.1 keeps its own, on the new nodes
    assert set(expert._unit_memo) == {0.1} and not before & {0.1}
    np.testing.assert_array_equal(expert._unit_memo[0.1][1],
                                  unit_covariance(Matern32(0.1, 1.0), expert.nodes)[0])
    expert.fit(max_iter=3)
    assert expert._unit_memo
    for length_scale, (_, k1, _) in expert._unit_memo.items():
        np.testing.assert_array_equal(
            k1, unit_covariance(Matern32(length_scale, 1.0), expert.nodes)[0])


def test_kept_cross_covariances_give_the_same_prediction_bit_for_bit():
    # Named points are predicted again after observations left and joined, with new points
    # among them, in another order, on both prediction paths (triangular solves for few
    # points, the inverse factor for many); the numbers equal those computed afresh.
    results = {}
    for reuse in (False, True):
        rng = np.random.default_rng(4)
        obs = beam_obs(rng, scans=40, per_scan=10)
        n = len(obs)
        xs = rng.uniform(0.0, 6.0, (900, 2))
        keys = np.arange(900, dtype=np.int64) * 7 + 3
        learning.REUSE_COVARIANCES = reuse
        try:
            e = GPExpert(obs.subset(np.arange(n - 40)), hyper=Hyperparameters(0.3, 1.0, 0.1))
            outs = [e.predict(xs[:500], keys=keys[:500])]
            e.remove(np.array([0, 5, 9, 100]))
            e.append(obs.subset(np.arange(n - 40, n - 20)))
            outs.append(e.predict(xs[200:260], keys=keys[200:260]))
            e.edit(np.array([1, 2, 3]), obs.subset(np.arange(n - 20, n)))
            perm = rng.permutation(900)
            outs.append(e.predict(xs[perm], keys=keys[perm]))
            e.set_hyper(Hyperparameters(0.35, 1.2, 0.1))  # the same nodes, another kernel
            outs.append(e.predict(xs[::3], keys=keys[::3]))
        finally:
            learning.REUSE_COVARIANCES = True
        results[reuse] = outs
        if reuse:
            assert e._predict_memo is not None and e._predict_memo.u.shape == (e.n, 300)
    for plain, kept in zip(results[False], results[True]):
        np.testing.assert_array_equal(plain[0], kept[0])
        np.testing.assert_array_equal(plain[1], kept[1])


@pytest.mark.parametrize('bound', [1 << 21, 3_000])
def test_kept_cross_covariances_stay_exact_through_a_long_churn(monkeypatch, bound):
    # Thirty rounds of an online expert: observations leave and join, random sets of named
    # points are asked for (points left idle are forgotten and their slots taken by new
    # ones; the buffer grows, and with a small bound it starts again or is compacted), and
    # every answer equals the prediction computed afresh, bit for bit.
    from imgp_mapping.gp import expert as expert_module

    monkeypatch.setattr(expert_module, '_PREDICT_MEMO_ENTRIES', bound)
    rng = np.random.default_rng(11)
    pool = beam_obs(rng, scans=60, per_scan=8)
    xs = rng.uniform(0.0, 6.0, (600, 2))
    keys = np.arange(600, dtype=np.int64) * 3 + 1
    e = GPExpert(pool.subset(np.arange(40)), hyper=Hyperparameters(0.3, 1.0, 0.1))
    joined, slots_seen = 40, set()
    for _ in range(30):
        if e.n > 30:
            e.remove(np.sort(rng.choice(e.n, size=int(rng.integers(1, 6)), replace=False)))
        add = int(rng.integers(0, 12))
        if add and joined + add <= len(pool):
            e.append(pool.subset(np.arange(joined, joined + add)))
            joined += add
        ask = rng.choice(600, size=int(rng.integers(1, 120)), replace=False)
        mean, var = e.predict(xs[ask], keys=keys[ask])
        memo = e._predict_memo
        if memo is not None:
            slots_seen.add(memo.slot_key.shape[0])
        plain_mean, plain_var = e.predict(xs[ask])
        np.testing.assert_array_equal(mean, plain_mean)
        np.testing.assert_array_equal(var, plain_var)
    assert len(slots_seen) > 1  # the buffer grew (or started again) along the way
    # forgotten points' slots are taken again: the buffer stays near what three calls ask
    assert max(slots_seen) <= 3 * 120 * 5 // 4


def test_an_expert_that_grows_after_its_points_were_forgotten_keeps_little_room(monkeypatch):
    from imgp_mapping.gp import expert as expert_module

    monkeypatch.setattr(expert_module, '_PREDICT_MEMO_ENTRIES', 3_000)
    rng = np.random.default_rng(12)
    pool = beam_obs(rng, scans=20, per_scan=5)
    xs = rng.uniform(0.0, 6.0, (80, 2))
    keys = np.arange(80, dtype=np.int64)
    e = GPExpert(pool.subset(np.arange(40)), hyper=Hyperparameters(0.3, 1.0, 0.1))
    e.predict(xs[:70], keys=keys[:70])  # 40 x 70 entries, within the bound
    for _ in range(3):  # the 70 go idle and are forgotten; their slots stay
        e.predict(xs[70:75], keys=keys[70:75])
    assert e._predict_memo.slot_key.shape[0] >= 70
    e.append(pool.subset(np.arange(40, 100)))  # 100 rows of 70 slots would pass twice the bound
    mean, var = e.predict(xs[70:], keys=keys[70:])
    memo = e._predict_memo
    assert memo.slot_key.shape[0] < 20 and memo.entries <= 3_000
    np.testing.assert_array_equal(mean, e.predict(xs[70:])[0])
    np.testing.assert_array_equal(var, e.predict(xs[70:])[1])


def test_points_predicted_with_the_same_factor_are_answered_without_solving_again():
    rng = np.random.default_rng(5)
    e = GPExpert(beam_obs(rng, scans=30, per_scan=10), hyper=Hyperparameters(0.3, 1.0, 0.1))
    xs = rng.uniform(0.0, 6.0, (400, 2))
    keys = np.arange(400, dtype=np.int64)
    solved = []
    block = e._predict_block

    def counting(x, *args):
        solved.append(x.shape[0])
        return block(x, *args)

    e._predict_block = counting
    e.predict(xs[:300], keys=keys[:300])
    mean, var = e.predict(xs[100:], keys=keys[100:])
    assert solved == [300, 100]  # the 200 points already predicted with this factor
    plain = e.predict(xs[100:])
    np.testing.assert_allclose(mean, plain[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(var, plain[1], rtol=0, atol=1e-12)
    e.append(beam_obs(rng, scans=1, per_scan=10))  # a new factor: every point again
    mean, var = e.predict(xs[100:], keys=keys[100:])
    assert solved[-1] == 300
    plain = e.predict(xs[100:])
    np.testing.assert_allclose(mean, plain[0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(var, plain[1], rtol=0, atol=1e-12)


def test_an_expert_not_asked_drops_its_kept_cross_covariances():
    rng = np.random.default_rng(6)
    e = GPExpert(beam_obs(rng, scans=4), hyper=Hyperparameters(0.3, 1.0, 0.1))
    e.predict(rng.uniform(0.0, 6.0, (10, 2)), keys=np.arange(10, dtype=np.int64))
    for _ in range(2):
        e.idle_prediction(limit=3)
    assert e._predict_memo is not None
    e.idle_prediction(limit=3)
    assert e._predict_memo is None


def _fan(rng):
    """Return 12 beams' origins and ends: three scans of four, 1-3 m long."""
    origins = np.repeat(rng.uniform(0.0, 4.0, (3, 2)), 4, axis=0)
    angle = rng.uniform(0.0, 2.0 * np.pi, 12)
    return origins, origins + rng.uniform(1.0, 3.0, 12)[:, None] * np.column_stack(
        [np.cos(angle), np.sin(angle)])


@pytest.mark.parametrize('form', ['integral', 'mean'])
def test_a_hit_of_weight_w_is_w_identical_hits(form):
    # Observations.scale: a hit scaled by sqrt(w) (label and node weight) is the same GP as
    # the hit repeated w times (its noise sn2 / w), for the map and for the squashing's LOO
    # moments of every other observation; no scale is the unscaled model bit for bit.
    from imgp_mapping.gp.plsc import loo_class_moments
    rng = np.random.default_rng(4)
    origins, ends = _fan(rng)
    plain = beams_to_observations(Beams(origins, ends, np.ones(12, dtype=bool)),
                                  segment_form=form)
    w = np.ones(len(plain))
    w[[2, 7]] = [4.0, 3.0]
    c = np.sqrt(w)
    scaled = Observations(plain.start, plain.end, plain.y * c, plain.is_segment, form, c)
    repeat = np.repeat(np.arange(12), w[:12].astype(int))  # hits come first, in beam order
    copies = Observations.concat([plain.subset(repeat),
                                  plain.subset(np.arange(12, len(plain)))])
    hyper = Hyperparameters(0.6, 1.0, 0.2)
    a, b = GPExpert(scaled, hyper=hyper), GPExpert(copies, hyper=hyper)
    test = rng.uniform(-1.0, 6.0, (50, 2))
    np.testing.assert_allclose(a.predict(test), b.predict(test), rtol=1e-9, atol=1e-12)
    mu_a, var_a, cls_a = loo_class_moments(a)
    mu_b, var_b, cls_b = loo_class_moments(b)
    # the other hits and every segment keep their moments (the copies' rows are the
    # repeated hits' with one copy left out, not the same number)
    keep_a = np.flatnonzero(~np.isin(np.arange(len(scaled)), [2, 7]))
    single = np.flatnonzero(np.repeat(w[:12], w[:12].astype(int)) == 1.0)
    keep_b = np.concatenate([single, np.arange(repeat.size, len(copies))])
    assert keep_a.size == keep_b.size == len(scaled) - 2
    np.testing.assert_allclose(mu_a[keep_a], mu_b[keep_b], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(var_a[keep_a], var_b[keep_b], rtol=1e-8, atol=1e-10)
    assert np.array_equal(cls_a, np.where(scaled.y > 0, 1.0, -1.0))
    # what the expert keeps and edits carries the scales
    half = scaled.subset(np.arange(6))
    again = Observations.concat([half, scaled.subset(np.arange(6, len(scaled)))])
    assert np.array_equal(again.scales, scaled.scales)
    grown = GPExpert(half, hyper=hyper)
    grown.append(scaled.subset(np.arange(6, len(scaled))))
    np.testing.assert_allclose(grown.predict(test), a.predict(test), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize('end_piece', [0.0, 0.5])
def test_a_weighted_hit_keeps_its_beam_and_a_point_of_its_own_carries_the_rest(end_piece):
    from imgp_mapping.models.imgp.units import beam_units
    origins, ends = _fan(np.random.default_rng(5))
    hit = np.ones(12, dtype=bool)
    hit[5] = False
    beams = Beams(origins, ends, hit)
    plain = beams_to_observations(beams, end_piece_length=end_piece)
    w = np.ones(11)
    w[[2, 7]] = [4.0, 2.5]
    obs = beams_to_observations(beams, end_piece_length=end_piece, hit_weight=w)
    # the beams' own observations unchanged, two more points, the segments after them
    assert obs.n_points == plain.n_points + 2 and obs.n_segments == plain.n_segments
    np.testing.assert_array_equal(obs.start[:11], plain.start[:11])
    np.testing.assert_array_equal(obs.y[:11], plain.y[:11])
    np.testing.assert_array_equal(obs.start[13:], plain.start[11:])
    np.testing.assert_allclose(obs.start[11:13], plain.start[[2, 7]], atol=2e-6)
    np.testing.assert_allclose(obs.scales[11:13], np.sqrt([3.0, 1.5]))
    np.testing.assert_allclose(obs.y[11:13], np.sqrt([3.0, 1.5]))
    assert np.all(obs.scales[:11] == 1.0) and np.all(obs.scales[13:] == 1.0)
    # each beam's unit is the one it had; the second points are units of their own
    units = {tuple(u.tolist()) for u in beam_units(obs)}
    shift = np.where(np.arange(len(plain)) < 11, 0, 2)
    assert units == {tuple((u + shift[u]).tolist()) for u in beam_units(plain)} | {(11,), (12,)}
    with pytest.raises(ObservationError, match='hit_weight'):
        beams_to_observations(beams, hit_weight=np.r_[w[:10], 0.0])
