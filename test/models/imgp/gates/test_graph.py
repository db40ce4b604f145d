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

"""The Dirichlet-process gate against a brute-force Eq. 15 over all pairs."""

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.models.imgp.gates.graph import (DirichletGate, GateConfig, GateError,
                                                  location_nodes, sample_rows)
import numpy as np
import pytest
from scipy import sparse


def random_obs(rng, n_points=30, n_segments=20, size=6.0):
    pts = rng.uniform(0, size, (n_points, 2))
    s0 = rng.uniform(0, size, (n_segments, 2))
    ang = rng.uniform(0, 2 * np.pi, n_segments)
    length = rng.uniform(0.2, 4.0, n_segments)
    s1 = s0 + length[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
    return Observations(np.concatenate([pts, s0]), np.concatenate([pts, s1]),
                        np.concatenate([np.ones(n_points), -length]),
                        np.concatenate([np.zeros(n_points, bool), np.ones(n_segments, bool)]))


def brute_kernel(obs_a, obs_b, cfg, fine=64):
    """K_phi averaged over a fine midpoint discretisation of every segment, all pairs."""

    def disc(obs):
        u = (np.arange(fine) + 0.5) / fine
        return obs.start[:, None, :] + u[None, :, None] * (obs.end - obs.start)[:, None, :]

    a, b = disc(obs_a), disc(obs_b)
    d2 = ((a[:, None, :, None, :] - b[None, :, None, :, :]) ** 2).sum(-1)
    return np.exp(-0.5 * d2 / cfg.phi ** 2).mean(axis=(2, 3))


def test_location_nodes_sum_to_one_and_lie_on_segments():
    obs = random_obs(np.random.default_rng(0))
    nodes, owner, w = location_nodes(obs, spacing=0.5)
    np.testing.assert_allclose(np.bincount(owner, weights=w), 1.0)
    seg = obs.is_segment[owner]
    d = obs.end[owner] - obs.start[owner]
    t = ((nodes - obs.start[owner]) * d).sum(1) / np.maximum((d * d).sum(1), 1e-12)
    assert np.all((t[seg] > 0) & (t[seg] < 1))
    np.testing.assert_allclose(nodes[~seg], obs.start[owner[~seg]])
    assert np.all(np.bincount(owner)[obs.is_segment] >= np.ceil(obs.lengths[obs.is_segment] / 0.5))


def test_weights_match_brute_force_within_cutoff():
    rng = np.random.default_rng(1)
    obs = random_obs(rng)
    cfg = GateConfig(phi=1.0, cutoff=5.0, node_spacing=0.25)
    gate = DirichletGate(cfg)
    gate.add(obs)
    ref = brute_kernel(obs, obs, cfg)
    np.fill_diagonal(ref, 0.0)
    np.testing.assert_allclose(gate.weights.toarray(), ref, atol=3e-3)
    np.testing.assert_allclose(gate.weights.toarray(), gate.weights.toarray().T, atol=1e-12)


def test_incremental_add_equals_batch():
    rng = np.random.default_rng(2)
    obs = random_obs(rng, 40, 30, size=10.0)
    cfg = GateConfig(phi=0.7, cutoff=3.0)
    batch = DirichletGate(cfg)
    batch.add(obs)
    inc = DirichletGate(cfg)
    inc.add(obs.subset(np.arange(0, 25)))
    inc.add(obs.subset(np.arange(25, 50)))
    inc.add(obs.subset(np.arange(50, 70)))
    # The nodes come in a different order, the weights are the same.
    np.testing.assert_allclose(inc.weights.toarray(), batch.weights.toarray(), atol=1e-12)


def test_prior_is_eq16():
    rng = np.random.default_rng(3)
    obs = random_obs(rng, 25, 15, size=4.0)
    cfg = GateConfig(alpha=2.0, phi=1.5, cutoff=6.0, location='midpoint')
    gate = DirichletGate(cfg)
    gate.add(obs)
    labels = rng.integers(0, 4, len(obs))
    x = obs.midpoints
    n = len(obs)
    for i in (0, 7, 30):
        k = np.exp(-0.5 * ((x - x[i]) ** 2).sum(1) / cfg.phi ** 2)
        k[i] = 0.0
        occ = np.array([(n - 1) * k[labels == e].sum() / k.sum() for e in range(4)])
        experts, prob, p_new = gate.prior(i, labels)
        full = np.zeros(4)
        full[experts] = prob
        np.testing.assert_allclose(full, occ / (n - 1 + cfg.alpha), rtol=1e-9, atol=1e-12)
        assert p_new == pytest.approx(cfg.alpha / (n - 1 + cfg.alpha))
        assert full.sum() + p_new == pytest.approx(1.0)


def test_isolated_observation_falls_back_to_nearest_neighbours():
    x = np.array([[0.0, 0.0], [0.05, 0.0], [10.0, 0.0], [10.0, 0.2]])
    obs = Observations(x, x.copy(), np.ones(4), np.zeros(4, bool))
    cfg = GateConfig(phi=0.1, cutoff=3.0)
    gate = DirichletGate(cfg)
    gate.add(obs)
    labels = np.array([0, 0, 1, 2])
    experts, prob, _ = gate.prior(2, labels)
    # Observation 2's only neighbour within any sane radius is 3, 0.2 m = 2 phi away; 0 and
    # 1 are 100 phi away: the limit of Eq. 15 puts all weight on 3.
    assert list(experts) == [2]
    far = np.array([[5.0, 0.0]])
    w = gate.point_weights(far)
    assert w.shape == (1, 4) and w.nnz >= 1 and np.all(w.data > 0)
    # The limit is the ratio of kernels rescaled by the nearest: exact relative weights.
    dense = w.toarray().ravel()
    d2 = ((x - far) ** 2).sum(1)
    ref = np.exp(-0.5 * (d2 - d2.min()) / cfg.phi ** 2)
    np.testing.assert_allclose(dense / dense.sum(), ref / ref.sum(), atol=1e-12)


def test_point_weights_and_test_probabilities_match_brute_force():
    rng = np.random.default_rng(4)
    obs = random_obs(rng)
    cfg = GateConfig(phi=1.0, cutoff=5.0, node_spacing=0.25)
    gate = DirichletGate(cfg)
    gate.add(obs)
    pts = rng.uniform(0, 6, (40, 2))
    w = gate.point_weights(pts, block=16)
    pobs = Observations(pts, pts.copy(), np.ones(40), np.zeros(40, bool))
    ref = brute_kernel(pobs, obs, cfg)
    np.testing.assert_allclose(w.toarray(), ref, atol=3e-3)
    labels = rng.integers(3, 6, len(obs))
    prob, experts = gate.expert_probabilities(w, labels)
    assert list(experts) == [3, 4, 5]
    refp = np.stack([ref[:, labels == e].sum(1) for e in (3, 4, 5)], axis=1)
    refp /= refp.sum(1, keepdims=True)
    np.testing.assert_allclose(prob.toarray(), refp, atol=5e-3)


def test_sample_rows_frequencies_and_seed():
    w = sparse.csr_matrix(np.array([[0.0, 1.0, 3.0], [2.0, 0.0, 0.0], [1.0, 1.0, 2.0]]))
    rng = np.random.default_rng(5)
    draws = np.stack([sample_rows(w, rng) for _ in range(4000)])
    assert np.all(draws[:, 1] == 0)
    assert np.all(draws[:, 0] != 0)
    np.testing.assert_allclose((draws[:, 0] == 2).mean(), 0.75, atol=0.03)
    np.testing.assert_allclose(np.bincount(draws[:, 2], minlength=3) / 4000,
                               [0.25, 0.25, 0.5], atol=0.03)
    a = sample_rows(w, np.random.default_rng(9))
    b = sample_rows(w, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(GateError):
        sample_rows(sparse.csr_matrix(np.array([[0.0, 0.0]])), rng)


def test_config_is_validated():
    with pytest.raises(GateError, match='phi'):
        GateConfig(phi=0.0)
    with pytest.raises(GateError, match='location'):
        GateConfig(location='centroid')


def test_many_small_adds_with_isolated_observations_equal_batch():
    rng = np.random.default_rng(5)
    obs = random_obs(rng, 50, 20, size=25.0)  # sparse: many rows fall back on neighbours
    cfg = GateConfig(phi=0.8, cutoff=3.0)
    batch = DirichletGate(cfg)
    batch.add(obs)
    inc = DirichletGate(cfg)
    inc.add(obs.subset(np.array([0])))
    bounds = [1, 2, 9, 16, 23, 30, 37, 44, 51, 58, 65, 70]
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        before = inc.weights.toarray() if inc.n else None
        inc.add(obs.subset(np.arange(lo, hi)))
        after = inc.weights.toarray()
        # Old rows that changed are exactly those reported.
        diff = np.flatnonzero(np.any(after[:lo, :lo] != before, axis=1)
                              | np.any(after[:lo, lo:] != 0, axis=1))
        assert set(diff.tolist()) <= set(inc.changed.tolist())
    ref = batch.weights.toarray()
    assert len(batch._fallback) >= 5  # the case under test: isolated rows
    assert np.all(np.diff(batch.weights.indptr) > 0)  # every row has weight
    np.testing.assert_allclose(inc.weights.toarray(), ref, rtol=1e-12, atol=1e-15)
    for i in range(len(obs)):
        idx, w = inc.neighbours(i)
        row = np.zeros(len(obs))
        np.add.at(row, idx, w)
        np.testing.assert_allclose(row, ref[i], rtol=1e-12, atol=1e-15)
    pts = rng.uniform(0, 25.0, (40, 2))
    np.testing.assert_allclose(inc.point_weights(pts).toarray(),
                               batch.point_weights(pts).toarray(), rtol=1e-12, atol=1e-15)
