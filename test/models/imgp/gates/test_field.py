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

"""The field gate against a brute-force Eq. 15 over every pair of gate nodes."""

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.models.imgp.gates.field import FieldGate
from imgp_mapping.models.imgp.gates.graph import DirichletGate, GateConfig, location_nodes
import numpy as np
import pytest
from test_graph import random_obs


def pair_units(n_points, n_segments):
    """Units of a hit and a segment, then lone segments (as beam units are)."""
    pairs = min(n_points, n_segments)
    units = [np.array([i, n_points + i]) for i in range(pairs)]
    units += [np.array([i]) for i in range(pairs, n_points)]
    units += [np.array([n_points + i]) for i in range(pairs, n_segments)]
    return units


def brute_shares(obs, units, labels, cfg):
    """Eq. 15 numerators per unit and expert with the box cut-off, from the gate nodes."""
    nodes, owner, w = location_nodes(obs, spacing=cfg.node_spacing * cfg.phi,
                                     location=cfg.location)
    unit_of = np.empty(len(obs), dtype=int)
    for g, m in enumerate(units):
        unit_of[m] = g
    nu = unit_of[owner]
    d = nodes[:, None, :] - nodes[None, :, :]
    box = np.all(np.abs(d) <= cfg.cutoff * cfg.phi, axis=-1)
    k = np.exp(-0.5 * (d ** 2).sum(-1) / cfg.phi ** 2) * box * w[:, None] * w[None, :]
    out = []
    for g in range(len(units)):
        rows = nu == g
        cols = nu != g
        by_unit = np.bincount(nu[cols], weights=k[rows][:, cols].sum(0), minlength=len(units))
        out.append({int(e): float(by_unit[labels == e].sum()) for e in np.unique(labels)})
    return out


@pytest.fixture(scope='module')
def scene():
    rng = np.random.default_rng(3)
    obs = random_obs(rng, n_points=40, n_segments=40, size=8.0)
    units = pair_units(40, 40)
    labels = rng.integers(0, 4, len(units))
    return obs, units, labels


def build(obs, units, labels, cfg, spacing=None):
    gate = FieldGate(cfg, spacing=spacing)
    gate.add_units(obs, units)
    for e in np.unique(labels):
        gate.set_expert(int(e), np.flatnonzero(labels == e))
    return gate


def one(gate, u, own):
    """Return unit ``u``'s positive shares as ``{expert: share}`` (a batch of one)."""
    _, experts, share = gate.shares(np.array([u]), np.array([own]))
    return dict(zip(experts.tolist(), share.tolist()))


def worst_share_error(gate, units, labels, ref):
    """Return the largest share error over units, relative to each unit's total."""
    worst = 0.0
    for u in range(len(units)):
        got = one(gate, u, int(labels[u]))
        scale = max(sum(ref[u].values()), 1e-12)
        for e, value in ref[u].items():
            worst = max(worst, abs(got.get(e, 0.0) - value) / scale)
    return worst


@pytest.mark.parametrize('phi', [1.0, 0.6])
def test_shares_match_brute_force(scene, phi):
    obs, units, labels = scene
    cfg = GateConfig(phi=phi)
    ref = brute_shares(obs, units, labels, cfg)
    worst = worst_share_error(build(obs, units, labels, cfg), units, labels, ref)
    # Bilinear reads at phi / 4 are within about 1% of the exact sums.
    assert worst < 0.015
    # A finer lattice is closer: the error is interpolation (of the Gaussian, and across the
    # cut-off's step, which shrinks only linearly), not a bookkeeping slip.
    fine = build(obs, units, labels, cfg, spacing=phi / 16)
    assert worst_share_error(fine, units, labels, ref) < 0.8 * worst


def test_a_lone_unit_has_no_share_in_its_own_expert(scene):
    obs, units, labels = scene
    gate = build(obs, units, labels, GateConfig())
    gate.set_expert(99, [5])
    assert 99 not in one(gate, 5, 99)
    assert one(gate, 5, -1)[99] > 0  # the unit's own stamp, when it is not in the expert


def test_moves_keep_fields_equal_to_rebuilt_ones(scene):
    obs, units, labels = scene
    cfg = GateConfig()
    labels = labels.copy()
    gate = build(obs, units, labels, cfg)
    rng = np.random.default_rng(0)
    for _ in range(300):  # enough growth to reuse and compact the pool
        u = int(rng.integers(len(units)))
        new = int(rng.integers(0, 6))
        if new == labels[u]:
            continue
        gate.move(u, int(labels[u]), new)
        labels[u] = new
    fresh = build(obs, units, labels, cfg)
    for e in np.unique(labels).tolist():
        a, b = gate.field(e), fresh.field(e)
        pts = obs.start[::3] + 0.37
        np.testing.assert_allclose(a.read(pts[:, 1] / gate.h, pts[:, 0] / gate.h),
                                   b.read(pts[:, 1] / gate.h, pts[:, 0] / gate.h),
                                   rtol=1e-9, atol=1e-9)
    for u in range(len(units)):
        d1, d2 = one(gate, u, int(labels[u])), one(fresh, u, int(labels[u]))
        for e in set(d1) | set(d2):
            assert d1.get(e, 0.0) == pytest.approx(d2.get(e, 0.0), abs=1e-9)


def test_test_point_weights_match_the_graph_gate(scene):
    obs, units, labels = scene
    cfg = GateConfig()
    gate = build(obs, units, labels, cfg)
    graph = DirichletGate(cfg)
    graph.add(obs)
    obs_labels = np.empty(len(obs), dtype=np.intp)
    for g, m in enumerate(units):
        obs_labels[m] = labels[g]
    pts = np.random.default_rng(1).uniform(1.0, 7.0, (200, 2))
    experts, rows, values, total = gate.expert_weights(pts)
    assert np.all(total > 0)
    prob_field = np.zeros((200, 4))
    for e, r, v in zip(experts, rows, values):
        prob_field[r, e] = v / total[r]
    prob_graph, ids = graph.expert_probabilities(graph.point_weights(pts), obs_labels)
    ref = np.zeros((200, 4))
    ref[:, ids] = prob_graph.toarray()
    # The graph cuts K_phi off on a disk, the field on a box: weights 3 phi away differ.
    assert np.max(np.abs(prob_field - ref)) < 0.05
    assert np.mean(np.abs(prob_field - ref)) < 0.005
    # Beyond every window there is no weight; the caller falls back to the nearest unit.
    far = np.array([[100.0, 100.0]])
    assert gate.expert_weights(far)[3][0] == 0.0
    assert gate.nearest_units(far)[0] in range(len(units))


def test_shares_of_many_units_equal_one_at_a_time(scene):
    # Many units are read expert by expert, a few through their tiles: the same shares.
    obs, units, labels = scene
    gate = build(obs, units, labels, GateConfig())
    gate.set_expert(99, [5])  # a lone unit: no share in its own expert
    own = labels.copy()
    own[5] = 99
    order = np.random.default_rng(1).permutation(len(units))
    assert order.shape[0] > 5  # more units than experts: the expert-by-expert reads
    rows, experts, share = gate.shares(order, own[order])
    assert np.all(np.diff(rows) >= 0) and np.all(share > 0)
    for r, u in enumerate(order.tolist()):
        d1 = one(gate, u, int(own[u]))
        sel = rows == r
        assert experts[sel].tolist() == sorted(d1)
        np.testing.assert_allclose(share[sel], [d1[k] for k in sorted(d1)], rtol=1e-12,
                                   atol=1e-12)
    few = order[:3]
    rows3, experts3, share3 = gate.shares(few, own[few])
    first = rows < 3
    assert rows3.tolist() == rows[first].tolist() and experts3.tolist() == experts[first].tolist()
    np.testing.assert_allclose(share3, share[first], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize('shift', [0.0, -5.0])
def test_ancestral_draws_follow_the_fields_with_the_own_stamp(scene, shift):
    obs, units, labels = scene
    # Shifted, the scene spans tiles of negative index too.
    obs = Observations(obs.start + shift, obs.end + shift, obs.y, obs.is_segment)
    gate = build(obs, units, labels, GateConfig())
    picks = np.array([0, 7, 19, 23, 39])
    n = 20000
    drawn, total = gate.draw_experts(np.repeat(picks, n), np.random.default_rng(2))
    for i, u in enumerate(picks.tolist()):
        a = one(gate, u, int(labels[u]))
        a[int(labels[u])] = a.get(int(labels[u]), 0.0) + float(gate.self_shares([u])[0])
        t = sum(a.values())
        # T(u) is read from the summed field: the experts' reads, summed.
        np.testing.assert_allclose(total[i * n:(i + 1) * n], t, rtol=1e-9)
        got = drawn[i * n:(i + 1) * n]
        assert set(np.unique(got).tolist()) <= {k for k, v in a.items() if v > 0}
        for k, v in a.items():
            assert np.mean(got == k) == pytest.approx(v / t, abs=0.015)
    # No field at all: nothing to draw.
    empty = FieldGate(GateConfig())
    empty.add_units(obs, units)
    d, t = empty.draw_experts(picks, np.random.default_rng(0))
    assert np.all(d == -1) and np.all(t == 0)
