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

"""The one method pipeline: block prediction over a mask, the loop, the models by name."""

from __future__ import annotations

import math
from typing import Mapping

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, Observations
from imgp_mapping.models.adapters import make_model, METHODS, OGMModel
from imgp_mapping.models.base import cell_centres, ModelError, UNOBSERVED_VARIANCE
from imgp_mapping.models.median import MedianMap
from imgp_mapping.models.ogm import OccupancyGridMap
from imgp_mapping.models.pipeline import iterate_once, predict_map, run_pipeline
import numpy as np
from numpy.typing import NDArray
import pytest

GRID = GridSpec(-1.0, 0.5, 0.25, 7, 5)


class Ramp:
    """A sampling model whose map at cell ``(x, y)`` is ``x + y + noise`` of its iteration."""

    deterministic = False
    n_experts = 2

    def __init__(self, noise: list[float]) -> None:
        self.noise = noise
        self.iterations = 0
        self.calls: list[int] = []
        self.added = 0

    @property
    def stats(self) -> Mapping[str, int]:
        return {'moves': self.iterations}

    def add(self, beams: Beams | None, observations: Observations) -> None:
        self.added += len(observations)

    def iterate(self) -> dict[str, float]:
        self.iterations += 1
        return {'learning': 0.5}

    def predict(self, grid: GridSpec, cells: NDArray[np.intp] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        xy = cell_centres(grid, cells)
        self.calls.append(xy.shape[0])
        shift = self.noise[min(self.iterations, len(self.noise)) - 1]
        return xy.sum(axis=1) + shift, np.abs(xy[:, 0]) + 0.1


def test_cell_centres_are_the_grids_to_the_bit() -> None:
    cells = np.array([0, 3, 6, 7, 20, 34], dtype=np.intp)
    np.testing.assert_array_equal(cell_centres(GRID, cells), GRID.cell_centers()[cells])
    np.testing.assert_array_equal(cell_centres(GRID, None), GRID.cell_centers())


def test_blocks_over_a_mask_predict_what_one_call_does_and_fill_the_rest() -> None:
    model = Ramp([0.0])
    model.iterate()
    full_p, full_v = predict_map(model, GRID)
    mask = np.zeros(GRID.shape, dtype=bool)
    mask[1:4, 2:6] = True
    done: list[tuple[int, int]] = []
    p, v = predict_map(model, GRID, mask, block=5, variance_floor=-math.inf,
                       on_block=lambda a, b: done.append((a, b)))
    assert model.calls[1:] == [5, 5, 2] and done == [(5, 12), (10, 12), (12, 12)]
    np.testing.assert_array_equal(p[mask], full_p[mask])
    np.testing.assert_array_equal(v[mask], full_v[mask])
    assert np.all(p[~mask] == 0.5) and np.all(v[~mask] == full_v[mask].max())
    # With the default floor, unpredicted cells read as unknown whatever was predicted.
    _, v = predict_map(model, GRID, mask)
    assert np.all(v[~mask] == max(UNOBSERVED_VARIANCE, full_v[mask].max()))
    p, v = predict_map(model, GRID, np.zeros(GRID.shape, dtype=bool), variance_floor=-math.inf)
    assert np.all(p == 0.5) and np.all(v == UNOBSERVED_VARIANCE)
    with pytest.raises(ModelError, match='block'):
        predict_map(model, GRID, mask, block=0)


def test_the_loop_stops_when_the_median_converges_and_times_each_phase() -> None:
    model = Ramp([0.3, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    median = MedianMap(GRID.shape, burn_in=1, tolerance=1e-6, min_samples=3)
    seen: list[int] = []
    run = run_pipeline(model, GRID, Observations.empty(), median=median, max_iterations=20,
                       on_iteration=lambda r: seen.append(r.iteration))
    assert model.added == 0 and run.converged
    # Kept maps from iteration 2 on; the median stops moving once zeros outnumber the rest.
    assert 3 < run.iterations < 20 and seen == list(range(1, run.iterations + 1))
    np.testing.assert_allclose(run.probability, GRID.cell_centers().sum(axis=1).reshape(
        GRID.shape), atol=1e-6)
    assert [r.stats['moves'] for r in run.history] == seen
    assert math.isinf(run.history[0].change) and run.history[-1].change < 1e-6
    totals = run.totals()
    assert totals['learning'] == pytest.approx(0.5 * run.iterations)
    means = run.per_iteration(('learning', 'prediction'))
    assert means['learning'] == pytest.approx(0.5)
    assert means['total'] == pytest.approx(means['learning'] + means['prediction'])


def test_the_loop_stops_at_the_cap_and_a_sampling_model_needs_a_median() -> None:
    median = MedianMap(GRID.shape, burn_in=0, tolerance=0.0, min_samples=1)
    run = run_pipeline(Ramp([0.1, 0.2]), GRID, Observations.empty(), median=median,
                       max_iterations=4)
    assert run.iterations == 4 and not run.converged
    with pytest.raises(ModelError, match='median'):
        run_pipeline(Ramp([0.0]), GRID, Observations.empty(), max_iterations=2)
    with pytest.raises(ModelError, match='max_iterations'):
        run_pipeline(Ramp([0.0]), GRID, Observations.empty(), median=median, max_iterations=0)


def test_a_stopped_iteration_predicts_nothing() -> None:
    model = Ramp([0.0])
    median = MedianMap(GRID.shape, burn_in=0)
    assert iterate_once(model, GRID, median=median, should_stop=lambda: True) is None
    assert model.calls == [] and median.updates == 0


def _beams() -> Beams:
    origins = np.array([[-0.9, 0.6], [-0.9, 0.6], [0.5, 1.5]])
    ends = np.array([[0.6, 1.6], [0.7, 0.6], [0.5, 1.1]])
    return Beams(origins, ends, np.array([True, False, True]))


def test_the_grid_model_is_the_log_odds_grid_and_runs_once() -> None:
    model = make_model('ogm', rng=np.random.default_rng(0))
    run = run_pipeline(model, GRID, Observations.empty(), beams=_beams(), max_iterations=9)
    ogm = OccupancyGridMap(GRID)
    ogm.update(_beams())
    want = ogm.probability()
    assert run.iterations == 1 and run.converged
    np.testing.assert_array_equal(run.probability, want)
    seen = ogm.observed()
    np.testing.assert_array_equal(run.variance[seen], (want * (1 - want))[seen])
    assert np.all(run.variance[~seen] == UNOBSERVED_VARIANCE)
    # Another grid: the beams are counted again on it.
    assert isinstance(model, OGMModel)
    other = GridSpec(-1.0, 0.5, 0.5, 4, 3)
    p, _ = model.predict(other)
    assert p.shape == (other.size,) and model.grid_map.grid == other
    with pytest.raises(ModelError, match='beams'):
        OGMModel().add(None, Observations.empty())


def test_models_by_name() -> None:
    assert METHODS == ('ogm', 'gp', 'imgp')
    assert make_model('imgp', rng=np.random.default_rng(0)).deterministic is False
    assert make_model('gp', rng=np.random.default_rng(0)).deterministic is True
    with pytest.raises(ModelError, match="'nope'"):
        make_model('nope', rng=np.random.default_rng(0))
