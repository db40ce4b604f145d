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

"""map-log's session engine: --save-state and --resume (issue 16, point 1)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from imgp_mapping.experiments.maplog import main
from imgp_mapping.files.logs.carmen import read_carmen
from imgp_mapping.online.session import MappingSession
from imgp_mapping.online.state import read_state, write_state
from imgp_mapping.options import load_profile
from imgp_mapping.ros.config import MapperConfig
import numpy as np
import pytest
from test_maplog import _simulated_log

FLAGS = ['--resolution', '0.25', '--iterations', '4', '--quiet']


def _hits(log: Path, scans: range) -> np.ndarray:
    """Return the end points of the returns of ``scans`` of a simulated log."""
    pts = []
    for s in read_carmen(log).scans[scans.start:scans.stop]:
        ok = np.isfinite(s.ranges) & (s.ranges < 40.0)
        a = s.pose[2] + s.angles[ok]
        pts.append(np.c_[s.pose[0] + s.ranges[ok] * np.cos(a),
                         s.pose[1] + s.ranges[ok] * np.sin(a)])
    return np.concatenate(pts)


def _occupied(out: Path, points: np.ndarray) -> float:
    """Return the mean probability of the cells of ``points`` in ``out``'s map."""
    arrays = np.load(out / 'map.npz')
    res = float(arrays['resolution'])
    cols = np.floor((points[:, 0] - arrays['origin'][0]) / res).astype(int)
    rows = np.floor((points[:, 1] - arrays['origin'][1]) / res).astype(int)
    return float(arrays['probability'][rows, cols].mean())


def test_a_log_mapped_in_two_runs_continues_the_saved_session(tmp_path: Path) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=60, n_beams=40)
    first, second = tmp_path / 'state1.imgp', tmp_path / 'state2.imgp'
    # the first half of the circle, saved
    assert main([str(log), '--out', str(tmp_path / 'a'), '--exclude', '30-59',
                 '--save-state', str(first), *FLAGS]) == 0
    a = json.loads((tmp_path / 'a' / 'report.json').read_text())
    assert a['engine'] == 'session' and a['converged'] and a['scans']['used'] == 30
    # the second half, continuing the first: the map holds both, the first half unseen here
    assert main([str(log), '--out', str(tmp_path / 'b'), '--exclude', '0-29',
                 '--resume', str(first), '--save-state', str(second), *FLAGS]) == 0
    b = json.loads((tmp_path / 'b' / 'report.json').read_text())
    assert b['resumed']['scans'] == 30 and b['resumed']['beams'] == a['beams']['used']
    assert b['beams']['used'] > a['beams']['used']
    assert b['beams_offered'] == a['beams_offered'] + b['beams_offered_here']
    first_half, second_half = _hits(log, range(0, 30)), _hits(log, range(30, 60))
    assert _occupied(tmp_path / 'b', first_half) > 0.6
    assert _occupied(tmp_path / 'b', second_half) > 0.6
    # without the resume, the second run alone knows nothing of the first half's walls
    assert main([str(log), '--out', str(tmp_path / 'c'), '--exclude', '0-29',
                 '--engine', 'session', *FLAGS]) == 0
    assert _occupied(tmp_path / 'c', first_half) < _occupied(tmp_path / 'b', first_half) - 0.05
    # a mapper node with the same profile and flags continues the file: its first map is
    # the one map-log wrote
    values = {**load_profile('real_laser'), 'resolution': 0.25, 'max_iterations': 4}
    node = MapperConfig.of(**values)
    resumed = read_state(second, node.session)
    saved = np.load(tmp_path / 'b' / 'map.npz')
    np.testing.assert_allclose(resumed.snapshot.prob, saved['probability'], rtol=0, atol=1e-9)


def test_map_log_resumes_a_node_state_and_refuses_what_it_cannot_continue(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=40, n_beams=30)
    # a node's checkpoint (the node's settings, its pace options included)
    node = MapperConfig.of(**{**load_profile('real_laser'), 'backend': 'ogm',
                              'resolution': 0.25})
    session = MappingSession(node.session, rng=np.random.default_rng(0))
    for s in read_carmen(log).scans[:20]:
        session.add_scan(s.pose, s.angles, np.where(s.ranges >= 40.0, math.inf, s.ranges),
                         range_min=0.0, range_max=40.0, stamp_ns=int(s.stamp * 1e9) + 1,
                         beam_stride=3, no_return_range=0.0)
    while not session.idle:
        session.step()
    state = tmp_path / 'mapper_state.imgp'
    write_state(state, session)
    before = state.read_bytes()
    ogm = ['--method', 'ogm', '--resolution', '0.25', '--quiet']
    assert main([str(log), '--out', str(tmp_path / 'a'), '--exclude', '0-19',
                 '--resume', str(state), *ogm]) == 0
    report = json.loads((tmp_path / 'a' / 'report.json').read_text())
    assert report['resumed']['scans'] == 20 and report['scans']['used'] == 20
    assert state.read_bytes() == before  # resumed without --save-state: the file is kept
    # the grid's log-odds add up in any order: scans offered five at a time, a step after
    # each five, make the map all of them at once make
    one, five = tmp_path / 'one', tmp_path / 'five'
    assert main([str(log), '--out', str(one), '--engine', 'session', *ogm]) == 0
    assert main([str(log), '--out', str(five), '--engine', 'session', '--batch-scans', '5',
                 *ogm]) == 0
    steps = [json.loads((d / 'report.json').read_text())['steps'] for d in (one, five)]
    assert steps[1] >= 8 > steps[0]
    np.testing.assert_allclose(np.load(five / 'map.npz')['probability'],
                               np.load(one / 'map.npz')['probability'], rtol=0, atol=1e-12)
    capsys.readouterr()
    # other settings: refused with what differs, the file untouched, exit 2
    assert main([str(log), '--out', str(tmp_path / 'b'), '--resume', str(state),
                 '--method', 'ogm', '--resolution', '0.5', '--quiet']) == 2
    assert 'resolution: saved 0.25, now 0.5' in capsys.readouterr().err
    assert state.read_bytes() == before
    # a truncated file, a batch run asked to save, OM_GP, a folder that is not there
    cut = tmp_path / 'cut.imgp'
    cut.write_bytes(before[:-100])
    cases = [(['--resume', str(cut), *ogm], 'truncated or damaged'),
             (['--engine', 'batch', '--save-state', str(tmp_path / 'x'), *ogm],
              'need --engine session'),
             (['--method', 'gp', '--engine', 'session', '--quiet'], "not 'gp'"),
             (['--method', 'tiled', '--engine', 'session', '--quiet'], "not 'tiled'"),
             (['--save-state', str(tmp_path / 'no' / 'x'), *ogm], 'folder is missing')]
    for k, (flags, why) in enumerate(cases):
        assert main([str(log), '--out', str(tmp_path / f'r{k}'), *flags]) == 2, flags
        err = capsys.readouterr().err
        assert why in err and 'Traceback' not in err, err
