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
``bench --parts c``: every method against the free baselines on the real logs, held out.

Each row is one ``map-log`` run in its own process (so its peak memory is its own), on one
log, at one density, for one method and one held-out seed, with the ``real_laser`` profile
and no admission (unless ``gp_admission`` names a rule for the GP methods), so that every
method maps the same beams of the same training scans:

- densities: ``every`` beam, about a ``sixth`` (every second scan, every third beam) and about
  ``4%`` (every fifth scan, every fifth beam);
- methods: ``ogm`` (our log-odds grid), ``counts`` (the counting grid), ``tiled`` (the plain
  tiled GP), ``gp`` (OM_GP; skipped above ``gp_max_observations``, where one GP's matrix
  would not fit or finish) and ``imgp`` (OM_IMGP), see :mod:`imgp_mapping.models.tiled`;
- per row: held-out AUC, Brier score, negative log-likelihood and expected calibration error
  (:mod:`imgp_mapping.eval.calibration`), wall time and peak memory.

With ``keep`` (``bench`` keeps them in its ``real_logs`` folder), each log and density also
gets a picture: the grid, OM_IMGP and its variance side by side and zoomed where they differ
most, of the first seed that has both (``compare-<log>-<density>.png``).

The summary holds the mean over the seeds of each (log, density, method). A log that is not
in ``IMGP_DATA_DIR`` is reported as missing, not run. ``logs`` may also name a file.

"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile
from typing import Any, Sequence

from imgp_mapping.files.logs.carmen import data_dir
import numpy as np

__all__ = ['DENSITIES', 'LOGS', 'METHODS', 'real_logs', 'table']

#: ``name: (scan_stride, beam_stride)``
DENSITIES: dict[str, tuple[int, int]] = {'every': (1, 1), 'sixth': (2, 3),
                                         'four_percent': (5, 5)}
LOGS: dict[str, str] = {'intel': 'intel-corrected.log.gz', 'aces': 'aces-corrected.log.gz',
                        'freiburg': 'freiburg-079-corrected.log.gz'}
#: in the order they run: the grid first, whose observation count decides OM_GP's rows
METHODS: tuple[str, ...] = ('ogm', 'counts', 'tiled', 'gp', 'imgp')
SCORES: tuple[str, ...] = ('auc', 'brier', 'nll', 'ece')


def _log_path(name: str) -> pathlib.Path:
    return data_dir() / LOGS[name] if name in LOGS else pathlib.Path(name)


def _row(path: pathlib.Path, method: str, density: str, seed: int, folder: pathlib.Path,
         extra: Sequence[str], admission: str = 'none') -> dict[str, Any]:
    """Run one ``map-log`` in a child process; return its row."""
    scan_stride, beam_stride = DENSITIES[density]
    out = folder / f'{path.name}-{density}-{method}-{seed}'
    cmd = [sys.executable, '-m', 'imgp_mapping', 'map-log', str(path), '--out', str(out),
           '--method', method, '--heldout-seed', str(seed), '--admission', admission,
           '--scan-stride', str(scan_stride), '--beam-stride', str(beam_stride), '--quiet',
           *extra]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    row: dict[str, Any] = {'log': path.name, 'density': density, 'method': method,
                           'seed': seed}
    if done.returncode != 0:
        row['error'] = done.stderr.strip().splitlines()[-1:] or [f'exit {done.returncode}']
        return row
    report = json.loads((out / 'report.json').read_text())
    held = report['heldout']
    row.update({k: held.get(k) for k in SCORES})
    row.update({'time_s': report['time_s']['total'], 'peak_memory_mb': report['peak_memory_mb'],
                'beams': report['beams']['used'], 'beams_offered': report['beams_offered'],
                'observations': report['observations']['total'],
                'reliability': held.get('reliability'),
                'variance_error': held.get('variance_error')})
    return row


def real_logs(*, logs: Sequence[str], densities: Sequence[str], methods: Sequence[str],
              seeds: Sequence[int], gp_max_observations: int = 12_000,
              extra: Sequence[str] = (), keep: pathlib.Path | None = None,
              show: bool = True, gp_admission: str = 'none') -> dict[str, Any]:
    """
    Run the rows (module docstring); return ``{'rows': [...], 'summary': [...]}``.

    ``gp_admission``: the admission rule of the GP methods' rows (``gp``, ``imgp``); the grids
    and the tiled GP take every beam of the density whatever it is.
    """
    unknown = sorted(set(densities) - set(DENSITIES)) + sorted(set(methods) - set(METHODS))
    if unknown:
        msg = f'unknown densities or methods: {unknown!r}'
        raise ValueError(msg)
    rows: list[dict[str, Any]] = []
    figures: list[str] = []
    missing = []
    order = [m for m in METHODS if m in methods]
    with tempfile.TemporaryDirectory() as tmp:
        folder = keep if keep is not None else pathlib.Path(tmp)
        for name in logs:
            path = _log_path(name)
            if not path.is_file():
                missing.append(str(path))
                continue
            for density in densities:
                for seed in seeds:
                    observations = None
                    for method in order:
                        if method == 'gp' and (observations is None
                                               or observations > gp_max_observations):
                            rows.append({'log': path.name, 'density': density,
                                         'method': 'gp', 'seed': seed,
                                         'skipped': f'{observations} observations, more than '
                                                    f'{gp_max_observations} for one GP'})
                            continue
                        row = _row(path, method, density, seed, folder, extra,
                                   gp_admission if method in ('gp', 'imgp') else 'none')
                        observations = row.get('observations', observations)
                        rows.append(row)
                        if show:
                            sys.stderr.write(_line(row) + '\n')
                if keep is not None:
                    figure = _comparison(rows, path, density, folder)
                    if figure is not None:
                        figures.append(figure)
    return {'rows': rows, 'summary': _summary(rows), 'missing_logs': missing,
            'densities': {d: DENSITIES[d] for d in densities}, 'seeds': list(seeds),
            'figures': figures, 'gp_admission': gp_admission}


def _comparison(rows: Sequence[dict[str, Any]], path: pathlib.Path, density: str,
                folder: pathlib.Path) -> str | None:
    """
    Draw the grid and OM_IMGP of the first seed that has both (point 4 of issue 17).

    Return the figure's path, or None when no seed has both rows.
    """
    from imgp_mapping.experiments.plotting import plot_comparison
    from imgp_mapping.files.maps import load_arrays

    done = {(r['method'], r['seed']) for r in rows if r['log'] == path.name
            and r['density'] == density and r.get('auc') is not None}
    seeds = sorted(s for m, s in done if m == 'imgp' and ('ogm', s) in done)
    if not seeds:
        return None
    seed = seeds[0]
    maps = [load_arrays(folder / f'{path.name}-{density}-{m}-{seed}' / 'map.npz')
            for m in ('ogm', 'imgp')]
    scan_stride, beam_stride = DENSITIES[density]
    figure = folder / f'compare-{path.name.split(".")[0]}-{density}.png'
    plot_comparison(maps[0], maps[1], figure,
                    title=f'{path.name}, {density} of the beams (scan stride {scan_stride}, '
                          f'beam stride {beam_stride}), held-out seed {seed}, the same beams')
    return str(figure)


def _line(row: dict[str, Any]) -> str:
    head = f"{row['log']} {row['density']} {row['method']} seed {row['seed']}:"
    if 'error' in row:
        return f"{head} failed: {row['error']}"
    return (f"{head} AUC {row['auc']:.4f} Brier {row['brier']:.4f} NLL {row['nll']:.4f} "
            f"ECE {row['ece']:.4f} {row['time_s']:.1f} s {row['peak_memory_mb']:.0f} MB")


def _summary(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    keys = []
    for r in rows:
        k = (r['log'], r['density'], r['method'])
        if k not in keys:
            keys.append(k)
    out = []
    for log, density, method in keys:
        done = [r for r in rows if (r['log'], r['density'], r['method']) == (log, density, method)
                and r.get('auc') is not None]
        entry: dict[str, Any] = {'log': log, 'density': density, 'method': method,
                                 'seeds': [r['seed'] for r in done]}
        for field in (*SCORES, 'time_s', 'peak_memory_mb', 'beams'):
            vals = [r[field] for r in done if r.get(field) is not None]
            entry[field] = float(np.mean(vals)) if vals else None
        out.append(entry)
    return out


def table(result: dict[str, Any]) -> str:
    """Return the summary in markdown, one row per log, density and method (seed means)."""
    lines = ['| log | density | method | seeds | beams | AUC | Brier | NLL | ECE | time [s] '
             '| peak [MB] |', '|' + ' --- |' * 11]

    def f(v: float | None, fmt: str) -> str:
        return '-' if v is None else format(v, fmt)

    for e in result['summary']:
        lines.append(f"| {e['log']} | {e['density']} | {e['method']} | "
                     f"{','.join(map(str, e['seeds'])) or 'none'} | {f(e['beams'], ',.0f')} | "
                     f"{f(e['auc'], '.4f')} | {f(e['brier'], '.4f')} | {f(e['nll'], '.4f')} | "
                     f"{f(e['ece'], '.4f')} | {f(e['time_s'], '.1f')} | "
                     f"{f(e['peak_memory_mb'], '.0f')} |")
    for m in result['missing_logs']:
        lines.append(f'(missing, not run: {m})')
    return '\n'.join(lines)
