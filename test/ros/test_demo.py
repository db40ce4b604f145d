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

"""``python -m imgp_mapping demo`` end to end: the scenario, and a streamed log (``--log``)."""

import json

from imgp_mapping.files import maps
from imgp_mapping.ros import demo
from imgp_mapping.sim import world
import pytest

pytestmark = pytest.mark.ros


def test_demo_maps_the_scenario_and_writes_its_files(tmp_path, capsys, domain):
    out = tmp_path / 'demo'
    assert demo.main(['--backend', 'ogm', '--out', str(out), '--rate', '50',
                      '--domain-id', str(domain),
                      '--timeout', '300']) == 0
    assert '[demo] OK: backend ogm, 26 scans / 442 beams integrated' in capsys.readouterr().out
    report = json.loads((out / 'report.json').read_text())
    assert report['converged'] and report['clean_exit']
    assert report['exit_codes'] == {'mapper': 0, 'simulator': 0}
    assert report['mapper_status']['scans_integrated'] == 26
    nav = maps.load_map(out / 'map.yaml')
    grid = world.TWO_ROBOT_WORLD.grid(0.2)
    assert (nav.grid.width, nav.grid.height) == (grid.width, grid.height)
    for name in ('map.png', 'variance.png', 'variance.pgm', 'map.npz'):
        assert (out / name).is_file(), name
    # OGM integrates the same 26 scans on every run: its scores do not depend on timing.
    assert report['scores']['auc'] == pytest.approx(0.8288, abs=1e-3)
    assert report['scores']['auc_probability'] == pytest.approx(report['scores']['auc'],
                                                                abs=1e-3)


def test_demo_refuses_an_output_path_that_is_a_file(tmp_path, capsys):
    target = tmp_path / 'taken'
    target.write_text('a file, not a folder')
    assert demo.main(['--backend', 'ogm', '--out', str(target)]) == 2
    assert 'demo:' in capsys.readouterr().err


@pytest.mark.data
def test_demo_streams_a_log_and_scores_the_held_out_scans(tmp_path, domain):
    from imgp_mapping.files.logs.carmen import data_dir

    out = tmp_path / 'log'
    log = data_dir() / 'intel-corrected.log.gz'
    assert demo.main(['--backend', 'ogm', '--log', str(log), '--out', str(out),
                      '--max-scans', '30', '--iterations', '2', '--beam-stride', '5',
                      '--time-scale', '20', '--heldout-seed', '0', '--resolution', '0.2',
                      '--domain-id', str(domain), '--timeout', '300']) == 0
    report = json.loads((out / 'report.json').read_text())
    assert report['scans']['streamed'] == 30 and report['scans']['heldout'] == 80
    assert report['stream']['scans_never_mapped'] == 0
    assert report['exit_codes'] == {'mapper': 0, 'simulator': 0}
    assert report['heldout']['blocks'] == report['scans']['excluded_ranges']
    assert 0.55 < report['heldout']['auc'] <= 1.0
    assert maps.load_map(out / 'map.yaml').grid.resolution == pytest.approx(0.2)
