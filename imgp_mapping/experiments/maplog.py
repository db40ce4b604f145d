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
Map a CARMEN laser log offline: ``python3 -m imgp_mapping map-log LOG --out DIR``.

Pipeline: read the log (:mod:`imgp_mapping.files.logs.carmen`), leave out the ``--exclude`` scans
and,
with ``--heldout-seed``, the held-out blocks of :mod:`imgp_mapping.eval.heldout`; thin the rest
(every ``--scan-stride``-th scan, every ``--beam-stride``-th beam); turn the beams into
observations (Alg. 1, lines 1-2) and map them with the chosen method:

``ogm``
    the log-odds occupancy grid (the paper's baseline). It has no posterior variance; the
    variance written is the Bernoulli variance ``p (1 - p)`` of the cell's occupancy.
``gp``
    a single GP over all observations (OM_GP), feasible only with heavy thinning.
``imgp``
    the infinite mixture of GP experts (OM_IMGP, Alg. 1), iterated until the median map
    converges or ``--iterations`` is reached.

Readings at the site's cap are no returns (``+inf``); a no-return beam becomes a free segment
of ``--no-return-range`` metres (0 drops them). The grid covers the training beams and the
held-out test points with a margin of ``--margin`` metres.

Outputs in ``DIR``: ``map.npz`` (``probability``, ``variance`` float ``(H, W)``, row 0 at the
origin's y; ``origin`` ``(x, y)`` [m]; ``resolution`` [m]), nav2 ``map.yaml`` + ``map.pgm``,
``variance.pgm``, ``probability.png``, ``variance.png`` and ``report.json``.

"""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, field, replace
import json
import math
import os
import pathlib
import resource
import sys
import time
from typing import Any, Dict, Literal, Optional, Sequence, TextIO, Tuple

from imgp_mapping.eval.heldout import heldout_split, HeldoutSplit, LOOKUPS, score_map
from imgp_mapping.files.logs.carmen import CarmenLog, read_carmen
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import (Beams, beams_to_observations, concat_beams,
                                                Observations, scan_to_beams)
from imgp_mapping.models.imgp.config import IMGPConfig
from imgp_mapping.online.session import SessionConfig
from imgp_mapping.options import (add_arguments, build, carry, declarations, from_arguments,
                                  load_profile, option, PROFILES, shared, validate)
import numpy as np
from numpy.typing import NDArray

__all__ = ['MapLogConfig', 'MapLogError', 'MapLogResult', 'Progress', 'main', 'map_log',
           'observed_cells', 'parse_ranges', 'peak_memory_mb', 'prediction_mask',
           'profile_config', 'run_method', 'write_outputs']

METHODS: tuple[str, ...] = ('ogm', 'gp', 'imgp')

#: ``(probability (H, W), variance (H, W), observed or predicted cells (H, W) or None,
#: report fields)`` of a mapping method
MethodOutput = Tuple[NDArray[np.float64], NDArray[np.float64], Optional[NDArray[np.bool_]],
                     Dict[str, Any]]


class MapLogError(ValueError):
    """Invalid map-log options."""


def parse_ranges(text: str) -> tuple[tuple[int, int], ...]:
    """Parse ``'394-433,864-903,7'`` into inclusive ``(first, last)`` pairs."""
    out: list[tuple[int, int]] = []
    for part in text.split(','):
        part = part.strip()
        if not part:
            continue
        try:
            if '-' in part:
                a, b = (int(v) for v in part.split('-', 1))
            else:
                a = b = int(part)
        except ValueError:
            msg = f'bad scan range {part!r} (want FIRST-LAST or INDEX)'
            raise MapLogError(msg) from None
        if a < 0 or b < a:
            msg = f'bad scan range {part!r} (need 0 <= first <= last)'
            raise MapLogError(msg)
        out.append((a, b))
    return tuple(out)


def peak_memory_mb() -> float:
    """Return the process's peak resident memory [MiB] (``ru_maxrss``, KiB on Linux)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == 'darwin' else rss / 1024.0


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


@dataclass(frozen=True)
class MapLogConfig:
    """
    Options of :func:`map_log` (the command line's, one to one).

    Each option is declared with its meaning, default and range (:mod:`imgp_mapping.options`);
    the grid's and the mixture's are :func:`~imgp_mapping.options.shared` with
    :class:`~imgp_mapping.online.session.SessionConfig` and
    :class:`~imgp_mapping.models.imgp.config.IMGPConfig`, so the defaults are the paper's
    and ``map-log`` loads the ``real_laser`` profile (``config/real_laser.yaml``) on top.
    ``exclude``, ``heldout_seed`` (None: no held-out evaluation) and ``max_range`` (None: every
    reading below the log's cap) say which data to map, and are flags of their own.

    Notes from the measurements behind the profile: ``angles`` ``'half_open'`` gives sharper
    maps than ``'closed'`` on Intel and ACES (held-out AUC of the log-odds grid 0.969 against
    0.966 on Intel, 0.957 against 0.939 on ACES). The ``'parallel'`` sampler on Intel at scan
    and beam stride 5, seeds 0-2: held-out AUC 0.957 / 0.962 / 0.960 against the sequential
    sampler's 0.951 / 0.963 / 0.960, at 1.6 times the speed. Every expert ends on
    ``max_length_scale``, so it sets the map's sharpness. 0.3 m: Intel at scan and beam stride
    5, held-out seed 0, AUC 0.951 against 0.936 with 1 m (stride 10: 0.904 at 1 m, 0.916 at
    0.5, 0.932 at 0.3 and 0.2); ACES at stride 4 x 5, 0.965 against 0.960.

    """

    method: Literal['ogm', 'gp', 'imgp'] = option(
        'imgp', "'ogm' (log-odds grid), 'gp' (one GP, OM_GP) or 'imgp' (OM_IMGP, Alg. 1)")
    resolution: float = shared(SessionConfig, 'resolution')
    scan_stride: int = option(1, 'keep every scan_stride-th training scan', low=1,
                              high=100_000)
    beam_stride: int = option(1, 'keep every beam_stride-th beam of a scan', low=1,
                              high=10_000)
    exclude: tuple[tuple[int, int], ...] = ()
    heldout_seed: int | None = None
    angles: Literal['half_open', 'closed'] = option(
        'half_open', "training beam angles: 'half_open' (-pi/2 + i pi/n) or 'closed' "
        '(-pi/2 + i pi/(n-1))')
    range_min: float = option(0.05, 'shortest valid reading [m]', low=0.0, high=1e3)
    max_range: float | None = None
    no_return_range: float = option(math.inf, 'free length of a no-return (+inf) reading [m]; '
                                    "0: drop such beams; inf: to the scan's range_max (a "
                                    "log's cap)", low=0.0, high=math.inf)
    stop_short: float = shared(SessionConfig, 'stop_short')
    segment_form: Literal['integral', 'mean'] = shared(SessionConfig, 'segment_form')
    max_segment_length: float = shared(SessionConfig, 'max_segment_length')
    margin: float = option(1.0, 'margin of the grid around the data [m]', low=0.0, high=1e3)
    lookup: Literal['bilinear', 'nearest'] = option(
        'bilinear', "how held-out test points read the map: 'bilinear' or 'nearest'")
    iterations: int = shared(IMGPConfig, 'max_iterations')
    seed: int = option(0, "seed of the method's own randomness (OM_IMGP's sampler)", low=0,
                       high=2**31 - 1)
    prediction: Literal['median', 'mixture'] = shared(IMGPConfig, 'prediction')
    predict_margin: float = shared(SessionConfig, 'predict_margin')
    block: int = option(16384, 'cells predicted per block (bounds memory)', low=1,
                        high=100_000_000)
    sampler: Literal['gibbs', 'metropolis', 'parallel'] = shared(IMGPConfig, 'sampler')
    parallel_batches: int = shared(IMGPConfig, 'parallel_batches')
    proposal: Literal['shares', 'lattice'] = shared(IMGPConfig, 'proposal')
    gate: Literal['field', 'graph'] = shared(IMGPConfig, 'gate_backend')
    sweep_fraction: float = shared(IMGPConfig, 'sweep_fraction')
    learn: Literal['all', 'changed'] = shared(IMGPConfig, 'learn')
    max_length_scale: float = shared(SessionConfig, 'max_length_scale')

    def __post_init__(self) -> None:
        validate(self, MapLogError)
        if self.lookup not in LOOKUPS:
            msg = f'lookup must be one of {LOOKUPS}, got {self.lookup!r}'
            raise MapLogError(msg)


@dataclass
class MapLogResult:
    """A mapped log: the grid, the maps and the report."""

    grid: GridSpec
    probability: NDArray[np.float64]
    variance: NDArray[np.float64]
    observed: NDArray[np.bool_] | None
    report: dict[str, Any] = field(default_factory=dict)
    split: HeldoutSplit | None = None


def _training_mask(n: int, config: MapLogConfig, split: HeldoutSplit | None) -> NDArray[np.bool_]:
    keep = np.ones(n, dtype=bool)
    for a, b in config.exclude:
        keep[a:b + 1] = False
    if split is not None:
        keep[split.heldout] = False
    index = np.flatnonzero(keep)[::config.scan_stride]
    mask = np.zeros(n, dtype=bool)
    mask[index] = True
    return mask


def _beams(log: CarmenLog, mask: NDArray[np.bool_], config: MapLogConfig) -> Beams:
    range_max = config.max_range
    if range_max is None:
        range_max = log.cap if log.cap is not None else max(log.max_return, 1.0)
    no_return = config.no_return_range
    parts = []
    for i in np.flatnonzero(mask):
        scan = log.scans[int(i)]
        ranges = scan.ranges
        if no_return == 0:
            ranges = np.where(np.isposinf(ranges), np.nan, ranges)
        parts.append(scan_to_beams(scan.pose, scan.angles, ranges, range_min=config.range_min,
                                   range_max=float(range_max),
                                   no_return_range=no_return if no_return > 0 else None,
                                   beam_stride=config.beam_stride))
    return concat_beams(parts)


def observed_cells(grid: GridSpec, beams: Beams) -> NDArray[np.bool_]:
    """``(H, W)`` True for the cells a beam passes through or ends in (half-cell sampling)."""
    seen = np.zeros(grid.shape, dtype=bool)
    chunk = 20000
    for s in range(0, len(beams), chunk):
        o, e = beams.origins[s:s + chunk], beams.endpoints[s:s + chunk]
        d = e - o
        steps = np.maximum(1, np.ceil(np.linalg.norm(d, axis=1) / (0.5 * grid.resolution)))
        steps = steps.astype(np.intp)
        beam = np.repeat(np.arange(o.shape[0]), steps)
        k = np.arange(beam.shape[0]) - np.repeat(np.cumsum(steps) - steps, steps)
        pts = np.concatenate([o[beam] + (k / steps[beam])[:, None] * d[beam], e])
        r, c = grid.world_to_index(pts)
        ok = grid.contains(r, c)
        seen[r[ok], c[ok]] = True
    return seen


def prediction_mask(grid: GridSpec, beams: Beams, margin: float | None) -> NDArray[np.bool_]:
    """``(H, W)`` cells to predict: within ``margin`` m of an observed cell (None: all)."""
    if margin is None or margin < 0:
        return np.ones(grid.shape, dtype=bool)
    from scipy.ndimage import distance_transform_edt

    seen = observed_cells(grid, beams)
    if margin == 0:
        return seen
    return np.asarray(distance_transform_edt(~seen) * grid.resolution <= margin)


def _grid(beams: Beams, split: HeldoutSplit | None, config: MapLogConfig) -> GridSpec:
    pts = [beams.origins, beams.endpoints]
    if split is not None and split.n_points:
        pts.append(split.points)
    xy = np.concatenate(pts)
    if xy.shape[0] == 0:
        msg = 'no beams left to map (check --exclude and the strides)'
        raise MapLogError(msg)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    return GridSpec.covering(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]),
                             config.resolution, margin=config.margin)


def _run_ogm(grid: GridSpec, beams: Beams, config: MapLogConfig, show: bool) -> MethodOutput:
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


def _predict_blocks(predict: Any, grid: GridSpec, mask: NDArray[np.bool_], block: int,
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


def _run_gp(grid: GridSpec, obs: Observations, mask: NDArray[np.bool_], config: MapLogConfig,
            show: bool) -> MethodOutput:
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
    prob, var = _predict_blocks(model.predict, grid, mask, config.block, 'gp predict', show)
    t2 = time.perf_counter()
    hyper = getattr(model.expert, 'hyper', None)
    return prob, var, None, {
        'experts': 1, 'iterations': 1,
        'time_s': {'learning': t1 - t0, 'prediction': t2 - t1},
        'hyperparameters': asdict(hyper) if hyper is not None else None}


def _run_imgp(grid: GridSpec, obs: Observations, mask: NDArray[np.bool_],
              config: MapLogConfig, show: bool) -> MethodOutput:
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
        prob, var = _predict_blocks(model.predict, grid, mask, config.block, '', False)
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
             'expert_hyperparameters': _hyper_summary(model, imgp_config),
             'history': history})


def _hyper_summary(model: Any, config: Any) -> dict[str, Any]:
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


def run_method(method: str, grid: GridSpec, beams: Beams, obs: Observations, *,
               config: MapLogConfig | None = None, show: bool = False
               ) -> MethodOutput:
    """
    Map beams (``ogm``) or their observations (``gp``, ``imgp``) on a grid.

    Returns
    -------
    probability, variance, observed, extra
        ``(H, W)`` maps, the observed-cell mask (None if the method has none) and report
        fields (``time_s`` per phase [s], ``experts``, ``iterations``, ...).

    """
    config = MapLogConfig(method=method) if config is None else config  # type: ignore[arg-type]
    if method == 'ogm':
        return _run_ogm(grid, beams, config, show)
    t0 = time.perf_counter()
    margin = config.predict_margin
    mask = prediction_mask(grid, beams, margin if math.isfinite(margin) else None)
    mask_s = time.perf_counter() - t0
    if method in ('gp', 'imgp'):
        run = _run_gp if method == 'gp' else _run_imgp
        prob, var, _, extra = run(grid, obs, mask, config, show)
        extra['time_s']['prediction_mask'] = mask_s
        extra['predicted_cells'] = int(mask.sum())
        return prob, var, mask, extra
    msg = f'method must be one of {METHODS}, got {method!r}'
    raise MapLogError(msg)


def map_log(path: str | os.PathLike[str], config: MapLogConfig = MapLogConfig(), *,
            show_progress: bool = False) -> MapLogResult:
    """
    Map a CARMEN log and score it on held-out scans (module docstring).

    Parameters
    ----------
    path
        the log, plain or gzip.
    config
        the options.
    show_progress
        draw progress bars on stderr.

    Returns
    -------
    MapLogResult
        grid, ``(H, W)`` probability and variance maps, and the report.

    """
    t_start = time.perf_counter()
    t0 = time.perf_counter()
    log = read_carmen(path, convention=config.angles)
    t_read = time.perf_counter() - t0
    n = len(log)
    for a, b in config.exclude:
        if a >= n:
            msg = f'excluded range {a}-{b} lies past the last scan ({n - 1})'
            raise MapLogError(msg)
    split = None
    if config.heldout_seed is not None:
        split = heldout_split(log.scans, rng=np.random.default_rng(config.heldout_seed))
    t0 = time.perf_counter()
    mask = _training_mask(n, config, split)
    beam_config = config
    if math.isinf(config.no_return_range):
        # Free to the range limit: what a beam without a free length gets from scan_to_beams.
        limit = config.max_range
        if limit is None:
            limit = log.cap if log.cap is not None else max(log.max_return, 1.0)
        beam_config = replace(config, no_return_range=float(limit))
    beams = _beams(log, mask, beam_config)
    obs = beams_to_observations(beams, stop_short=config.stop_short,
                                segment_form=config.segment_form,
                                max_segment_length=(config.max_segment_length
                                                    if math.isfinite(config.max_segment_length)
                                                    else None))
    grid = _grid(beams, split, config)
    t_obs = time.perf_counter() - t0
    if show_progress:
        sys.stderr.write(f'{os.path.basename(os.fspath(path))}: {n} scans, {int(mask.sum())} '
                         f'for training, {len(beams)} beams, grid {grid.width}x{grid.height} '
                         f'at {grid.resolution} m\n')
    prob, var, observed, extra = run_method(config.method, grid, beams, obs, config=config,
                                            show=show_progress)
    time_s = {'read': t_read, 'observations': t_obs}
    time_s.update(extra.pop('time_s'))
    report: dict[str, Any] = {
        'log': os.path.abspath(os.fspath(path)),
        'method': config.method,
        'config': {k: (list(map(list, v)) if k == 'exclude' else v)
                   for k, v in asdict(config).items()},
        'scans': {'total': n, 'excluded': int(sum(min(b, n - 1) - a + 1
                                                  for a, b in config.exclude)),
                  'heldout': 0 if split is None else int(split.heldout.shape[0]),
                  'used': int(mask.sum())},
        'cap_m': log.cap,
        'skipped_lines': log.skipped,
        'beams': {'available': log.n_beams,
                  'available_training': int(sum(log.scans[int(i)].n_beams
                                                for i in np.flatnonzero(mask))),
                  'used': len(beams), 'returns': beams.returns,
                  'no_returns': beams.no_returns,
                  'thinning': {'scan_stride': config.scan_stride,
                               'beam_stride': config.beam_stride}},
        'observations': {'total': len(obs), 'points': obs.n_points,
                         'segments': obs.n_segments},
        'grid': {'origin': [grid.origin_x, grid.origin_y], 'resolution': grid.resolution,
                 'width': grid.width, 'height': grid.height},
        'experts': extra.pop('experts', None),
        'iterations': extra.pop('iterations', None),
    }
    report.update(extra)
    if split is not None:
        t0 = time.perf_counter()
        n_occ = int(split.occupied.sum())
        aucs: dict[str, float | None] = dict.fromkeys(LOOKUPS)
        if 0 < n_occ < split.n_points:
            aucs = {m: score_map(split, grid, prob, method=m)  # type: ignore[arg-type]
                    for m in LOOKUPS}
        time_s['evaluation'] = time.perf_counter() - t0
        report['heldout'] = {'seed': config.heldout_seed,
                             'blocks': [list(b) for b in split.blocks],
                             'test_points': split.n_points, 'occupied_points': n_occ,
                             'auc': aucs[config.lookup], 'lookup': config.lookup,
                             'auc_by_lookup': aucs}
    time_s['total'] = time.perf_counter() - t_start
    report['time_s'] = time_s
    report['peak_memory_mb'] = peak_memory_mb()
    return MapLogResult(grid, prob, var, observed, report, split)


def write_outputs(result: MapLogResult, out: pathlib.Path) -> None:
    """
    Write ``map.npz``, ``map.yaml``/``map.pgm``, ``variance.pgm``, PNGs, ``report.json``.

    The map files come first and need only numpy. The PNGs need matplotlib: without it they
    are skipped with a warning, and ``report.json`` says why, so a finished map is kept.

    """
    from imgp_mapping.files.maps import save_map

    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    grid = result.grid
    var_max = float(np.nanmax(result.variance)) if np.isfinite(result.variance).any() else 1.0
    unknown = None if result.observed is None else ~result.observed
    saved = save_map(out / 'map', grid, result.probability, result.variance, unknown=unknown,
                     var_max=var_max if var_max > 0 else 1.0)
    os.replace(saved.variance_pgm, out / 'variance.pgm')
    try:
        _write_figures(result, out)
    except ImportError as err:
        result.report['figures_skipped'] = f'matplotlib is not importable: {err}'
        sys.stderr.write(f'map-log: wrote no PNG figures ({result.report["figures_skipped"]})\n')
    result.report['time_s']['write'] = time.perf_counter() - t0
    result.report['files'] = sorted(p.name for p in out.iterdir())
    (out / 'report.json').write_text(json.dumps(result.report, indent=2) + '\n')


def _write_figures(result: MapLogResult, out: pathlib.Path) -> None:
    """Write ``probability.png`` and ``variance.png`` (raises ImportError without matplotlib)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    grid = result.grid
    for name, image, cmap, label in (
            ('probability', result.probability, 'gray_r', 'occupancy probability'),
            ('variance', result.variance, 'viridis', 'variance')):
        fig, ax = plt.subplots(figsize=(8, 8 * grid.height / max(grid.width, 1) + 0.5))
        im = ax.imshow(image, origin='lower', extent=grid.extent, cmap=cmap,
                       interpolation='nearest')
        fig.colorbar(im, ax=ax, label=label, shrink=0.8)
        ax.set_xlabel('x [m]')
        ax.set_ylabel('y [m]')
        title = f"{result.report['method']}: {label}"
        if result.report.get('heldout', {}).get('auc') is not None:
            title += f" (held-out AUC {result.report['heldout']['auc']:.3f})"
        ax.set_title(title)
        fig.savefig(out / f'{name}.png', dpi=120, bbox_inches='tight')
        plt.close(fig)


def profile_config(name: str | os.PathLike[str]) -> tuple[MapLogConfig, list[str]]:
    """
    Return the config of profile ``name`` (:data:`~imgp_mapping.options.PROFILES` or a file).

    Also returns the mapper-node parameters the file sets that map-log has no use for
    (``robots``, ``iteration_period``, ...), so that the caller can say so; a name that is
    neither map-log's nor the node's raises :class:`~imgp_mapping.options.OptionError`.

    """
    from imgp_mapping.ros.config import MAPPER_PARAMETERS

    values = load_profile(name)
    own = {o.name for o in declarations(MapLogConfig)}
    # The same option under another name (the node's max_iterations is map-log's iterations).
    by_source = {o.source: o.name for o in declarations(MapLogConfig) if o.source}
    renamed = {o.name: by_source[o.source] for o in MAPPER_PARAMETERS
               if o.source in by_source and o.name not in own}
    values = {renamed.get(k, k): v for k, v in values.items()}
    node_only = sorted(set(values) - own & {o.name for o in MAPPER_PARAMETERS})
    config = build(MapLogConfig, {k: v for k, v in values.items() if k not in node_only})
    return config, node_only


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='python3 -m imgp_mapping map-log',
        description=__doc__.split('\n\n')[1] if __doc__ else None,
        epilog="Settings: the declared defaults (the paper's, docs/parameters.md) with the "
               'real_laser profile (config/real_laser.yaml: 0.1 m cells, length-scale at '
               'most 0.3 m, parallel sampler with the lattice proposal, every third beam, '
               'free segments 5 cm short, no-return beams dropped, prediction within 1 m) '
               'loaded on top; --profile paper maps with the defaults alone. Flags override '
               'the profile.')
    p.add_argument('log', help='CARMEN log file (plain or gzip)')
    p.add_argument('--out', required=True, type=pathlib.Path, help='output folder')
    source = p.add_mutually_exclusive_group()
    source.add_argument('--profile', choices=sorted(PROFILES), default='real_laser',
                        help='settings profile in config/ (default: real_laser)')
    source.add_argument('--params-file', type=pathlib.Path, default=None,
                        help='a ROS params file (mapper: ros__parameters:) to load instead')
    p.add_argument('--exclude', type=parse_ranges, default=(),
                   help='scan indices left out of training, e.g. 394-433,864-903 '
                        '(0-based, inclusive, in FLASER order)')
    p.add_argument('--heldout-seed', type=int, default=None,
                   help='hold out blocks of scans chosen by this seed and report their AUC')
    p.add_argument('--max-range', type=float, default=None,
                   help='longest reading used as a return [m] (default: all below the cap)')
    add_arguments(p, MapLogConfig)
    p.add_argument('--quiet', action='store_true', help='no progress bars')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``map-log``; return the exit code."""
    from imgp_mapping.experiments.common import refuse_output_folder

    args = _parser().parse_args(argv)
    if refuse_output_folder('map-log', args.out):
        return 2
    try:
        base, node_only = profile_config(args.params_file or args.profile)
        if node_only:
            sys.stderr.write(f'map-log: not used here (mapper node only): {node_only}\n')
        config = replace(from_arguments(MapLogConfig, args, base), exclude=args.exclude,
                         heldout_seed=args.heldout_seed, max_range=args.max_range)
        result = map_log(args.log, config, show_progress=not args.quiet)
    except (MapLogError, ValueError, OSError) as err:
        sys.stderr.write(f'map-log: {err}\n')
        return 2
    try:
        write_outputs(result, args.out)
    except OSError as err:
        sys.stderr.write(f'map-log: mapped, but could not write {args.out}: {err}\n')
        return 2
    r = result.report
    line = (f"{r['method']}: {r['beams']['used']} beams, {r['time_s']['total']:.1f} s, "
            f"peak {r['peak_memory_mb']:.0f} MiB")
    if 'heldout' in r and r['heldout']['auc'] is not None:
        line += f", held-out AUC {r['heldout']['auc']:.4f} ({r['heldout']['test_points']} points)"
    print(line)
    print(f'wrote {args.out}')
    return 0
