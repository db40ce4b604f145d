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

Each ``run_*`` maps beams (``ogm``) or their observations (``gp``, ``imgp``) on a grid and
returns a :data:`MethodOutput`; :func:`imgp_mapping.experiments.maplog.run_method` picks one by
name. The GP methods predict only the cells of a prediction mask
(:func:`imgp_mapping.geometry.coverage.prediction_mask`), in blocks that bound the memory.

"""

from __future__ import annotations

from dataclasses import asdict, replace
import math
import sys
import time
from typing import Any, Dict, Optional, TextIO, Tuple, TYPE_CHECKING

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, Observations
from imgp_mapping.options import carry
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from imgp_mapping.experiments.maplog import MapLogConfig  # maplog runs these methods

__all__ = ['MethodOutput', 'Progress', 'hyper_summary', 'predict_blocks', 'run_gp', 'run_imgp',
           'run_ogm']

#: ``(probability (H, W), variance (H, W), observed or predicted cells (H, W) or None,
#: report fields)`` of a mapping method
MethodOutput = Tuple[NDArray[np.float64], NDArray[np.float64], Optional[NDArray[np.bool_]],
                     Dict[str, Any]]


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
    from imgp_mapping.models.ogm import OccupancyGridMap

    t0 = time.perf_counter()
    ogm = OccupancyGridMap(grid)
    chunk = 20000
    bar = Progress('ogm', len(beams), enabled=show)
    for s in range(0, len(beams), chunk):
        ogm.update(Beams(beams.origins[s:s + chunk], beams.endpoints[s:s + chunk],
                         beams.hit[s:s + chunk]))
        bar.update(min(chunk, len(beams) - s))
    prob = np.asarray(ogm.probability(), dtype=float)
    bar.close()
    observed = np.asarray(ogm.observed(), dtype=bool)
    return prob, prob * (1.0 - prob), observed, {
        'time_s': {'prediction': time.perf_counter() - t0},
        'variance_kind': 'bernoulli p(1-p); the log-odds grid has no posterior variance'}


def predict_blocks(predict: Any, grid: GridSpec, mask: NDArray[np.bool_], block: int,
                   label: str, show: bool) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Predict the cells in ``mask`` in blocks; the others get 0.5 and the largest variance."""
    flat = np.flatnonzero(mask.ravel())
    centres = grid.cell_centers()[flat]
    prob = np.full(grid.size, 0.5)
    var = np.full(grid.size, np.nan)
    bar = Progress(label, centres.shape[0], enabled=show)
    for s in range(0, centres.shape[0], block):
        p, v = predict(centres[s:s + block])
        prob[flat[s:s + block]], var[flat[s:s + block]] = p, v
        bar.update(min(block, centres.shape[0] - s))
    bar.close()
    if flat.shape[0] < grid.size:
        var[np.isnan(var)] = np.nanmax(var) if flat.shape[0] else 1.0
    return prob.reshape(grid.shape), var.reshape(grid.shape)


def run_gp(grid: GridSpec, obs: Observations, mask: NDArray[np.bool_], config: MapLogConfig,
           show: bool) -> MethodOutput:
    """Map observations with one GP (OM_GP), predicting the cells of ``mask``."""
    from imgp_mapping.gp.expert import cap_length_scale
    from imgp_mapping.models.imgp import IMGPConfig
    from imgp_mapping.models.omgp import OMGP, OMGPConfig

    if show:
        sys.stderr.write(f'gp: learning on {len(obs)} observations\n')
    # The experts' quadrature (5 nodes per panel instead of 7): on the two-robot scenario
    # with l <= 0.3 m, AUC 0.9546 against 0.9544, learning + prediction 2.4 s against 4.2 s.
    gp_config = OMGPConfig(quadrature=IMGPConfig().quadrature)
    if math.isfinite(config.max_length_scale):
        bounds, hyper = cap_length_scale(gp_config.bounds, gp_config.hyper,
                                         float(config.max_length_scale))
        gp_config = replace(gp_config, bounds=bounds, hyper=hyper)
    t0 = time.perf_counter()
    model = OMGP(gp_config).fit(obs)
    t1 = time.perf_counter()
    prob, var = predict_blocks(model.predict, grid, mask, config.block, 'gp predict', show)
    t2 = time.perf_counter()
    fitted = getattr(model.expert, 'hyper', None)
    return prob, var, None, {
        'experts': 1, 'iterations': 1,
        'time_s': {'learning': t1 - t0, 'prediction': t2 - t1},
        'hyperparameters': asdict(fitted) if fitted is not None else None}


def run_imgp(grid: GridSpec, obs: Observations, mask: NDArray[np.bool_],
             config: MapLogConfig, show: bool) -> MethodOutput:
    """Map observations with OM_IMGP (Alg. 1) until the median map converges."""
    from imgp_mapping.models.imgp import mixture

    rng = np.random.default_rng(config.seed)
    imgp_config = carry(config, mixture.IMGPConfig)
    if math.isfinite(config.max_length_scale):
        imgp_config = imgp_config.with_max_length_scale(config.max_length_scale)
    times = {'setup': 0.0, 'clustering': 0.0, 'learning': 0.0, 'prediction': 0.0}
    if show:
        sys.stderr.write(f'imgp: partition and initial training of {len(obs)} observations\n')
    t0 = time.perf_counter()
    model = mixture.IMGPMap(imgp_config, rng=rng)
    model.add(obs)
    times['setup'] = time.perf_counter() - t0
    median = mixture.MedianMap(grid.shape, burn_in=imgp_config.burn_in,
                               tolerance=imgp_config.tolerance,
                               min_samples=imgp_config.min_samples)
    history = []
    bar = Progress('imgp', config.iterations, enabled=show)
    for it in range(config.iterations):
        stats = model.iterate()
        t = time.perf_counter()
        prob, var = predict_blocks(model.predict, grid, mask, config.block, '', False)
        change = median.update(prob, var)
        predict_s = time.perf_counter() - t
        clus = float(stats.timings.get('clustering', 0.0))
        learn = float(stats.timings.get('learning', 0.0))
        times['clustering'] += clus
        times['learning'] += learn
        times['prediction'] += predict_s
        history.append({'iteration': it + 1, 'experts': int(stats.n_experts),
                        'moves': int(stats.moves), 'splits': int(stats.splits),
                        'change': float(change) if math.isfinite(change) else None,
                        'clustering_s': clus, 'learning_s': learn, 'prediction_s': predict_s})
        bar.update(note=f'experts {stats.n_experts} moves {stats.moves}')
        if median.converged:
            break
    bar.close()
    iterations = len(history)
    per_iter = {k: times[k] / iterations for k in ('clustering', 'learning', 'prediction')}
    per_iter['total'] = sum(per_iter.values())
    return (np.asarray(median.probability, dtype=float),
            np.asarray(median.variance, dtype=float), None,
            {'experts': int(model.n_experts), 'iterations': iterations,
             'converged': bool(median.converged), 'time_s': times,
             'seconds_per_iteration': per_iter['total'], 'per_iteration_s': per_iter,
             'expert_hyperparameters': hyper_summary(model, imgp_config),
             'history': history})


def hyper_summary(model: Any, config: Any) -> dict[str, Any]:
    """Quantiles (0, 0.5, 1) of the experts' theta, and the share on the bounds of ``l``."""
    hypers = [e.hyper for e in model.experts.values()]
    length = np.array([h.length_scale for h in hypers])
    noise = np.array([h.noise_var for h in hypers])
    lo, hi = config.bounds.length_scale
    return {'length_scale': np.quantile(length, [0, 0.5, 1]).tolist(),
            'noise_var': np.quantile(noise, [0, 0.5, 1]).tolist(),
            'length_scale_bounds': [lo, hi],
            'share_at_length_bounds': float(np.mean((length <= lo * 1.001)
                                                    | (length >= hi * 0.999)))}
