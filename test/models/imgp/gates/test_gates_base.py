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

"""The gate interface: both gates answer the mixture's questions alike and consistently."""

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.models.imgp import IMGPConfig, IMGPMap
import numpy as np
import pytest

from test_graph import random_obs

CONFIG = {'alpha': 5.0, 'phi': 1.0, 'initial_learn_iters': 0, 'initial_expert_size': 10,
          'max_expert_size': 0, 'units': 'observation'}


def far_apart(obs):
    """Return ``obs`` with one more point far from every other (no neighbour in the cut-off)."""
    lone = Observations(np.array([[60.0, 60.0]]), np.array([[60.0, 60.0]]), np.ones(1),
                        np.zeros(1, dtype=bool))
    return Observations.concat([obs, lone])


@pytest.mark.parametrize('backend', ['field', 'graph'])
def test_shares_of_many_units_are_the_shares_of_each(backend):
    model = IMGPMap(IMGPConfig(**CONFIG, gate_backend=backend), rng=np.random.default_rng(0))
    model.add(far_apart(random_obs(np.random.default_rng(1), n_points=40, n_segments=30)))
    book, gating = model.book, model.gating
    units = np.arange(model.n_units)
    own = np.array([book.expert_of(u) for u in units.tolist()])
    row, expert, share = gating.shares(units, own, book)
    assert np.all(np.diff(row) >= 0) and np.all(share > 0)
    for r, u in enumerate(units.tolist()):
        # A batch of one gives the unit's row of the batch (the field reads a few units
        # through their tiles, many expert by expert).
        _, ks, sh = gating.shares(np.array([u]), own[r:r + 1], book)
        sel = row == r
        assert expert[sel].tolist() == ks.tolist()
        np.testing.assert_allclose(share[sel], sh, rtol=1e-9, atol=1e-12)
    assert set(expert.tolist()) <= set(model.experts)
    # The far unit has no neighbour in the cut-off: Eq. 15's limit as the kernel vanishes
    # (the graph rescales the nearest neighbours' weights, the field takes the nearest unit).
    far = model.n_units - 1
    _, ks, sh = gating.shares(np.array([far]), np.array([book.expert_of(far)]), book)
    assert ks.size and np.sum(sh) > 0
    if backend == 'field':
        assert ks.tolist() == [book.expert_of(gating.backend.nearest_unit(far))]
        np.testing.assert_array_equal(sh, [1.0])


@pytest.mark.parametrize('backend', ['field', 'graph'])
def test_test_point_weights_are_a_distribution_over_experts(backend):
    model = IMGPMap(IMGPConfig(**CONFIG, gate_backend=backend), rng=np.random.default_rng(0))
    model.add(random_obs(np.random.default_rng(2), n_points=40, n_segments=30))
    points = np.random.default_rng(3).uniform(-1.0, 7.0, (200, 2))
    total = np.zeros(points.shape[0])
    for k, rows, g in model.gating.mixing_weights(points, model.book):
        assert k in model.experts and np.all(g > 0)
        total[rows] += g
    reached = total > 0
    np.testing.assert_allclose(total[reached], 1.0, rtol=1e-9)
    if backend == 'field':
        assert np.all(reached), 'a point beyond every window takes its nearest unit'
    chosen = model.gating.sample_experts(points, model.book, np.random.default_rng(4))
    assert chosen.shape == (points.shape[0],)
    assert set(chosen[reached].tolist()) <= set(model.experts)
