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

"""OM_IMGP: Gibbs bookkeeping, Eq. 17 moments against fresh experts, prediction, median."""

import dataclasses
import math

import eq17_reference
from eq17_reference import conditional as eq17_conditional
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, beams_to_observations, Observations
from imgp_mapping.gp.expert import GPExpert, HyperBounds, Hyperparameters
from imgp_mapping.gp.kernels import expand_observations, observation_covariance
from imgp_mapping.gp.plsc import fit_plsc, loo_class_moments
from imgp_mapping.models.imgp import beam_units, IMGPConfig, IMGPError, IMGPMap, run_imgp
from imgp_mapping.models.imgp.likelihood import factor
from imgp_mapping.models.imgp.samplers.gibbs import conditional, GibbsSampler
from imgp_mapping.models.imgp.samplers.metropolis import MetropolisSampler
from imgp_mapping.models.imgp.samplers.parallel import ParallelSampler
from imgp_mapping.models.imgp.units import kmeans
import numpy as np
import pytest
from sklearn.metrics import roc_auc_score


def room_beams(n_poses=3, n_beams=9, seed=0):
    """Beams from a few poses in a 6 m x 4 m room; beams leaving through a gap get no return."""
    rng = np.random.default_rng(seed)
    origins, ends, hits = [], [], []
    for p in range(n_poses):
        o = np.array([1.0 + 1.5 * p, 1.0 + 0.5 * rng.random()])
        ang = np.linspace(-0.4 * np.pi, 0.9 * np.pi, n_beams) + 0.05 * rng.random()
        d = np.column_stack([np.cos(ang), np.sin(ang)])
        # Distances to the walls x = 0, x = 6, y = 0, y = 4.
        with np.errstate(divide='ignore'):
            tx = np.where(d[:, 0] > 0, (6.0 - o[0]) / d[:, 0], -o[0] / d[:, 0])
            ty = np.where(d[:, 1] > 0, (4.0 - o[1]) / d[:, 1], -o[1] / d[:, 1])
        t = np.minimum(tx, ty)
        gap = (t == ty) & (d[:, 1] > 0) & (np.abs(o[0] + t * d[:, 0] - 3.0) < 0.6)
        t = np.where(gap, 3.5, t)
        origins.append(np.broadcast_to(o, d.shape))
        ends.append(o + t[:, None] * d)
        hits.append(~gap)
    return Beams(np.concatenate(origins), np.concatenate(ends), np.concatenate(hits))


@pytest.fixture(scope='module')
def obs():
    return beams_to_observations(room_beams(), stop_short=0.1)


SMALL = {'alpha': 5.0, 'phi': 1.0, 'max_iterations': 4, 'burn_in': 1, 'learn_iters': 2,
         'initial_learn_iters': 5, 'min_expert_size': 8, 'initial_expert_size': 10,
         'max_expert_size': 0}


def one_conditional(model, u):
    """Return Eq. 17's candidates and log weights of unit ``u``, a batch of one."""
    _, cand, logp = conditional(model, np.array([u]))
    return cand.tolist(), logp.tolist()


def log_density(model, u, mu, cov):
    """Return ``log N(y_u; mu, cov)`` of unit ``u``'s labels."""
    return eq17_reference.log_normal(model.observations.y[model.book.units[u]], mu, cov)


def check_invariants(model):
    obs = model.observations
    labels = model.labels
    assert np.all(labels >= 0)
    seen = np.zeros(len(obs), dtype=int)
    for k, expert in model.experts.items():
        members = model.members(k)
        assert members.size > 0, 'emptied experts must be removed'
        seen[members] += 1
        assert np.all(labels[members] == k)
        np.testing.assert_array_equal(expert.obs.y, obs.y[members])
        np.testing.assert_array_equal(expert.obs.start, obs.start[members])
    assert np.all(seen == 1)
    if model.config.units == 'beam':
        for unit in beam_units(obs):
            assert np.unique(labels[unit]).size == 1


def check_factors(model):
    """Check that the updated (or rebuilt) factors are those of the experts' covariances."""
    for expert in model.experts.values():
        chol, alpha = factor(expert)
        k = observation_covariance(expert.hyper.kernel, expert.nodes)
        k[np.diag_indices_from(k)] += expert.hyper.noise_var + expert.jitter
        np.testing.assert_allclose(chol @ chol.T, k, rtol=1e-8, atol=1e-8)
        np.testing.assert_allclose(k @ alpha, expert.obs.y, rtol=1e-6, atol=1e-6)


def test_beam_units_pair_each_hit_with_its_segment():
    beams = room_beams()
    obs = beams_to_observations(beams, stop_short=0.1)
    units = beam_units(obs)
    flat = np.sort(np.concatenate(units))
    np.testing.assert_array_equal(flat, np.arange(len(obs)))
    pairs = [u for u in units if u.size == 2]
    assert len(pairs) == beams.returns
    for h, s in pairs:
        assert not obs.is_segment[h] and obs.is_segment[s]
        assert np.linalg.norm(obs.start[h] - obs.end[s]) == pytest.approx(0.1)
    singles = [u for u in units if u.size == 1]
    assert len(singles) == beams.no_returns
    assert all(obs.is_segment[u[0]] for u in singles)


@pytest.mark.parametrize('sampler, batches, proposal', [
    ('metropolis', 1, 'shares'), ('gibbs', 1, 'shares'), ('parallel', 1, 'shares'),
    ('parallel', 3, 'shares'), ('parallel', 1, 'lattice'), ('parallel', 3, 'lattice')])
@pytest.mark.parametrize('units', ['beam', 'observation'])
def test_sweeps_keep_experts_consistent_with_labels(obs, units, sampler, batches, proposal):
    cfg = IMGPConfig(**SMALL, units=units, sampler=sampler, parallel_batches=batches,
                     proposal=proposal)
    model = IMGPMap(cfg, rng=np.random.default_rng(1))
    model.add(obs)
    check_invariants(model)
    moves = 0
    for _ in range(3):
        stats = model.iterate()
        moves += stats.moves
        check_invariants(model)
        assert stats.n_experts == model.n_experts
        assert set(stats.timings) == {'clustering', 'learning'}
    assert moves > 0
    check_factors(model)


def test_eq17_moments_match_fresh_experts(obs):
    # The mixture's own sweep quadrature (3 nodes per panel), not the fine one of the maps.
    cfg = IMGPConfig(**SMALL)
    assert cfg.sweep_quadrature != cfg.quadrature
    model = IMGPMap(cfg, rng=np.random.default_rng(3))
    model.add(obs)
    ks = sorted(model.experts)
    k0 = ks[0]
    members = model.members(k0)
    unit = next(u for u in beam_units(obs) if np.isin(u, members).all() and u.size == 2)
    # Own expert: the leave-unit-out density (on the expert's own nodes) is that of an
    # expert without the unit, built from scratch.
    u0 = int(model.book.unit_of[unit[0]])
    own = model.likelihoods.own_logp(k0, model.book.unit_pair[[u0]])[0]
    rest = members[~np.isin(members, unit)]
    expert = model.experts[k0]
    hyper = expert.hyper
    at = dict(zip(members.tolist(), eq17_reference.node_blocks(
        obs.subset(members), expert.reference_length, cfg.quadrature)))
    noise = hyper.noise_var + expert.jitter
    m_ref, c_ref = eq17_reference.predictive([at[j] for j in rest.tolist()], obs.y[rest],
                                             [at[j] for j in unit.tolist()], hyper, noise,
                                             noise)
    assert own == pytest.approx(eq17_reference.log_normal(obs.y[unit], m_ref, c_ref), abs=1e-8)
    without = GPExpert(obs.subset(rest), hyper=hyper, quadrature=cfg.quadrature)
    m_fine, v_fine = without.predict_obs(obs.subset(unit))
    np.testing.assert_allclose(m_ref, m_fine, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.diag(c_ref) - noise, v_fine, rtol=1e-4, atol=1e-6)
    # Other experts: the predictive of every unit outside them, noise added. On the sweep's
    # nodes it is exactly the GP predictive built from scratch on those nodes; against the
    # fine quadrature (the expert's own, within 1e-3 of scipy) the 3-node rule moves the
    # mean by up to 0.18 sd, the variance by up to 26% and each label's log density by up to
    # 0.19 (measured here); an expert scored without its noise, or with another expert's
    # data, is off by far more.
    checked = 0
    for k1 in ks[1:]:
        other = model.experts[k1]
        sn2 = other.hyper.noise_var
        idx = model.members(k1)
        train = eq17_reference.node_blocks(obs.subset(idx), other.reference_length,
                                           cfg.quadrature)
        for u in beam_units(obs):
            if np.isin(u, idx).any():
                continue
            uu = int(model.book.unit_of[u[0]])
            got = model.likelihoods.other_logp(k1, model.book.unit_pair[[uu]])[0]
            nodes = eq17_reference.node_blocks(
                obs.subset(u), eq17_reference.half_octave(other.reference_length),
                cfg.sweep_quadrature)
            mu, cov = eq17_reference.predictive(train, obs.y[idx], nodes, other.hyper,
                                                sn2 + other.jitter, sn2)
            assert got == pytest.approx(eq17_reference.log_normal(obs.y[u], mu, cov),
                                        abs=1e-9)
            m_ref, v_ref = other.predict_obs(obs.subset(u))
            var = v_ref + sn2
            assert np.all(np.abs(mu - m_ref) <= 0.25 * np.sqrt(var)), (k1, u)
            np.testing.assert_allclose(np.diag(cov), var, rtol=0.35)
            for j, y in enumerate(obs.y[u].tolist()):
                lp = eq17_reference.log_normal(np.array([y]), mu[j:j + 1],
                                               cov[j:j + 1, j:j + 1])
                lp_ref = eq17_reference.log_normal(np.array([y]), m_ref[j:j + 1],
                                                   var[j:j + 1, None])
                assert lp == pytest.approx(lp_ref, abs=0.25), (k1, u, j)
            checked += 1
    assert checked >= 20


def test_same_seed_same_map_and_new_experts_appear(obs):
    grid = GridSpec.covering(0, 0, 6, 4, 0.25)
    cfg = IMGPConfig(**{**SMALL, 'alpha': 200.0})
    a = run_imgp(obs, grid, cfg, rng=np.random.default_rng(7))
    b = run_imgp(obs, grid, cfg, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.probability, b.probability)
    np.testing.assert_array_equal(a.model.labels, b.model.labels)
    c = run_imgp(obs, grid, cfg, rng=np.random.default_rng(8))
    assert not np.array_equal(a.model.labels, c.model.labels)
    model = IMGPMap(cfg, rng=np.random.default_rng(9))
    model.add(obs)
    created = sum(model.iterate().created for _ in range(3))
    assert created > 0
    check_invariants(model)


def two_batches():
    """Return the room's observations, and its beams' first and second halves."""
    beams = room_beams(n_poses=4, seed=4)
    obs = beams_to_observations(beams, stop_short=0.1)
    half = len(beams) // 2
    first = beams_to_observations(Beams(beams.origins[:half], beams.endpoints[:half],
                                        beams.hit[:half]), stop_short=0.1)
    second = beams_to_observations(Beams(beams.origins[half:], beams.endpoints[half:],
                                         beams.hit[half:]), stop_short=0.1)
    return beams, obs, first, second


@pytest.mark.parametrize('sampler', ['metropolis', 'parallel'])
def test_incremental_add_joins_existing_mixture(sampler):
    beams, obs, first, second = two_batches()
    model = IMGPMap(IMGPConfig(**SMALL, sampler=sampler), rng=np.random.default_rng(5))
    model.add(first)
    model.iterate()
    before = set(model.experts)
    model.add(second)
    assert model.n_observations == len(obs)
    check_invariants(model)
    assert before & set(model.experts), 'existing experts are kept, not rebuilt'
    # The sweep's node cache grew with the new observations instead of being rebuilt.
    cfg = model.config
    for i in (0, len(first), len(obs) - 1):
        idx = np.array([i])
        ref = expand_observations(model.observations.subset(idx), length_scale=1.0,
                                  quadrature=cfg.sweep_quadrature)
        got = model.likelihoods.sweep_nodes(1.0).subset(idx)
        np.testing.assert_allclose(got.nodes, ref.nodes)
        np.testing.assert_allclose(got.weights, ref.weights)
    model.iterate()
    check_invariants(model)
    prob, var = model.predict(np.array([[3.0, 2.0], [5.5, 3.5]]))
    assert prob.shape == (2,) and np.all((prob >= 0) & (prob <= 1)) and np.all(var >= 0)
    with pytest.raises(IMGPError, match='segment form'):
        model.add(beams_to_observations(beams, segment_form='mean'))


def test_a_batch_joining_by_the_gate_takes_the_experts_the_gate_draws(monkeypatch):
    # join='gate': no Eq. 17 density for the new units; each gets the expert the gate draws
    # at its end point, or a new expert where no gate reaches; the sweeps then move them.
    beams, obs, first, second = two_batches()
    far = dataclasses.replace(second, start=second.start + 50.0, end=second.end + 50.0)
    model = IMGPMap(IMGPConfig(**SMALL, sampler='parallel', join='gate'),
                    rng=np.random.default_rng(5))
    model.add(first)
    model.iterate()
    before = set(model.experts)
    drawn = []
    sample = model.gating.sample_experts

    def spying(points, book, rng):
        drawn.append((points.copy(), sample(points, book, rng)))
        return drawn[-1][1]

    monkeypatch.setattr(model.gating, 'sample_experts', spying)
    monkeypatch.setattr(model.sampler, 'assign', None)  # never asked
    model.add(Observations.concat([second, far]))
    check_invariants(model)
    (points, target), = drawn
    n_near = target.shape[0] - len(beam_units(far))
    assert 0 < n_near < target.shape[0]
    assert np.all(target[:n_near] >= 0) and np.all(target[n_near:] == -1)
    units = np.arange(model.n_units - target.shape[0], model.n_units)
    labels = np.array([model.book.expert_of(u) for u in units])
    np.testing.assert_array_equal(labels[:n_near], target[:n_near])
    assert not set(labels[n_near:]) & before  # the far room: new experts
    assert np.all(points[n_near:, 0] > 40.0) and np.all(points[:n_near, 0] < 20.0)
    monkeypatch.undo()
    model.iterate()
    check_invariants(model)


def test_prediction_modes_and_split_cap(obs):
    # The first batch's experts (about 26 observations) are all above the cap of 12.
    model = IMGPMap(IMGPConfig(**{**SMALL, 'max_expert_size': 12, 'initial_expert_size': 30}),
                    rng=np.random.default_rng(6))
    model.add(obs)
    before = model.n_experts
    assert np.all(model.expert_sizes() > 12)
    stats = model.iterate()
    assert np.all(model.expert_sizes() <= 12)
    # Each split turns one expert into two: the count is what the sweep and the splits did.
    assert stats.splits >= before
    assert model.n_experts == before + stats.created - stats.removed + stats.splits
    check_invariants(model)
    pts = GridSpec.covering(0, 0, 6, 4, 0.3).cell_centers()
    for mode in ('median', 'mixture'):
        mean, var, prob = model.predict_latent(pts, mode=mode)
        assert np.all(np.isfinite(mean)) and np.all(var >= 0)
        assert np.all((prob >= 0) & (prob <= 1))
    # Named points (the session's cells) are kept by the experts in either mode: the mixture,
    # asked again about some of them after the experts changed, answers as it does unnamed.
    keys = np.arange(pts.shape[0], dtype=np.int64) * 7 + 3
    for again in (slice(None), slice(10, 60), slice(None, None, 2)):
        named = model.predict_latent(pts[again], mode='mixture', keys=keys[again])
        for got, want in zip(named, model.predict_latent(pts[again], mode='mixture')):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
        model.iterate()
    assert any(e._predict_memo is not None for e in model.experts.values())
    # Every point's mixture is a weighted mean of its experts' probabilities, whatever the
    # threshold: the point's first expert always stays (an absolute threshold left the
    # points where no expert reached it at 0), and the weights shrink to 0 at the threshold.
    lo, hi = np.full(len(pts), np.inf), np.full(len(pts), -np.inf)
    for k, rows, g in model.gating.mixing_weights(pts, model.book):
        p = model.trainer.plsc_of(k).probability(*model.experts[k].predict(pts[rows]))
        np.minimum.at(lo, rows, p)
        np.maximum.at(hi, rows, p)
    for threshold in (0.0, 0.5, 0.95):
        tapered = _with_threshold(model, threshold).predict_latent(pts, mode='mixture')[2]
        assert np.all(tapered >= lo - 1e-12) and np.all(tapered <= hi + 1e-12), threshold
    _with_threshold(model, 0.0)
    # At most K experts per point (those of largest weight), and the mixture still lies
    # between its experts' probabilities; no limit is the plain mixture.
    asked = []
    for e in model.experts.values():
        e.predict = _spy(e, asked)
    plain = model.predict_latent(pts, mode='mixture')[2]
    plain_pairs = sum(asked)
    assert plain_pairs > 1.5 * len(pts)  # most points have several experts
    for k in (1, 2):
        model.config = dataclasses.replace(model.config, mixture_experts=k)
        asked.clear()
        capped = model.predict_latent(pts, mode='mixture')[2]
        assert sum(asked) <= k * len(pts) < plain_pairs, k
        assert np.all(capped >= lo - 1e-12) and np.all(capped <= hi + 1e-12), k
    # K = 1: each point's heaviest expert alone, as the median's most likely draw
    weights = np.zeros(len(pts))
    best = np.full(len(pts), -1)
    for k, rows, g in model.gating.mixing_weights(pts, model.book):
        better = g > weights[rows]
        weights[rows[better]], best[rows[better]] = g[better], k
    model.config = dataclasses.replace(model.config, mixture_experts=1)
    single = model.predict_latent(pts, mode='mixture')[2]
    for k in np.unique(best):
        rows = np.flatnonzero(best == k)
        p = model.trainer.plsc_of(k).probability(*model.experts[k].predict(pts[rows]))
        np.testing.assert_allclose(single[rows], p, rtol=0, atol=1e-9)
    model.config = dataclasses.replace(model.config, mixture_experts=0)
    np.testing.assert_array_equal(model.predict_latent(pts, mode='mixture')[2], plain)
    # With one expert both modes are that expert's prediction.
    one = IMGPMap(IMGPConfig(**{**SMALL, 'initial_expert_size': 10 ** 6, 'alpha': 1e-9}),
                  rng=np.random.default_rng(0))
    one.add(obs)
    assert one.n_experts == 1
    (expert,) = one.experts.values()
    m_ref, v_ref = expert.predict(pts)
    for mode in ('median', 'mixture'):
        mean, var, _ = one.predict_latent(pts, mode=mode)
        np.testing.assert_allclose(mean, m_ref, atol=1e-9)
        np.testing.assert_allclose(var, v_ref, atol=1e-9)


def _spy(expert, asked):
    """Return ``expert.predict`` counting the points it is asked into ``asked``."""
    predict = type(expert).predict.__get__(expert)

    def spy(x, **kw):
        asked.append(len(x))
        return predict(x, **kw)
    return spy


def _with_threshold(model, threshold):
    """Return ``model`` predicting with ``mixture_threshold`` set (its config swapped)."""
    model.config = dataclasses.replace(model.config, mixture_threshold=threshold)
    return model


def test_run_imgp_reports_phases(obs):
    grid = GridSpec.covering(0, 0, 6, 4, 0.25)
    r = run_imgp(obs, grid, IMGPConfig(**SMALL), rng=np.random.default_rng(0))
    assert r.probability.shape == grid.shape == r.variance.shape
    assert set(r.timings) == {'clustering', 'learning', 'prediction', 'total'}
    assert r.timings['total'] == pytest.approx(r.timings['clustering'] + r.timings['learning']
                                               + r.timings['prediction'])
    assert 1 <= r.iterations <= SMALL['max_iterations'] and r.experts == r.model.n_experts


def test_config_is_validated():
    with pytest.raises(IMGPError, match='prediction'):
        IMGPConfig(prediction='mean')
    with pytest.raises(IMGPError, match='max_iterations'):
        IMGPConfig(max_iterations=0)
    with pytest.raises(ValueError, match='phi'):
        IMGPConfig(phi=-1.0)
    x = np.zeros((1, 2))
    with pytest.raises(IMGPError):
        IMGPMap(rng=np.random.default_rng(0)).predict(x)
    empty = Observations.empty()
    model = IMGPMap(rng=np.random.default_rng(0))
    model.add(empty)
    assert model.n_observations == 0
    assert Hyperparameters() == IMGPConfig().hyper


@pytest.mark.parametrize('precision', ['float64', 'float32'])
def test_room_map_separates_walls_from_free_space(obs, precision, monkeypatch):
    import imgp_mapping.gp.covariances as covariances

    monkeypatch.setattr(covariances, '_FLOAT32_MIN_ENTRIES', 1)  # float32 on this small map
    grid = GridSpec.covering(0, 0, 6, 4, 0.2)
    r = run_imgp(obs, grid, IMGPConfig(**{**SMALL, 'max_iterations': 6,
                                          'cross_precision': precision}),
                 rng=np.random.default_rng(0))
    assert all(e.kernel.precision == precision for e in r.model.book.experts.values())
    c = grid.cell_centers()
    wall = np.minimum.reduce([c[:, 0], 6 - c[:, 0], c[:, 1], 4 - c[:, 1]]) < 0.25
    score = roc_auc_score(wall, r.probability.ravel())
    assert score > 0.85, score


def test_pooled_hyperparameters_are_shared_and_lower_the_summed_nlml(obs):
    cfg = IMGPConfig(**{**SMALL, 'hyper_sharing': 'pooled', 'initial_learn_iters': 0,
                        'learn_iters': 10, 'bounds': HyperBounds()})
    model = IMGPMap(cfg, rng=np.random.default_rng(0))
    model.add(obs)
    big = [k for k, e in model.experts.items() if e.n >= cfg.min_expert_size]
    assert big
    before = sum(model.experts[k].nlml() for k in big)
    model.trainer.train(cfg.learn_iters, all_experts=True)
    hypers = {e.hyper for e in model.experts.values()}
    assert len(hypers) == 1 and hypers != {cfg.hyper}
    after = sum(model.experts[k].nlml() for k in big)
    assert after < before
    # Each expert's factor is that of a fresh expert at the shared hyperparameters.
    k = big[0]
    fresh = GPExpert(model.experts[k].obs, hyper=model.experts[k].hyper,
                     quadrature=cfg.quadrature)
    assert model.experts[k].nlml() == pytest.approx(fresh.nlml(), rel=1e-6)
    check_invariants(model)


def _state(model, u):
    """Return a unit's expert, or -1 if it is alone in it (Eq. 17's 'new expert')."""
    k = int(model.labels[model.book.units[u][0]])
    return -1 if model.members(k).shape[0] == model.book.units[u].shape[0] else k


@pytest.mark.parametrize('backend, sampler, proposal, alpha', [
    ('field', 'gibbs', 'shares', 5.0), ('graph', 'gibbs', 'shares', 5.0),
    ('field', 'metropolis', 'shares', 5.0), ('graph', 'metropolis', 'shares', 5.0),
    ('field', 'parallel', 'shares', 5.0), ('graph', 'parallel', 'shares', 5.0),
    ('field', 'parallel', 'lattice', 5.0), ('field', 'parallel', 'lattice', 400.0)])
def test_sampler_step_keeps_eq17_conditional(obs, backend, sampler, proposal, alpha):
    # The sequential steps are batches of one through the batched primitives; the parallel
    # sampler's batch of one unit is the sequential Metropolis step; the
    # lattice proposal is another proposal for the same target. A large alpha gives the
    # new expert a share of the target, which the moves to and from it must keep.
    cfg = IMGPConfig(**{**SMALL, 'prior_floor': 0.0, 'alpha': alpha}, gate_backend=backend,
                     sampler=sampler, proposal=proposal)
    model = IMGPMap(cfg, rng=np.random.default_rng(4))
    model.add(obs)
    # The unit whose conditional is the most spread out (the least trivial to match); the
    # model's own conditional only picks the unit, the target is Eq. 17 written from scratch
    # (for the field gate with its box cut-off; its lattice moves weights by < 1%).
    best, best_u = None, -1
    for u in range(model.n_units):
        cands, logp = one_conditional(model, u)
        p = np.exp(np.array(logp) - max(logp))
        if p.max() / p.sum() < 0.8 and (best is None or p.max() / p.sum() < best):
            best, best_u = p.max() / p.sum(), u
    assert best is not None
    ref = eq17_conditional(model, best_u)
    cands = list(ref)
    p = np.exp(np.array(list(ref.values())) - max(ref.values()))
    p /= p.sum()
    if alpha > 100:
        assert 0.1 < p[cands.index(-1)] < 0.9
    k0 = int(model.labels[model.book.units[best_u][0]])
    target = {(-1 if k == k0 and model.members(k0).shape[0] == 1 else k): q
              for k, q in zip(cands, p)}
    counts: dict[int, int] = {}
    # The gate's proposals mix within 1500 steps: each such case is then within 0.011 of its
    # target (0.05 allowed). The lattice mixes slower (0.038 after 1500, 0.015 after 2000), so
    # it keeps 4000.
    n = 4000 if proposal == 'lattice' else 1500
    for _ in range(n):
        if sampler == 'gibbs':
            GibbsSampler().step(model, np.array([best_u]))
        elif sampler == 'metropolis':
            MetropolisSampler().step(model, np.array([best_u]))
        else:
            ParallelSampler().batch(model, np.array([best_u]))
        s = _state(model, best_u)
        counts[s] = counts.get(s, 0) + 1
    for k, q in target.items():
        assert counts.get(k, 0) / n == pytest.approx(q, abs=0.05)
    assert set(counts) <= set(target)


def test_field_and_graph_gates_predict_alike(obs):
    grid = GridSpec.covering(0.0, 0.0, 6.0, 4.0, 0.2)
    cells = grid.cell_centers()
    out = {}
    for backend in ('field', 'graph'):
        model = IMGPMap(IMGPConfig(**SMALL, gate_backend=backend), rng=np.random.default_rng(0))
        model.add(obs)  # the same seed gives the same k-means start and experts
        out[backend] = (model.labels, model.predict_latent(cells, mode='mixture')[2])
    np.testing.assert_array_equal(out['field'][0], out['graph'][0])
    diff = np.abs(out['field'][1] - out['graph'][1])
    assert np.mean(diff) < 0.005 and np.max(diff) < 0.03


def test_sweep_fraction_visits_a_random_share_and_every_new_unit(obs):
    # Keep beam units whole: split the observations by their beam units.
    units = beam_units(obs)
    take = np.sort(np.concatenate(units[:len(units) // 2]))
    rest = np.setdiff1d(np.arange(len(obs)), take)
    first, second = obs.subset(take), obs.subset(rest)
    model = IMGPMap(IMGPConfig(**SMALL, sweep_fraction=0.3), rng=np.random.default_rng(2))
    model.add(first)
    n = model.n_units
    stats = model.iterate()
    assert stats.updated == math.ceil(0.3 * n)
    model.add(second)
    new = model.n_units - n
    stats = model.iterate()
    low = max(math.ceil(0.3 * model.n_units), new)
    assert low <= stats.updated <= math.ceil(0.3 * model.n_units) + new
    check_invariants(model)


def test_learning_changed_experts_only_keeps_the_others_and_the_pooled_squashing(obs):
    cfg = IMGPConfig(**SMALL, learn='changed', sampler='metropolis', sweep_fraction=0.1)
    model = IMGPMap(cfg, rng=np.random.default_rng(5))
    model.add(obs)
    model.iterate()
    before = {k: (tuple(model.members(k)), e.hyper) for k, e in model.experts.items()}
    previous = model.trainer.pooled
    model.iterate()
    kept = 0
    for k, e in model.experts.items():
        if k in before and tuple(model.members(k)) == before[k][0]:
            assert e.hyper == before[k][1]
            kept += 1
    assert kept > 0
    parts = [loo_class_moments(e) for e in model.experts.values() if e.n >= 2]
    mu, var, cls = (np.concatenate([p[j] for p in parts]) for j in range(3))
    fresh = fit_plsc(mu, var, cls, init=previous)
    assert model.trainer.pooled.alpha == pytest.approx(fresh.alpha, rel=1e-9)
    assert model.trainer.pooled.beta == pytest.approx(fresh.beta, rel=1e-9, abs=1e-12)


def test_max_length_scale_bounds_the_experts_and_their_default():
    cfg = IMGPConfig().with_max_length_scale(0.3)
    assert cfg.bounds.length_scale == (0.05, 0.3)
    assert cfg.hyper.length_scale == 0.3
    assert IMGPConfig().with_max_length_scale(0.06).bounds.length_scale == (0.03, 0.06)
    with pytest.raises(IMGPError):
        IMGPConfig().with_max_length_scale(0.0)


def test_batched_likelihoods_equal_one_unit_at_a_time(obs):
    # Every density takes a batch; a batch of one takes the cheap form inside (a solve for
    # the own expert's block of the inverse, one dense cross-covariance), a large batch the
    # whole inverse and the block machinery. Both are checked against Eq. 17 from scratch
    # unit by unit (test_eq17_moments_match_fresh_experts, test_gibbs_conditional_is_eq17_*).
    model = IMGPMap(IMGPConfig(**SMALL), rng=np.random.default_rng(2))
    model.add(obs)
    units = np.arange(model.n_units)
    pair = model.book.unit_pair[units]
    k0 = model.labels[pair[:, 0]]
    lik, units_of = model.likelihoods, model.book.units
    for k in model.experts:
        mine = units[(k0 == k)]
        if model.members(k).shape[0] > units_of[int(mine[0])].shape[0]:
            inverses = {}
            own = lik.own_logp(k, pair[mine], inverses)
            assert k in inverses, 'all the units of an expert take the whole inverse'
            ref = [lik.own_logp(k, pair[[u]])[0] for u in mine]
            np.testing.assert_allclose(own, ref, rtol=1e-9, atol=1e-9)
            cached = lik.own_logp(k, pair[mine[:1]], inverses)
            np.testing.assert_allclose(cached, ref[:1], rtol=1e-9, atol=1e-9)
        others = units[k0 != k]
        ref = [lik.other_logp(k, pair[[u]])[0] for u in others]
        for blocks in ({}, {'block': 7}, {'max_entries': 1}):  # one, several, one per unit
            other = lik.other_logp(k, pair[others], **blocks)
            np.testing.assert_allclose(other, ref, rtol=1e-9, atol=1e-9)
    prior = lik.prior_logp(pair)
    np.testing.assert_array_equal(lik.prior_logp(pair[::-1]), prior[::-1])


def test_parallel_sampler_same_seed_same_map(obs):
    grid = GridSpec.covering(0, 0, 6, 4, 0.25)
    cfg = IMGPConfig(**SMALL, sampler='parallel', parallel_batches=2)
    a = run_imgp(obs, grid, cfg, rng=np.random.default_rng(7))
    b = run_imgp(obs, grid, cfg, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a.probability, b.probability)
    np.testing.assert_array_equal(a.model.labels, b.model.labels)
    with pytest.raises(IMGPError, match='parallel_batches'):
        IMGPConfig(sampler='parallel', parallel_batches=0)
    with pytest.raises(IMGPError, match='sampler'):
        IMGPConfig(sampler='hogwild')
    with pytest.raises(IMGPError, match='proposal'):
        IMGPConfig(proposal='oracle')
    with pytest.raises(IMGPError, match='gate_backend'):
        IMGPConfig(proposal='lattice', gate_backend='graph')


def test_kmeans_seeding_in_linear_time_matches_kmeans2_quality():
    rng = np.random.default_rng(0)
    points = rng.random((3000, 2)) * 30.0
    inertia = {}
    for name, budget in (('kmeans2', 2e9), ('linear', 0.0)):
        labels = kmeans(points, 60, np.random.default_rng(1), max_seeding=budget)
        assert labels.shape == (3000,) and labels.min() == 0
        np.testing.assert_array_equal(np.unique(labels), np.arange(labels.max() + 1))
        centres = np.array([points[labels == g].mean(axis=0) for g in range(labels.max() + 1)])
        inertia[name] = float(((points - centres[labels]) ** 2).sum())
        again = kmeans(points, 60, np.random.default_rng(1), max_seeding=budget)
        np.testing.assert_array_equal(labels, again)
    # The O(k n) seeding and k-d tree steps land within 10% of scipy's inertia.
    assert inertia['linear'] < 1.1 * inertia['kmeans2']


@pytest.mark.parametrize('proposal', ['shares', 'lattice'])
@pytest.mark.parametrize('chunk', [7, None])
def test_parallel_batch_in_chunks_keeps_experts_consistent(obs, proposal, chunk):
    model = IMGPMap(IMGPConfig(**SMALL, sampler='parallel', proposal=proposal),
                    rng=np.random.default_rng(5))
    model.add(obs)
    moved = 0
    for _ in range(3):
        moved += int(ParallelSampler().batch(model, np.arange(model.n_units), chunk=chunk)[0])
        check_invariants(model)
    assert moved > 0
    check_factors(model)


def test_new_units_weights_equal_eq17_conditional():
    _, _, first, second = two_batches()
    model = IMGPMap(IMGPConfig(**{**SMALL, 'alpha': 50.0}, sampler='parallel'),
                    rng=np.random.default_rng(6))
    model.add(first)
    model.iterate()
    assign = model.sampler.assign
    model.sampler.assign = lambda model, units: None  # keep the second batch unassigned
    u0 = model.n_units
    model.add(second)
    new = np.arange(u0, model.n_units)
    row, cand, logp = conditional(model, new)
    for r, u in enumerate(new.tolist()):
        # The batch reads the gate expert by expert, a batch of one through its tiles.
        cands, ref = one_conditional(model, u)
        sel = row == r
        assert cand[sel].tolist() == cands
        np.testing.assert_allclose(logp[sel], ref, rtol=1e-9, atol=1e-9)
    assign(model, new)
    check_invariants(model)
    assert model.book.n_assigned == model.n_observations


@pytest.mark.parametrize('units', ['observation', 'beam'])
@pytest.mark.parametrize('backend, cutoff, floor', [
    ('graph', 1.5, 0.0), ('graph', 3.0, None), ('field', 3.0, 0.0)])
def test_gibbs_conditional_is_eq17_from_scratch(obs, units, backend, cutoff, floor):
    # Every unit's candidates and log weights against eq17_reference: the gate prior of Eqs.
    # 15-16 summed pair by pair and each expert's predictive from a plain Cholesky. The graph
    # gate is exact (a short cut-off so that it drops pairs; the config's prior floor in one
    # case), the field gate reads K_phi from a lattice (weights within about 1%).
    extra = {} if floor is None else {'prior_floor': floor}
    cfg = IMGPConfig(**{**SMALL, **extra}, units=units, gate_backend=backend,
                     gate_cutoff=cutoff, sampler='gibbs')
    model = IMGPMap(cfg, rng=np.random.default_rng(4))
    model.add(obs)
    model.iterate()  # trained experts with their own hyperparameters, moved units
    assert len({e.hyper for e in model.experts.values()}) > 1
    checked = 0
    for u in range(model.n_units):
        ref = eq17_conditional(model, u)
        if ref is None:
            continue  # nobody inside the cut-off: the gate's nearest-neighbour limit
        cands, logp = one_conditional(model, u)
        got = dict(zip(cands, logp))
        if backend == 'graph':
            assert set(got) == set(ref), u
            np.testing.assert_allclose([got[k] for k in ref], list(ref.values()),
                                       rtol=0, atol=1e-8)
        else:
            norm = {}
            for name, lp in (('got', got), ('ref', ref)):
                p = np.exp(np.array(list(lp.values())) - max(lp.values()))
                norm[name] = dict(zip(lp, p / p.sum()))
            for k in set(got) | set(ref):
                assert norm['got'].get(k, 0.0) == pytest.approx(norm['ref'].get(k, 0.0),
                                                                abs=0.01), (u, k)
        checked += 1
    assert checked >= 0.8 * model.n_units


def test_the_lattice_proposal_refuses_a_gate_without_a_lattice(obs):
    # IMGPConfig refuses proposal='lattice' with the graph gate; the proposal itself refuses
    # a model built another way rather than reading a lattice it does not have.
    from imgp_mapping.models.imgp.samplers.proposals import lattice_proposal
    model = IMGPMap(IMGPConfig(**SMALL, gate_backend='graph', sampler='parallel',
                               proposal='shares'), rng=np.random.default_rng(0))
    model.add(obs)
    units = np.arange(3)
    k0 = np.array([model.book.expert_of(int(u)) for u in units])
    with pytest.raises(IMGPError, match="proposal 'lattice' draws from the field gate, not "
                                        "'DirichletGate'"):
        lattice_proposal(model, units, k0, k0.copy(), np.full(3, 10.0))


def test_the_lattice_proposal_moves_a_lone_unit_no_field_reaches_by_the_nearest_rule():
    # A hit 40 m from the room, its beam's free segment with it: one unit, alone in its own
    # expert, which no other unit's field reaches (T(u) = S_u). The lattice draw can only give
    # its own expert back; the proposal takes the gate prior's nearest-unit rule instead
    # (shares_proposal): the expert of the nearest other observation, with Eq. 16's prior
    # n / (n + alpha) against staying alone, alpha / (n + alpha).
    from imgp_mapping.models.imgp.samplers.proposals import lattice_proposal
    room = room_beams()
    beams = Beams(np.vstack([room.origins, [[40.0, 40.0]]]),
                  np.vstack([room.endpoints, [[40.0, 41.0]]]), np.append(room.hit, True))
    far_obs = beams_to_observations(beams, stop_short=0.1)
    model = IMGPMap(IMGPConfig(**SMALL, sampler='parallel', proposal='lattice'),
                    rng=np.random.default_rng(5))
    model.add(far_obs)
    book = model.book
    is_far = np.all(far_obs.start > 30.0, axis=1)
    u = next(v for v in range(model.n_units) if is_far[book.units[v]].all())
    members = book.units[u]
    assert sorted(np.flatnonzero(is_far).tolist()) == sorted(members.tolist())
    k_far = book.expert_of(u)
    assert book.members[k_far].shape[0] == members.shape[0]  # alone in its expert
    _, total = model.gate.draw_experts(np.array([u]), np.random.default_rng(0))
    assert total[0] == pytest.approx(model.gate.self_shares(np.array([u]))[0])

    # The nearest other observation, point to segment, from the far unit's end points.
    def distance(p, a, b):
        d = b - a
        t = np.clip((p - a) @ d / max(d @ d, 1e-300), 0.0, 1.0)
        return float(np.linalg.norm(p - (a + t * d)))

    ends = np.vstack([far_obs.start[members], far_obs.end[members]])
    room_obs = np.flatnonzero(~is_far)
    nearest = room_obs[np.argmin([min(distance(p, far_obs.start[i], far_obs.end[i])
                                      for p in ends) for i in room_obs])]
    k_near = int(book.labels[nearest])
    assert k_near >= 0 and k_near != k_far
    n = float(book.n_assigned - members.shape[0])
    alpha = model.config.alpha
    for seed in range(40):
        model.rng = np.random.default_rng(seed)
        # current -1: a lone unit's state is the new expert (as MetropolisSampler passes it).
        proposal, log_q, valid = lattice_proposal(model, np.array([u]), np.array([k_far]),
                                                  np.array([-1]), np.array([n]))
        assert proposal.tolist() == [k_near] and valid.tolist() == [True], seed
        # log((1 - p(stay alone)) / (1 - p(join))) = log(n / alpha)
        assert log_q[0] == pytest.approx(math.log(n / alpha), rel=1e-12)
