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

"""The toy example of Fig. 2: data as Section 4.1 describes, fits, report and figures."""

from imgp_mapping.experiments.toy import (fit_toy, REGIONS, run_toy, toy_config, toy_data,
                                          toy_function)
import numpy as np
import pytest
from sklearn import gaussian_process
from sklearn.gaussian_process import kernels


def test_toy_function_matches_the_paper():
    x = np.array([0.125, 1.5, 2.0625])
    ref = [0.1 * np.sin(4 * np.pi * 0.125), 40 * 1.5 ** 4 - 141 * 1.5 ** 3 + 131 * 1.5 ** 2 - 30,
           2 * np.sin(8 * np.pi * 2.0625 - 16) + 7]
    np.testing.assert_allclose(toy_function(x), ref)


def test_toy_data_has_50_points_per_region_and_the_stated_noise():
    x, y = toy_data(np.random.default_rng(0))
    assert x.shape == y.shape == (150,)
    for lo, hi in REGIONS:
        assert np.count_nonzero((x >= lo) & (x < hi)) == 50
    # Noise variances 1, 1.5, 1 pooled over many draws.
    res = {0: [], 1: [], 2: []}
    rng = np.random.default_rng(1)
    for _ in range(40):
        x, y = toy_data(rng)
        r = y - toy_function(x)
        for j, (lo, hi) in enumerate(REGIONS):
            res[j].append(r[(x >= lo) & (x < hi)])
    var = [np.var(np.concatenate(res[j])) for j in range(3)]
    np.testing.assert_allclose(var, [1.0, 1.5, 1.0], rtol=0.1)


def test_run_toy_reports_and_draws(tmp_path):
    cfg = toy_config(max_iterations=12, burn_in=4)
    assert cfg.alpha == 1.0 and toy_config(phi=0.01).phi == 0.01
    report = run_toy(rng=np.random.default_rng(0), out=tmp_path, config=cfg)
    assert set(report) >= {'rmse_gp', 'rmse_imgp', 'experts'}
    assert report['experts'] >= 2
    assert report['iterations'] == 12
    # Both fit the truth far better than its spread (std about 6) and the noise.
    assert report['rmse_gp'] < 1.2 and report['rmse_imgp'] < 1.2
    for name in ('fig2a_toy_data.png', 'fig2b_toy_gp.png', 'fig2c_toy_imgp.png'):
        assert (tmp_path / name).stat().st_size > 1000


def test_toy_honours_the_prediction_mode():
    cfg = toy_config(max_iterations=3, burn_in=1, prediction='mixture')
    report = run_toy(rng=np.random.default_rng(1), config=cfg)
    assert report['iterations'] == 3 and len(report['rmse_imgp_regions']) == 3
    assert report['rmse_imgp'] < 1.5


def test_theta_readings_configure_the_gp_and_the_experts():
    learned, paper = toy_config(), toy_config(theta='paper', phi=0.01)
    assert learned.learn_signal_var and learned.hyper.signal_var == 100.0
    assert not paper.learn_signal_var and paper.hyper.signal_var == 1.0 and paper.phi == 0.01
    # Explicit changes override the reading.
    assert toy_config(theta='paper', learn_signal_var=True).learn_signal_var
    with pytest.raises(ValueError, match='nope'):
        toy_config(theta='nope')


def test_the_papers_theta_misfits_the_third_region_for_every_gp():
    # sf2 = 1 and a zero mean cannot carry the third region's offset of 7: the single GP
    # misfits it (Fig. 2b), but so do GPs trained on the true regions alone.
    short = {'max_iterations': 2, 'burn_in': 0}
    learned = run_toy(rng=np.random.default_rng(0), config=toy_config(**short))
    paper = run_toy(rng=np.random.default_rng(0), config=toy_config(theta='paper', **short))
    assert paper['gp_signal_var'] == 1.0 and not paper['learn_signal_var']
    assert learned['gp_signal_var'] > 5.0
    assert paper['rmse_gp_regions'][2] > 1.5 * learned['rmse_gp_regions'][2]
    assert paper['rmse_true_regions'][2] > 1.2 > learned['rmse_true_regions'][2]
    # With sf2 learned, one GP per true region wins the first region, where the single GP's
    # short length-scale costs it.
    assert learned['rmse_true_regions'][0] < 0.2 < learned['rmse_gp_regions'][0]


@pytest.mark.parametrize('theta', ['learned', 'paper'])
def test_the_single_gp_fits_the_regions_as_scikit_learn_does(theta):
    # The toy's verdict on the single GP (it fits the third region once sf2 is learned, and
    # misfits it with sf2 = 1) rests on our GP's learning; an independent GP must agree.
    cfg = toy_config(theta=theta)
    b = cfg.bounds
    for seed in (0, 1):
        result = fit_toy(np.random.default_rng(seed), config=toy_config(
            theta=theta, max_iterations=1, burn_in=0))
        x, y, grid = result.x, result.y, result.grid
        signal = (kernels.ConstantKernel(cfg.hyper.signal_var, b.signal_var)
                  if theta == 'learned' else kernels.ConstantKernel(1.0, 'fixed'))
        kernel = (signal * kernels.Matern(cfg.hyper.length_scale, b.length_scale, nu=1.5)
                  + kernels.WhiteKernel(cfg.hyper.noise_var, b.noise_var))
        ref = gaussian_process.GaussianProcessRegressor(
            kernel, n_restarts_optimizer=3, random_state=0).fit(x[:, None], y)
        # Pointwise, not per-region RMSE: the two optimisers' optima differ by < 4e-4 on a
        # function that spans 19 (measured), and a misfit region would move it by far more.
        np.testing.assert_allclose(result.gp_mean, ref.predict(grid[:, None]), rtol=0,
                                   atol=2e-3)
        assert result.gp_hyper.length_scale == pytest.approx(
            ref.kernel_.k1.k2.length_scale, rel=0.05)
