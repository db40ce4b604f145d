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

"""
The grid and OM_GP behind the map-model interface: what they count, fit and refit, and when.

The references are the wrapped classes driven directly: the log-odds grid updated with each
batch once, OM_GP fitted on every observation added. A model that counted a batch twice,
refitted on the last batch alone or not at all, or read cells from the wrong place fails.
"""

from __future__ import annotations

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, beams_to_observations, Observations
from imgp_mapping.models.adapters import GPModel, make_model, OGMModel
from imgp_mapping.models.base import ModelError, UNOBSERVED_VARIANCE
from imgp_mapping.models.ogm import OccupancyGridMap, SensorModel
from imgp_mapping.models.omgp import OMGP, OMGPConfig
import numpy as np
import pytest

GRID = GridSpec(-0.5, -0.5, 0.5, 14, 10)
CELLS = np.array([0, 3, 17, 44, 139, 70], dtype=np.intp)


def _fan(x: float, y: float, n: int = 7, r: float = 3.0, seed: int = 0) -> Beams:
    """Return ``n`` beams from ``(x, y)`` over a half circle; every third has no return."""
    th = np.linspace(0.0, np.pi, n) + np.random.default_rng(seed).normal(0.0, 0.05, n)
    ends = np.column_stack([x + r * np.cos(th), y + r * np.sin(th)])
    return Beams(np.tile([x, y], (n, 1)), ends, np.arange(n) % 3 != 2)


def _grid_of(*batches: Beams, model: SensorModel = SensorModel()) -> OccupancyGridMap:
    ogm = OccupancyGridMap(GRID, p_hit=model.p_hit, p_miss=model.p_miss, clamp=model.clamp)
    for b in batches:
        ogm.update(b)
    return ogm


def test_the_grid_counts_each_batch_once_however_often_it_predicts() -> None:
    model = OGMModel(SensorModel(p_hit=0.8, p_miss=0.3, clamp=(0.01, 0.99)))
    first, second = _fan(2.0, 1.0), _fan(4.0, 1.5, seed=1)
    model.add(first, Observations.empty())
    assert model.iterate() == {} and model.stats == {}
    p1, _ = model.predict(GRID)
    again, _ = model.predict(GRID)
    # a second prediction with nothing new counts nothing again
    np.testing.assert_array_equal(again, p1)
    np.testing.assert_array_equal(p1, _grid_of(first, model=model.config).probability().ravel())
    model.add(second, Observations.empty())
    p2, v2 = model.predict(GRID)
    want = _grid_of(first, second, model=model.config)
    np.testing.assert_array_equal(p2, want.probability().ravel())
    assert not np.array_equal(p2, p1)
    seen = want.observed().ravel()
    np.testing.assert_array_equal(v2[seen], (p2 * (1 - p2))[seen])
    assert np.all(v2[~seen] == UNOBSERVED_VARIANCE)
    assert model.grid_map.grid == GRID


def test_the_grid_reads_the_cells_asked_for() -> None:
    model = make_model('ogm', rng=np.random.default_rng(0))
    model.add(_fan(2.0, 1.0), Observations.empty())
    p, v = model.predict(GRID)
    pc, vc = model.predict(GRID, CELLS)
    np.testing.assert_array_equal(pc, p[CELLS])
    np.testing.assert_array_equal(vc, v[CELLS])


def test_the_grid_map_exists_only_after_a_prediction() -> None:
    model = OGMModel()
    model.add(_fan(2.0, 1.0), Observations.empty())
    with pytest.raises(ModelError, match=r'predict before reading the map \(1 beam batches'):
        _ = model.grid_map


def _obs(*batches: Beams) -> list[Observations]:
    return [beams_to_observations(b, stop_short=0.1) for b in batches]


CONFIG = OMGPConfig(max_iter=8)


def _reference(parts: list[Observations]) -> OMGP:
    return OMGP(CONFIG).fit(Observations.concat(parts))


def test_om_gp_fits_once_on_everything_added_and_refits_only_on_new_data() -> None:
    a, b, c = _obs(_fan(2.0, 1.0), _fan(4.0, 1.5, seed=1), _fan(3.0, 3.0, seed=2))
    model = GPModel(CONFIG)
    assert model.deterministic and model.n_experts == 1 and model.stats == {}
    model.add(None, a)
    model.add(None, b)
    timings = model.iterate()
    assert set(timings) == {'learning'} and timings['learning'] >= 0.0
    fitted = model.model
    p, v = model.predict(GRID)
    wp, wv = _reference([a, b]).predict(GRID.cell_centers())
    np.testing.assert_allclose(p, wp, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(v, wv, rtol=1e-12, atol=1e-12)
    # nothing new: no refit, the same model
    assert model.iterate() == {} and model.model is fitted
    model.add(None, c)
    assert set(model.iterate()) == {'learning'} and model.model is not fitted
    p3, _ = model.predict(GRID)
    np.testing.assert_allclose(p3, _reference([a, b, c]).predict(GRID.cell_centers())[0],
                               rtol=1e-12, atol=1e-12)
    assert not np.allclose(p3, p)


def test_om_gp_reads_the_cells_asked_for() -> None:
    (a,) = _obs(_fan(2.0, 1.0))
    model = make_model('gp', CONFIG, rng=np.random.default_rng(0))
    model.add(None, a)
    model.iterate()
    p, v = model.predict(GRID)
    pc, vc = model.predict(GRID, CELLS)
    np.testing.assert_allclose(pc, p[CELLS], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(vc, v[CELLS], rtol=1e-12, atol=1e-14)


def test_om_gp_needs_observations_and_a_fit_before_it_predicts() -> None:
    model = GPModel()
    with pytest.raises(ModelError, match='no observations'):
        model.iterate()
    model.add(None, Observations.empty())
    with pytest.raises(ModelError, match=r'iterate before reading the model \(1 batches'):
        _ = model.model
    with pytest.raises(ModelError, match='iterate before'):
        model.predict(GRID)
