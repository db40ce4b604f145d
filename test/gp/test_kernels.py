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


"""Matern-3/2 point and integral kernels: scikit-learn, finite differences, invariants."""

from imgp_mapping.geometry.observations import Beams, beams_to_observations, Observations
from imgp_mapping.gp.kernels import (cross_covariance, expand_observations, Matern32,
                                     node_cross_covariance, node_distance_blocks, NodeSet,
                                     observation_covariance, self_covariance)
import numpy as np
import pytest
from sklearn.gaussian_process.kernels import ConstantKernel, Matern


def scan_obs(rng, form='integral', scans=3, per_scan=6):
    origins = np.repeat(rng.uniform(0.0, 6.0, (scans, 2)), per_scan, axis=0)
    angle = rng.uniform(0.0, 2.0 * np.pi, scans * per_scan)
    reach = rng.uniform(0.3, 6.0, scans * per_scan)
    hit = rng.random(scans * per_scan) < 0.6
    ends = origins + reach[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    return beams_to_observations(Beams(origins, ends, hit), segment_form=form)


def brute_covariance(kernel, ns):
    """Naive double loop over observations and their nodes (the reference)."""
    n = len(ns)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            for a in range(ns.starts[i], ns.starts[i] + ns.counts[i]):
                for b in range(ns.starts[j], ns.starts[j] + ns.counts[j]):
                    r = np.linalg.norm(ns.nodes[a] - ns.nodes[b])
                    out[i, j] += ns.weights[a] * ns.weights[b] * kernel.from_distance(r)
    return out


def test_point_kernel_equals_sklearn():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 4, (15, 2)), rng.uniform(0, 4, (9, 2))
    ours = Matern32(0.7, 2.3)
    ref = ConstantKernel(2.3) * Matern(0.7, nu=1.5)
    np.testing.assert_allclose(ours(x, y), ref(x, y), rtol=1e-12, atol=1e-14)
    k, dk = ours(x, eval_gradient=True)
    k_ref, dk_ref = ref(x, eval_gradient=True)
    np.testing.assert_allclose(k, k_ref, rtol=1e-12)
    # sklearn orders the gradient (log constant, log length-scale).
    np.testing.assert_allclose(dk[..., 0], dk_ref[..., 1], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dk[..., 1], dk_ref[..., 0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours(x), ours(x, x))
    np.testing.assert_allclose(ours.diag(x), np.diag(ours(x)))


def test_point_kernel_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 3, (10, 2))
    kern = Matern32(1.3, 0.8)
    _, dk = kern(x, eval_gradient=True)
    h = 1e-6
    for p in range(2):
        step = np.exp(h * np.eye(2)[p])
        up = Matern32(kern.length_scale * step[0], kern.signal_var * step[1])(x)
        down = Matern32(kern.length_scale / step[0], kern.signal_var / step[1])(x)
        np.testing.assert_allclose(dk[..., p], (up - down) / (2 * h), atol=1e-8)


@pytest.mark.parametrize('form', ['integral', 'mean'])
def test_observation_covariance_equals_brute_force_and_is_psd(form):
    rng = np.random.default_rng(2)
    obs = scan_obs(rng, form, scans=2, per_scan=4)
    ns = expand_observations(obs, length_scale=0.8)
    kern = Matern32(0.8, 1.4)
    k = observation_covariance(kern, ns)
    np.testing.assert_allclose(k, brute_covariance(kern, ns), rtol=1e-10, atol=1e-12)
    np.testing.assert_array_equal(k, k.T)
    assert np.linalg.eigvalsh(k).min() > -1e-9 * np.abs(k).max()
    np.testing.assert_allclose(self_covariance(kern, ns), np.diag(k), rtol=1e-10)


def test_integral_form_is_the_mean_form_scaled_by_lengths():
    rng = np.random.default_rng(3)
    integral = scan_obs(rng, 'integral')
    mean_obs = Observations(integral.start, integral.end, np.sign(integral.y),
                            integral.is_segment, 'mean')
    kern = Matern32(1.1, 1.0)
    k_int = observation_covariance(kern, expand_observations(integral, length_scale=1.1))
    k_mean = observation_covariance(kern, expand_observations(mean_obs, length_scale=1.1))
    scale = np.where(integral.is_segment, integral.lengths, 1.0)
    np.testing.assert_allclose(k_int, scale[:, None] * k_mean * scale[None, :], rtol=1e-12)


def test_gradient_and_distance_reuse():
    rng = np.random.default_rng(4)
    obs = scan_obs(rng, scans=4, per_scan=8)
    ns = expand_observations(obs, length_scale=0.5)
    kern = Matern32(0.6, 1.7)
    dist = node_distance_blocks(ns)
    k, dk = observation_covariance(kern, ns, eval_gradient=True)
    k2, dk2 = observation_covariance(kern, ns, distances=dist, eval_gradient=True)
    np.testing.assert_array_equal(k, k2)
    np.testing.assert_array_equal(dk, dk2)
    np.testing.assert_allclose(k, observation_covariance(kern, ns), rtol=1e-14)
    h = 1e-6
    for p in range(2):
        f = np.exp(h * np.eye(2)[p])
        up = observation_covariance(Matern32(0.6 * f[0], 1.7 * f[1]), ns)
        down = observation_covariance(Matern32(0.6 / f[0], 1.7 / f[1]), ns)
        np.testing.assert_allclose(dk[..., p], (up - down) / (2 * h), rtol=1e-6, atol=1e-7)


def test_cross_covariances_are_blocks_of_the_joint_covariance():
    rng = np.random.default_rng(5)
    obs = scan_obs(rng)
    kern = Matern32(0.9, 1.2)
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


def test_tiled_covariances_equal_the_untiled_sums(monkeypatch):
    import imgp_mapping.gp.kernels as kernels

    rng = np.random.default_rng(11)
    obs = scan_obs(rng, scans=6, per_scan=10)
    ns = expand_observations(obs, length_scale=0.3)
    kern = Matern32(0.4, 1.3)
    # one tile (large limits) against many small tiles, and a brute-force W^T K W
    k, dk = observation_covariance(kern, ns, eval_gradient=True)
    monkeypatch.setattr(kernels, '_TILE_GROUP', 1)
    monkeypatch.setattr(kernels, '_BLOCK_ROWS', 16)
    k_small, dk_small = observation_covariance(kern, ns, eval_gradient=True)
    np.testing.assert_allclose(k_small, k, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(dk_small, dk, rtol=1e-12, atol=1e-14)
    w = ns.weight_matrix().toarray()
    brute = w @ kern(ns.nodes) @ w.T
    np.testing.assert_allclose(k, brute, rtol=1e-11, atol=1e-13)
    assert np.array_equal(k, k.T) and np.array_equal(dk[..., 0], dk[..., 0].T)
    xs = rng.uniform(-2.0, 8.0, (300, 2))
    full = cross_covariance(kern, xs, ns)
    monkeypatch.setattr(kernels, '_BLOCK_ENTRIES', 1)
    monkeypatch.setattr(kernels, '_CROSS_TILE_NODES', 20)
    monkeypatch.setattr(kernels, '_CROSS_TILE_POINTS', 7)
    np.testing.assert_allclose(cross_covariance(kern, xs, ns), full, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(full, kern(xs, ns.nodes) @ w.T, rtol=1e-11, atol=1e-13)
