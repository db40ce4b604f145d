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
The mapping methods of ``map-log`` and ``bench``, run on a grid, and their progress bar.

Each ``run_*`` sets up one method's model (:mod:`imgp_mapping.models.adapters`), runs it
through the one pipeline (:func:`imgp_mapping.models.pipeline.run_pipeline`) and returns a
:data:`MethodOutput` with the method's report fields;
:func:`imgp_mapping.experiments.maplog.run_method` picks one by name. The GP methods predict
only the cells of a prediction mask (:func:`imgp_mapping.geometry.coverage.prediction_mask`),
in blocks of ``block`` cells that bound the memory; a cell outside it reads 0.5 with the
largest predicted variance.

"""

from __future__ import annotations

from dataclasses import asdict, replace
import math
import sys
import time
from typing import Any, Callable, Dict, Optional, TextIO, Tuple, TYPE_CHECKING

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, Observations
from imgp_mapping.models.pipeline import IterationRecord, run_pipeline
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from imgp_mapping.experiments.maplog import MapLogConfig  # maplog runs these methods

__all__ = ['MethodOutput', 'Progress', 'hyper_summary', 'run_baseline', 'run_gp', 'run_imgp',
           'run_ogm']

#: ``(probability (H, W), variance (H, W), observed or predicted cells (H, W) or None,
#: report fields)`` of a mapping method
MethodOutput = Tuple[NDArray[np.float64], NDArray[np.float64], Optional[NDArray[np.bool_]],
                     Dict[str, Any]]

#: map-log's cells outside the prediction mask get the largest predicted variance itself
_NO_FLOOR = -math.inf


class Progress:
    """A one-line progress bar on a text stream (stderr by default)."""

    def __init__(self, label: str, total: int, *, stream: TextIO | None = None,
                 enabled: bool = True, width: int = 30) -> None:
        self.label, self.total, self.width = label, max(int(total), 1), width
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.done = 0
        self._t0 = time.perf_counter()
        self._last = -1.0
        self._draw(force=True)

    def update(self, n: int = 1, *, note: str = '') -> None:
        """Advance by ``n`` steps."""
        self.done = min(self.done + n, self.total)
        self._draw(note=note)

    def close(self, note: str = '') -> None:
        """Finish the bar and end the line."""
        self.done = self.total
        self._draw(force=True, note=note)
        if self.enabled:
            self.stream.write('\n')
            self.stream.flush()

    def _draw(self, *, force: bool = False, note: str = '') -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.2 and self.done < self.total:
            return
        self._last = now
        frac = self.done / self.total
        bar = '#' * int(round(frac * self.width))
        self.stream.write(f'\r{self.label:<12} [{bar:<{self.width}}] {100 * frac:5.1f}% '
                          f'{now - self._t0:7.1f}s {note}')
        self.stream.flush()


def run_ogm(grid: GridSpec, beams: Beams, config: MapLogConfig, show: bool) -> MethodOutput:
    """Map beams with the log-odds grid; its variance is the Bernoulli ``p (1 - p)``."""
    from imgp_mapping.models.adapters import OGMModel

    t0 = time.perf_counter()
    bar = Progress('ogm', len(beams), enabled=show)
    model = OGMModel()
    run = run_pipeline(model, grid, Observations.empty(), beams=beams)
    bar.close()
    prob = run.probability
    observed = np.asarray(model.grid_map.observed(), dtype=bool)
    # Bernoulli everywhere, unobserved cells too (0.25), as map-log always wrote it.
    return prob, prob * (1.0 - prob), observed, {
        'time_s': {'prediction': time.perf_counter() - t0},
        'variance_kind': 'bernoulli p(1-p); the log-odds grid has no posterior variance'}


def run_baseline(method: str, grid: GridSpec, beams: Beams, config: MapLogConfig
                 ) -> MethodOutput:
    """Map beams with a baseline of :mod:`imgp_mapping.models.tiled`: 'counts' or 'tiled'."""
    from imgp_mapping.models.tiled import counting_grid, TiledGP, tiled_gp_map

    t0 = time.perf_counter()
    if method == 'counts':
        prob, var, seen = counting_grid(grid, beams)
        return prob, var, seen, {'time_s': {'prediction': time.perf_counter() - t0},
                                 'variance_kind': 'Beta(hits + 1, passes + 1) posterior'}
    baseline = TiledGP(stop_short=config.observations.stop_short)
    prob, var, predicted, extra = tiled_gp_map(beams, grid, baseline,
                                               rng=np.random.default_rng(config.seed))
    extra['time_s'] = {'prediction': time.perf_counter() - t0}
    extra['settings'] = asdict(baseline)
    return prob, var, predicted, extra


def run_gp(grid: GridSpec, obs: Observations, mask: NDArray[np.bool_], config: MapLogConfig,
           show: bool) -> MethodOutput:
    """Map observations with one GP (OM_GP), predicting the cells of ``mask``."""
    from imgp_mapping.gp.expert import cap_length_scale, floor_noise_var
    from imgp_mapping.models.adapters import GPModel
    from imgp_mapping.models.omgp import OMGPConfig

    if show:
        sys.stderr.write(f'gp: learning on {len(obs)} observations\n')
    # The experts' quadrature (5 nodes per panel instead of 7): the same AUC at about half the
    # cost on the scenario (docs/results.md, 'Against scikit-learn').
    gp_config = OMGPConfig(quadrature=config.experts.quadrature(),
                           plsc_free=config.experts.plsc_free)
    if math.isfinite(config.experts.max_length_scale):
        bounds, hyper = cap_length_scale(gp_config.bounds, gp_config.hyper,
                                         float(config.experts.max_length_scale))
        gp_config = replace(gp_config, bounds=bounds, hyper=hyper)
    if config.experts.min_noise_var > 0:
        bounds, hyper = floor_noise_var(gp_config.bounds, gp_config.hyper,
                                        float(config.experts.min_noise_var))
        gp_config = replace(gp_config, bounds=bounds, hyper=hyper)
    model = GPModel(gp_config)
    bars: list[Progress] = []

    def on_block(done: int, total: int) -> None:
        if not bars:
            bars.append(Progress('gp predict', total, enabled=show))
        bars[0].update(done - bars[0].done)

    run = run_pipeline(model, grid, obs, mask=mask, block=config.block,
                       variance_floor=_NO_FLOOR, on_block=on_block)
    for bar in bars:
        bar.close()
    totals = run.totals()
    fitted = getattr(model.model.expert, 'hyper', None)
    return run.probability, run.variance, None, {
        'experts': 1, 'iterations': 1,
        'time_s': {'learning': totals.get('learning', 0.0),
                   'prediction': totals.get('prediction', 0.0)},
        'hyperparameters': asdict(fitted) if fitted is not None else None}


#: ``on_map(iteration, probability, variance, observed)``: the median map after an iteration
OnMap = Callable[[int, NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]], None]


def run_imgp(grid: GridSpec, obs: Observations, mask: NDArray[np.bool_],
             config: MapLogConfig, show: bool, on_map: OnMap | None = None) -> MethodOutput:
    """
    Map observations with OM_IMGP (Alg. 1) until the median map converges.

    ``on_map`` is handed the median map after each iteration that has one (map-log's
    ``--mcap``).
    """
    from imgp_mapping.models.imgp import mixture

    rng = np.random.default_rng(config.seed)
    imgp_config = mixture.IMGPConfig.from_options(config)
    if show:
        sys.stderr.write(f'imgp: partition and initial training of {len(obs)} observations\n')
    model = mixture.IMGPModel(imgp_config, rng=rng)
    median = mixture.MedianMap(grid.shape, burn_in=imgp_config.burn_in,
                               tolerance=imgp_config.tolerance,
                               min_samples=imgp_config.min_samples)
    history: list[dict[str, Any]] = []
    bars: list[Progress] = []

    def on_iteration(record: IterationRecord) -> None:
        if not bars:  # after the partition and initial training
            bars.append(Progress('imgp', imgp_config.max_iterations, enabled=show))
        t = record.timings
        history.append({'iteration': record.iteration, 'experts': record.n_experts,
                        'moves': record.stats['moves'], 'splits': record.stats['splits'],
                        'change': record.change if math.isfinite(record.change) else None,
                        'clustering_s': t.get('clustering', 0.0),
                        'learning_s': t.get('learning', 0.0),
                        'prediction_s': t['prediction']})
        bars[0].update(note=f'experts {record.n_experts} moves {record.stats["moves"]}')
        if on_map is not None and median.samples > 0:
            on_map(record.iteration, median.probability, median.variance, mask)

    run = run_pipeline(model, grid, obs, median=median, max_iterations=imgp_config.max_iterations,
                       mask=mask, block=config.block, variance_floor=_NO_FLOOR,
                       on_iteration=on_iteration)
    for bar in bars:
        bar.close()
    phases = ('clustering', 'learning', 'prediction')
    totals = run.totals()
    times = {'setup': run.setup_s, **{k: totals.get(k, 0.0) for k in phases}}
    per_iter = run.per_iteration(phases)
    return (np.asarray(run.probability, dtype=float),
            np.asarray(run.variance, dtype=float), None,
            {'experts': int(model.n_experts), 'iterations': run.iterations,
             'converged': bool(run.converged), 'time_s': times,
             'seconds_per_iteration': per_iter['total'], 'per_iteration_s': per_iter,
             'expert_hyperparameters': hyper_summary(model.model, imgp_config),
             'history': history})


def hyper_summary(model: Any, config: Any) -> dict[str, Any]:
    """Quantiles (0, 0.5, 1) of the experts' theta, and the shares on the bounds of theta."""
    hypers = [e.hyper for e in model.experts.values()]
    length = np.array([h.length_scale for h in hypers])
    noise = np.array([h.noise_var for h in hypers])
    lo, hi = config.bounds.length_scale
    floor, top = config.bounds.noise_var
    return {'length_scale': np.quantile(length, [0, 0.5, 1]).tolist(),
            'noise_var': np.quantile(noise, [0, 0.5, 1]).tolist(),
            'length_scale_bounds': [lo, hi],
            'share_at_length_bounds': float(np.mean((length <= lo * 1.001)
                                                    | (length >= hi * 0.999))),
            'noise_var_bounds': [floor, top],
            'share_at_noise_floor': float(np.mean(noise <= floor * 1.001))}
