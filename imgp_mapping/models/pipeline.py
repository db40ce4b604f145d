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
The one loop that runs a map model (Alg. 1, lines 5-11), offline and online alike.

:func:`run_pipeline` adds the data to a :class:`~imgp_mapping.models.base.MapModel`, then
repeats :func:`iterate_once` until the median map converges or ``max_iterations`` is reached:
one step of the model (a Gibbs sweep and expert training, lines 6-7), the prediction of the
grid (lines 8-9) by :func:`predict_map`, in blocks over a prediction mask, and the element-wise
median of :class:`~imgp_mapping.models.median.MedianMap` (lines 10-11). A deterministic model
runs once and its map is taken as it is. ``reproduce``, ``map-log``, ``bench`` and the online
session (one :func:`iterate_once` per step) all run their models through here.

Timings per phase: the model's own (``'clustering'``, ``'learning'``) and ``'prediction'``
(the prediction and the median), in seconds.

"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time
from typing import Callable

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, Observations
from imgp_mapping.models.base import MapModel, ModelError, UNOBSERVED_VARIANCE
from imgp_mapping.models.median import MedianMap
import numpy as np
from numpy.typing import NDArray

__all__ = ['IterationRecord', 'PipelineResult', 'iterate_once', 'predict_map', 'run_pipeline']

#: ``(cells done, cells to do)`` after each predicted block
BlockCallback = Callable[[int, int], None]


def predict_map(model: MapModel, grid: GridSpec, mask: NDArray[np.bool_] | None = None, *,
                block: int | None = None, variance_floor: float = UNOBSERVED_VARIANCE,
                on_block: BlockCallback | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Predict the cells of ``mask`` in blocks; the others read 0.5 with a large variance.

    Parameters
    ----------
    model
        the map model.
    grid
        the grid.
    mask
        ``(H, W)`` cells to predict (:func:`imgp_mapping.geometry.coverage.prediction_mask`);
        None for every cell.
    block
        cells per call of the model (bounds memory); None: all at once.
    variance_floor
        a cell outside the mask gets the largest predicted variance, at least this
        (``-inf``: the largest predicted variance itself); 1 when no cell was predicted.
    on_block
        called after each block with the cells done and the cells to do.

    Returns
    -------
    prob, var
        ``(H, W)`` occupancy probability and latent variance.

    """
    if block is not None and block < 1:
        msg = f'block must be None or >= 1, got {block!r}'
        raise ModelError(msg)
    if mask is None and block is None:
        prob, var = model.predict(grid)
        if on_block is not None:
            on_block(grid.size, grid.size)
        return (np.asarray(prob, dtype=float).reshape(grid.shape),
                np.asarray(var, dtype=float).reshape(grid.shape))
    flat = (np.arange(grid.size, dtype=np.intp) if mask is None
            else np.flatnonzero(np.asarray(mask, dtype=bool).ravel()))
    n = int(flat.shape[0])
    step = n if block is None else block
    prob_out = np.full(grid.size, 0.5)
    var_out = np.full(grid.size, UNOBSERVED_VARIANCE)
    for s in range(0, n, max(step, 1)):
        cells = flat[s:s + step]
        p, v = model.predict(grid, cells)
        prob_out[cells] = np.asarray(p, dtype=float)
        var_out[cells] = np.asarray(v, dtype=float)
        if on_block is not None:
            on_block(min(s + step, n), n)
    if 0 < n < grid.size:
        outside = np.ones(grid.size, dtype=bool)
        outside[flat] = False
        var_out[outside] = max(variance_floor, float(np.nanmax(var_out[flat])))
    return prob_out.reshape(grid.shape), var_out.reshape(grid.shape)


@dataclass(frozen=True)
class IterationRecord:
    """
    What one iteration of the pipeline did.

    Attributes
    ----------
    iteration
        1 for the first iteration.
    timings
        seconds per phase: the model's (``'clustering'``, ``'learning'``) and
        ``'prediction'`` (prediction and median).
    change
        mean absolute change of the median map (``inf`` until it holds two maps, and always
        for a deterministic model).
    n_experts
        experts after the iteration.
    stats
        the model's counts of the iteration (:attr:`MapModel.stats`).

    """

    iteration: int
    timings: dict[str, float]
    change: float
    n_experts: int
    stats: dict[str, int] = field(default_factory=dict)


def iterate_once(model: MapModel, grid: GridSpec, *, median: MedianMap | None,
                 iteration: int = 1, mask: NDArray[np.bool_] | None = None,
                 block: int | None = None, variance_floor: float = UNOBSERVED_VARIANCE,
                 on_block: BlockCallback | None = None,
                 should_stop: Callable[[], bool] | None = None
                 ) -> tuple[IterationRecord, NDArray[np.float64], NDArray[np.float64]] | None:
    """
    Run one iteration: a model step, the grid's prediction, the median (Alg. 1, lines 6-10).

    Parameters
    ----------
    model
        the map model, holding data.
    grid, mask, block, variance_floor, on_block
        the prediction, see :func:`predict_map`.
    median
        the median the map joins (None, or a deterministic model: the map as predicted).
    iteration
        number of the iteration, for the record.
    should_stop
        polled between the model step and the prediction: True ends the iteration early.

    Returns
    -------
    record, prob, var
        what the iteration did and the ``(H, W)`` maps (the median's when there is one), or
        None when it was stopped.

    """
    timings = {k: float(v) for k, v in model.iterate().items()}
    if should_stop is not None and should_stop():
        return None
    t0 = time.perf_counter()
    prob, var = predict_map(model, grid, mask, block=block, variance_floor=variance_floor,
                            on_block=on_block)
    change = math.inf
    if median is not None and not model.deterministic:
        change = median.update(prob, var)
        prob, var = median.probability, median.variance
    timings['prediction'] = time.perf_counter() - t0
    record = IterationRecord(iteration=iteration, timings=timings, change=change,
                             n_experts=int(model.n_experts), stats=dict(model.stats))
    return record, prob, var


@dataclass(frozen=True)
class PipelineResult:
    """
    Outcome of :func:`run_pipeline`.

    Attributes
    ----------
    probability
        ``(H, W)`` occupancy probability (the median map, for a sampling model).
    variance
        ``(H, W)`` latent variance (likewise).
    converged
        the median converged before the iteration cap (always True for a deterministic model).
    setup_s
        seconds of :meth:`MapModel.add` (OM_IMGP: the initial partition and training, Alg. 1,
        lines 3-4).
    history
        one record per iteration.
    model
        the model, fitted.

    """

    probability: NDArray[np.float64]
    variance: NDArray[np.float64]
    converged: bool
    setup_s: float
    history: list[IterationRecord]
    model: MapModel

    @property
    def iterations(self) -> int:
        """Return the number of iterations run."""
        return len(self.history)

    def totals(self) -> dict[str, float]:
        """Return seconds per phase summed over the iterations."""
        out: dict[str, float] = {}
        for record in self.history:
            for phase, seconds in record.timings.items():
                out[phase] = out.get(phase, 0.0) + seconds
        return out

    def per_iteration(self, phases: tuple[str, ...] | None = None) -> dict[str, float]:
        """Return mean seconds per iteration of ``phases`` (default: all) and their ``total``."""
        totals = self.totals()
        names = tuple(totals) if phases is None else phases
        means = {k: totals.get(k, 0.0) / max(self.iterations, 1) for k in names}
        means['total'] = sum(means.values())
        return means


def run_pipeline(model: MapModel, grid: GridSpec, observations: Observations, *,
                 beams: Beams | None = None, median: MedianMap | None = None,
                 max_iterations: int = 1, mask: NDArray[np.bool_] | None = None,
                 block: int | None = None, variance_floor: float = UNOBSERVED_VARIANCE,
                 on_block: BlockCallback | None = None,
                 on_iteration: Callable[[IterationRecord], None] | None = None
                 ) -> PipelineResult:
    """
    Map data with a model (Alg. 1): add it, then iterate until the median map converges.

    Parameters
    ----------
    model
        a fresh map model.
    grid
        the grid to map.
    observations, beams
        the data, see :meth:`MapModel.add`.
    median
        the median over the iterations' maps, with its burn-in and convergence test; needed
        unless the model is deterministic.
    max_iterations
        iteration cap (a deterministic model runs once).
    mask, block, variance_floor, on_block
        the prediction, see :func:`predict_map`.
    on_iteration
        called after each iteration with its record (progress bars).

    Returns
    -------
    PipelineResult
        the maps, the iterations and their timings.

    """
    if not model.deterministic and median is None:
        msg = f'a sampling model needs a median map (model {type(model).__name__!r})'
        raise ModelError(msg)
    if max_iterations < 1:
        msg = f'max_iterations must be >= 1, got {max_iterations!r}'
        raise ModelError(msg)
    t0 = time.perf_counter()
    model.add(beams, observations)
    setup = time.perf_counter() - t0
    history: list[IterationRecord] = []
    prob = var = np.full(grid.shape, 0.5)
    for it in range(1 if model.deterministic else max_iterations):
        done = iterate_once(model, grid, median=median, iteration=it + 1, mask=mask,
                            block=block, variance_floor=variance_floor, on_block=on_block)
        assert done is not None  # nothing asks it to stop
        record, prob, var = done
        history.append(record)
        if on_iteration is not None:
            on_iteration(record)
        if median is not None and median.converged:
            break
    converged = model.deterministic or (median is not None and median.converged)
    return PipelineResult(probability=prob, variance=var, converged=converged,
                          setup_s=setup, history=history, model=model)
