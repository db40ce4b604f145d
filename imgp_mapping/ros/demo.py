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
``python3 -m imgp_mapping demo``: the simulator and the mapper over real DDS, end to end.

Starts the simulator and the mapper as separate processes on a private ``ROS_DOMAIN_ID``,
shows progress, waits until every scan is integrated and the map has converged, calls
``~/save_map``, scores the published map against ``ground_truth_map`` (AUC), writes
``map.pgm``, ``map.yaml``, ``variance.pgm``, ``map.npz``, ``map.png``, ``variance.png`` and
``report.json`` under ``--out``, prints a summary and ends both nodes with SIGINT.

With ``--log PATH`` it streams a CARMEN log instead (see :func:`run_log`): the simulator
publishes map-log's training set (``--exclude``, the held-out blocks of ``--heldout-seed``,
``--scan-stride``) paced by the log's timestamps at ``--time-scale`` times real time, the
mapper thins beams by ``--beam-stride`` and maps with map-log's settings: the ``real_laser``
profile (``config/real_laser.yaml``) both load, and the grid; a ``--param`` that is a map-log
option too applies to both. Every ~0.5 s
the demo samples both nodes' ``~/status``; it records the backlog, the lag of every scan, the
iteration times and the final map's held-out AUC, and with ``--offline`` runs ``map-log`` with
the same settings afterwards for comparison.

Definitions (``report.json``, key ``stream``):

- *backlog* [scans]: scans the simulator has published minus scans the mapper has integrated
  (the latest of each status at the sampling instant), so it counts scans queued in DDS,
  waiting for a pose, buffered and being integrated.
- *lag* of a scan [s]: arrival time at the demo's subscriber of the first ``map`` whose header
  stamp (the newest integrated scan's stamp) is at least the scan's stamp, minus the scan's
  stamp (its publication time: the simulator stamps scans with the wall clock). It is the time
  from a scan's publication to the map that includes it being received. Both clocks are this
  machine's system clock.
- *iteration*: one :meth:`imgp_mapping.online.session.MappingSession.step` (integrate, Gibbs
  sweep and training, prediction), its seconds per phase from the mapper's status.

ROS is imported only when the demo runs, so this module stays importable without it.

"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import random
import sys
import time
from typing import Any, Callable, Sequence

from imgp_mapping.geometry.grid import GridSpec
import numpy as np
from numpy.typing import NDArray

__all__ = ['main', 'run_log', 'score_map', 'resample_to', 'scan_lags']


def _exited_early(log: Callable[[str], None], *nodes: Any) -> None:
    """Say which node ended before the demo did, with its exit code and last output."""
    for node in nodes:
        if not node.alive():
            tail = '\n'.join(node.output().splitlines()[-15:])
            log(f'a node exited early: {node.args[3]} (exit code {node.process.poll()}); its '
                f'last output:\n{tail}')


def _fmt(value: Any) -> str:
    return f'{value:.4f}' if isinstance(value, float) else str(value)


def resample_to(target: GridSpec, grid: GridSpec, values: NDArray[Any],
                fill: float) -> NDArray[np.float64]:
    """Return ``values`` on ``grid`` read at the cell centres of ``target`` (``fill`` outside)."""
    rows, cols = grid.world_to_index(target.cell_centers())
    inside = grid.contains(rows, cols)
    out = np.full(target.size, float(fill))
    out[inside] = np.asarray(values, dtype=float)[rows[inside], cols[inside]]
    return out.reshape(target.shape)


def score_map(truth_grid: GridSpec, truth: NDArray[np.int8], grid: GridSpec,
              values: NDArray[np.int8]) -> dict[str, float]:
    """
    Return the AUC of an ``OccupancyGrid``'s values against a 0/100 ground truth.

    Unknown cells (-1) and cells outside the map count as 0.5. ``auc`` covers every ground-truth
    cell, ``auc_known`` only those the map knows. (The demo's report adds ``auc_probability``,
    the AUC of the saved float probability, without rounding or unknown cells.)
    """
    from imgp_mapping.eval.roc import auc

    prob = np.where(values < 0, 0.5, values / 100.0)
    on_truth = resample_to(truth_grid, grid, prob, 0.5)
    known = resample_to(truth_grid, grid, values >= 0, 0.0) > 0
    occupied = np.asarray(truth) >= 50
    scores = {'auc': float(auc(on_truth, occupied))}
    if known.any() and occupied[known].any() and (~occupied[known]).any():
        scores['auc_known'] = float(auc(on_truth, occupied, mask=known))
    scores['known_fraction'] = float(known.mean())
    return scores


def _stop_nodes(out: pathlib.Path, watcher: Any, nodes: dict[str, Any]) -> dict[str, Any]:
    """Close the watcher, end the nodes, write their logs; return exit codes and cleanliness."""
    watcher.close()
    codes = {name: node.stop() for name, node in nodes.items()}
    outputs = {name: node.output() for name, node in nodes.items()}
    for name, text in outputs.items():
        (out / f'{name}.log').write_text(text)
    clean = all(c == 0 for c in codes.values()) and not any('Traceback' in o
                                                            for o in outputs.values())
    return {'exit_codes': codes, 'clean_exit': clean}


def _save_png(path: pathlib.Path, image: NDArray[np.float64], grid: GridSpec, *,
              title: str, cmap: str, vmax: float, label: str) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 5.2), dpi=100)
    shown = ax.imshow(image, origin='lower', extent=grid.extent, cmap=cmap, vmin=0.0,
                      vmax=vmax, interpolation='nearest')
    fig.colorbar(shown, ax=ax, label=label)
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='python3 -m imgp_mapping demo', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--out', type=pathlib.Path, default=pathlib.Path('demo_out'),
                   help='output folder (default: demo_out)')
    p.add_argument('--backend', choices=('imgp', 'ogm'), default='imgp',
                   help='mapper backend (default: imgp)')
    p.add_argument('--rate', type=float, default=10.0, help='scans per second (default: 10)')
    p.add_argument('--resolution', type=float, default=None,
                   help="cell edge [m] (default: 0.2; with --log the real_laser profile's 0.1)")
    p.add_argument('--timeout', type=float, default=110.0,
                   help='give up waiting for convergence after this many seconds')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID of the demo (default: a random one in 1..200)')
    p.add_argument('--seed', type=int, default=0, help='seed of the Gibbs sampler')
    p.add_argument('--integration-delay', type=float, default=4.0,
                   help='mapper integration_delay [s]: the 26 scans (2.6 s at 10 Hz) join the '
                        'mixture as one batch, as in the offline algorithm (default: 4; 0 '
                        'integrates scan by scan). The scenario only: a streamed --log is '
                        'integrated scan by scan (0), as a robot streams it')
    p.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                   help='extra mapper parameter (repeatable)')
    g = p.add_argument_group('streaming a CARMEN log (map-log settings)')
    g.add_argument('--log', type=pathlib.Path, default=None,
                   help='stream this CARMEN log instead of the two-robot scenario')
    g.add_argument('--time-scale', type=float, default=10.0,
                   help='pace the log at this many times real time (default: 10)')
    g.add_argument('--heldout-seed', type=int, default=None,
                   help="hold out map-log's blocks for this seed and score the map on them")
    g.add_argument('--exclude', default='', help="scan ranges left out, as map-log's --exclude")
    g.add_argument('--scan-stride', type=int, default=1,
                   help="stream every k-th training scan (map-log's --scan-stride, default 1)")
    g.add_argument('--beam-stride', type=int, default=1,
                   help="mapper beam_stride (map-log's --beam-stride, default 1)")
    g.add_argument('--max-scans', type=int, default=0,
                   help='stream only the first scans of the training set (0: all)')
    g.add_argument('--iterations', type=int, default=30,
                   help="iterations after the last data at most (map-log's --iterations)")
    g.add_argument('--offline', action='store_true',
                   help='afterwards run map-log with the same settings and compare')
    return p


def _extra_params(items: Sequence[str]) -> dict[str, Any]:
    """Parse ``NAME:=VALUE`` items as ROS does (YAML), checked against the declarations."""
    import yaml

    from imgp_mapping.options import OptionError
    from imgp_mapping.ros.config import MAPPER_PARAMETERS

    declared = {o.name: o for o in MAPPER_PARAMETERS}
    out = {}
    for item in items:
        name, sep, value = item.partition(':=')
        if not sep or not name:
            msg = f'--param needs NAME:=VALUE, got {item!r}'
            raise SystemExit(msg)
        if name not in declared:
            msg = f'--param {name!r}: the mapper has no such parameter'
            raise SystemExit(msg)
        try:
            out[name] = declared[name].check(yaml.safe_load(value))
        except (OptionError, yaml.YAMLError) as e:
            raise SystemExit(f'--param {item!r}: {e}') from None
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; return 0 when the map converged and both nodes ended cleanly."""
    from imgp_mapping.experiments.common import refuse_output_folder

    args = _parser().parse_args(argv)
    if refuse_output_folder('demo', args.out):
        return 2
    if args.log is not None:
        return run_log(args)
    from imgp_mapping.ros.harness import NodeProcess, Watcher
    from imgp_mapping.sim import world

    if args.resolution is None:
        args.resolution = 0.2
    out: pathlib.Path = args.out.resolve()
    domain = args.domain_id if args.domain_id is not None else random.randint(1, 200)
    grid = world.TWO_ROBOT_WORLD.grid(args.resolution)
    x0, x1, y0, y1 = grid.extent
    mapper_params: dict[str, Any] = {
        'backend': args.backend, 'resolution': args.resolution, 'bounds': [x0, y0, x1, y1],
        'iteration_period': 0.0, 'seed': args.seed, 'output_dir': str(out), 'map_save_path': 'map',
        'integration_delay': args.integration_delay,
        # the mixture of experts, not the median of sampled maps (the paper's): the map a
        # user should see first has no speckles (docs/results.md, "Speckles and seams")
        'prediction': 'mixture', 'mixture_threshold': 0.2,
    }
    mapper_params.update(_extra_params(args.param))
    sim_params = {'rate': args.rate, 'ground_truth_resolution': args.resolution}

    def log(text: str) -> None:
        print(f'[demo {time.monotonic() - t0:6.1f} s] {text}', flush=True)

    t0 = time.monotonic()
    log(f'ROS_DOMAIN_ID={domain}: starting mapper ({args.backend}) and simulator')
    report: dict[str, Any] = {'backend': args.backend, 'domain_id': domain,
                              'resolution': args.resolution, 'mapper_parameters': mapper_params,
                              'simulator_parameters': sim_params}
    mapper = NodeProcess('mapper', mapper_params, domain_id=domain)
    simulator = NodeProcess('simulator', sim_params, domain_id=domain)
    watcher = Watcher(domain_id=domain)
    converged = False
    try:
        last_line = ''
        deadline = t0 + args.timeout
        while time.monotonic() < deadline:
            if not (mapper.alive() and simulator.alive()):
                _exited_early(log, mapper, simulator)
                break
            st, sim = watcher.mapper_status, watcher.simulator_status
            total = sim.get('total_scans')
            done = (bool(sim.get('done')) and total is not None
                    and st.get('scans_integrated') == total)
            if done and st.get('converged') and watcher.get('map') is not None:
                converged = True
                break
            line = (f"scans published {sim.get('published', 0)}/{total or '?'}, "
                    f"integrated {st.get('scans_integrated', 0)}, "
                    f"iteration {st.get('iteration', 0)} (+{st.get('since_data', 0)} since "
                    f"data), experts {st.get('experts', '-')}, change {_fmt(st.get('change'))}")
            if line != last_line:
                log(line)
                last_line = line
            time.sleep(0.2)
        elapsed = time.monotonic() - t0
        st = watcher.mapper_status
        log(('converged' if converged else 'NOT converged') + f' after {elapsed:.1f} s')
        report.update({'converged': converged, 'seconds_to_map': elapsed,
                       'mapper_status': st, 'simulator_status': watcher.simulator_status})
        saved = None
        if watcher.get('map') is not None:
            response = watcher.call('save_map')
            report['save_map'] = {'success': bool(response.success),
                                  'message': response.message}
            if response.success:
                saved = json.loads(response.message)
                variance = out / 'variance.pgm'
                pathlib.Path(saved['variance_pgm']).replace(variance)
                saved['variance_pgm'] = str(variance)
        truth_msg = watcher.map_arrays('ground_truth_map')
        published = watcher.map_arrays('map')
        if truth_msg is not None and published is not None:
            report['scores'] = score_map(truth_msg[0], truth_msg[1], *published)
        if saved is not None:
            from imgp_mapping.files.maps import load_arrays

            g, prob, var = load_arrays(saved['npz'])
            if truth_msg is not None:
                from imgp_mapping.eval.roc import auc

                from imgp_mapping.eval.texture import free_space_texture

                on_truth = resample_to(truth_msg[0], g, prob, 0.5)
                truth = np.asarray(truth_msg[1]).reshape(truth_msg[0].shape) >= 50
                scores = report.setdefault('scores', {})
                scores['auc_probability'] = float(auc(on_truth, truth))
                # speckles and seams in open free space (issue 17, point 4)
                known = resample_to(truth_msg[0], g, np.isfinite(prob), 0.0) > 0
                scores['free_space'] = free_space_texture(on_truth, truth,
                                                          truth_msg[0].resolution, known=known)
            _save_png(out / 'map.png', prob, g, title='occupancy probability', cmap='gray_r',
                      vmax=1.0, label='p(occupied)')
            _save_png(out / 'variance.png', var, g, title='predictive variance',
                      cmap='viridis', vmax=max(float(np.nanmax(var)), 1e-12), label='variance')
            report['files'] = {**saved, 'map_png': str(out / 'map.png'),
                               'variance_png': str(out / 'variance.png')}
    finally:
        stopped = _stop_nodes(out, watcher, {'simulator': simulator, 'mapper': mapper})
    report.update({**stopped, 'seconds_total': time.monotonic() - t0})
    clean, codes = stopped['clean_exit'], stopped['exit_codes']
    (out / 'report.json').write_text(json.dumps(report, indent=2, sort_keys=True, default=str))
    scores = report.get('scores', {})
    st = report.get('mapper_status', {})
    free = scores.get('free_space', {})
    print(f"[demo] {'OK' if converged and clean else 'FAILED'}: backend {args.backend}, "
          f"{st.get('scans_integrated', 0)} scans / {st.get('beams_integrated', 0)} beams "
          f"integrated, {st.get('iteration', 0)} iterations, {st.get('experts', '-')} experts, "
          f"AUC {scores.get('auc', float('nan')):.4f}, free space {free.get('speckles', '-')} "
          f"speckles, roughness {_fmt(free.get('roughness'))}, map in "
          f"{report['seconds_to_map']:.1f} s, total {report['seconds_total']:.1f} s; nodes "
          f'exited {codes}; files in {out}', flush=True)
    return 0 if converged and clean else 1


if __name__ == '__main__':
    sys.exit(main())


def scan_lags(scan_stamps: Sequence[int], maps: Sequence[tuple[float, int]]
              ) -> NDArray[np.float64]:
    """
    Return each scan's lag [s] (NaN if no map included it).

    Parameters
    ----------
    scan_stamps
        ``(n,)`` scan stamps [ns] (their publication times).
    maps
        ``(arrival time [s], header stamp [ns])`` of every map received, in arrival order.

    Returns
    -------
    lags
        ``(n,)`` arrival of the first map whose stamp is at least the scan's, minus the
        scan's stamp [s].

    """
    stamps = np.asarray(scan_stamps, dtype=np.int64)
    out = np.full(stamps.shape[0], np.nan)
    if not maps or stamps.shape[0] == 0:
        return out
    arrival = np.array([a for a, _ in maps], dtype=float)
    # the newest stamp in any map received so far (maps arrive in order, stamps never fall)
    newest = np.maximum.accumulate(np.array([s for _, s in maps], dtype=np.int64))
    k = np.searchsorted(newest, stamps, side='left')
    ok = k < newest.shape[0]
    out[ok] = arrival[k[ok]] - stamps[ok] * 1e-9
    return out


def _summary(values: Any) -> dict[str, float | None]:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.shape[0] == 0:
        return {'max': None, 'mean': None, 'median': None, 'p95': None, 'n': 0}
    return {'max': float(v.max()), 'mean': float(v.mean()), 'median': float(np.median(v)),
            'p95': float(np.percentile(v, 95)), 'n': int(v.shape[0])}


def _offline_grid(log: Any, keep: NDArray[np.intp], split: Any, *, beam_stride: int,
                  range_min: float, resolution: float, margin: float) -> GridSpec:
    """Return the grid ``map-log`` maps on: its training beams and test points, a margin."""
    from imgp_mapping.files.logs.base import log_beams

    beams = log_beams((log.scans[int(i)] for i in keep), range_min=range_min,
                      beam_stride=beam_stride)
    xy = [beams.origins, beams.endpoints]
    if split is not None and split.n_points:
        xy.append(split.points)
    pts = np.concatenate(xy)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return GridSpec.covering(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]),
                             resolution, margin=margin)


def run_log(args: argparse.Namespace) -> int:
    """
    Stream a CARMEN log through simulator and mapper and measure backlog, lag and accuracy.

    Returns 0 when every streamed scan was integrated, the map converged and both nodes
    ended cleanly.
    """
    from geometry_msgs.msg import PoseStamped
    from imgp_mapping.eval.heldout import heldout_split, score_map as heldout_auc
    from imgp_mapping.experiments.maplog import (heldout_scans, MapLogConfig, parse_ranges,
                                                 profile_config, read_log)
    from imgp_mapping.experiments.stream import per_quarter
    from imgp_mapping.files.logs.base import select_scans
    from imgp_mapping.options import declarations, option_values
    from imgp_mapping.ros.config import MAPPER_PARAMETERS
    from imgp_mapping.ros.harness import NodeProcess, Watcher
    from sensor_msgs.msg import LaserScan

    out: pathlib.Path = args.out.resolve()
    domain = args.domain_id if args.domain_id is not None else random.randint(1, 200)
    extra = _extra_params(args.param)
    # Node and offline map share the real_laser profile, and the offline comparison maps the
    # way the node is told to: every --param that is a map-log option too.
    offline_names = {o.name for o in declarations(MapLogConfig)}
    profile, _ = profile_config('real_laser')
    offline_cfg = dataclasses.replace(
        profile.replace(**{k: v for k, v in extra.items() if k in offline_names},
                        method='imgp', scan_stride=args.scan_stride,
                        beam_stride=args.beam_stride, iterations=args.iterations,
                        seed=args.seed),
        exclude=parse_ranges(args.exclude), heldout_seed=args.heldout_seed)
    resolution = offline_cfg.grid.resolution if args.resolution is None else args.resolution
    log_data = read_log(args.log, offline_cfg)
    n = len(log_data)
    split = (heldout_split(heldout_scans(args.log, log_data, offline_cfg),
                           rng=np.random.default_rng(args.heldout_seed))
             if args.heldout_seed is not None else None)
    excluded = list(offline_cfg.exclude) + (list(split.blocks) if split is not None else [])
    keep = select_scans(n, exclude=excluded, scan_stride=args.scan_stride)
    if args.max_scans:
        keep = keep[:args.max_scans]
    grid = _offline_grid(log_data, keep, split, beam_stride=args.beam_stride,
                         range_min=offline_cfg.log.range_min, resolution=resolution,
                         margin=offline_cfg.margin)
    x0, x1, y0, y1 = grid.extent
    inset = 0.25 * grid.resolution  # the node's covering() then yields exactly these cells
    mapper_params: dict[str, Any] = {
        'backend': args.backend, 'robots': ['robot1'], 'resolution': resolution,
        'bounds': [x0 + inset, y0 + inset, x1 - inset, y1 - inset],
        'iteration_period': 0.0, 'seed': args.seed, 'output_dir': str(out), 'map_save_path': 'map',
        'integration_delay': 0.0, 'beam_stride': args.beam_stride,
        'max_cells': max(grid.size, 4_000_000), 'max_iterations': args.iterations,
        'pose_wait': 10.0, 'median_window': max(30, args.iterations),
    }
    # The offline settings the node shares by name (the profile's among them), where they are
    # not the node's defaults already.
    offline_values = option_values(offline_cfg)
    for opt in MAPPER_PARAMETERS:
        if opt.name in offline_names and opt.name not in mapper_params:
            value = offline_values[opt.name]
            if value != opt.default:
                mapper_params[opt.name] = value
    mapper_params.update(extra)
    sim_params: dict[str, Any] = {
        'log_path': str(args.log.resolve()), 'time_scale': args.time_scale,
        'exclude': ','.join(f'{a}-{b}' for a, b in excluded) or "''",
        'scan_stride': args.scan_stride, 'angles': offline_cfg.log.angles,
        'range_min': offline_cfg.log.range_min, 'max_scans': args.max_scans,
        'min_subscribers': 2}  # the mapper and the demo's watcher (it records scan stamps)

    t0 = time.monotonic()

    def log(text: str) -> None:
        print(f'[demo {time.monotonic() - t0:6.1f} s] {text}', flush=True)

    log(f'ROS_DOMAIN_ID={domain}: streaming {len(keep)} of {n} scans of {args.log.name} at '
        f'{args.time_scale}x real time (scan stride {args.scan_stride}, beam stride '
        f'{args.beam_stride}), grid {grid.width}x{grid.height} at {resolution} m')
    report: dict[str, Any] = {
        'log': str(args.log.resolve()), 'backend': args.backend, 'domain_id': domain,
        'time_scale': args.time_scale, 'heldout_seed': args.heldout_seed,
        'thinning': {'scan_stride': args.scan_stride, 'beam_stride': args.beam_stride,
                     'max_scans': args.max_scans},
        'scans': {'total': n, 'streamed': int(len(keep)),
                  'heldout': 0 if split is None else int(split.heldout.shape[0]),
                  'excluded_ranges': [list(r) for r in excluded]},
        'grid': {'origin': [grid.origin_x, grid.origin_y], 'width': grid.width,
                 'height': grid.height, 'resolution': grid.resolution},
        'mapper_parameters': mapper_params, 'simulator_parameters': sim_params,
        'definitions': {
            'backlog_scans': 'simulator published - mapper scans_integrated, sampled ~0.5 s',
            'lag_s': "arrival of the first map whose stamp >= the scan's stamp - the scan's "
                     'stamp (its publication wall time)'}}
    mapper = NodeProcess('mapper', mapper_params, domain_id=domain)
    simulator = NodeProcess('simulator', sim_params, domain_id=domain)
    watcher = Watcher(domain_id=domain, record=('map', '/mapper/status', 'robot1/scan'),
                      streams=(('robot1/scan', LaserScan), ('robot1/pose', PoseStamped)))
    samples: list[dict[str, Any]] = []
    converged = False
    stream_end: float | None = None
    try:
        deadline = t0 + args.timeout
        last_print = -math.inf
        while time.monotonic() < deadline:
            if not (mapper.alive() and simulator.alive()):
                _exited_early(log, mapper, simulator)
                break
            st, sim = watcher.mapper_status, watcher.simulator_status
            published = int(sim.get('published', 0))
            integrated = int(st.get('scans_integrated', 0))
            now = time.monotonic() - t0
            if sim.get('started'):
                samples.append({'t': now, 'published': published, 'integrated': integrated,
                                'received': int(st.get('scans_received', 0)),
                                'backlog': published - integrated,
                                'pending_beams': int(st.get('pending_beams', 0)),
                                'iteration': int(st.get('iteration', 0))})
            total = sim.get('total_scans')
            if sim.get('done') and stream_end is None:
                stream_end = now
            if (sim.get('done') and total is not None and integrated == total
                    and st.get('converged') and watcher.get('map') is not None):
                converged = True
                break
            if now - last_print >= 5.0:
                last_print = now
                log(f"published {published}/{total or '?'}, integrated {integrated}, backlog "
                    f"{published - integrated}, iteration {st.get('iteration', 0)} "
                    f"(+{st.get('since_data', 0)}), experts {st.get('experts', '-')}, "
                    f"step {sum((st.get('timings') or {}).values()):.2f} s")
            time.sleep(0.5)
        elapsed = time.monotonic() - t0
        log(('converged' if converged else 'NOT converged') + f' after {elapsed:.1f} s')
        statuses = watcher.recorded('/mapper/status')
        maps = watcher.recorded('map')
        scans = watcher.recorded('robot1/scan')
        steps: dict[int, dict[str, float]] = {}
        by_step: dict[int, tuple[int, float, int, dict[str, float]]] = {}
        for _, stat in statuses:
            if stat.get('iteration') and stat.get('timings'):
                steps[int(stat['iteration'])] = stat['timings']
                by_step[int(stat['iteration'])] = (
                    int(stat.get('scans_integrated', 0)), float(sum(stat['timings'].values())),
                    int(stat.get('pending_beams', 0)), stat['timings'])
        totals = [sum(v.values()) for v in steps.values()]
        lags = scan_lags([s for _, s in scans], maps)
        backlog = [s['backlog'] for s in samples]
        report['stream'] = {
            'seconds_streaming': stream_end, 'seconds_to_map': elapsed,
            'scans_seen_by_demo': len(scans), 'maps_received': len(maps),
            'backlog_max': max(backlog) if backlog else None,
            'backlog_mean': float(np.mean(backlog)) if backlog else None,
            'backlog_at_stream_end': next((s['backlog'] for s in reversed(samples)
                                           if stream_end is not None and s['t'] <= stream_end),
                                          None),
            'lag_s': _summary(lags),
            # as the stream command reports them (a step in the quarter of the scans it had
            # integrated when it ended; its seconds are its stages' sum)
            'quarters': per_quarter(np.asarray(lags, dtype=float),
                                    [by_step[k] for k in sorted(by_step)]),
            'scans_never_mapped': int(np.isnan(lags).sum()),
            'lags_s': [None if not math.isfinite(v) else round(float(v), 3) for v in lags],
            'iterations_s': {**_summary(totals),
                             'by_phase_mean': {k: float(np.mean([v.get(k, 0.0)
                                                                 for v in steps.values()]))
                                               for k in ('integrate', 'clustering',
                                                         'learning', 'prediction')}
                             if steps else {}},
            'samples': samples,
        }
        report.update({'converged': converged, 'mapper_status': watcher.mapper_status,
                       'simulator_status': watcher.simulator_status})
        if watcher.get('map') is not None:
            response = watcher.call('save_map')
            report['save_map'] = {'success': bool(response.success)}
            if response.success:
                saved = json.loads(response.message)
                report['files'] = saved
                if split is not None:
                    from imgp_mapping.files.maps import load_arrays

                    g, prob, _ = load_arrays(saved['npz'])
                    pg, values = watcher.map_arrays('map')
                    published_prob = np.where(values < 0, 0.5, values / 100.0)
                    report['heldout'] = {
                        'seed': args.heldout_seed, 'blocks': [list(b) for b in split.blocks],
                        'test_points': split.n_points, 'lookup': offline_cfg.lookup,
                        'auc': heldout_auc(split, g, prob, method=offline_cfg.lookup),
                        'auc_published_grid': heldout_auc(split, pg, published_prob,
                                                          method=offline_cfg.lookup)}
    finally:
        stopped = _stop_nodes(out, watcher, {'simulator': simulator, 'mapper': mapper})
    report.update(stopped)
    clean = stopped['clean_exit']
    if args.offline:
        from imgp_mapping.experiments.maplog import map_log

        log('offline map-log with the same settings ...')

        result = map_log(str(args.log), offline_cfg.replace(resolution=resolution))
        off = result.report
        report['offline'] = {
            'command': ' '.join(['python3 -m imgp_mapping map-log', str(args.log), '--out DIR',
                                 '--method imgp', f'--scan-stride {args.scan_stride}',
                                 f'--beam-stride {args.beam_stride}',
                                 f'--iterations {args.iterations}', f'--seed {args.seed}',
                                 f'--resolution {resolution}']
                                + ([f'--exclude {args.exclude}'] if args.exclude else [])
                                + ([f'--heldout-seed {args.heldout_seed}']
                                   if args.heldout_seed is not None else [])
                                + [f"--{k.replace('_', '-')} {v}" for k, v in extra.items()
                                   if k in offline_names]),
            'heldout_auc': off.get('heldout', {}).get('auc'), 'experts': off.get('experts'),
            'iterations': off.get('iterations'), 'beams_used': off['beams']['used'],
            'time_s': off.get('time_s')}
        if report.get('heldout', {}).get('auc') is not None and off.get('heldout'):
            report['auc_difference_node_minus_offline'] = (report['heldout']['auc']
                                                           - off['heldout']['auc'])
    report['seconds_total'] = time.monotonic() - t0
    (out / 'report.json').write_text(json.dumps(report, indent=2, sort_keys=True, default=str))
    s = report.get('stream', {})
    lag = s.get('lag_s', {})
    for q in s.get('quarters', []):
        ql, qs = q['lag_s'], q['step_s']
        print(f"[demo] scans {q['scans'][0]}-{q['scans'][1]}: lag p50 / p95 / max "
              f"{_fmt(ql['p50'])} / {_fmt(ql['p95'])} / {_fmt(ql['max'])} s, step p50 / p95 "
              f"{_fmt(qs['p50'])} / {_fmt(qs['p95'])} s over {q['steps']} steps", flush=True)
    print(f"[demo] {'OK' if converged and clean else 'FAILED'}: {args.log.name} at "
          f"{args.time_scale}x, {report['scans']['streamed']} scans streamed, backlog max "
          f"{s.get('backlog_max')}, lag median {_fmt(lag.get('median'))} s max "
          f"{_fmt(lag.get('max'))} s, held-out AUC {_fmt(report.get('heldout', {}).get('auc'))}"
          + (f", offline {_fmt(report['offline']['heldout_auc'])}" if 'offline' in report
             else '') + f'; files in {out}', flush=True)
    return 0 if converged and clean else 1
