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


"""OM_GP end to end on a small room seen by three scans."""

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, beams_to_observations
from imgp_mapping.gp.expert import GPExpert, Hyperparameters
from imgp_mapping.gp.quadrature import QuadratureConfig
from imgp_mapping.models.omgp import OMGP, OMGPConfig, OMGPError
import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

ROOM = (0.0, 0.0, 6.0, 4.0)   # walls on the rectangle's sides [m]


def room_beams():
    """Return scans from three poses in a 6 m x 4 m room, 5 m range (no return beyond)."""
    x0, y0, x1, y1 = ROOM
    origins, ends, hit = [], [], []
    for ox, oy in [(1.5, 1.5), (3.0, 2.5), (4.5, 1.2)]:
        for th in np.linspace(0.0, 2.0 * np.pi, 13, endpoint=False):
            d = np.array([np.cos(th), np.sin(th)])
            with np.errstate(divide='ignore'):
                tx = np.where(d[0] > 0, (x1 - ox) / d[0], (x0 - ox) / d[0])
                ty = np.where(d[1] > 0, (y1 - oy) / d[1], (y0 - oy) / d[1])
            t = float(np.nanmin([tx if np.isfinite(tx) else np.inf,
                                 ty if np.isfinite(ty) else np.inf]))
            returned = t <= 5.0
            origins.append((ox, oy))
            ends.append((ox, oy) + min(t, 5.0) * d)
            hit.append(returned)
    return Beams(np.array(origins), np.array(ends), np.array(hit))


def truth(grid):
    c = grid.cell_centers()
    x0, y0, x1, y1 = ROOM
    near = np.minimum.reduce([np.abs(c[:, 0] - x0), np.abs(c[:, 0] - x1),
                              np.abs(c[:, 1] - y0), np.abs(c[:, 1] - y1)])
    return near <= 0.5 * grid.resolution


def test_predict_before_fit_raises():
    with pytest.raises(OMGPError):
        OMGP().predict(np.zeros((2, 2)))


@pytest.mark.parametrize('form', ['integral', 'mean'])
def test_room_map(form):
    obs = beams_to_observations(room_beams(), stop_short=0.1, segment_form=form)
    grid = GridSpec.covering(-0.5, -0.5, 6.5, 4.5, 0.25)
    model = OMGP(OMGPConfig(hyper=Hyperparameters(1.0, 1.0, 0.1), max_iter=20)).fit(obs)
    prob, var = model.predict(grid.cell_centers())
    assert prob.shape == var.shape == (grid.size,)
    assert np.all((prob >= 0) & (prob <= 1)) and np.all(var >= 0)
    assert set(model.timings) == {'learning', 'prediction'}
    assert model.plsc.alpha > 0
    inside = np.all((grid.cell_centers() > 0.3) & (grid.cell_centers() < [5.7, 3.7]), axis=1)
    gt = truth(grid)
    # Walls are likelier occupied than the free room interior, and ranking is good overall.
    assert prob[gt].mean() > prob[inside].mean() + 0.2
    keep = gt | inside
    assert roc_auc_score(gt[keep], prob[keep]) > 0.9


def test_learning_on_a_coarse_quadrature_agrees_with_the_fine():
    obs = beams_to_observations(room_beams(), stop_short=0.1)
    # 5 nodes per panel, not 7; the 3-node rule of the Eq. 17 sweeps learns l = 1.7 m here,
    # against 5.3 m on the fine nodes.
    coarse_rule = QuadratureConfig(panel_nodes=5)
    fine = OMGP(OMGPConfig(max_iter=20)).fit(obs)
    coarse = OMGP(OMGPConfig(learning_quadrature=coarse_rule, max_iter=20)).fit(obs)
    # The coarse branch: theta of an expert fitted on the coarse nodes, the final factor and
    # the prediction on the fine ones, not fitted again.
    learner = GPExpert(obs, quadrature=coarse_rule)
    learner.fit(max_iter=20)
    assert coarse.expert.hyper == learner.hyper != fine.expert.hyper
    assert coarse.expert.quadrature == fine.expert.quadrature == QuadratureConfig()
    final = GPExpert(obs, hyper=learner.hyper)
    assert coarse.expert.nlml() == pytest.approx(final.nlml(), rel=1e-12)
    assert coarse.expert.hyper.length_scale == pytest.approx(fine.expert.hyper.length_scale,
                                                             rel=0.15)
    # On the fine nodes the fine fit is the better optimum, the coarse one close to it.
    assert fine.expert.nlml() <= coarse.expert.nlml() <= fine.expert.nlml() + 1.0
    pts = np.array([[3.0, 2.0], [0.0, 2.0], [6.0, 1.0]])
    np.testing.assert_allclose(coarse.predict(pts)[0], fine.predict(pts)[0], atol=0.15)


def test_the_squashing_can_be_fitted_at_points_along_the_free_segments():
    from imgp_mapping.gp.plsc import plsc_from_expert

    obs = beams_to_observations(room_beams(), stop_short=0.1)
    hyper = Hyperparameters(1.0, 1.0, 0.1)
    segments = OMGP(OMGPConfig(hyper=hyper, max_iter=0)).fit(obs)
    points = OMGP(OMGPConfig(hyper=hyper, max_iter=0, plsc_free='points')).fit(obs)
    assert segments.expert is not None and points.expert is not None
    assert segments.plsc == plsc_from_expert(segments.expert)
    assert points.plsc == plsc_from_expert(points.expert, 'points') != segments.plsc
