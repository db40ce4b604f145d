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

Pipeline: read the log (:mod:`imgp_mapping.files.logs.registry`; CARMEN,
:mod:`imgp_mapping.files.logs.carmen`), leave out the ``--exclude`` scans and, with
``--heldout-seed``, the held-out blocks of :mod:`imgp_mapping.eval.heldout`; thin the rest
(every ``--scan-stride``-th scan, every ``--beam-stride``-th beam,
:mod:`imgp_mapping.files.logs.base`); offer each scan's beams to the ``--admission`` rule
(:mod:`imgp_mapping.geometry.admission`; ``report.json`` counts ``beams_offered``,
``beams_admitted`` and ``beams_rejected``); turn the beams into observations (Alg. 1, lines
1-2) and map them with the chosen method:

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

``--engine session`` (implied by ``--save-state FILE`` and ``--resume FILE``) maps with the
mapper node's own session instead of the batch pipeline, and saves or continues its whole state
(:func:`map_log_session`).

Outputs in ``DIR``: ``map.npz`` (``probability``, ``variance`` float ``(H, W)``, row 0 at the
origin's y; ``origin`` ``(x, y)`` [m]; ``resolution`` [m]), nav2 ``map.yaml`` + ``map.pgm``,
``variance.pgm``, ``probability.png``, ``variance.png`` and ``report.json``.

"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, replace
import json
import math
import os
import pathlib
import resource
import sys
import time
from typing import Any, ClassVar, Literal, Mapping, Sequence

from imgp_mapping.eval.calibration import calibration, variance_error, wall_distance_bands
from imgp_mapping.eval.heldout import (heldout_split, HeldoutSplit, lookup, LOOKUPS,
                                       PROTOCOL_ANGLES, score_map)
from imgp_mapping.experiments.methods import (MethodOutput, OnMap, Progress, run_baseline,
                                              run_gp, run_imgp, run_ogm)
from imgp_mapping.files import live_view
from imgp_mapping.files.live_view import LiveView, ViewError
from imgp_mapping.files.logs import base
from imgp_mapping.files.logs.base import log_beams, LogError, LogScan, ScanLog, select_scans
from imgp_mapping.files.logs.options import LogOptions
from imgp_mapping.files.logs.registry import open_log
from imgp_mapping.files.maps import occupancy_values, variance_values
from imgp_mapping.geometry.admission import Admission, ADMISSION_NAMES, AdmissionOptions
from imgp_mapping.geometry.coverage import prediction_mask
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, beams_to_observations, Observations
from imgp_mapping.geometry.options import GridOptions, ObservationOptions
from imgp_mapping.models.imgp.config import IMGPConfig, IMGPError
from imgp_mapping.models.options import (ConvergenceOptions, ExpertOptions, GateOptions,
                                         SamplerOptions)
from imgp_mapping.online.session import (MappingSession, SessionConfig, SessionError, Snapshot,
                                         UNOBSERVED_VARIANCE)
from imgp_mapping.online.state import read_state, write_state
from imgp_mapping.options import (add_arguments, build, Configurable, declarations,
                                  from_arguments, group, load_profile, option, option_values,
                                  PROFILES,
                                  unlimited_as_none, validate)
import numpy as np
from numpy.typing import NDArray

__all__ = ['MapLogConfig', 'MapLogError', 'MapLogResult', 'Progress', 'heldout_scans', 'main',
           'map_log', 'parse_ranges', 'peak_memory_mb', 'profile_config', 'read_log',
           'run_method', 'write_outputs', 'ENGINES', 'map_log_session', 'session_settings']

METHODS: tuple[str, ...] = ('ogm', 'gp', 'imgp', 'counts', 'tiled')


class MapLogError(ValueError):
    """Invalid map-log options."""


def parse_ranges(text: str) -> tuple[tuple[int, int], ...]:
    """Parse ``--exclude`` (:func:`imgp_mapping.files.logs.base.parse_ranges`)."""
    try:
        return base.parse_ranges(text)
    except LogError as err:
        raise MapLogError(str(err)) from None


def peak_memory_mb() -> float:
    """Return the process's peak resident memory [MiB] (``ru_maxrss``, KiB on Linux)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == 'darwin' else rss / 1024.0


@dataclass(frozen=True)
class MapLogConfig(Configurable):
    """
    Options of :func:`map_log` (the command line's, one to one).

    It composes the option groups (:mod:`imgp_mapping.options`) of log reading, the grid and
    the observations and the model's (the experts, the gate, the sampler, the convergence of
    Alg. 1), under their flat names, the ones the online session composes too; two keep the
    flags they had before the groups: ``--iterations`` is ``max_iterations`` and ``--gate`` is
    ``gate_backend``. ``MapLogConfig.of(iterations=4, resolution=0.2)`` sets them by name;
    they are read as ``config.convergence.max_iterations``. The defaults are the paper's and
    ``map-log`` loads the ``real_laser`` profile (``config/real_laser.yaml``) on top.
    ``exclude``, ``heldout_seed`` (None: no held-out evaluation) and ``max_range`` (None: every
    reading below the log's cap) say which data to map, and are flags of their own.

    The real-laser profile rests on measurements on the CARMEN logs (``docs/results.md``,
    "Real logs, held out" and "Measurements behind the design choices"): the ``'half_open'``
    beam angles give sharper maps than ``'closed'``; the ``'parallel'`` sampler maps as well
    as the sequential one in less time; and every expert ends on ``max_length_scale``, so the
    bound sets the map's sharpness.

    """

    error: ClassVar[type[ValueError]] = MapLogError

    method: Literal['ogm', 'gp', 'imgp', 'counts', 'tiled'] = option(
        'imgp', "'ogm' (log-odds grid), 'gp' (one GP, OM_GP), 'imgp' (OM_IMGP, Alg. 1), or "
        "the baselines 'counts' (counting grid, hits / (hits + passes)) and 'tiled' (a plain "
        'GP of fixed hyperparameters on points, solved in 2 m tiles)')
    log: LogOptions = group(LogOptions)
    exclude: tuple[tuple[int, int], ...] = ()
    heldout_seed: int | None = None
    max_range: float | None = None
    grid: GridOptions = group(GridOptions)
    observations: ObservationOptions = group(ObservationOptions)
    margin: float = option(1.0, 'margin of the grid around the data [m]', low=0.0, high=1e3)
    lookup: Literal['bilinear', 'nearest'] = option(
        'bilinear', "how held-out test points read the map: 'bilinear' or 'nearest'")
    seed: int = option(0, "seed of the method's own randomness (OM_IMGP's sampler)", low=0,
                       high=2**31 - 1)
    block: int = option(16384, 'cells predicted per block (bounds memory)', low=1,
                        high=100_000_000)
    experts: ExpertOptions = group(ExpertOptions)
    gating: GateOptions = group(GateOptions, names={'gate_backend': 'gate'})
    sampling: SamplerOptions = group(SamplerOptions)
    convergence: ConvergenceOptions = group(ConvergenceOptions,
                                            names={'max_iterations': 'iterations'})
    # Admission after the strides (flat names, so that the rule is --admission).
    admission: AdmissionOptions = group(AdmissionOptions, names=ADMISSION_NAMES)

    def __post_init__(self) -> None:
        validate(self, MapLogError)
        if self.lookup not in LOOKUPS:
            msg = f'lookup must be one of {LOOKUPS}, got {self.lookup!r}'
            raise MapLogError(msg)
        try:  # the mixture's checks of how options relate
            IMGPConfig.from_options(self)
        except IMGPError as e:
            raise MapLogError(str(e)) from None


@dataclass
class MapLogResult:
    """A mapped log: the grid, the maps and the report."""

    grid: GridSpec
    probability: NDArray[np.float64]
    variance: NDArray[np.float64]
    observed: NDArray[np.bool_] | None
    report: dict[str, Any] = field(default_factory=dict)
    split: HeldoutSplit | None = None


#: reader options by format (:func:`~imgp_mapping.files.logs.registry.open_log`)
Formats = Mapping[str, Mapping[str, Any]]


def read_log(path: str | os.PathLike[str], config: MapLogConfig,
             angles: str | None = None, formats: Formats | None = None) -> ScanLog:
    """
    Read a log with the training beam angles of ``config`` (or ``angles``) for CARMEN.

    ``formats``: the options of the other formats' readers (``{'rosbag2': {...}}``, map-bag's).
    """
    options = {**(formats or {}), 'carmen': {'convention': angles or config.log.angles}}
    return open_log(path, options=options)


def heldout_scans(path: str | os.PathLike[str], log: ScanLog, config: MapLogConfig,
                  formats: Formats | None = None) -> Sequence[LogScan]:
    """Return the scans of ``log`` with the held-out protocol's beam angles (step 1)."""
    if config.log.angles == PROTOCOL_ANGLES:
        return log.scans
    return read_log(path, config, PROTOCOL_ANGLES, formats).scans


def _read(path: str | os.PathLike[str], config: MapLogConfig, formats: Formats | None
          ) -> tuple[ScanLog, HeldoutSplit | None, float]:
    """Return the log, its held-out split (``--heldout-seed``) and the seconds it took."""
    t0 = time.perf_counter()
    log = read_log(path, config, formats=formats)
    n = len(log)
    for a, b in config.exclude:
        if a >= n:
            msg = f'excluded range {a}-{b} lies past the last scan ({n - 1})'
            raise MapLogError(msg)
    split = None
    if config.heldout_seed is not None:
        split = heldout_split(heldout_scans(path, log, config, formats),
                              rng=np.random.default_rng(config.heldout_seed))
    return log, split, time.perf_counter() - t0


def _training_scans(n: int, config: MapLogConfig,
                    split: HeldoutSplit | None) -> NDArray[np.intp]:
    return select_scans(n, exclude=config.exclude, scan_stride=config.log.scan_stride,
                        leave_out=() if split is None else split.heldout)


def _beams(log: ScanLog, chosen: NDArray[np.intp], config: MapLogConfig,
           admission: Admission | None = None) -> Beams:
    seen = config.observations
    return log_beams((log.scans[int(i)] for i in chosen), range_min=config.log.range_min,
                     max_range=config.max_range, no_return_range=seen.no_return_range,
                     beam_stride=seen.beam_stride, admission=admission)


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
                             config.grid.resolution, margin=config.margin)


def run_method(method: str, grid: GridSpec, beams: Beams, obs: Observations, *,
               config: MapLogConfig | None = None, show: bool = False,
               on_map: OnMap | None = None) -> MethodOutput:
    """
    Map beams (``ogm``) or their observations (``gp``, ``imgp``) on a grid.

    ``on_map(iteration, probability, variance, observed)`` is handed OM_IMGP's median map
    after each iteration (the other methods have one map, the result).

    Returns
    -------
    probability, variance, observed, extra
        ``(H, W)`` maps, the observed-cell mask (None if the method has none) and report
        fields (``time_s`` per phase [s], ``experts``, ``iterations``, ...).

    """
    config = MapLogConfig(method=method) if config is None else config  # type: ignore[arg-type]
    if method == 'ogm':
        return run_ogm(grid, beams, config, show)
    if method in ('counts', 'tiled'):
        return run_baseline(method, grid, beams, config)
    t0 = time.perf_counter()
    margin = config.grid.predict_margin
    mask = prediction_mask(grid, beams, unlimited_as_none(margin))
    mask_s = time.perf_counter() - t0
    if method in ('gp', 'imgp'):
        if method == 'gp':
            prob, var, _, extra = run_gp(grid, obs, mask, config, show)
        else:
            prob, var, _, extra = run_imgp(grid, obs, mask, config, show, on_map)
        extra['time_s']['prediction_mask'] = mask_s
        extra['predicted_cells'] = int(mask.sum())
        return prob, var, mask, extra
    msg = f'method must be one of {METHODS}, got {method!r}'
    raise MapLogError(msg)


def map_log(path: str | os.PathLike[str], config: MapLogConfig = MapLogConfig(), *,
            show_progress: bool = False, formats: Formats | None = None,
            view: LiveView | None = None) -> MapLogResult:
    """
    Map a scan log and score it on held-out scans (module docstring).

    Parameters
    ----------
    path
        the log (a format of :mod:`imgp_mapping.files.logs.registry`).
    config
        the options.
    show_progress
        draw progress bars on stderr.
    formats
        the options of the readers of other formats than CARMEN (map-bag's).
    view
        where the training scans and the map of every iteration are logged (``--mcap``).

    Returns
    -------
    MapLogResult
        grid, ``(H, W)`` probability and variance maps, and the report.

    """
    t_start = time.perf_counter()
    log, split, t_read = _read(path, config, formats)
    n = len(log)
    t0 = time.perf_counter()
    chosen = _training_scans(n, config, split)
    admission = Admission(config.admission)
    beams = _beams(log, chosen, config, admission)
    seen = config.observations
    # every beam offered: each admitted hit now stands for its cell's refused hits
    weights = admission.hit_weights(beams.endpoints[beams.hit])
    obs = beams_to_observations(beams, stop_short=seen.stop_short,
                                segment_form=seen.segment_form,
                                max_segment_length=unlimited_as_none(seen.max_segment_length),
                                end_piece_length=seen.end_piece_length, hit_weight=weights)
    grid = _grid(beams, split, config)
    t_obs = time.perf_counter() - t0
    if show_progress:
        sys.stderr.write(f'{os.path.basename(os.fspath(path))}: {n} scans, {len(chosen)} '
                         f'for training, {len(beams)} beams, grid {grid.width}x{grid.height} '
                         f'at {grid.resolution} m\n')
    maps_logged: list[int] = []
    end = 0 if view is None else _log_scans(view, log, chosen)

    def log_map(k: int, p: NDArray[np.float64], v: NDArray[np.float64],
                seen_cells: NDArray[np.bool_]) -> None:
        assert view is not None
        maps_logged.append(k)
        _log_map(view, grid, p, v, seen_cells, end + k * 1_000_000)

    prob, var, observed, extra = run_method(config.method, grid, beams, obs, config=config,
                                            show=show_progress,
                                            on_map=None if view is None else log_map)
    if view is not None and not maps_logged:  # one map, the result
        _log_map(view, grid, prob, var, observed, end + 1_000_000)
    time_s = {'read': t_read, 'observations': t_obs, 'admission': admission.seconds}
    time_s.update(extra.pop('time_s'))
    report: dict[str, Any] = {
        'log': os.path.abspath(os.fspath(path)),
        'method': config.method,
        # by option name, as the flags and the profiles spell them
        'config': {'exclude': [list(r) for r in config.exclude],
                   'heldout_seed': config.heldout_seed, 'max_range': config.max_range,
                   **option_values(config)},
        'scans': {'total': n, 'excluded': int(sum(min(b, n - 1) - a + 1
                                                  for a, b in config.exclude)),
                  'heldout': 0 if split is None else int(split.heldout.shape[0]),
                  'used': len(chosen)},
        **log.notes,
        'beams': {'available': sum(s.n_beams for s in log.scans),
                  'available_training': int(sum(log.scans[int(i)].n_beams for i in chosen)),
                  'used': len(beams), 'returns': beams.returns,
                  'no_returns': beams.no_returns,
                  'thinning': {'scan_stride': config.log.scan_stride,
                               'beam_stride': config.observations.beam_stride}},
        'beams_offered': admission.offered,
        'beams_admitted': admission.admitted,
        'beams_rejected': admission.rejected,
        'admission': {**option_values(admission.config), 'invalid': admission.invalid,
                      'cells': admission.cells,
                      'hit_weights': {'mean': float(weights.mean()) if weights.size else 1.0,
                                      'above_one': int(np.count_nonzero(weights > 1.0)),
                                      'at_most': float(weights.max(initial=1.0))}},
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
        report['heldout'] = _heldout_report(split, grid, prob, var, config)
        time_s['evaluation'] = time.perf_counter() - t0
    time_s['total'] = time.perf_counter() - t_start
    report['time_s'] = time_s
    report['peak_memory_mb'] = peak_memory_mb()
    return MapLogResult(grid, prob, var, observed, report, split)


def _log_scans(view: LiveView, log: ScanLog, chosen: NDArray[np.intp]) -> int:
    """Log the training scans and their poses to ``view``; return the last stamp [ns]."""
    stamp = 0
    for k, i in enumerate(chosen):
        scan = log.scans[int(i)]
        stamp = max(stamp + 1, _stamp_ns(scan.stamp, k + 1))  # the session's stamps, rising
        view.log_cdr('/pose', live_view.POSE, live_view.pose_cdr(scan.pose, stamp), stamp)
        view.log_cdr('/scan', live_view.LASERSCAN, live_view.scan_cdr(
            scan.angles, scan.ranges, range_min=scan.range_min, range_max=scan.range_max,
            stamp_ns=stamp, frame='laser'), stamp)
    return stamp


def _log_map(view: LiveView, grid: GridSpec, prob: NDArray[np.float64],
             var: NDArray[np.float64], observed: NDArray[np.bool_] | None, stamp: int) -> None:
    """Log a map and its variance to ``view``, as the mapper publishes them."""
    unknown = None if observed is None else ~observed
    finite = var[np.isfinite(var)]
    top = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    view.log_cdr('/map', live_view.OCCUPANCY, live_view.occupancy_cdr(
        grid, occupancy_values(prob, unknown), stamp), stamp)
    view.log_cdr('/map_variance', live_view.OCCUPANCY, live_view.occupancy_cdr(
        grid, variance_values(var, var_max=top), stamp), stamp)


def _heldout_report(split: HeldoutSplit, grid: GridSpec, prob: NDArray[np.float64],
                    var: NDArray[np.float64], config: MapLogConfig) -> dict[str, Any]:
    """
    Return the report's ``heldout`` block: the AUC of ``prob`` on the held-out points.

    Beside it, read by ``config.lookup``: the Brier score, log-likelihood, reliability table
    and expected calibration error of the probabilities, the Brier score in bins of the
    predicted variance, and the free points' scores by distance to a wall
    (:mod:`imgp_mapping.eval.calibration`).
    """
    n_occ = int(split.occupied.sum())
    aucs: dict[str, float | None] = dict.fromkeys(LOOKUPS)
    if 0 < n_occ < split.n_points:
        aucs = {m: score_map(split, grid, prob, method=m)  # type: ignore[arg-type]
                for m in LOOKUPS}
    at = np.clip(lookup(grid, prob, split.points, method=config.lookup), 0.0, 1.0)
    var_at = lookup(grid, np.where(np.isfinite(var), var, np.nan), split.points,
                    method=config.lookup, outside=math.nan)
    return {'seed': config.heldout_seed, 'blocks': [list(b) for b in split.blocks],
            'test_points': split.n_points, 'occupied_points': n_occ,
            'auc': aucs[config.lookup], 'lookup': config.lookup, 'auc_by_lookup': aucs,
            **calibration(at, split.occupied),
            'variance_error': variance_error(var_at, at, split.occupied),
            'free_by_wall_distance': wall_distance_bands(split.points, at, split.occupied)}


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
    heldout = result.report.get('heldout')
    if heldout is not None and heldout.get('ece') is not None:
        _calibration_figures(plt, heldout, result.report['method'], out)


def _calibration_figures(plt: Any, heldout: dict[str, Any], method: str,
                         out: pathlib.Path) -> None:
    """Write ``reliability.png`` and ``variance_error.png`` from the held-out block."""
    rows = [r for r in heldout['reliability'] if r['count']]
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot([0, 1], [0, 1], color='0.6', linestyle='--', label='calibrated')
    ax.plot([r['mean_predicted'] for r in rows], [r['observed'] for r in rows], 'o-',
            label=f"{method} (ECE {heldout['ece']:.3f})")
    for r in rows:
        ax.annotate(str(r['count']), (r['mean_predicted'], r['observed']), fontsize=7,
                    textcoords='offset points', xytext=(4, -10))
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel('predicted occupancy probability (bin mean)')
    ax.set_ylabel('observed frequency of occupied test points')
    ax.set_title('reliability on the held-out points (counts beside)')
    ax.legend(loc='upper left')
    fig.savefig(out / 'reliability.png', dpi=120, bbox_inches='tight')
    plt.close(fig)
    bins = heldout['variance_error']
    if not bins:
        return
    fig, ax = plt.subplots(figsize=(5, 4))
    ax.plot([b['mean_variance'] for b in bins], [b['brier'] for b in bins], 'o-')
    ax.set_xlabel('predicted variance (bin mean, equal-count bins)')
    ax.set_ylabel('held-out Brier score')
    ax.set_title(f'{method}: held-out error against predicted variance')
    fig.savefig(out / 'variance_error.png', dpi=120, bbox_inches='tight')
    plt.close(fig)


#: map-log's engines: the batch pipeline, or the mapper node's session
ENGINES: tuple[str, ...] = ('batch', 'session')


def session_settings(config: MapLogConfig, profile: str | os.PathLike[str]) -> SessionConfig:
    """
    Return the session's settings for map-log ``config``.

    The options the session shares with map-log come from ``config`` (the profile with the
    flags on top; ``iterations`` is the session's ``max_iterations``, ``gate`` its
    ``gate_backend``); the session's own (``step``, ``median_window``, the growth and pace of
    the grid) from the ``profile``, as the node would load it, except ``integration_delay``,
    which is 0 offline (a pace option: a resumed node may use its own).
    """
    if config.method not in ('imgp', 'ogm'):
        msg = f"the session engine maps with 'imgp' or 'ogm', not {config.method!r}"
        raise MapLogError(msg)
    own = {o.name: o for o in declarations(SessionConfig)}
    values = {k: v for k, v in load_profile(profile).items() if k in own}
    # the groups both compose (grid, observations, experts, gate, sampler, convergence,
    # admission) hold the same fields: map-log's values, the profile's with the flags on top
    for o in own.values():
        try:
            values[o.name] = _value(config, o.path)
        except AttributeError:  # the session's own group (online): the profile's
            pass
    values.update(backend=config.method, integration_delay=0.0)
    try:
        return SessionConfig.of(**values)
    except SessionError as e:
        raise MapLogError(str(e)) from None


def _value(config: Any, path: tuple[str, ...]) -> Any:
    for part in path:
        config = getattr(config, part)
    return config


def _stamp_ns(stamp: float, fallback: int) -> int:
    return int(stamp * 1e9) if math.isfinite(stamp) and 0 < stamp < 1e10 else fallback


def map_log_session(path: str | os.PathLike[str], config: MapLogConfig,
                    settings: SessionConfig, *, resume: pathlib.Path | None = None,
                    batch_scans: int = 0, show_progress: bool = False,
                    formats: Formats | None = None, view: LiveView | None = None
                    ) -> tuple[MapLogResult, MappingSession]:
    """
    Map a log with the mapper node's session, offline; return the result and the session.

    The training scans (after ``--exclude``, the held-out blocks and the strides) are offered
    in log order to a :class:`~imgp_mapping.online.session.MappingSession`, ``batch_scans`` at
    a time (0: all as one batch, what the batch algorithm sees), and the session steps until
    it converges (Alg. 1, line 11) or ``--iterations`` steps pass without new data; no wall
    clock is involved. ``settings`` are the session's (:func:`session_settings`); ``config``
    says which scans, the held-out evaluation and the seed; ``view`` is where the training
    scans and the map of every step are logged (``--mcap``).

    This is the engine that saves and resumes (issue 16, point 1): the session returned is
    what ``--save-state`` writes (:func:`~imgp_mapping.online.state.write_state`, the format
    of the node's ``state_file``), and with ``resume`` the session saved there (by map-log or a
    mapper node's checkpoint) continues with this log's scans;
    :func:`~imgp_mapping.online.state.read_state` refuses a file it cannot continue
    (:class:`~imgp_mapping.online.state.StateError`, what differs). A mapper started with
    ``resume: true``, the same profile and that file continues where map-log stopped.

    """
    t_start = time.perf_counter()
    log, split, t_read = _read(path, config, formats)
    n = len(log)
    chosen = _training_scans(n, config, split)
    if resume is not None:
        session = read_state(resume, settings)
        before = session.snapshot
    else:
        session = MappingSession(settings, rng=np.random.default_rng(config.seed))
        before = None
    seen = config.observations
    offered_before = session.admission_counts[0]
    refused: dict[str, int] = {}
    step = len(chosen) if batch_scans <= 0 else batch_scans
    end = 0 if view is None else _log_scans(view, log, chosen)
    snap: Snapshot | None = before
    steps = 0
    t_map = time.perf_counter()
    for start in range(0, max(len(chosen), 1), max(step, 1)):
        for i in chosen[start:start + step]:
            scan = log.scans[int(i)]
            beams = log_beams([scan], range_min=config.log.range_min,
                              max_range=config.max_range,
                              no_return_range=seen.no_return_range,
                              beam_stride=seen.beam_stride)
            try:
                session.add_beams(beams, stamp_ns=_stamp_ns(scan.stamp, int(i) + 1))
            except SessionError as e:  # absurd values: refused alone, as the node does
                reason = str(e).split(':', 1)[0]
                refused[reason] = refused.get(reason, 0) + 1
        # one step integrates what is buffered; the next ones iterate to convergence when
        # nothing more is coming, else until the next batch is due
        last_batch = start + step >= len(chosen)
        # nothing more is coming: the steps need not take the tiles in turns
        session.draining = last_batch
        while True:
            out = session.step()
            steps += 1
            snap = out or snap
            if view is not None and out is not None:
                _log_map(view, out.grid, out.prob, out.var, out.var < UNOBSERVED_VARIANCE,
                         end + steps * 1_000_000)
            if show_progress and out is not None:
                st = out.stats
                sys.stderr.write(f'\rscans {st.n_scans} beams {st.n_beams} experts '
                                 f'{st.n_experts} step {st.iteration} change {st.change:.2g}  ')
            if session.idle or (not last_batch and out is not None):
                break
    session.draining = False  # a saved state goes on as the node's, taking turns
    if show_progress:
        sys.stderr.write('\n')
    t_map = time.perf_counter() - t_map
    if snap is None:
        msg = 'no beams left to map (check --exclude and the strides)'
        raise MapLogError(msg)
    offered, admitted, rejected = session.admission_counts
    stats = snap.stats
    grid = snap.grid
    report: dict[str, Any] = {
        'log': os.path.abspath(os.fspath(path)), 'method': config.method,
        'engine': 'session',
        'config': {'exclude': [list(r) for r in config.exclude],
                   'heldout_seed': config.heldout_seed, 'max_range': config.max_range,
                   **option_values(config)},
        'session': option_values(settings),
        'scans': {'total': n, 'heldout': 0 if split is None else int(split.heldout.shape[0]),
                  'used': len(chosen), 'refused': refused},
        **log.notes,
        'beams_offered': offered, 'beams_admitted': admitted, 'beams_rejected': rejected,
        'beams_offered_here': offered - offered_before,
        'admission': option_values(settings.admission),
        'beams': {'used': stats.n_beams,
                  'thinning': {'scan_stride': config.log.scan_stride,
                               'beam_stride': seen.beam_stride}},
        'observations': {'total': stats.n_observations},
        'grid': {'origin': [grid.origin_x, grid.origin_y], 'resolution': grid.resolution,
                 'width': grid.width, 'height': grid.height},
        'experts': stats.n_experts, 'iterations': stats.iteration, 'steps': steps,
        'converged': stats.converged,
        'failed_scans': stats.n_failed_scans, 'rebuilds': stats.n_rebuilds,
    }
    if resume is not None:
        report['resumed'] = {'file': os.path.abspath(resume),
                             'scans': 0 if before is None else before.stats.n_scans,
                             'beams': 0 if before is None else before.stats.n_beams}
    time_s: dict[str, float] = {'read': t_read, 'mapping': t_map}
    if split is not None:
        t0 = time.perf_counter()
        report['heldout'] = _heldout_report(split, grid, snap.prob, snap.var, config)
        time_s['evaluation'] = time.perf_counter() - t0
    time_s['total'] = time.perf_counter() - t_start
    report['time_s'] = time_s
    report['peak_memory_mb'] = peak_memory_mb()
    # cells the session never predicted read 0.5 with the unobserved variance
    observed = snap.var < UNOBSERVED_VARIANCE
    return MapLogResult(grid, snap.prob, snap.var, observed, report, split), session


def profile_config(name: str | os.PathLike[str]) -> tuple[MapLogConfig, list[str]]:
    """
    Return the config of profile ``name`` (:data:`~imgp_mapping.options.PROFILES` or a file).

    Also returns the mapper-node parameters the file sets that map-log has no use for
    (``robots``, ``iteration_period``, ...), so that the caller can say so; a name that is
    neither map-log's nor the node's raises :class:`~imgp_mapping.options.OptionError`.

    """
    values = load_profile(name)
    # Every mapper-node parameter, from the 'paper' profile, which holds each declared default
    # (test_options checks it against the declarations): map-log does not import the node.
    node = load_profile('paper')
    own = {o.name for o in declarations(MapLogConfig)}
    # The same option under another name (the node's max_iterations is map-log's iterations).
    renamed = {}
    for o in declarations(MapLogConfig):
        original = o.source.split('.', 1)[1] if o.source else None
        if original in node and original not in own:
            renamed[original] = o.name
    values = {renamed.get(k, k): v for k, v in values.items()}
    node_only = sorted(set(values) - own & set(node))
    config = build(MapLogConfig, {k: v for k, v in values.items() if k not in node_only})
    return config, node_only


def _parser(command: str = 'map-log', description: str | None = None,
            log_help: str = 'CARMEN log file (plain or gzip)') -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=f'python3 -m imgp_mapping {command}',
        description=description or (__doc__.split('\n\n')[1] if __doc__ else None),
        epilog="Settings: the declared defaults (the paper's, docs/parameters.md) with the "
               'real_laser profile (config/real_laser.yaml: 0.1 m cells, length-scale at '
               'most 0.3 m, parallel sampler with the lattice proposal, every third beam '
               "offered to admission 'both' (0.1 m cells, k 2, f 3), "
               'free segments 5 cm short, no-return beams dropped, prediction within 1 m) '
               'loaded on top; --profile paper maps with the defaults alone. Flags override '
               'the profile.')
    p.add_argument('log', help=log_help)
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
    engine = p.add_argument_group("engine, save and resume (the mapper node's session)")
    engine.add_argument('--engine', choices=ENGINES, default=None,
                        help="'batch' (the pipeline, the default) or 'session' (the mapper "
                             "node's own session, offline; the default with --save-state or "
                             '--resume)')
    engine.add_argument('--batch-scans', type=int, default=0,
                        help='session: scans offered before each step (default 0: all at once)')
    engine.add_argument('--save-state', type=pathlib.Path, default=None, metavar='FILE',
                        help="session: write the session's whole state here at the end (the "
                             "node's state_file format: a mapper started with resume: true "
                             'continues from it)')
    engine.add_argument('--resume', type=pathlib.Path, default=None, metavar='FILE',
                        help='session: continue the session saved in FILE (by map-log or a '
                             "mapper node's checkpoint) with this log's scans")
    p.add_argument('--mcap', type=pathlib.Path, default=None, metavar='FILE',
                   help='record the training scans and the map of every iteration (step) to '
                        'this MCAP file, which Foxglove replays (needs foxglove-sdk)')
    p.add_argument('--quiet', action='store_true', help='no progress bars')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``map-log``; return the exit code."""
    return run(_parser().parse_args(argv))


def run(args: argparse.Namespace, command: str = 'map-log',
        formats: Formats | None = None) -> int:
    """Map ``args.log`` as the parsed flags say (map-log, map-bag); return the exit code."""
    from imgp_mapping.experiments.common import refuse_output_folder

    if refuse_output_folder(command, args.out):
        return 2
    if args.mcap is not None and args.mcap.exists():
        sys.stderr.write(f'{command}: {args.mcap} exists; name a new MCAP file\n')
        return 2
    if args.save_state is not None and not os.access(args.save_state.parent or '.', os.W_OK):
        sys.stderr.write(f'{command}: cannot write the state to {args.save_state}: its folder '
                         'is missing or not writable\n')
        return 2
    try:
        base, node_only = profile_config(args.params_file or args.profile)
        if node_only and args.params_file is not None:  # a profile serves both on purpose
            sys.stderr.write(f'{command}: not used here (mapper node only): {node_only}\n')
        config = replace(from_arguments(MapLogConfig, args, base), exclude=args.exclude,
                         heldout_seed=args.heldout_seed, max_range=args.max_range)
        engine = args.engine or ('session' if args.save_state or args.resume else 'batch')
        if engine != 'session' and (args.save_state or args.resume):
            raise MapLogError('--save-state and --resume need --engine session')
        view = None if args.mcap is None else LiveView.mcap(args.mcap)
        session = None
        try:
            if engine == 'session':
                settings = session_settings(config, args.params_file or args.profile)
                result, session = map_log_session(
                    args.log, config, settings, resume=args.resume,
                    batch_scans=args.batch_scans, show_progress=not args.quiet,
                    formats=formats, view=view)
            else:
                result = map_log(args.log, config, show_progress=not args.quiet,
                                 formats=formats, view=view)
        finally:
            if view is not None:
                view.close()
    except (MapLogError, ValueError, OSError, ViewError) as err:
        sys.stderr.write(f'{command}: {err}\n')
        return 2
    try:
        write_outputs(result, args.out)
    except OSError as err:
        sys.stderr.write(f'{command}: mapped, but could not write {args.out}: {err}\n')
        return 2
    r = result.report
    line = (f"{r['method']}: {r['beams']['used']} beams ({r['beams_offered']} offered, "
            f"{r['beams_admitted']} admitted, {r['beams_rejected']} rejected by "
            f"{r['admission']['rule']!r}), {r['time_s']['total']:.1f} s, "
            f"peak {r['peak_memory_mb']:.0f} MiB")
    if 'heldout' in r and r['heldout']['auc'] is not None:
        line += f", held-out AUC {r['heldout']['auc']:.4f} ({r['heldout']['test_points']} points)"
    print(line)
    print(f'wrote {args.out}')
    if session is not None and args.save_state is not None:
        try:
            size = write_state(args.save_state, session)
        except OSError as err:
            sys.stderr.write(f'{command}: mapped, but could not save the state to '
                             f'{args.save_state}: {err}\n')
            return 2
        print(f'saved the state to {args.save_state} ({size} bytes)')
    return 0
