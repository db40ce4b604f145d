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
"""Integral covariances of every kernel: brute force, finite differences, tiles, scipy."""

from gp_reference import brute_covariance, KERNEL_IDS, KERNELS, profile, scan_obs
from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.covariances import (cross_covariance, expand_observations,
                                         node_cross_covariance, node_distance_blocks, NodeSet,
                                         observation_covariance, self_covariance,
                                         unit_covariance, unit_covariance_rows)
from imgp_mapping.gp.kernels import Matern32
import numpy as np
import pytest
from scipy import integrate

KERNEL = pytest.mark.parametrize('kern', KERNELS, ids=KERNEL_IDS)


@KERNEL
@pytest.mark.parametrize('form', ['integral', 'mean'])
def test_observation_covariance_equals_brute_force_and_is_psd(form, kern):
    rng = np.random.default_rng(2)
    obs = scan_obs(rng, form, scans=2, per_scan=4)
    ns = expand_observations(obs, length_scale=0.8)
    k = observation_covariance(kern, ns)
    np.testing.assert_allclose(k, brute_covariance(kern, ns), rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(k, k.T)
    assert np.linalg.eigvalsh(k).min() > -1e-9 * np.abs(k).max()
    np.testing.assert_allclose(self_covariance(kern, ns), np.diag(k), rtol=1e-10)


@KERNEL
def test_integral_form_is_the_mean_form_scaled_by_lengths(kern):
    rng = np.random.default_rng(3)
    integral = scan_obs(rng, 'integral')
    mean_obs = Observations(integral.start, integral.end, np.sign(integral.y),
                            integral.is_segment, 'mean')
    k_int = observation_covariance(kern, expand_observations(integral, length_scale=1.1))
    k_mean = observation_covariance(kern, expand_observations(mean_obs, length_scale=1.1))
    scale = np.where(integral.is_segment, integral.lengths, 1.0)
    np.testing.assert_allclose(k_int, scale[:, None] * k_mean * scale[None, :], rtol=1e-12)


@KERNEL
def test_gradient_and_distance_reuse(kern):
    rng = np.random.default_rng(4)
    obs = scan_obs(rng, scans=4, per_scan=8)
    ns = expand_observations(obs, length_scale=0.5)
    dist = node_distance_blocks(ns)
    k, dk = observation_covariance(kern, ns, eval_gradient=True)
    k2, dk2 = observation_covariance(kern, ns, distances=dist, eval_gradient=True)
    np.testing.assert_array_equal(k, k2)
    np.testing.assert_array_equal(dk, dk2)
    np.testing.assert_allclose(k, observation_covariance(kern, ns), rtol=1e-14)
    h = 1e-6
    for p in range(2):
        up = observation_covariance(kern.clone_with_theta(kern.theta + h * np.eye(2)[p]), ns)
        down = observation_covariance(kern.clone_with_theta(kern.theta - h * np.eye(2)[p]), ns)
        np.testing.assert_allclose(dk[..., p], (up - down) / (2 * h), rtol=1e-6, atol=1e-7)


@KERNEL
def test_cross_covariances_are_blocks_of_the_joint_covariance(kern):
    rng = np.random.default_rng(5)
    obs = scan_obs(rng)
    ns = expand_observations(obs, length_scale=0.9)
    k = observation_covariance(kern, ns)
    a, b = ns.subset(np.arange(7)), ns.subset(np.arange(7, len(ns)))
    np.testing.assert_allclose(node_cross_covariance(kern, a, b), k[:7, 7:], rtol=1e-11,
                               atol=1e-13)
    np.testing.assert_allclose(observation_covariance(kern, NodeSet.concat(a, b)), k,
                               rtol=1e-12)
    pts = obs.subset(np.flatnonzero(~obs.is_segment))
    np.testing.assert_allclose(cross_covariance(kern, pts.start, ns),
                               k[np.flatnonzero(~obs.is_segment)], rtol=1e-11, atol=1e-13)
    assert cross_covariance(kern, np.zeros((0, 2)), ns).shape == (0, len(ns))


@KERNEL
def test_tiled_covariances_equal_the_untiled_sums(monkeypatch, kern):
    import imgp_mapping.gp.covariances as covariances

    rng = np.random.default_rng(11)
    obs = scan_obs(rng, scans=6, per_scan=10)
    ns = expand_observations(obs, length_scale=0.3)
    # one tile (large limits) against many small tiles, and a brute-force W^T K W
    k, dk = observation_covariance(kern, ns, eval_gradient=True)
    monkeypatch.setattr(covariances, '_TILE_GROUP', 1)
    monkeypatch.setattr(covariances, '_BLOCK_ROWS', 16)
    k_small, dk_small = observation_covariance(kern, ns, eval_gradient=True)
    np.testing.assert_allclose(k_small, k, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(dk_small, dk, rtol=1e-12, atol=1e-14)
    w = ns.weight_matrix().toarray()
    brute = w @ kern(ns.nodes) @ w.T
    np.testing.assert_allclose(k, brute, rtol=1e-11, atol=1e-13)
    assert np.array_equal(k, k.T) and np.array_equal(dk[..., 0], dk[..., 0].T)
    xs = rng.uniform(-2.0, 8.0, (300, 2))
    full = cross_covariance(kern, xs, ns)
    monkeypatch.setattr(covariances, '_BLOCK_ENTRIES', 1)
    monkeypatch.setattr(covariances, '_CROSS_TILE_NODES', 20)
    monkeypatch.setattr(covariances, '_CROSS_TILE_POINTS', 7)
    np.testing.assert_allclose(cross_covariance(kern, xs, ns), full, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(full, kern(xs, ns.nodes) @ w.T, rtol=1e-11, atol=1e-13)


@KERNEL
def test_integral_kernel_matches_scipy(kern):
    # Two crossing segments and a point, in the integral form (weights L w_j).
    s = np.array([[0.0, 0.0], [1.0, -1.0], [0.4, 0.9]])
    e = np.array([[3.0, 0.5], [0.2, 2.5], [0.4, 0.9]])
    obs = Observations(s, e, np.array([-1.0, -1.0, 1.0]), np.array([True, True, False]))
    lengths = obs.lengths
    k = observation_covariance(kern, expand_observations(obs, length_scale=kern.length_scale))

    def line(i, u):
        return s[i] + u * (e[i] - s[i])

    ref_ab = lengths[0] * lengths[1] * integrate.dblquad(
        lambda v, u: profile(kern, np.linalg.norm(line(0, u) - line(1, v))), 0.0, 1.0, 0.0,
        1.0, epsabs=1e-12, epsrel=1e-10)[0]
    ref_ax = lengths[0] * integrate.quad(
        lambda u: profile(kern, np.linalg.norm(line(0, u) - s[2])), 0.0, 1.0,
        epsabs=1e-13, epsrel=1e-11)[0]
    assert k[0, 1] == pytest.approx(ref_ab, rel=1e-3)
    assert k[0, 2] == pytest.approx(ref_ax, rel=1e-3)
    assert k[2, 2] == pytest.approx(kern.signal_var, rel=1e-14)


@pytest.mark.parametrize('first', [1, 17, 59])
def test_rows_of_later_observations_equal_the_full_covariance_bit_for_bit(first):
    rng = np.random.default_rng(first)
    counts = rng.integers(1, 40, 60).astype(np.intp)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
    total = int(counts.sum())
    ns = NodeSet(rng.uniform(0.0, 8.0, (total, 2)), rng.uniform(0.1, 1.0, total), starts,
                 counts)
    kern = Matern32(0.3, 1.0)
    full, d_full = unit_covariance(kern, ns, eval_gradient=True)
    rows, d_rows = unit_covariance_rows(kern, ns, first, eval_gradient=True)
    np.testing.assert_array_equal(rows, full[first:, :first])
    np.testing.assert_array_equal(d_rows, d_full[first:, :first])
    assert unit_covariance_rows(kern, ns, first)[1] is None
    assert unit_covariance_rows(kern, ns, 60)[0].shape == (0, 60)


@pytest.mark.parametrize('tiles', ['one', 'many'])
def test_float32_cross_covariances_agree_with_float64_far_from_the_origin(monkeypatch, tiles):
    import imgp_mapping.gp.covariances as covariances

    rng = np.random.default_rng(12)
    # a scan 2 km from the origin: float32 coordinates there would be off by 0.1 mm, so the
    # distances are taken from the points' centre
    obs = scan_obs(rng, scans=6, per_scan=10)
    obs = Observations(obs.start + 2000.0, obs.end + 2000.0, obs.y, obs.is_segment,
                       obs.segment_form)
    ns = expand_observations(obs, length_scale=0.3)
    xs = rng.uniform(-2.0, 8.0, (300, 2)) + 2000.0
    if tiles == 'many':
        monkeypatch.setattr(covariances, '_CROSS_TILE_NODES', 20)
        monkeypatch.setattr(covariances, '_CROSS_TILE_POINTS', 7)
    monkeypatch.setattr(covariances, '_FLOAT32_MIN_ENTRIES', 1)
    exact = cross_covariance(Matern32(0.3, 1.7), xs, ns)
    single = cross_covariance(Matern32(0.3, 1.7, 'float32'), xs, ns)
    assert single.dtype == np.float64 and single.shape == exact.shape
    scale = np.abs(exact).max()
    assert 0 < np.abs(single - exact).max() < 1e-5 * scale  # rounded, and close
    # below the size where float32 pays, the double-precision path is taken
    monkeypatch.setattr(covariances, '_FLOAT32_MIN_ENTRIES', 10 ** 9)
    assert np.array_equal(cross_covariance(Matern32(0.3, 1.7, 'float32'), xs, ns), exact)
