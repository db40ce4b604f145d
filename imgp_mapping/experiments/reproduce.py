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
Reproduce the paper's experiments offline: ``python3 -m imgp_mapping reproduce --out DIR``.

Runs the two-robot scenario of Section 4.2 through the requested methods (``ogm``, ``gp``,
``imgp``), scores each map against the ground truth (ROC / AUC over all cells and over the
cells a beam observed), times every phase, and writes ``DIR/report.json``, ``DIR/report.md``
and the figures (Figs. 2-4 of the paper).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import json
import pathlib
import platform
import sys
from typing import Any, Callable, Sequence

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import beams_to_observations, Observations
from imgp_mapping.models.imgp.config import IMGPConfig
from imgp_mapping.models.pipeline import PipelineResult, run_pipeline
from imgp_mapping.online.session import SessionConfig
from imgp_mapping.options import add_arguments, unlimited_as_none
import numpy as np
from numpy.typing import NDArray

__all__ = ['main', 'MethodResult', 'PAPER_TABLE_1', 'run_method']

#: Table 1 of the paper: seconds per iteration, MATLAB on a Core 2 Duo 3.0 GHz.
PAPER_TABLE_1: dict[str, dict[str, float]] = {
    'ogm': {'prediction': 0.087, 'total': 0.087},
    'gp': {'learning': 158.5, 'prediction': 3.0, 'total': 161.5},
    'imgp': {'clustering': 24.8, 'learning': 21.5, 'prediction': 0.4, 'total': 46.7},
}
METHODS = ('ogm', 'gp', 'imgp')
LABELS = {'ogm': 'OGM', 'gp': 'OM_GP', 'imgp': 'OM_IMGP'}


@dataclass
class MethodResult:
    """A method's maps, timings [s] and extra report fields."""

    probability: NDArray[np.float64]
    variance: NDArray[np.float64] | None
    time_s: dict[str, float]
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Experiment:
    """The data every method sees."""

    scenario: Any
    grid: GridSpec
    observations: Observations
    seed: int
    iterations: int
    sampler: str = 'metropolis'


def _gp_fields(run: PipelineResult, config: Any) -> dict[str, Any]:
    from imgp_mapping.models.adapters import GPModel

    assert isinstance(run.model, GPModel)
    omgp = run.model.model
    assert omgp.expert is not None and omgp.plsc is not None
    hyper = omgp.expert.hyper
    return {'hyperparameters': {'length_scale': hyper.length_scale,
                                'signal_var': hyper.signal_var,
                                'noise_var': hyper.noise_var},
            'plsc': {'alpha': omgp.plsc.alpha, 'beta': omgp.plsc.beta}}


def _imgp_fields(run: PipelineResult, config: Any) -> dict[str, Any]:
    return {'iterations': run.iterations, 'experts': run.model.n_experts,
            'converged': run.converged, 'setup_s': run.setup_s,
            'alpha': config.alpha, 'phi': config.phi, 'sampler': config.sampler}


#: a method's report fields beyond AUC and time, from its run and model config
REPORT_FIELDS: dict[str, Callable[[PipelineResult, Any], dict[str, Any]]] = {
    'ogm': lambda run, config: {}, 'gp': _gp_fields, 'imgp': _imgp_fields}


def run_method(name: str, exp: Experiment) -> MethodResult:
    """
    Map the experiment with a method through the one pipeline; time each phase.

    OGM and OM_GP run with their defaults, OM_IMGP with ``exp.iterations`` and
    ``exp.sampler``. ``time_s`` holds the mean seconds per iteration of each phase; the grid
    has no posterior variance (None).

    """
    from imgp_mapping.models.adapters import make_model
    from imgp_mapping.models.median import MedianMap

    config: Any = None
    median = None
    if name == 'imgp':
        from imgp_mapping.models.imgp import IMGPConfig

        config = IMGPConfig(max_iterations=exp.iterations,
                            sampler=exp.sampler)  # type: ignore[arg-type]
        median = MedianMap(exp.grid.shape, burn_in=config.burn_in, tolerance=config.tolerance,
                           min_samples=config.min_samples)
    model = make_model(name, config, rng=np.random.default_rng(exp.seed))
    run = run_pipeline(model, exp.grid, exp.observations, beams=exp.scenario.beams(),
                       median=median, max_iterations=exp.iterations)
    time_s = run.per_iteration()
    if name == 'ogm':
        # The grid's counts are its map: their update is its prediction (Table 1's OGM row).
        time_s = {'prediction': time_s['prediction'] + run.setup_s}
    variance = None if name == 'ogm' else run.variance
    return MethodResult(run.probability, variance, time_s, REPORT_FIELDS[name](run, config))


def _score(result: MethodResult, truth: NDArray[np.bool_],
           observed: NDArray[np.bool_]) -> dict[str, Any]:
    from imgp_mapping.eval.roc import auc, roc_curve

    fpr, tpr, _ = roc_curve(result.probability, truth)
    return {'auc': float(auc(result.probability, truth)),
            'auc_observed': float(auc(result.probability, truth, mask=observed)),
            'roc': (fpr, tpr)}


def _table_1(methods: dict[str, dict[str, Any]]) -> list[str]:
    phases = ('clustering', 'learning', 'prediction', 'total')
    lines = ['| method | ' + ' | '.join(phases) + ' | paper total |',
             '|---|' + '---|' * (len(phases) + 1)]
    for name, rep in methods.items():
        ours = rep['time_s']
        paper = PAPER_TABLE_1[name]
        cells = []
        for phase in phases:
            if phase in ours:
                ref = f' (paper {paper[phase]:g})' if phase in paper else ''
                cells.append(f'{ours[phase]:.3f}{ref}')
            else:
                cells.append('-')
        lines.append(f'| {LABELS[name]} | ' + ' | '.join(cells) + f' | {paper["total"]:g} |')
    return lines


def _markdown(report: dict[str, Any]) -> str:
    sc = report['scenario']
    lines = ['# Reproduction of Kim & Kim (ACRA 2011)', '',
             f'Scenario: {sc["poses"]} poses, {sc["beams"]} beams ({sc["returns"]} returns, '
             f'{sc["no_returns"]} without), world {sc["extent_m"][0]:g} m x '
             f'{sc["extent_m"][1]:g} m, map resolution {sc["resolution"]:g} m.', '',
             '## Accuracy (Fig. 4)', '', '| method | AUC (all cells) | AUC (observed cells) |',
             '|---|---|---|']
    for name, rep in report['methods'].items():
        lines.append(f'| {LABELS[name]} | {rep["auc"]:.4f} | {rep["auc_observed"]:.4f} |')
    lines += ['', '## Seconds per iteration (Table 1)', '',
              "Ours on this machine; the paper's MATLAB figures in brackets "
              '(Core 2 Duo 3.0 GHz).', '']
    lines += _table_1(report['methods'])
    if 'toy' in report:
        toy = report['toy']
        lines += ['', '## Toy example (Fig. 2)', '',
                  f'RMSE against the true function, seed {toy["over_seeds"]["seeds"][0]} '
                  f'(the figures): GP {toy["rmse_gp"]:.3f}, IMGP {toy["rmse_imgp"]:.3f} with '
                  f'{toy["experts"]} experts (alpha {toy["alpha"]:g}, phi {toy["phi"]:g}).', '',
                  f'Mean over seeds {toy["over_seeds"]["seeds"]}, all three regions and '
                  'per region [0,1), [1,2), [2,3); theta learned = {sf2, sn2, l} (ours), '
                  'paper = {sn2, l} with sf2 = 1 (Section 2.1), for the GP and every expert; '
                  'true regions = one GP per true region, the reference:', '',
                  '| theta | phi | GP | IMGP | GP per region | IMGP per region '
                  '| true regions per region |', '|---|---|---|---|---|---|---|']
        for theta, key in (('learned', 'mean'), ('paper', 'paper_theta')):
            for name, m in toy['over_seeds'][key].items():
                per = {k: ', '.join(f'{v:.3f}' for v in m[f'rmse_{k}_regions'])
                       for k in ('gp', 'imgp', 'true')}
                lines.append(f'| {theta} | {name[4:]} | {m["rmse_gp"]:.3f} | '
                             f'{m["rmse_imgp"]:.3f} | {per["gp"]} | {per["imgp"]} | '
                             f'{per["true"]} |')
    lines += ['', f'Machine: {report["machine"]}.', '']
    return '\n'.join(lines)


def _json_ready(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def run(*, out: pathlib.Path, methods: Sequence[str], resolution: float, seed: int,
        segment_form: str, iterations: int, toy: bool, figures: bool,
        toy_seeds: int = 5, max_segment_length: float | None = None,
        sampler: str = 'metropolis') -> dict[str, Any]:
    """Run the experiments and write the report; return it."""
    from imgp_mapping.sim.world import two_robot_scenario

    out.mkdir(parents=True, exist_ok=True)
    scenario = two_robot_scenario()
    beams = scenario.beams()
    grid = scenario.grid(resolution)
    obs = beams_to_observations(beams, stop_short=0.5 * resolution,
                                segment_form=segment_form,  # type: ignore[arg-type]
                                max_segment_length=max_segment_length)
    exp = Experiment(scenario, grid, obs, seed, iterations, sampler)
    truth = scenario.world.ground_truth(grid)

    from imgp_mapping.models.ogm import OccupancyGridMap
    seen = OccupancyGridMap(grid)
    seen.update(beams)
    observed = seen.observed()

    report: dict[str, Any] = {
        'scenario': {'poses': len(scenario.scans), 'beams': len(beams),
                     'returns': beams.returns, 'no_returns': beams.no_returns,
                     'observations': len(obs), 'resolution': resolution,
                     'extent_m': list(scenario.extent_m), 'segment_form': segment_form,
                     'max_segment_length': max_segment_length,
                     'cells': grid.size, 'observed_cells': int(observed.sum())},
        'methods': {},
        'machine': f'{platform.processor() or platform.machine()}, Python '
                   f'{platform.python_version()}, numpy {np.__version__}',
    }
    results: dict[str, MethodResult] = {}
    for name in methods:
        print(f'[reproduce] {LABELS[name]} ...', file=sys.stderr, flush=True)
        result = run_method(name, exp)
        results[name] = result
        scored = _score(result, truth, observed)
        total = sum(v for k, v in result.time_s.items() if k != 'total')
        time_s = {**result.time_s, 'total': result.time_s.get('total', total)}
        report['methods'][name] = {'auc': scored['auc'], 'auc_observed': scored['auc_observed'],
                                   'time_s': time_s, **result.extra}
        print(f'[reproduce] {LABELS[name]}: AUC {scored["auc"]:.4f} '
              f'(observed {scored["auc_observed"]:.4f}), {time_s["total"]:.3f} s',
              file=sys.stderr, flush=True)
        result.extra['_roc'] = (*scored['roc'], scored['auc'])
    if toy:
        report['toy'] = _toy(seed, toy_seeds, out if figures else None)
    if figures:
        _figures(out, scenario, grid, results)
    (out / 'report.json').write_text(json.dumps(_json_ready(report), indent=2) + '\n')
    (out / 'report.md').write_text(_markdown(report))
    return report


def _toy(seed: int, seeds: int, out: pathlib.Path | None) -> dict[str, Any]:
    """
    Run Fig. 2 for ``seed``; average the RMSEs over ``seeds`` seeds at our phi and the paper's.

    ``over_seeds['mean']`` is our theta (``sf2`` learned), ``over_seeds['paper_theta']`` the
    paper's (``sf2 = 1``; see :mod:`imgp_mapping.experiments.toy`).

    """
    from imgp_mapping.experiments.toy import run_toy, toy_config

    report = run_toy(rng=np.random.default_rng(seed), out=out)
    # One seed of 150 noisy points says little: the mean over seeds is the figure to compare.
    keys = ('rmse_gp', 'rmse_imgp', 'rmse_gp_regions', 'rmse_imgp_regions', 'rmse_true_regions')
    over: dict[str, Any] = {'seeds': list(range(seed, seed + seeds))}
    for theta, name in (('learned', 'mean'), ('paper', 'paper_theta')):
        means: dict[str, Any] = {}
        for phi in sorted({float(report['phi']), 0.01}):
            config = toy_config(theta=theta, phi=phi)  # type: ignore[arg-type]
            # The figures' run is the first seed at the default theta and phi: reuse it.
            runs = [report if s == seed and phi == report['phi'] and theta == 'learned'
                    else run_toy(rng=np.random.default_rng(s), config=config)
                    for s in range(seed, seed + seeds)]
            means[f'phi={phi:g}'] = {key: np.mean([r[key] for r in runs], axis=0).tolist()
                                     for key in keys}
        over[name] = means
    report['over_seeds'] = over
    return report


def _figures(out: pathlib.Path, scenario: Any, grid: GridSpec,
             results: dict[str, MethodResult]) -> None:
    from imgp_mapping.experiments import plotting

    plotting.plot_scenario(scenario, out / 'fig3a_scenario.png')
    letters = {'ogm': ('3b', None), 'gp': ('3c', '3d'), 'imgp': ('3e', '3f')}
    curves = {}
    for name, result in results.items():
        occ, unc = letters[name]
        plotting.plot_map(result.probability, grid, out / f'fig{occ}_{name}_occupancy.png',
                          title=f'{LABELS[name]} occupancy')
        if unc is not None and result.variance is not None:
            plotting.plot_variance(result.variance, grid, out / f'fig{unc}_{name}_variance.png',
                                   title=f'{LABELS[name]} uncertainty')
        fpr, tpr, area = result.extra.pop('_roc')
        curves[LABELS[name]] = (fpr, tpr, area)
    if curves:
        plotting.plot_roc(curves, out / 'fig4_roc.png')


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='python3 -m imgp_mapping reproduce',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--out', type=pathlib.Path, required=True, help='output folder')
    parser.add_argument('--methods', default=','.join(METHODS),
                        help=f'comma-separated subset of {",".join(METHODS)} (default: all)')
    parser.add_argument('--seed', type=int, default=0, help='random seed')
    add_arguments(parser, SessionConfig, only=('resolution', 'segment_form',
                                               'max_segment_length'), defaults=True)
    parser.add_argument('--iterations', type=int, default=IMGPConfig().max_iterations,
                        help="IMGPConfig's max_iterations (the paper: 30)")
    add_arguments(parser, IMGPConfig, only=('sampler',), defaults=True)
    parser.add_argument('--no-toy', action='store_true', help='skip the toy example (Fig. 2)')
    parser.add_argument('--toy-seeds', type=int, default=5,
                        help='seeds the toy RMSEs are averaged over (default 5)')
    parser.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``reproduce`` from the command line."""
    parser = _parser()
    args = parser.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(',') if m.strip()]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown or not methods:
        parser.error(f'--methods takes a subset of {",".join(METHODS)}, got {args.methods!r}')
    if args.toy_seeds < 1:
        parser.error(f'--toy-seeds must be >= 1, got {args.toy_seeds!r}')
    if not args.resolution > 0:
        parser.error(f'--resolution must be > 0, got {args.resolution!r}')
    from imgp_mapping.experiments.common import refuse_output_folder

    if refuse_output_folder('reproduce', args.out):
        return 2
    report = run(out=args.out, methods=methods, resolution=args.resolution, seed=args.seed,
                 segment_form=args.segment_form, iterations=args.iterations,
                 toy='imgp' in methods and not args.no_toy, figures=not args.no_figures,
                 toy_seeds=args.toy_seeds,
                 max_segment_length=unlimited_as_none(args.max_segment_length),
                 sampler=args.sampler)
    print(_markdown(report))
    return 0
