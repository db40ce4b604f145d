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

"""A local step touches only what lies within the gate's reach of what changed."""

from imgp_mapping.geometry.observations import Beams, beams_to_observations, Observations
from imgp_mapping.models.imgp import IMGPConfig, IMGPMap
from imgp_mapping.models.imgp.local import LocalSteps
import numpy as np
import pytest

SMALL = {'alpha': 5.0, 'phi': 1.0, 'learn_iters': 2, 'initial_learn_iters': 5,
         'min_expert_size': 8, 'initial_expert_size': 10, 'max_expert_size': 0}


def room(x0, poses, seed):
    """Beams from ``poses`` x positions in a 6 m x 4 m room whose corner is at ``(x0, 0)``."""
    rng = np.random.default_rng(seed)
    origins, ends = [], []
    for px in poses:
        o = np.array([x0 + px, 1.0 + 2.0 * rng.random()])
        ang = np.linspace(-np.pi, np.pi, 24, endpoint=False) + 0.1 * rng.random()
        d = np.column_stack([np.cos(ang), np.sin(ang)])
        with np.errstate(divide='ignore'):
            tx = np.where(d[:, 0] > 0, (x0 + 6.0 - o[0]) / d[:, 0], (x0 - o[0]) / d[:, 0])
            ty = np.where(d[:, 1] > 0, (4.0 - o[1]) / d[:, 1], -o[1] / d[:, 1])
        origins.append(np.broadcast_to(o, d.shape))
        ends.append(o + np.minimum(tx, ty)[:, None] * d)
    o, e = np.concatenate(origins), np.concatenate(ends)
    return beams_to_observations(Beams(o, e, np.ones(o.shape[0], dtype=bool)), stop_short=0.1)


@pytest.mark.parametrize('sampler', ['metropolis', 'parallel'])
def test_a_local_step_leaves_what_is_beyond_the_gates_reach_alone(sampler):
    # Two rooms 40 m apart; then new beams in the first one only.
    cfg = IMGPConfig(**SMALL, sampler=sampler)
    model = IMGPMap(cfg, rng=np.random.default_rng(0))
    model.add(Observations.concat([room(0.0, [1.5, 3.0], 1), room(40.0, [1.5, 3.0, 4.5], 2)]))
    for _ in range(3):
        model.iterate()
    steps = LocalSteps(model, background=0, settle=1)
    steps.step()  # the units it has not seen are new to it: all of them, swept once
    far_units = [u for u in range(model.n_units)
                 if model.book.obs.start[model.book.units[u][0], 0] > 20.0]
    far_experts = {model.book.expert_of(u) for u in far_units}
    assert far_experts.isdisjoint({model.book.expert_of(u) for u in range(model.n_units)
                                   if u not in set(far_units)})
    hyper = {k: model.book.experts[k].hyper for k in far_experts}
    probe = np.column_stack([np.linspace(40.5, 45.5, 30), np.linspace(0.5, 3.5, 30)])
    before = model.predict_latent(probe, mode='mixture')
    labels = model.labels
    model.add(room(0.0, [4.5], 3))  # new data near x = 0..6 only
    done = steps.step()
    assert done.stats.updated > 0
    assert done.region.shape[0] > 0 and done.region[:, 0].max() < 6.0 + steps.reach
    assert done.fresh.shape[0] > 0 and done.fresh[:, 0].max() <= 6.0 + 1e-9
    after = model.predict_latent(probe, mode='mixture')
    # the far room's latent predictive distribution did not change (its probability may, by
    # the pooled squashing of Eq. 8 refitted to every expert: the one global part)
    assert np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1])
    far_obs = np.concatenate([model.book.units[u] for u in far_units])
    assert np.array_equal(model.labels[far_obs], labels[far_obs])
    assert all(model.book.experts[k].hyper == hyper[k] for k in far_experts)  # not trained
    # a background share reaches the far room again
    mixing = LocalSteps(model, background=10_000)
    assert mixing.step().stats.updated == model.n_units


def test_a_bounded_step_sweeps_the_least_swept_first_and_pays_every_sweep_owed():
    # Every unit is new to the steps, so each is owed `settle` sweeps; at most `limit` a step.
    model = IMGPMap(IMGPConfig(**SMALL, sampler='parallel'), rng=np.random.default_rng(0))
    model.add(Observations.concat([room(0.0, [1.5, 3.0], 1), room(40.0, [1.5, 3.0, 4.5], 2)]))
    n = model.n_units
    steps = LocalSteps(model, background=0, settle=2, limit=7)
    assert n > 3 * 7
    swept, owed = [], []
    while True:
        swept.append(steps.step().stats.updated)
        owed.append(steps.owed)
        if steps.owed == 0 or len(swept) > 100:
            break
    assert max(swept) == 7 and swept[-1] >= 1
    assert sum(swept) == 2 * n  # every sweep owed was paid, none twice
    # nobody had a second sweep before everybody had a first
    assert owed[:n // 7] == [n] * (n // 7)
    assert LocalSteps(model, background=0, settle=2).step().stats.updated == n  # no limit


def test_units_near_new_data_owe_nearby_sweeps_and_new_units_settle_sweeps():
    # Two rooms 40 m apart, known to the steps; then new beams in the first room.
    model = IMGPMap(IMGPConfig(**SMALL, sampler='parallel'), rng=np.random.default_rng(0))
    model.add(Observations.concat([room(0.0, [1.5, 3.0], 1), room(40.0, [1.5, 3.0, 4.5], 2)]))
    steps = LocalSteps(model, background=0, settle=4, nearby=1)
    steps.step()  # every unit is new to it
    while steps.owed:
        steps.step()
    old = model.n_units
    model.add(room(0.0, [4.5], 3))
    new = model.n_units - old
    swept = []
    while True:
        swept.append(steps.step().stats.updated)
        if steps.owed == 0 or len(swept) > 20:
            break
    # the first step sweeps the new units and the old ones of the first room, once each;
    # after it only the new ones are owed sweeps, three more each
    near = swept[0] - new
    assert 0 < near < old
    assert swept[1:] == [new] * 3
    # nearby 0: the old units near new data are owed as many sweeps as the new ones
    model.add(room(0.0, [2.0], 4))
    same = LocalSteps(model, background=0, settle=4)
    same.step()
    assert same.owed == model.n_units  # all of them were new to it: 3 sweeps still owed
    assert LocalSteps(model, background=0, settle=4, nearby=9).nearby == 4  # at most settle


def test_a_training_limit_trains_the_experts_waiting_longest_and_keeps_the_rest_owed():
    model = IMGPMap(IMGPConfig(**SMALL, sampler='parallel'), rng=np.random.default_rng(0))
    model.add(Observations.concat([room(0.0, [1.5, 3.0], 1), room(40.0, [1.5, 3.0, 4.5], 2)]))
    model.iterate()
    trainer = model.trainer
    fitted = []
    keys = sorted(k for k, e in model.book.experts.items() if e.n >= SMALL['min_expert_size'])
    assert len(keys) >= 4
    for k in keys:
        model.book.experts[k].fit = (lambda k: lambda max_iter: fitted.append(k))(k)
    model.book.dirty.update(keys)
    trainer.train(2, all_experts=False, changed_only=True, limit=3)
    assert len(fitted) == 3 and set(fitted) <= set(keys)
    waiting = set(keys) - set(fitted)
    again = fitted[0]
    fitted.clear()
    model.book.dirty.add(again)  # its data changed again
    trainer.train(2, all_experts=False, changed_only=True, limit=len(waiting))
    assert set(fitted) == waiting  # those that waited come first
    fitted.clear()
    trainer.train(2, all_experts=False, changed_only=True, limit=10)
    assert fitted == [again]  # then the one changed since; then nothing is owed
    fitted.clear()
    trainer.train(2, all_experts=False, changed_only=True, limit=10)
    assert fitted == []
    # an expert too small to train takes no turn from the others
    tiny = [k for k, e in model.book.experts.items() if e.n < SMALL['min_expert_size']]
    if tiny:
        model.book.dirty.update([tiny[0], keys[1]])
        trainer.train(2, all_experts=False, changed_only=True, limit=1)
        assert fitted == [keys[1]]
        fitted.clear()
    # no limit: every expert whose data changed, and none owed from before
    model.book.dirty.update(keys[:2])
    trainer.train(2, all_experts=False, changed_only=True)
    assert sorted(fitted) == keys[:2]


def test_a_trainer_pickled_before_the_training_limit_still_trains():
    import pickle

    model = IMGPMap(IMGPConfig(**SMALL, sampler='parallel'), rng=np.random.default_rng(0))
    model.add(room(0.0, [1.5, 3.0], 1))
    trainer = model.trainer
    del trainer._owed, trainer._round  # as a state file of the version before them
    restored = pickle.loads(pickle.dumps(model))
    restored.book.dirty.update(restored.book.experts)
    restored.trainer.train(1, all_experts=False, changed_only=True, limit=2)
    assert restored.trainer._owed  # the experts beyond the limit wait their turn


def test_a_squashing_limit_recomputes_the_moments_out_of_date_longest_and_keeps_the_rest(
        monkeypatch):
    from imgp_mapping.models.imgp import training

    model = IMGPMap(IMGPConfig(**SMALL, sampler='parallel'), rng=np.random.default_rng(0))
    model.add(Observations.concat([room(0.0, [1.5, 3.0], 1), room(40.0, [1.5, 3.0, 4.5], 2)]))
    model.iterate()
    trainer, book = model.trainer, model.book
    assert model.config.plsc == 'pooled'
    keys = sorted(k for k, e in book.experts.items() if e.n >= 2)
    assert len(keys) >= 5 and set(keys) <= trainer._loo_cache.keys()
    name = {id(e): k for k, e in book.experts.items()}
    computed = []
    real = training.class_moments

    def spy(expert, *args):
        computed.append(name[id(expert)])
        return real(expert, *args)

    monkeypatch.setattr(training, 'class_moments', spy)
    book.dirty.update(keys)
    trainer.train(0, all_experts=False, changed_only=True, plsc_limit=2)
    first = list(computed)
    assert len(first) == 2
    # the others keep their last moments in the pooled fit until their turn
    assert set(keys) <= trainer._loo_cache.keys()
    computed.clear()
    book.dirty.add(first[0])  # out of date again: it waits behind those waiting longer
    turns = []
    while True:
        trainer.train(0, all_experts=False, changed_only=True, plsc_limit=2)
        if not computed:
            break
        turns.append(list(computed))
        computed.clear()
    order = [k for turn in turns for k in turn]
    assert sorted(order[:-1]) == sorted(set(keys) - set(first)) and order[-1] == first[0]
    assert all(len(turn) <= 2 for turn in turns)
    # without a limit, every expert whose data changed at once, as before the option
    book.dirty.update(keys[:3])
    trainer.train(0, all_experts=False, changed_only=True)
    assert sorted(computed) == keys[:3] and not trainer._stale
