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
Benchmarks: ``python3 -m imgp_mapping bench --out DIR``.

(a) **Side by side** on the paper's two-robot scenario (Section 4.2): OGM, OM_GP and OM_IMGP
per phase (Table 1's clustering / learning / prediction), in the same run as scikit-learn's
``GaussianProcessRegressor`` with ``C * Matern(nu=1.5) + WhiteKernel`` (hyperparameters
optimised by its L-BFGS-B) trained on the same beams discretised into points: each hit point
labelled +1 and free points every ``--sk-spacing`` metres along each free segment labelled -1,
the approach integral kernels replace. Its map is ``Phi(mu / sqrt(1 + var))`` (Eq. 8 with
``alpha = 1``, ``beta = 0``). Every map is scored by AUC against the ground truth (all cells
and observed cells); the ratios are scikit-learn's total seconds over each method's.
With ``--max-segment-length L`` the part also runs OM_GP and OM_IMGP on free segments split into
pieces of at most ``L`` metres (an extension of the paper's one segment per beam, see
:func:`imgp_mapping.geometry.observations.beams_to_observations`), as extra rows ``gp_splitL`` and
``imgp_splitL`` next to the paper's ``gp`` and ``imgp`` rows, so both models are timed in the
same run (``bench.json`` records each row's ``max_segment_length`` and observation count).

(b) **Scaling series** on generated worlds (:func:`scaling_world`): a building of 20 m x 20 m
rooms with doors and random boxes, one room per ~500 beams, scans of 17 beams over 180 degrees
with 8 m range from random poses, so the beam density stays that of the two-robot scenario
while n grows from about 500 to 64,000. Each size runs in a fresh process (peak memory is the
child's ``ru_maxrss``): a few IMGP iterations (seconds per iteration = clustering + learning +
prediction of the cells within 1 m of an observed cell), and OM_GP until one fit passes
``--gp-limit`` seconds. The exponents are least-squares slopes of ``log(cost)`` on ``log(n)``.

(c) **Real logs against the free baselines** (:mod:`imgp_mapping.experiments.reallogs`):
``--logs`` x ``--densities`` x ``--seeds`` x ``--real-methods``, each row one ``map-log`` in its
own process on the same training beams: held-out AUC, Brier score, log-likelihood,
calibration error, time and peak memory, and their means over the seeds.

"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import json
import math
import multiprocessing
import pathlib
import sys
import time
from typing import Any, Sequence

from imgp_mapping.eval.roc import auc
from imgp_mapping.experiments.maplog import MapLogConfig, peak_memory_mb, run_method
from imgp_mapping.geometry.coverage import observed_cells
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import (Beams, beams_to_observations, concat_beams,
                                                Observations)
from imgp_mapping.models.imgp.config import IMGPConfig, SamplerName
from imgp_mapping.models.tiled import discretise_beams
from imgp_mapping.online.session import SessionConfig
from imgp_mapping.options import add_arguments, unlimited_as_none
import numpy as np
from numpy.typing import NDArray
from scipy.stats import norm

__all__ = ['BenchError', 'ScalingWorld', 'fit_exponent', 'main', 'scaling_world',
           'sklearn_map', 'discretise_beams']

DEFAULT_SIZES: tuple[int, ...] = (500, 1000, 2000, 4000, 8000, 16000, 32000, 64000)
QUICK_SIZES: tuple[int, ...] = (500, 1000)
ROOM = 20.0
BEAMS_PER_ROOM = 500
LASER_BEAMS = 17
LASER_RANGE = 8.0


class BenchError(ValueError):
    """Invalid benchmark options."""


def fit_exponent(n: Sequence[float], cost: Sequence[float]) -> float | None:
    """Return the least-squares slope of ``log(cost)`` on ``log(n)`` (None if < 2 points)."""
    x = np.log(np.asarray(n, dtype=float))
    y = np.log(np.maximum(np.asarray(cost, dtype=float), 1e-12))
    if x.shape[0] < 2 or np.ptp(x) == 0:
        return None
    return float(np.polyfit(x, y, 1)[0])


def sklearn_map(beams: Beams, grid: GridSpec, *, spacing: float, seed: int = 0
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], dict[str, Any]]:
    """Fit scikit-learn's GP on discretised beams; return ``(H, W)`` prob, var and extras."""
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    x, y = discretise_beams(beams, spacing=spacing)
    kernel = (ConstantKernel(1.0, (1e-2, 1e2)) * Matern(1.0, (0.05, 20.0), nu=1.5)
              + WhiteKernel(0.1, (1e-4, 10.0)))
    gpr = GaussianProcessRegressor(kernel=kernel, random_state=seed)
    t0 = time.perf_counter()
    gpr.fit(x, y)
    t1 = time.perf_counter()
    centres = grid.cell_centers()
    mean = np.empty(centres.shape[0])
    std = np.empty(centres.shape[0])
    for s in range(0, centres.shape[0], 4096):
        mean[s:s + 4096], std[s:s + 4096] = gpr.predict(centres[s:s + 4096], return_std=True)
    # the latent variance excludes the white noise the fitted kernel adds on the diagonal
    noise = float(gpr.kernel_.k2.noise_level)
    var = np.maximum(std ** 2 - noise, 0.0)
    prob = norm.cdf(mean / np.sqrt(1.0 + var))
    t2 = time.perf_counter()
    return prob.reshape(grid.shape), var.reshape(grid.shape), {
        'time_s': {'learning': t1 - t0, 'prediction': t2 - t1},
        'points': int(x.shape[0]), 'spacing_m': spacing, 'kernel': str(gpr.kernel_)}


def _score(prob: NDArray[np.float64], truth: NDArray[np.bool_], seen: NDArray[np.bool_]
           ) -> dict[str, float]:
    return {'auc': auc(prob, truth),
            'auc_observed': auc(prob, truth, seen)}


def side_by_side(*, methods: Sequence[str], resolution: float, sk_spacing: float,
                 iterations: int, seed: int, show: bool,
                 max_segment_length: float | None = None,
                 sampler: SamplerName = 'metropolis',
                 max_length_scale: float | None = 0.3) -> dict[str, Any]:
    """
    Run part (a): every method on the two-robot scenario; return the report section.

    With ``max_segment_length``, ``gp`` and ``imgp`` also run on split free segments, as rows
    ``gp_splitL`` and ``imgp_splitL`` (module docstring).
    """
    from imgp_mapping.sim.world import two_robot_scenario

    if max_segment_length is not None and not (math.isfinite(max_segment_length)
                                               and max_segment_length > 0):
        msg = f'max_segment_length must be a finite number > 0, got {max_segment_length!r}'
        raise BenchError(msg)
    scenario = two_robot_scenario()
    beams = scenario.beams()
    obs = beams_to_observations(beams, stop_short=0.5 * resolution)
    split = (None if max_segment_length is None else
             beams_to_observations(beams, stop_short=0.5 * resolution,
                                   max_segment_length=max_segment_length))
    grid = scenario.grid(resolution)
    truth = np.asarray(scenario.world.ground_truth(grid), dtype=bool)
    seen = observed_cells(grid, beams)
    out: dict[str, Any] = {
        'scenario': {'poses': len(scenario.scans), 'beams': len(beams),
                     'returns': beams.returns, 'no_returns': beams.no_returns,
                     'observations': len(obs), 'resolution': resolution,
                     'cells': grid.size, 'max_segment_length': max_segment_length,
                     'observations_split': None if split is None else len(split)},
        'imgp_sampler': sampler, 'max_length_scale': max_length_scale,
        'methods': {}}
    # every cell is predicted, as in the paper's figures
    config = MapLogConfig.of(method='imgp', iterations=iterations, seed=seed,
                             resolution=resolution, predict_margin=math.inf, sampler=sampler,
                             max_length_scale=(math.inf if max_length_scale is None
                                               else max_length_scale))
    runs: list[tuple[str, str, Observations, float | None]] = []
    for method in methods:
        runs.append((method, method, obs, None))
        if split is not None and method in ('gp', 'imgp'):
            runs.append((f'{method}_split{max_segment_length:g}', method, split,
                         max_segment_length))
    for name, method, method_obs, length in runs:
        if show:
            sys.stderr.write(f'bench (a): {name}\n')
        t0 = time.perf_counter()
        if method == 'sklearn':
            prob, _, extra = sklearn_map(beams, grid, spacing=sk_spacing, seed=seed)
        else:
            prob, _, _, extra = run_method(method, grid, beams, method_obs, config=config,
                                           show=show)
        total = time.perf_counter() - t0
        entry = {'time_s': extra.pop('time_s'), 'total_s': total}
        entry.update(_score(prob, truth, seen))
        if method in ('gp', 'imgp'):
            entry.update({'observations': len(method_obs), 'max_segment_length': length})
        entry.update({k: v for k, v in extra.items() if k != 'history'})
        out['methods'][name] = entry
    if 'sklearn' in out['methods']:
        sk = out['methods']['sklearn']['total_s']
        out['speedup_vs_sklearn'] = {m: sk / max(e['total_s'], 1e-12)
                                     for m, e in out['methods'].items() if m != 'sklearn'}
    return out


@dataclass(frozen=True)
class ScalingWorld:
    """
    A generated building and the beams of its scans.

    Attributes
    ----------
    world
        the obstacles (:class:`imgp_mapping.sim.world.World`).
    beams
        all scans' beams.
    rooms
        ``(rows, cols)`` of 20 m rooms.
    poses
        number of scans.

    """

    world: Any
    beams: Beams
    rooms: tuple[int, int]
    poses: int


def _room_boxes(i: int, j: int, rows: int, cols: int, rng: np.random.Generator) -> list[Any]:
    from imgp_mapping.sim.world import Box, wall

    x0, y0 = j * ROOM, i * ROOM
    boxes = []

    def door_wall(a: tuple[float, float], b: tuple[float, float]) -> None:
        # a wall along a-b with a 2 m door at a random place
        horizontal = a[1] == b[1]
        lo, hi = (a[0], b[0]) if horizontal else (a[1], b[1])
        door = rng.uniform(lo + 3.0, hi - 5.0)
        for s, e in ((lo, door), (door + 2.0, hi)):
            if horizontal:
                boxes.append(wall(s, a[1], e, a[1]))
            else:
                boxes.append(wall(a[0], s, a[0], e))

    # bottom and left walls with doors (outer walls closed), top / right only on the border
    if i == 0:
        boxes.append(wall(x0, y0, x0 + ROOM, y0))
    else:
        door_wall((x0, y0), (x0 + ROOM, y0))
    if j == 0:
        boxes.append(wall(x0, y0, x0, y0 + ROOM))
    else:
        door_wall((x0, y0), (x0, y0 + ROOM))
    if i == rows - 1:
        boxes.append(wall(x0, y0 + ROOM, x0 + ROOM, y0 + ROOM))
    if j == cols - 1:
        boxes.append(wall(x0 + ROOM, y0, x0 + ROOM, y0 + ROOM))
    for _ in range(3):
        w, h = rng.uniform(0.5, 3.0, size=2)
        bx, by = rng.uniform(2.0, ROOM - 2.0 - w), rng.uniform(2.0, ROOM - 2.0 - h)
        boxes.append(Box(x0 + bx, y0 + by, x0 + bx + w, y0 + by + h))
    return boxes


def scaling_world(n_beams: int, *, rng: np.random.Generator) -> ScalingWorld:
    """
    Generate a building and scans giving about ``n_beams`` beams (module docstring, (b)).

    Rooms are laid out in a near-square grid; each scan ray-casts only against the boxes of
    its room and the eight around it (the range, 8 m, is shorter than a room).
    """
    from imgp_mapping.sim.world import LASER_ANGLES, simulate_scan, World

    if n_beams < LASER_BEAMS:
        msg = f'n_beams must be >= {LASER_BEAMS}, got {n_beams!r}'
        raise BenchError(msg)
    n_rooms = max(1, round(n_beams / BEAMS_PER_ROOM))
    cols = math.ceil(math.sqrt(n_rooms))
    rows = math.ceil(n_rooms / cols)
    room_boxes = {(i, j): _room_boxes(i, j, rows, cols, rng)
                  for i in range(rows) for j in range(cols)}
    n_poses = math.ceil(n_beams / LASER_BEAMS)
    parts = []
    all_boxes = [b for bs in room_boxes.values() for b in bs]
    for k in range(n_poses):
        # rooms in turn (only the first n_rooms), random free pose inside
        i, j = divmod(k % n_rooms, cols)
        near = World(boxes=tuple(b for di in (-1, 0, 1) for dj in (-1, 0, 1)
                                 for b in room_boxes.get((i + di, j + dj), ())))
        while True:
            xy = np.array([j * ROOM, i * ROOM]) + rng.uniform(1.0, ROOM - 1.0, size=2)
            if not near.occupied(xy[None])[0]:
                break
        pose = (float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))
        parts.append(simulate_scan(near, pose, LASER_ANGLES, range_max=LASER_RANGE).beams())
    return ScalingWorld(world=World(boxes=tuple(all_boxes)), beams=concat_beams(parts),
                        rooms=(rows, cols), poses=n_poses)


def _truth_raster(world: Any, grid: GridSpec) -> NDArray[np.bool_]:
    """Ground truth by box slices (no ``(boxes, H, W)`` temporary)."""
    truth = np.zeros(grid.shape, dtype=bool)
    res = grid.resolution
    for b in world.boxes:
        c0 = max(0, int(math.floor((b.xmin - grid.origin_x) / res)))
        c1 = min(grid.width, int(math.ceil((b.xmax - grid.origin_x) / res)))
        r0 = max(0, int(math.floor((b.ymin - grid.origin_y) / res)))
        r1 = min(grid.height, int(math.ceil((b.ymax - grid.origin_y) / res)))
        truth[r0:r1, c0:c1] = True
    return truth


def _scaling_point(n_beams: int, methods: tuple[str, ...], resolution: float,
                   iterations: int, seed: int, sampler: SamplerName = 'metropolis'
                   ) -> dict[str, Any]:
    """Run one size of the series (in a child process); return its figures."""
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    sw = scaling_world(n_beams, rng=rng)
    obs: Observations = beams_to_observations(sw.beams, stop_short=0.5 * resolution)
    origins, ends = sw.beams.origins, sw.beams.endpoints
    xy = np.concatenate([origins, ends])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    grid = GridSpec.covering(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]),
                             resolution, margin=0.5)
    out: dict[str, Any] = {'n_beams': len(sw.beams), 'observations': len(obs),
                           'rooms': list(sw.rooms), 'cells': grid.size,
                           'world_s': time.perf_counter() - t0,
                           'baseline_memory_mb': peak_memory_mb()}
    truth = _truth_raster(sw.world, grid)
    seen = observed_cells(grid, sw.beams)
    # map-log's real-laser prediction margin and length-scale bound, as recorded in the README.
    config = MapLogConfig.of(method='imgp', iterations=iterations, seed=seed,
                             resolution=resolution, sampler=sampler, predict_margin=1.0,
                             max_length_scale=0.3)
    for method in methods:
        t = time.perf_counter()
        prob, _, _, extra = run_method(method, grid, sw.beams, obs, config=config)
        entry = {'total_s': time.perf_counter() - t, 'time_s': extra.get('time_s'),
                 'experts': extra.get('experts'), 'iterations': extra.get('iterations'),
                 'auc_observed': auc(prob, truth, seen)}
        if method == 'imgp':
            hist = extra.get('history', [])
            per = [h['clustering_s'] + h['learning_s'] for h in hist]
            pred = extra['time_s'].get('prediction', 0.0) / max(len(hist), 1)
            entry['seconds_per_iteration'] = extra.get('seconds_per_iteration')
            # the first sweep moves the most observations; steady state excludes it
            entry['seconds_per_iteration_after_first'] = (
                float(np.mean(per[1:])) + pred if len(per) > 1 else None)
        out[method] = entry
    out['peak_memory_mb'] = peak_memory_mb()
    return out


def _in_child(args: tuple[int, tuple[str, ...], float, int, int, SamplerName]
              ) -> dict[str, Any]:
    return _scaling_point(*args)


def scaling_series(*, sizes: Sequence[int], resolution: float, iterations: int, seed: int,
                   gp_limit: float, show: bool, sampler: SamplerName = 'metropolis'
                   ) -> dict[str, Any]:
    """Run part (b); return the report section."""
    ctx = multiprocessing.get_context('spawn')
    points = []
    gp_on = True
    for n in sizes:
        methods = ('imgp', 'gp') if gp_on else ('imgp',)
        point: dict[str, Any] = {}
        for method in methods:
            if show:
                sys.stderr.write(f'bench (b): n = {n} beams, {method}\n')
            # one fresh process per method and size, so each peak memory is its own
            with ctx.Pool(1, maxtasksperchild=1) as pool:
                child = pool.apply(_in_child, ((n, (method,), resolution, iterations, seed,
                                                sampler),))
            child[method]['peak_memory_mb'] = child.pop('peak_memory_mb')
            child[method]['baseline_memory_mb'] = child.pop('baseline_memory_mb')
            point.update(child)
        points.append(point)
        if show:
            im = point['imgp']
            sys.stderr.write(f"  imgp {im['seconds_per_iteration']:.2f} s/iter, "
                             f"peak {im['peak_memory_mb']:.0f} MiB\n")
        if 'gp' in point and point['gp']['total_s'] > gp_limit:
            gp_on = False
    n_imgp = [p['n_beams'] for p in points]
    exps = {
        'imgp_seconds_per_iteration': fit_exponent(
            n_imgp, [p['imgp']['seconds_per_iteration'] for p in points]),
        'imgp_peak_memory_above_baseline': fit_exponent(
            n_imgp, [max(p['imgp']['peak_memory_mb'] - p['imgp']['baseline_memory_mb'], 1.0)
                     for p in points]),
    }
    gp_pts = [p for p in points if 'gp' in p]
    exps['gp_total_seconds'] = fit_exponent([p['n_beams'] for p in gp_pts],
                                            [p['gp']['total_s'] for p in gp_pts])
    return {'sizes': list(sizes), 'resolution': resolution, 'iterations': iterations,
            'gp_limit_s': gp_limit, 'imgp_sampler': sampler, 'points': points,
            'exponents': exps}


def _table(report: dict[str, Any]) -> str:
    lines = []
    a = report.get('side_by_side')
    if a:
        lines.append('(a) two-robot scenario: seconds per phase, AUC vs ground truth')
        split = a.get('scenario', {}).get('max_segment_length')
        if split is not None:
            lines.append(f'(*_split{split:g}: free segments split into pieces of at most '
                         f'{split:g} m)')
        lines.append(f"{'method':<12} {'obs':>5} {'clustering':>10} {'learning':>9} "
                     f"{'prediction':>10} {'total':>8} {'AUC':>6} {'AUC obs':>7} {'sk/x':>7}")
        for m, e in a['methods'].items():
            t = e['time_s']
            ratio = a.get('speedup_vs_sklearn', {}).get(m)
            n_obs = e.get('observations', e.get('points'))
            lines.append(f"{m:<12} {'' if n_obs is None else n_obs:>5} "
                         f"{t.get('clustering', 0.0):10.3f} {t.get('learning', 0.0):9.3f} "
                         f"{t.get('prediction', 0.0):10.3f} {e['total_s']:8.3f} {e['auc']:6.3f} "
                         f"{e['auc_observed']:7.3f} "
                         f"{'' if ratio is None else f'{ratio:7.1f}'}")
    b = report.get('scaling')
    if b:
        lines.append('')
        lines.append('(b) scaling: IMGP seconds per iteration and peak memory vs n')
        lines.append(f"{'beams':>7} {'obs':>7} {'experts':>7} {'s/iter':>8} {'peak MiB':>9} "
                     f"{'GP s':>8}")
        for p in b['points']:
            gp = p.get('gp')
            lines.append(f"{p['n_beams']:7d} {p['observations']:7d} "
                         f"{p['imgp']['experts'] or 0:7d} "
                         f"{p['imgp']['seconds_per_iteration']:8.3f} "
                         f"{p['imgp']['peak_memory_mb']:9.0f} "
                         f"{'' if gp is None else format(gp['total_s'], '8.2f')}")
        ex = b['exponents']
        lines.append('fitted exponents (log-log least squares): ' + ', '.join(
            f'{k} {v:.2f}' if v is not None else f'{k} n/a' for k, v in ex.items()))
    return '\n'.join(lines)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='python3 -m imgp_mapping bench',
                                description='Benchmarks: methods side by side and scaling.')
    p.add_argument('--out', required=True, type=pathlib.Path, help='output folder')
    p.add_argument('--quick', action='store_true',
                   help='small and fast: sizes 500,1000, 2 IMGP iterations, '
                        'scikit-learn points every 2 m')
    p.add_argument('--parts', default='a,b',
                   help='which parts to run, comma-separated: a, b, c (default a,b)')
    p.add_argument('--logs', default='intel,aces,freiburg',
                   help='part (c): real logs by name (intel, aces, freiburg) or path')
    p.add_argument('--densities', default='every,sixth,four_percent',
                   help='part (c): every, sixth, four_percent')
    p.add_argument('--seeds', default='0,1,2', help='part (c): held-out seeds')
    p.add_argument('--real-methods', default='ogm,counts,tiled,gp,imgp',
                   help='part (c): methods among ogm, counts, tiled, gp, imgp')
    p.add_argument('--gp-max-observations', type=int, default=12_000,
                   help='part (c): skip OM_GP where the grid row had more observations')
    p.add_argument('--gp-admission', default='none',
                   choices=('none', 'endpoints', 'coverage', 'both'),
                   help='part (c): admission rule of the OM_GP and OM_IMGP rows (default '
                        "none: the grids' beams); the grids and the tiled GP take every beam")
    p.add_argument('--methods', default='ogm,gp,imgp,sklearn',
                   help='part (a) methods among ogm, gp, imgp, sklearn')
    add_arguments(p, SessionConfig, only=('resolution',), defaults=True)
    p.add_argument('--sk-spacing', type=float, default=None,
                   help='scikit-learn free-point spacing along beams [m] (default 1, quick 2)')
    p.add_argument('--iterations', type=int, default=None,
                   help='IMGP iterations (default 30 in (a), 3 in (b))')
    p.add_argument('--sizes', default=None,
                   help='comma-separated beam counts of (b) (default 500 ... 64000)')
    p.add_argument('--gp-limit', type=float, default=60.0,
                   help='stop OM_GP in (b) after a fit takes longer than this [s]')
    p.add_argument('--max-segment-length', type=float, default=None,
                   help='part (a): also run gp and imgp on free segments split into pieces '
                        'of at most this length [m], as rows gp_splitL and imgp_splitL '
                        "(default: only the paper's one segment per beam)")
    p.add_argument('--max-length-scale', type=float, default=0.3,
                   help="part (a): upper bound of the GP's and the experts' length-scale [m] "
                        "(default: 0.3, the real_laser profile's, with which the README's "
                        "figures were measured); inf: reproduce's settings (OM_GP 20 m, "
                        'experts 1 m)')
    add_arguments(p, IMGPConfig, only=('sampler',), defaults=True)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--quiet', action='store_true')
    return p


def _names(text: str) -> list[str]:
    return [v.strip() for v in text.split(',') if v.strip()]


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``bench``; return the exit code."""
    args = _parser().parse_args(argv)
    parts = set(_names(args.parts))
    methods = _names(args.methods)
    bad = [m for m in methods if m not in ('ogm', 'gp', 'imgp', 'sklearn')]
    if bad or not parts <= {'a', 'b', 'c'}:
        sys.stderr.write(f'bench: unknown methods {bad!r} or parts {sorted(parts)!r}\n')
        return 2
    from imgp_mapping.experiments.common import refuse_output_folder

    if refuse_output_folder('bench', args.out):
        return 2
    sizes = (QUICK_SIZES if args.quick else DEFAULT_SIZES) if args.sizes is None else tuple(
        int(s) for s in args.sizes.split(','))
    spacing = args.sk_spacing or (2.0 if args.quick else 1.0)
    show = not args.quiet
    report: dict[str, Any] = {'quick': args.quick, 'seed': args.seed}
    if 'a' in parts:
        report['side_by_side'] = side_by_side(
            methods=methods, resolution=args.resolution, sk_spacing=spacing,
            iterations=args.iterations or (2 if args.quick else 30), seed=args.seed, show=show,
            max_segment_length=args.max_segment_length, sampler=args.sampler,
            max_length_scale=unlimited_as_none(args.max_length_scale))
    if 'b' in parts:
        report['scaling'] = scaling_series(
            sizes=sizes, resolution=args.resolution,
            iterations=args.iterations or (2 if args.quick else 3), seed=args.seed,
            gp_limit=args.gp_limit, show=show, sampler=args.sampler)
    if 'c' in parts:
        from imgp_mapping.experiments.reallogs import real_logs, table

        try:
            report['real_logs'] = real_logs(
                logs=_names(args.logs), densities=_names(args.densities),
                methods=_names(args.real_methods),
                seeds=[int(v) for v in _names(args.seeds)], keep=args.out / 'real_logs',
                gp_max_observations=args.gp_max_observations,
                show=show, gp_admission=args.gp_admission)
        except ValueError as err:
            sys.stderr.write(f'bench: {err}\n')
            return 2
    (args.out / 'bench.json').write_text(json.dumps(report, indent=2) + '\n')
    if 'a' in parts or 'b' in parts:
        print(_table(report))
    if 'c' in parts:
        print(table(report['real_logs']))
    print(f"wrote {args.out / 'bench.json'}")
    return 0
