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

ROS is imported only when the demo runs, so this module stays importable without it.

"""

from __future__ import annotations

import argparse
import json
import pathlib
import random
import sys
import time
from typing import Any, Sequence

from imgp_mapping.grid import GridSpec
import numpy as np
from numpy.typing import NDArray

__all__ = ['main', 'score_map', 'resample_to']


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
    from imgp_mapping.evaluation import auc

    prob = np.where(values < 0, 0.5, values / 100.0)
    on_truth = resample_to(truth_grid, grid, prob, 0.5)
    known = resample_to(truth_grid, grid, values >= 0, 0.0) > 0
    occupied = np.asarray(truth) >= 50
    scores = {'auc': float(auc(on_truth, occupied))}
    if known.any() and occupied[known].any() and (~occupied[known]).any():
        scores['auc_known'] = float(auc(on_truth, occupied, mask=known))
    scores['known_fraction'] = float(known.mean())
    return scores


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
    p.add_argument('--resolution', type=float, default=0.2, help='cell edge [m] (default: 0.2)')
    p.add_argument('--timeout', type=float, default=110.0,
                   help='give up waiting for convergence after this many seconds')
    p.add_argument('--domain-id', type=int, default=None,
                   help='ROS_DOMAIN_ID of the demo (default: a random one in 1..200)')
    p.add_argument('--seed', type=int, default=0, help='seed of the Gibbs sampler')
    p.add_argument('--integration-delay', type=float, default=4.0,
                   help='mapper integration_delay [s]: the 26 scans (2.6 s at 10 Hz) join the '
                        'mixture as one batch, as in the offline algorithm (default: 4; 0 '
                        'integrates scan by scan)')
    p.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                   help='extra mapper parameter (repeatable)')
    return p


def _extra_params(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, value = item.partition(':=')
        if not sep or not name:
            msg = f'--param needs NAME:=VALUE, got {item!r}'
            raise SystemExit(msg)
        out[name] = value
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; return 0 when the map converged and both nodes ended cleanly."""
    args = _parser().parse_args(argv)
    from imgp_mapping import world
    from imgp_mapping.nodes.harness import NodeProcess, Watcher

    out: pathlib.Path = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else random.randint(1, 200)
    grid = world.TWO_ROBOT_WORLD.grid(args.resolution)
    x0, x1, y0, y1 = grid.extent
    mapper_params: dict[str, Any] = {
        'backend': args.backend, 'resolution': args.resolution, 'bounds': [x0, y0, x1, y1],
        'iteration_period': 0.0, 'seed': args.seed, 'map_save_path': str(out / 'map'),
        'integration_delay': args.integration_delay,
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
                log('a node exited early')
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
            from imgp_mapping.mapio import load_arrays

            g, prob, var = load_arrays(saved['npz'])
            if truth_msg is not None:
                from imgp_mapping.evaluation import auc

                on_truth = resample_to(truth_msg[0], g, prob, 0.5)
                report.setdefault('scores', {})['auc_probability'] = float(
                    auc(on_truth, np.asarray(truth_msg[1]) >= 50))
            _save_png(out / 'map.png', prob, g, title='occupancy probability', cmap='gray_r',
                      vmax=1.0, label='p(occupied)')
            _save_png(out / 'variance.png', var, g, title='predictive variance',
                      cmap='viridis', vmax=max(float(np.nanmax(var)), 1e-12), label='variance')
            report['files'] = {**saved, 'map_png': str(out / 'map.png'),
                               'variance_png': str(out / 'variance.png')}
    finally:
        watcher.close()
        codes = {'simulator': simulator.stop(), 'mapper': mapper.stop()}
        outputs = {'simulator': simulator.output(), 'mapper': mapper.output()}
    clean = all(c == 0 for c in codes.values()) and not any('Traceback' in o
                                                            for o in outputs.values())
    report.update({'exit_codes': codes, 'clean_exit': clean,
                   'seconds_total': time.monotonic() - t0})
    (out / 'report.json').write_text(json.dumps(report, indent=2, sort_keys=True, default=str))
    for name, text in outputs.items():
        (out / f'{name}.log').write_text(text)
    scores = report.get('scores', {})
    st = report.get('mapper_status', {})
    print(f"[demo] {'OK' if converged and clean else 'FAILED'}: backend {args.backend}, "
          f"{st.get('scans_integrated', 0)} scans / {st.get('beams_integrated', 0)} beams "
          f"integrated, {st.get('iteration', 0)} iterations, {st.get('experts', '-')} experts, "
          f"AUC {scores.get('auc', float('nan')):.4f}, map in {report['seconds_to_map']:.1f} s, "
          f"total {report['seconds_total']:.1f} s; nodes exited {codes}; files in {out}",
          flush=True)
    return 0 if converged and clean else 1


if __name__ == '__main__':
    sys.exit(main())
