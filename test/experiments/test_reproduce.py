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

"""The offline reproduction writes the report the issues promise, for every method."""

import json
import subprocess
import sys

import pytest


@pytest.fixture(scope='module')
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp('reproduce')
    subprocess.run([sys.executable, '-m', 'imgp_mapping', 'reproduce', '--out', str(out),
                    '--methods', 'ogm,gp,imgp', '--iterations', '6', '--toy-seeds', '1'],
                   check=True, capture_output=True, text=True)
    return out, json.loads((out / 'report.json').read_text())


def test_scenario_counts_are_the_papers(report):
    _, rep = report
    sc = rep['scenario']
    assert (sc['poses'], sc['beams'], sc['returns'], sc['no_returns']) == (26, 442, 254, 188)
    assert sc['resolution'] == 0.2 and len(sc['extent_m']) == 2


def test_every_method_is_scored_and_timed(report):
    _, rep = report
    methods = rep['methods']
    assert set(methods) == {'ogm', 'gp', 'imgp'}
    for name, phases in {'ogm': {'prediction'}, 'gp': {'learning', 'prediction'},
                         'imgp': {'clustering', 'learning', 'prediction', 'total'}}.items():
        assert 0.5 < methods[name]['auc'] <= 1.0 and 0.5 < methods[name]['auc_observed'] <= 1.0
        assert phases <= set(methods[name]['time_s'])
    assert set(methods['gp']['hyperparameters']) == {'length_scale', 'signal_var', 'noise_var'}
    assert methods['imgp']['iterations'] >= 1 and methods['imgp']['experts'] >= 1
    # The dense GP map beats the sparse grid over all cells (Fig. 4).
    assert methods['gp']['auc'] > methods['ogm']['auc'] + 0.05


def test_imgp_reaches_the_scenarios_known_level(report):
    # Six iterations of the two-robot scenario score 0.915 over all cells and 0.985 over the
    # observed ones (30 iterations: 0.928-0.934, docs/results.md); a mixture that sorts the
    # data by class instead of by place scored 0.69-0.80, and OM_GP scores 0.934 here.
    _, rep = report
    imgp, gp = rep['methods']['imgp'], rep['methods']['gp']
    assert imgp['auc'] > 0.90 and imgp['auc_observed'] > 0.97, imgp
    assert imgp['auc'] > gp['auc'] - 0.03, (imgp['auc'], gp['auc'])


def test_toy_and_files(report):
    out, rep = report
    assert {'rmse_gp', 'rmse_imgp', 'experts'} <= set(rep['toy'])
    assert set(rep['toy']['over_seeds']['mean']) == {'phi=0.01', 'phi=0.1'}
    table = (out / 'report.md').read_text()
    assert '| OM_IMGP |' in table and '46.7' in table   # Table 1 beside the paper's seconds
    for name in ('fig2a_toy_data', 'fig2b_toy_gp', 'fig2c_toy_imgp', 'fig3a_scenario',
                 'fig3b_ogm_occupancy', 'fig3c_gp_occupancy', 'fig3d_gp_variance',
                 'fig3e_imgp_occupancy', 'fig3f_imgp_variance', 'fig4_roc'):
        assert (out / f'{name}.png').stat().st_size > 1000, name


def test_toy_seeds_and_no_toy(report, tmp_path):
    # test_cli_flags.py sends these two flags here: the fixture's report has the toy example,
    # which costs most of a reproduce run, and running it again there would only repeat it.
    from imgp_mapping.experiments import reproduce

    _, rep = report
    assert rep['toy']['over_seeds']['seeds'] == [0]   # --toy-seeds 1 (default 5: 0-4)
    out = tmp_path / 'no_toy'
    assert reproduce.main(['--out', str(out), '--methods', 'imgp', '--iterations', '1',
                           '--sampler', 'parallel', '--resolution', '1.0', '--no-figures',
                           '--no-toy', '--toy-seeds', '1']) == 0
    no_toy = json.loads((out / 'report.json').read_text())
    assert 'toy' not in no_toy and 'imgp' in no_toy['methods'] and 'toy' in rep


def test_these_are_the_flags_the_flag_table_sends_here():
    from experiments.test_cli_flags import REPRODUCE

    here = {flag for flag, row in REPRODUCE.items() if 'test_reproduce.py' in row.elsewhere}
    assert here == {'--no-toy', '--toy-seeds'}


def test_bad_methods_are_refused(tmp_path):
    # Its own output folder: a fixed one (/tmp/x) was shared by runs at once and by users.
    done = subprocess.run([sys.executable, '-m', 'imgp_mapping', 'reproduce',
                           '--out', str(tmp_path / 'out'), '--methods', 'ogm,nope'],
                          capture_output=True, text=True)
    assert done.returncode == 2 and 'nope' in done.stderr
