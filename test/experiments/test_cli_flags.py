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
Every flag of every offline command, run on a tiny input, changes what it says it changes.

The flags are read from each command's parser; :data:`TABLE` maps each one to the run that
sets it and a check of that run's output (``report.json``, the written files, stdout and
stderr), mostly against the command's baseline run. A flag the parser has and the table lacks
fails :func:`test_every_flag_is_in_the_table`, so a new flag must come with its check. Runs
are in-process (``main(argv)``) and shared between the flags one run can check.
"""

from __future__ import annotations

import argparse
import contextlib
from dataclasses import dataclass, field
import importlib
import io
import json
from pathlib import Path
from typing import Any, Callable

from experiments.test_maplog import _simulated_log
from imgp_mapping.cli import COMMANDS
import numpy as np
from numpy.typing import NDArray
import pytest


@dataclass
class Output:
    """What one run of a command left: exit code, streams, output folder and its report."""

    rc: int
    stdout: str
    stderr: str
    out: Path
    report: dict[str, Any] = field(default_factory=dict)

    def probability(self) -> NDArray[np.float64]:
        """Return the written ``map.npz`` probability grid."""
        with np.load(self.out / 'map.npz') as data:
            return np.asarray(data['probability'], dtype=np.float64)


Get = Callable[[str], Output]
Check = Callable[[Output, Get], None]


@dataclass(frozen=True)
class Row:
    """
    One flag: the run that sets it (``run`` names a key of :data:`RUNS`) and its check.

    ``elsewhere`` names the test that checks a flag which needs DDS (``demo``); ``note`` says
    why a check is weaker than the flag's full effect.
    """

    run: str = ''
    check: Check | None = None
    elsewhere: str = ''
    note: str = ''


def _differs(a: Output, b: Output) -> None:
    assert a.rc == 0 and b.rc == 0
    assert not np.array_equal(a.probability(), b.probability(), equal_nan=True)


def _config(o: Output, **values: Any) -> None:
    assert o.rc == 0, o.stderr
    for key, value in values.items():
        assert o.report['config'][key] == value, (key, o.report['config'][key])


def _progress(o: Output) -> bool:
    return '%' in o.stderr


# --- map-log ---------------------------------------------------------------------------------

def _ml_out(o: Output, get: Get) -> None:
    assert o.rc == 0, o.stderr
    for name in ('map.yaml', 'map.pgm', 'map.npz', 'variance.pgm', 'report.json'):
        assert (o.out / name).is_file(), name
    assert f'wrote {o.out}' in o.stdout


def _ml_profile(o: Output, get: Get) -> None:
    # the paper profile: the declared defaults, none of real_laser's (0.3 m length-scale
    # bound, no-return beams dropped, segments 5 cm short, end pieces)
    from imgp_mapping.experiments.maplog import MapLogConfig

    paper = MapLogConfig()
    _config(o, max_length_scale=paper.experts.max_length_scale,
            stop_short=paper.observations.stop_short,
            no_return_range=paper.observations.no_return_range,
            end_piece_length=paper.observations.end_piece_length)
    assert get('base').report['config']['stop_short'] == 0.05 != paper.observations.stop_short
    # the no-return beams kept: more segments than the profile makes without its end pieces
    no_pieces = get('--end-piece-length').report['observations']['segments']
    assert o.report['observations']['segments'] > no_pieces


def _ml_params_file(o: Output, get: Get) -> None:
    # --resolution on the command line overrides the file's, as every flag does
    _config(o, resolution=1.0, beam_stride=2, stop_short=0.2)


def _ml_exclude(o: Output, get: Get) -> None:
    _config(o, exclude=[[0, 9]])
    assert (o.report['scans']['excluded'], o.report['scans']['used']) == (10, 30)


def _ml_heldout(o: Output, get: Get) -> None:
    h = o.report['heldout']
    assert h['seed'] == 3 and len(h['blocks']) == 1 and h['blocks'][0][1] - h['blocks'][0][0] == 39
    assert o.report['scans']['heldout'] == 40 and h['test_points'] > 0
    assert 0.5 < h['auc'] <= 1.0 and 'held-out AUC' in o.stdout


def _ml_lookup(o: Output, get: Get) -> None:
    h, ref = o.report['heldout'], get('heldout').report['heldout']
    assert h['lookup'] == 'nearest' and h['auc'] == h['auc_by_lookup']['nearest']
    assert h['auc'] == ref['auc_by_lookup']['nearest'] != ref['auc']


def _ml_max_range(o: Output, get: Get) -> None:
    base = get('base').report['beams']
    assert o.report['config']['max_range'] == 5.0
    assert o.report['beams']['returns'] < base['returns']


def _ml_method(o: Output, get: Get) -> None:
    assert o.report['method'] == 'ogm' and get('base').report['method'] == 'imgp'
    _differs(o, get('base'))


def _ml_resolution(o: Output, get: Get) -> None:
    grid, base = o.report['grid'], get('base').report['grid']
    assert grid['resolution'] == 0.5
    assert abs(grid['width'] - 2 * base['width']) <= 2
    assert o.probability().shape == (grid['height'], grid['width'])


def _ml_scan_stride(o: Output, get: Get) -> None:
    assert o.report['scans']['used'] == 14 and o.report['beams']['thinning']['scan_stride'] == 3
    # the strides decide what is offered to the admission rule
    base = get('base').report['beams_offered']
    assert 0.25 * base < o.report['beams_offered'] < 0.42 * base


def _ml_beam_stride(o: Output, get: Get) -> None:
    # every beam instead of every third (the real_laser profile's); invalid beams vary
    base = get('base').report['beams_offered']
    assert o.report['beams']['thinning']['beam_stride'] == 1
    assert 2.8 * base < o.report['beams_offered'] <= 3.1 * base


def _admitted(o: Output) -> int:
    assert o.rc == 0, o.stderr
    r = o.report
    assert r['beams_offered'] == r['beams_admitted'] + r['beams_rejected']
    assert r['beams_admitted'] == r['beams']['used']
    return int(r['beams_admitted'])


def _ml_admission(o: Output, get: Get) -> None:
    # every beam offered is admitted, where the real_laser profile's 'both' refuses some
    _config(o, admission='none')
    grid = get('grid400')
    assert o.report['beams_rejected'] == 0 and grid.report['beams_rejected'] > 0
    assert o.report['beams_offered'] == grid.report['beams_offered']
    assert _admitted(o) > _admitted(grid)


def _admits(run: str, more: bool, **config: Any) -> Check:
    def check(o: Output, get: Get) -> None:
        _config(o, **config)
        base = _admitted(get(run))
        assert _admitted(o) > base if more else _admitted(o) < base
    return check


def _ml_hit_weight(o: Output, get: Get) -> None:
    # the same beams admitted; the kept hits of walls passed again stand for the refused ones
    _config(o, admission_max_hit_weight=2.0)
    assert _admitted(o) == _admitted(get('grid400'))
    assert get('grid400').report['admission']['hit_weights']['at_most'] == 1.0
    w = o.report['admission']['hit_weights']
    assert w['at_most'] == 2.0 and w['above_one'] > 0  # clipped (3.5 unclipped)


def _ml_range_min(o: Output, get: Get) -> None:
    _config(o, range_min=3.0)
    assert o.report['beams']['returns'] < get('base').report['beams']['returns']


def _ml_no_return(o: Output, get: Get) -> None:
    _config(o, no_return_range=5.0)
    base = get('base').report['observations']['segments']
    assert o.report['observations']['segments'] > base


def _ml_max_segment(o: Output, get: Get) -> None:
    _config(o, max_segment_length=0.5)
    base = get('base').report['observations']['segments']
    assert o.report['observations']['segments'] > 2 * base


def _ml_end_piece(o: Output, get: Get) -> None:
    _config(o, end_piece_length=0.0)
    assert get('base').report['config']['end_piece_length'] == 0.5  # the profile's
    base, none = get('base').report['observations'], o.report['observations']
    # the profile's: one more segment per returned beam longer than the piece, the same hits
    assert none['points'] == base['points']
    assert none['segments'] < base['segments'] <= 2 * none['segments']
    _differs(o, get('base'))


def _ml_cross_precision(o: Output, get: Get) -> None:
    # the profile's float32 against float64: on this tiny map every cross-covariance is
    # below the size where float32 runs, so the map is the same; the kernel tests check
    # the float32 path itself (test_covariances, test_mixture)
    _config(o, cross_precision='float64')
    assert get('base').report['config']['cross_precision'] == 'float32'
    np.testing.assert_allclose(o.probability(), get('base').probability(), rtol=0, atol=1e-5)


def _ml_margin(o: Output, get: Get) -> None:
    grid, base = o.report['grid'], get('base').report['grid']
    assert grid['width'] == base['width'] + 4 and grid['height'] == base['height'] + 4
    assert grid['origin'] == [v - 2.0 for v in base['origin']]


def _ml_iterations(o: Output, get: Get) -> None:
    assert o.report['iterations'] == 2 and len(o.report['history']) == 2
    assert get('base').report['iterations'] == 1


def _ml_predict_margin(o: Output, get: Get) -> None:
    grid = o.report['grid']
    assert o.report['predicted_cells'] == grid['width'] * grid['height']
    assert get('base').report['predicted_cells'] < o.report['predicted_cells']
    _differs(o, get('base'))


def _ml_block(o: Output, get: Get) -> None:
    # the profile's deterministic (mixture) prediction: the median's sampled indicators are
    # drawn per block, so their map depends on the block size (reported to the integrator)
    _config(o, block=7)
    # float32 cross-covariances (the profile's) centre on each block's points: equal to
    # their rounding
    np.testing.assert_allclose(o.probability(), get('base').probability(), rtol=0, atol=1e-5)


def _ml_learn(o: Output, get: Get) -> None:
    # an expert whose data did not change retrains to the hyperparameters it has
    _config(o, learn='changed')
    np.testing.assert_allclose(o.probability(), get('iterations3').probability(),
                               rtol=1e-9, atol=1e-12)


def _ml_max_length_scale(o: Output, get: Get) -> None:
    hyper = o.report['expert_hyperparameters']
    assert hyper['length_scale_bounds'][1] == 0.2 and max(hyper['length_scale']) <= 0.2


def _ml_min_noise_var(o: Output, get: Get) -> None:
    hyper, base = o.report['expert_hyperparameters'], get('base').report
    assert base['expert_hyperparameters']['noise_var_bounds'][0] == 0.1  # the mixture's own
    assert hyper['noise_var_bounds'][0] == 0.3 and min(hyper['noise_var']) >= 0.3
    _differs(o, get('base'))


def _ml_quiet(o: Output, get: Get) -> None:
    assert o.rc == 0 and not _progress(o) and _progress(get('base'))


def _ml_burn_in(o: Output, get: Get) -> None:
    # burn-in 0: the median is over the three maps, not the last one alone
    _config(o, burn_in=0)
    assert o.report['iterations'] == 3
    _differs(o, get('iterations3'))


def _ml_tolerance(o: Output, get: Get) -> None:
    # a tolerance of 1 is met as soon as min_samples maps are in the median
    _config(o, tolerance=1.0)
    assert o.report['converged'] and o.report['iterations'] == 2
    assert get('converge').report['iterations'] == 6


def _ml_min_samples(o: Output, get: Get) -> None:
    _config(o, min_samples=4)
    assert o.report['converged'] and o.report['iterations'] == 4
    assert get('--tolerance').report['iterations'] == 2


def _ml_min_expert_size(o: Output, get: Get) -> None:
    # no expert is large enough to learn: every one keeps the default hyperparameters
    _config(o, min_expert_size=100_000_000)
    assert set(o.report['expert_hyperparameters']['length_scale']) == {0.3}
    _differs(o, get('base'))


def _ml_max_expert_size(o: Output, get: Get) -> None:
    _config(o, max_expert_size=10)
    assert o.report['experts'] > get('base').report['experts']


def _ml_initial_expert_size(o: Output, get: Get) -> None:
    _config(o, initial_expert_size=10)
    assert o.report['experts'] > get('base').report['experts']


def _differs_from(run: str, **config: Any) -> Check:
    def check(o: Output, get: Get) -> None:
        _config(o, **config)
        _differs(o, get(run))
    return check


def _help(o: Output, get: Get) -> None:
    assert o.rc == 0 and o.stdout.startswith('usage:')


MAPLOG_RUNS: dict[str, list[str]] = {
    'base': [],
    '--help': ['--help'],
    '--profile': ['--profile', 'paper', '--beam-stride', '3', '--sampler', 'parallel'],
    '--params-file': ['--params-file', '{params}'],
    '--exclude': ['--exclude', '0-9'],
    'heldout': ['--method', 'ogm', '--heldout-seed', '3', '{big}'],
    '--lookup': ['--method', 'ogm', '--heldout-seed', '3', '--lookup', 'nearest', '{big}'],
    '--max-range': ['--max-range', '5'],
    '--method': ['--method', 'ogm'],
    '--resolution': ['--resolution', '0.5'],
    '--scan-stride': ['--scan-stride', '3'],
    '--beam-stride': ['--beam-stride', '1'],
    '--angles': ['--angles', 'closed'],
    '--range-min': ['--range-min', '3'],
    '--no-return-range': ['--no-return-range', '5'],
    '--stop-short': ['--stop-short', '0.5'],
    '--segment-form': ['--segment-form', 'mean'],
    '--max-segment-length': ['--max-segment-length', '0.5'],
    # the profile's end piece of 0.5 m, taken away
    '--end-piece-length': ['--end-piece-length', '0'],
    '--cross-precision': ['--cross-precision', 'float64'],
    '--margin': ['--margin', '3'],
    'iterations2': ['--iterations', '2'],
    '--seed': ['--seed', '1'],
    # the profile predicts by the mixture; the paper's median of sampled maps differs
    '--prediction': ['--prediction', 'median'],
    '--predict-margin': ['--predict-margin', 'inf'],
    '--block': ['--block', '7'],
    '--sampler': ['--sampler', 'gibbs'],
    '--parallel-batches': ['--parallel-batches', '4'],
    '--proposal': ['--proposal', 'shares'],
    # the lattice proposal (real_laser's) needs the field gate
    '--gate': ['--proposal', 'shares', '--gate', 'graph'],
    '--sweep-fraction': ['--iterations', '2', '--sweep-fraction', '0.3'],
    'iterations3': ['--iterations', '3'],
    '--learn': ['--iterations', '3', '--learn', 'changed'],
    '--max-length-scale': ['--max-length-scale', '0.2'],
    '--min-noise-var': ['--min-noise-var', '0.3'],
    '--quiet': ['--quiet'],
    '--learn-iters': ['--learn-iters', '0'],
    '--initial-learn-iters': ['--initial-learn-iters', '0'],
    '--min-expert-size': ['--min-expert-size', '100000000'],
    '--max-expert-size': ['--max-expert-size', '10'],
    '--initial-expert-size': ['--initial-expert-size', '10'],
    '--initial-partition': ['--initial-partition', 'midpoints'],
    '--plsc': ['--plsc', 'expert'],
    '--plsc-free': ['--plsc-free', 'segments'],
    '--mixture-threshold': ['--mixture-threshold', '0.5'],
    '--mixture-experts': ['--mixture-experts', '2'],
    '--learn-signal-var': ['--learn-signal-var', 'true'],
    '--hyper-sharing': ['--hyper-sharing', 'pooled'],
    '--quadrature-panel-length': ['--quadrature-panel-length', '0.5'],
    '--quadrature-panel-nodes': ['--quadrature-panel-nodes', '3'],
    '--alpha': ['--alpha', '0.05'],
    '--phi': ['--phi', '0.2'],
    '--gate-cutoff': ['--gate-cutoff', '0.5'],
    '--gate-location': ['--gate-location', 'midpoint'],
    # the Gibbs sweep skips the experts below the floor
    '--prior-floor': ['--sampler', 'gibbs', '--prior-floor', '0.9'],
    '--units': ['--units', 'observation'],
    '--burn-in': ['--iterations', '3', '--burn-in', '0'],
    # convergence on the paper's sampled maps, which keep moving at the default tolerance
    # (with the paper's gate length-scale; at the profile's 0.5 m they settle at iteration 5)
    'converge': ['--iterations', '6', '--burn-in', '0', '--min-samples', '2',
                 '--prediction', 'median', '--phi', '1'],
    '--tolerance': ['--iterations', '6', '--burn-in', '0', '--min-samples', '2',
                    '--prediction', 'median', '--phi', '1', '--tolerance', '1'],
    '--min-samples': ['--iterations', '6', '--burn-in', '0', '--min-samples', '4',
                      '--prediction', 'median', '--phi', '1', '--tolerance', '1'],
    # the 400-scan log: the robot passes its walls again, so the profile's 'both' refuses some
    'grid400': ['--method', 'ogm', '{big}'],
    '--admission': ['--method', 'ogm', '--admission', 'none', '{big}'],
    '--admission-cell': ['--method', 'ogm', '--admission-cell', '0.5', '{big}'],
    '--admission-hits': ['--method', 'ogm', '--admission-hits', '6', '{big}'],
    'coverage': ['--method', 'ogm', '--admission', 'coverage', '{big}'],
    '--admission-crossings': ['--method', 'ogm', '--admission', 'coverage',
                              '--admission-crossings', '4', '{big}'],
    '--admission-fresh-cells': ['--method', 'ogm', '--admission', 'coverage',
                                '--admission-fresh-cells', '30', '{big}'],
    '--admission-max-hit-weight': ['--method', 'ogm', '--admission-max-hit-weight', '2',
                                   '{big}'],
}

_SESSION = 'test/experiments/test_maplog_session.py::{}'
_TWO_RUNS = _SESSION.format('test_a_log_mapped_in_two_runs_continues_the_saved_session')
_NODE_STATE = _SESSION.format(
    'test_map_log_resumes_a_node_state_and_refuses_what_it_cannot_continue')

MAPLOG: dict[str, Row] = {
    '--help': Row('--help', _help),
    '--engine': Row(elsewhere=_TWO_RUNS),
    '--batch-scans': Row(elsewhere=_NODE_STATE),
    '--save-state': Row(elsewhere=_TWO_RUNS),
    '--resume': Row(elsewhere=_TWO_RUNS),
    '--mcap': Row(elsewhere='test/files/test_live_view.py::'
                            'test_map_log_records_its_scans_and_every_map_to_an_mcap_file'),
    '--out': Row('base', _ml_out),
    '--profile': Row('--profile', _ml_profile),
    '--params-file': Row('--params-file', _ml_params_file),
    '--exclude': Row('--exclude', _ml_exclude),
    '--heldout-seed': Row('heldout', _ml_heldout, note='a 400-scan log: one 40-scan block'),
    '--lookup': Row('--lookup', _ml_lookup),
    '--max-range': Row('--max-range', _ml_max_range),
    '--method': Row('--method', _ml_method),
    '--resolution': Row('--resolution', _ml_resolution),
    '--scan-stride': Row('--scan-stride', _ml_scan_stride),
    '--beam-stride': Row('--beam-stride', _ml_beam_stride),
    '--angles': Row('--angles', _differs_from('base', angles='closed')),
    '--range-min': Row('--range-min', _ml_range_min),
    '--no-return-range': Row('--no-return-range', _ml_no_return),
    '--stop-short': Row('--stop-short', _differs_from('base', stop_short=0.5)),
    '--segment-form': Row('--segment-form', _differs_from('base', segment_form='mean')),
    '--max-segment-length': Row('--max-segment-length', _ml_max_segment),
    '--end-piece-length': Row('--end-piece-length', _ml_end_piece),
    '--cross-precision': Row('--cross-precision', _ml_cross_precision,
                             note='below the float32 size here: the same map'),
    '--margin': Row('--margin', _ml_margin),
    '--iterations': Row('iterations2', _ml_iterations),
    '--seed': Row('--seed', _differs_from('base', seed=1)),
    '--prediction': Row('--prediction', _differs_from('base', prediction='median')),
    '--predict-margin': Row('--predict-margin', _ml_predict_margin),
    '--block': Row('--block', _ml_block,
                   note='blocks bound memory only: the same map is what can be checked'),
    '--sampler': Row('--sampler', _differs_from('base', sampler='gibbs')),
    '--parallel-batches': Row('--parallel-batches',
                              _differs_from('base', parallel_batches=4)),
    '--proposal': Row('--proposal', _differs_from('base', proposal='shares')),
    '--gate': Row('--gate', _differs_from('--proposal', gate='graph')),
    '--sweep-fraction': Row('--sweep-fraction',
                            _differs_from('iterations2', sweep_fraction=0.3),
                            note='the first iteration updates every (new) unit: two'),
    '--learn': Row('--learn', _ml_learn,
                   note='skipping unchanged experts must not change the map: the same map'),
    '--max-length-scale': Row('--max-length-scale', _ml_max_length_scale),
    '--min-noise-var': Row('--min-noise-var', _ml_min_noise_var),
    '--quiet': Row('--quiet', _ml_quiet),
    # the model's options map-log gained when it composed the model's groups whole
    '--learn-iters': Row('--learn-iters', _differs_from('base', learn_iters=0)),
    '--initial-learn-iters': Row('--initial-learn-iters',
                                 _differs_from('base', initial_learn_iters=0)),
    '--min-expert-size': Row('--min-expert-size', _ml_min_expert_size),
    '--max-expert-size': Row('--max-expert-size', _ml_max_expert_size),
    '--initial-expert-size': Row('--initial-expert-size', _ml_initial_expert_size),
    '--initial-partition': Row('--initial-partition',
                               _differs_from('base', initial_partition='midpoints')),
    '--plsc': Row('--plsc', _differs_from('base', plsc='expert')),
    '--plsc-free': Row('--plsc-free', _differs_from('base', plsc_free='segments')),
    '--mixture-threshold': Row('--mixture-threshold',
                               _differs_from('base', mixture_threshold=0.5)),
    '--mixture-experts': Row('--mixture-experts', _differs_from('base', mixture_experts=2)),
    '--learn-signal-var': Row('--learn-signal-var',
                              _differs_from('base', learn_signal_var=True)),
    '--hyper-sharing': Row('--hyper-sharing', _differs_from('base', hyper_sharing='pooled')),
    '--quadrature-panel-length': Row('--quadrature-panel-length',
                                     _differs_from('base', quadrature_panel_length=0.5)),
    '--quadrature-panel-nodes': Row('--quadrature-panel-nodes',
                                    _differs_from('base', quadrature_panel_nodes=3)),
    '--alpha': Row('--alpha', _differs_from('base', alpha=0.05)),
    '--phi': Row('--phi', _differs_from('base', phi=0.2)),
    '--gate-cutoff': Row('--gate-cutoff', _differs_from('base', gate_cutoff=0.5)),
    '--gate-location': Row('--gate-location', _differs_from('base', gate_location='midpoint')),
    '--prior-floor': Row('--prior-floor', _differs_from('--sampler', prior_floor=0.9)),
    '--units': Row('--units', _differs_from('base', units='observation')),
    '--burn-in': Row('--burn-in', _ml_burn_in),
    '--tolerance': Row('--tolerance', _ml_tolerance),
    '--min-samples': Row('--min-samples', _ml_min_samples),
    '--admission': Row('--admission', _ml_admission),
    '--admission-cell': Row('--admission-cell', _admits('grid400', False, admission_cell=0.5)),
    '--admission-hits': Row('--admission-hits', _admits('grid400', True, admission_hits=6)),
    '--admission-crossings': Row('--admission-crossings',
                                 _admits('coverage', True, admission_crossings=4)),
    '--admission-fresh-cells': Row('--admission-fresh-cells',
                                   _admits('coverage', False, admission_fresh_cells=30)),
    '--admission-max-hit-weight': Row('--admission-max-hit-weight', _ml_hit_weight),
}


# --- reproduce -------------------------------------------------------------------------------

def _rp_out(o: Output, get: Get) -> None:
    assert o.rc == 0
    for name in ('report.json', 'report.md', 'fig3a_scenario.png', 'fig3b_ogm_occupancy.png'):
        assert (o.out / name).is_file(), name


def _rp_methods(o: Output, get: Get) -> None:
    assert set(o.report['methods']) == {'imgp'} and set(get('base').report['methods']) == {'ogm'}


def _rp_iterations(o: Output, get: Get) -> None:
    assert o.report['methods']['imgp']['iterations'] == 1


def _rp_sampler(o: Output, get: Get) -> None:
    assert o.report['methods']['imgp']['sampler'] == 'parallel'


def _rp_seed(o: Output, get: Get) -> None:
    # the scenario is fixed; the seed drives OM_IMGP's sampler
    assert o.report['methods']['imgp']['auc'] != get('imgp').report['methods']['imgp']['auc']


def _rp_resolution(o: Output, get: Get) -> None:
    sc, base = o.report['scenario'], get('base').report['scenario']
    assert sc['resolution'] == 0.5 and 3.5 * base['cells'] < sc['cells'] < 4.5 * base['cells']


def _rp_segment_form(o: Output, get: Get) -> None:
    assert o.report['scenario']['segment_form'] == 'mean'
    assert get('base').report['scenario']['segment_form'] == 'integral'


def _rp_max_segment(o: Output, get: Get) -> None:
    sc, base = o.report['scenario'], get('base').report['scenario']
    assert sc['max_segment_length'] == 0.5 and sc['observations'] > base['observations']


def _rp_no_figures(o: Output, get: Get) -> None:
    assert not list(o.out.glob('*.png')) and list(get('base').out.glob('*.png'))


_TOY = 'test_reproduce.py::test_toy_seeds_and_no_toy'
_IMGP = ['--methods', 'imgp', '--iterations', '1', '--sampler', 'parallel', '--no-figures',
         '--no-toy']
REPRODUCE_RUNS: dict[str, list[str]] = {
    'base': ['--methods', 'ogm', '--no-toy'],
    '--help': ['--help'],
    'imgp': _IMGP,
    '--seed': _IMGP + ['--seed', '2'],
    '--resolution': ['--methods', 'ogm', '--no-toy', '--no-figures', '--resolution', '0.5'],
    '--segment-form': ['--methods', 'ogm', '--no-toy', '--no-figures', '--segment-form', 'mean'],
    '--max-segment-length': ['--methods', 'ogm', '--no-toy', '--no-figures',
                             '--max-segment-length', '0.5'],
    '--no-figures': ['--methods', 'ogm', '--no-toy', '--no-figures'],
}

REPRODUCE: dict[str, Row] = {
    '--help': Row('--help', _help),
    '--out': Row('base', _rp_out),
    '--methods': Row('imgp', _rp_methods),
    '--iterations': Row('imgp', _rp_iterations),
    '--sampler': Row('imgp', _rp_sampler),
    # The toy example costs most of a reproduce run; test_reproduce.py's report has one.
    '--no-toy': Row(elsewhere=_TOY),
    '--toy-seeds': Row(elsewhere=_TOY),
    '--seed': Row('--seed', _rp_seed),
    '--resolution': Row('--resolution', _rp_resolution),
    '--segment-form': Row('--segment-form', _rp_segment_form,
                          note='the OGM does not read segment labels: the scenario says it'),
    '--max-segment-length': Row('--max-segment-length', _rp_max_segment),
    '--no-figures': Row('--no-figures', _rp_no_figures),
}


# --- bench -----------------------------------------------------------------------------------

def _bn_out(o: Output, get: Get) -> None:
    assert o.rc == 0 and (o.out / 'bench.json').is_file() and 'bench.json' in o.stdout


def _bn_quick(o: Output, get: Get) -> None:
    assert o.report['quick'] is True and get('base').report['quick'] is False
    # quick's default of 2 IMGP iterations (30 without)
    assert o.report['side_by_side']['methods']['imgp']['iterations'] == 2


def _bn_methods(o: Output, get: Get) -> None:
    assert set(o.report['side_by_side']['methods']) == {'imgp'}


def _bn_max_length_scale(o: Output, get: Get) -> None:
    a = o.report['side_by_side']
    bounds = a['methods']['imgp']['expert_hyperparameters']['length_scale_bounds']
    assert a['max_length_scale'] == 0.2 and bounds[1] == 0.2


def _bn_sampler(o: Output, get: Get) -> None:
    assert o.report['side_by_side']['imgp_sampler'] == 'parallel'
    assert get('base').report['side_by_side']['imgp_sampler'] == 'metropolis'


def _bn_parts(o: Output, get: Get) -> None:
    assert 'side_by_side' not in o.report and 'scaling' in o.report
    assert 'scaling' not in get('base').report


def _bn_sizes(o: Output, get: Get) -> None:
    points = o.report['scaling']['points']
    assert o.report['scaling']['sizes'] == [60, 120]
    assert [abs(p['n_beams'] - n) <= 17 for p, n in zip(points, (60, 120))] == [True, True]


def _bn_iterations(o: Output, get: Get) -> None:
    assert all(p['imgp']['iterations'] == 1 for p in o.report['scaling']['points'])


def _bn_gp_limit(o: Output, get: Get) -> None:
    first, second = o.report['scaling']['points']
    assert o.report['scaling']['gp_limit_s'] == 0.0
    assert first.get('gp') is not None and second.get('gp') is None


def _bn_resolution(o: Output, get: Get) -> None:
    sc, base = o.report['side_by_side']['scenario'], get('base').report['side_by_side']['scenario']
    assert sc['resolution'] == 0.5 and 3.5 * base['cells'] < sc['cells'] < 4.5 * base['cells']


def _bn_max_segment(o: Output, get: Get) -> None:
    sc = o.report['side_by_side']['scenario']
    assert sc['max_segment_length'] == 0.5 and sc['observations_split'] > sc['observations']


def _bn_seed(o: Output, get: Get) -> None:
    # the scenario is fixed; the seed drives OM_IMGP's sampler
    assert o.report['seed'] == 1
    imgp, ref = (r.report['side_by_side']['methods']['imgp']['auc'] for r in (o, get('imgp')))
    assert imgp != ref


def _bn_sk_spacing(o: Output, get: Get) -> None:
    sk = o.report['side_by_side']['methods']['sklearn']
    assert sk['spacing_m'] == 8.0


def _bn_real_logs(o: Output, get: Get) -> None:
    # part (c) alone, on one simulated log, one density, one seed, two methods
    result = o.report['real_logs']
    assert 'side_by_side' not in o.report and 'scaling' not in o.report
    assert {r['log'] for r in result['rows']} == {'big.log'}
    assert result['densities'] == {'four_percent': [5, 5]} and result['seeds'] == [3]
    assert [(r['method'], r['seed']) for r in result['rows']] == [('ogm', 3), ('gp', 3)]
    assert result['rows'][1].get('auc') is not None  # OM_GP ran: under the cap
    assert '| big.log | four_percent | gp | 3 |' in o.stdout


def _bn_gp_cap(o: Output, get: Get) -> None:
    gp = o.report['real_logs']['rows'][1]
    assert gp['method'] == 'gp' and 'more than 1 for one GP' in gp['skipped']


def _bn_gp_admission(o: Output, get: Get) -> None:
    # the 400-scan log passes its walls again: OM_GP admits fewer of the beams the grid takes
    ogm, gp = o.report['real_logs']['rows']
    assert o.report['real_logs']['gp_admission'] == 'both'
    assert ogm['beams'] == ogm['beams_offered'] == gp['beams_offered'] > gp['beams'] > 0
    assert gp.get('auc') is not None and len(gp['reliability']) == 10


def _bn_quiet(o: Output, get: Get) -> None:
    assert o.rc == 0 and not _progress(o) and _progress(get('base'))


_OGM = ['--parts', 'a', '--methods', 'ogm']
BENCH_RUNS: dict[str, list[str]] = {
    'base': _OGM,
    '--help': ['--help'],
    'imgp': ['--parts', 'a', '--quick', '--methods', 'imgp', '--max-length-scale', '0.2',
             '--sampler', 'parallel', '--quiet'],
    'b': ['--parts', 'b', '--sizes', '60,120', '--iterations', '1', '--gp-limit', '0',
          '--quiet'],
    '--resolution': _OGM + ['--resolution', '0.5', '--quiet'],
    '--max-segment-length': _OGM + ['--max-segment-length', '0.5', '--quiet'],
    '--seed': ['--parts', 'a', '--quick', '--methods', 'imgp', '--max-length-scale', '0.2',
               '--sampler', 'parallel', '--quiet', '--seed', '1'],
    '--sk-spacing': ['--parts', 'a', '--methods', 'sklearn', '--sk-spacing', '8', '--quiet'],
    '--quiet': _OGM + ['--quiet'],
    'c': ['--parts', 'c', '--logs', '{bigpath}', '--densities', 'four_percent', '--seeds', '3',
          '--real-methods', 'ogm,gp', '--quiet'],
    'c_cap': ['--parts', 'c', '--logs', '{bigpath}', '--densities', 'four_percent',
              '--seeds', '3', '--real-methods', 'ogm,gp', '--gp-max-observations', '1',
              '--quiet'],
    'c_admit': ['--parts', 'c', '--logs', '{bigpath}', '--densities', 'every', '--seeds', '3',
                '--real-methods', 'ogm,gp', '--gp-admission', 'both',
                '--gp-max-observations', '100000', '--quiet'],
}

BENCH: dict[str, Row] = {
    '--help': Row('--help', _help),
    '--out': Row('base', _bn_out),
    '--quick': Row('imgp', _bn_quick),
    '--methods': Row('imgp', _bn_methods),
    '--max-length-scale': Row('imgp', _bn_max_length_scale),
    '--sampler': Row('imgp', _bn_sampler),
    '--parts': Row('b', _bn_parts),
    '--sizes': Row('b', _bn_sizes),
    '--iterations': Row('b', _bn_iterations),
    '--gp-limit': Row('b', _bn_gp_limit),
    '--resolution': Row('--resolution', _bn_resolution),
    '--max-segment-length': Row('--max-segment-length', _bn_max_segment,
                                note='with ogm alone: the split count, no split rows'),
    '--seed': Row('--seed', _bn_seed),
    '--sk-spacing': Row('--sk-spacing', _bn_sk_spacing),
    '--quiet': Row('--quiet', _bn_quiet),
    '--logs': Row('c', _bn_real_logs),
    '--densities': Row('c', _bn_real_logs),
    '--seeds': Row('c', _bn_real_logs),
    '--real-methods': Row('c', _bn_real_logs),
    '--gp-max-observations': Row('c_cap', _bn_gp_cap),
    '--gp-admission': Row('c_admit', _bn_gp_admission),
}


# --- params ----------------------------------------------------------------------------------

_ROOT = Path(__file__).resolve().parents[2]


def _pm_markdown(o: Output, get: Get) -> None:
    assert o.stdout == (_ROOT / 'docs' / 'parameters.md').read_text()


def _pm_defaults(o: Output, get: Get) -> None:
    assert o.stdout == (_ROOT / 'config' / 'paper.yaml').read_text()
    assert o.stdout != get('base').stdout


PARAMS_RUNS: dict[str, list[str]] = {
    'base': [], '--help': ['--help'], '--markdown': ['--markdown'],
    '--defaults': ['--defaults', 'mapper'],
}

PARAMS: dict[str, Row] = {
    '--help': Row('--help', _help),
    '--markdown': Row('--markdown', _pm_markdown),
    '--defaults': Row('--defaults', _pm_defaults),
}


# --- demo: DDS; only --help runs here ----------------------------------------------------------

_SCENARIO = 'test/ros/test_demo.py::test_demo_maps_the_scenario_and_writes_its_files'
_LOG = 'test/ros/test_demo.py::test_demo_streams_a_log_and_scores_the_held_out_scans'
_REFUSE = 'test/ros/test_demo.py::test_demo_refuses_an_output_path_that_is_a_file'
_FLAGS = 'test/ros/test_demo_flags.py::test_demo_flag_does_what_it_says[{}]'
DEMO_RUNS: dict[str, list[str]] = {'--help': ['--help']}
DEMO: dict[str, Row] = {
    '--help': Row('--help', _help),
    '--param': Row(elsewhere='test_cli_flags.py::test_demo_param_is_checked_against_the_'
                             'declarations'),
    '--out': Row(elsewhere=_REFUSE),
    '--backend': Row(elsewhere=_SCENARIO),
    '--rate': Row(elsewhere=_SCENARIO, note='accepted; its pacing is not asserted'),
    '--domain-id': Row(elsewhere=_SCENARIO),
    '--timeout': Row(elsewhere=_SCENARIO, note='accepted; the give-up path is not run'),
    '--resolution': Row(elsewhere=_LOG),
    '--log': Row(elsewhere=_LOG),
    '--time-scale': Row(elsewhere=_LOG, note='accepted; its pacing is not asserted'),
    '--heldout-seed': Row(elsewhere=_LOG),
    '--max-scans': Row(elsewhere=_LOG),
    '--beam-stride': Row(elsewhere=_LOG, note='accepted; the beam count is not asserted'),
    '--iterations': Row(elsewhere=_LOG, note='accepted; the iteration count is not asserted'),
    '--seed': Row(elsewhere=_FLAGS.format('--seed')),
    '--integration-delay': Row(elsewhere=_FLAGS.format('--integration-delay')),
    '--exclude': Row(elsewhere=_FLAGS.format('--exclude')),
    '--scan-stride': Row(elsewhere=_FLAGS.format('--scan-stride')),
    '--offline': Row(elsewhere=_FLAGS.format('--offline')),
}


#: command -> (flag table, runs: name -> argv after the common part)
TABLE: dict[str, tuple[dict[str, Row], dict[str, list[str]]]] = {
    'map-log': (MAPLOG, MAPLOG_RUNS),
    'reproduce': (REPRODUCE, REPRODUCE_RUNS),
    'bench': (BENCH, BENCH_RUNS),
    'params': (PARAMS, PARAMS_RUNS),
    'demo': (DEMO, DEMO_RUNS),
}


def _module(command: str) -> Any:
    return importlib.import_module(COMMANDS[command][0])


def _flags(parser: argparse.ArgumentParser) -> set[str]:
    return {max(a.option_strings, key=len) for a in parser._actions if a.option_strings}


@pytest.mark.parametrize('command', sorted(TABLE))
def test_every_flag_is_in_the_table(command: str) -> None:
    table, runs = TABLE[command]
    assert _flags(_module(command)._parser()) == set(table)
    for flag, row in table.items():
        assert row.run in runs or row.elsewhere or row.note, flag
        assert (row.check is None) == (not row.run), flag


class Runner:
    """Runs each (command, run) once per module, in-process, and keeps its :class:`Output`."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.done: dict[tuple[str, str], Output] = {}
        small, big = root / 'small.log', root / 'big.log'
        _simulated_log(small, n_scans=40, n_beams=30)
        _simulated_log(big, n_scans=400, n_beams=12)
        params = root / 'params.yaml'
        params.write_text('mapper:\n  ros__parameters:\n    resolution: 0.5\n'
                          '    beam_stride: 2\n    stop_short: 0.2\n')
        self.paths = {'small': small, 'big': big, 'params': params}

    def get(self, command: str, name: str) -> Output:
        """Return the output of run ``name`` of ``command``, running it the first time."""
        key = (command, name)
        if key not in self.done:
            self.done[key] = self._run(command, TABLE[command][1][name],
                                       self.root / f'{command}-{name.strip("-")}')
        return self.done[key]

    def _run(self, command: str, extra: list[str], out: Path) -> Output:
        log = str(self.paths['small'])
        argv = []
        for arg in extra:
            if arg == '{big}':
                log = str(self.paths['big'])
            elif arg == '{bigpath}':
                argv.append(str(self.paths['big']))
            else:
                argv.append(str(self.paths['params']) if arg == '{params}' else arg)
        if command == 'map-log':
            argv = [log, '--out', str(out), '--resolution', '1.0', '--iterations', '1'] + argv
        elif command in ('reproduce', 'bench'):
            argv = ['--out', str(out), '--resolution', '1.0'] + argv
        stdout, stderr = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            try:
                rc = int(_module(command).main(argv) or 0)
            except SystemExit as stop:
                rc = int(stop.code or 0)
        report: dict[str, Any] = {}
        for name in ('report.json', 'bench.json'):
            if (out / name).is_file():
                report = json.loads((out / name).read_text())
        return Output(rc, stdout.getvalue(), stderr.getvalue(), out, report)


@pytest.fixture(scope='module')
def runner(tmp_path_factory: pytest.TempPathFactory) -> Runner:
    return Runner(tmp_path_factory.mktemp('cli_flags'))


_CASES = [(command, flag) for command, (table, _) in TABLE.items()
          for flag, row in table.items() if row.check is not None]


@pytest.mark.parametrize(('command', 'flag'), _CASES, ids=[f'{c}{f}' for c, f in _CASES])
def test_flag_does_what_it_says(runner: Runner, command: str, flag: str) -> None:
    row = TABLE[command][0][flag]
    assert row.check is not None
    output = runner.get(command, row.run)
    assert output.rc == 0, (output.rc, output.stderr)
    row.check(output, lambda name: runner.get(command, name))


def test_demo_param_is_checked_against_the_declarations() -> None:
    from imgp_mapping.ros.demo import _extra_params

    assert _extra_params(['backend:=ogm', 'resolution:=0.4']) == {'backend': 'ogm',
                                                                  'resolution': 0.4}
    for bad, says in (('resolution', 'NAME:=VALUE'), ('nope:=1', "'nope'"),
                      ('resolution:=-1', '-1')):
        with pytest.raises(SystemExit, match=says):
            _extra_params([bad])
