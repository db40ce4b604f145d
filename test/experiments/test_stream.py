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

"""``stream`` replays a log on the wall clock and reports lag, steps, memory and AUC."""

import json
import math
from pathlib import Path
from typing import Any

from imgp_mapping.experiments import stream
import numpy as np
from test_maplog import _simulated_log


def test_a_streamed_log_is_published_whole(tmp_path: Path, capsys) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=60, n_beams=30)
    # 60 scans 1 s apart at 40x: 1.5 s of stream; the last map holds every scan
    config = stream.session_config('paper', {'resolution': 0.4, 'sampler': 'parallel',
                                             'burn_in': 1, 'min_samples': 2,
                                             'max_iterations': 4, 'tile_size': 8})
    report = stream.stream(str(log), config, speed=40.0, heldout_seed=None,
                           publish_period=0.5, show=True)
    progress = capsys.readouterr().err
    assert 'scan 60/60' in progress and progress.endswith('\n')  # the progress line
    assert report['step'] == 'local' and report['scans'] == report['scans_arrived'] == 60
    assert report['beams_offered'] == report['beams_admitted'] > 0  # the paper's admission
    assert report['converged']
    for q in report['quarters']:
        assert q['scans_never_published'] == 0, q
        assert 0.0 <= q['lag_s']['p50'] <= q['lag_s']['p95'] <= q['lag_s']['max']
        assert q['peak_rss_mb'] > 0
    assert sum(q['steps'] for q in report['quarters']) >= 1
    stages = [q['stage_s'] for q in report['quarters'] if q['steps']]
    assert stages and all(set(st) >= {'integrate', 'prediction'} for st in stages)
    assert all(0.0 <= st['prediction']['p50'] <= q['step_s']['max']
               for q in report['quarters'] if q['steps'] for st in [q['stage_s']])
    assert 'heldout_auc' not in report  # no held-out blocks asked for


def test_the_command_writes_its_report(tmp_path: Path, capsys) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=40, n_beams=10)
    # no time to stream: the report says nothing arrived, and the command still ends well
    code = stream.main([str(log), '--speed', '1', '--max-seconds', '0', '--step', 'global',
                        '--out', str(tmp_path / 'out'), '--quiet'])
    assert code == 0
    report = json.loads((tmp_path / 'out' / 'report.json').read_text())
    assert json.loads(capsys.readouterr().out) == report
    assert report['step'] == 'global' and report['scans_arrived'] == 0
    assert all(q['scans_never_published'] == q['scans'][1] - q['scans'][0]
               for q in report['quarters'])


def test_a_params_file_sets_the_session_and_the_report_says(tmp_path: Path, capsys) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=10, n_beams=10)
    params = tmp_path / 'mine.yaml'
    params.write_text('mapper:\n  ros__parameters:\n    resolution: 0.4\n'
                      '    settle_units: 7\n    predict_tiles: 3\n')
    code = stream.main([str(log), '--params-file', str(params), '--max-seconds', '0',
                        '--quiet'])
    assert code == 0
    settings = json.loads(capsys.readouterr().out)['settings']
    assert (settings['resolution'], settings['settle_units'], settings['predict_tiles']) == (
        0.4, 7, 3)
    assert settings['max_length_scale'] == math.inf  # not the real_laser profile's 0.3
    params.write_text('mapper:\n  ros__parameters:\n    settle_units: -1\n')
    assert stream.main([str(log), '--params-file', str(params), '--quiet']) == 2
    assert 'settle_units' in capsys.readouterr().err


def test_a_bad_log_is_refused(tmp_path: Path, capsys) -> None:
    assert stream.main([str(tmp_path / 'missing.log'), '--quiet']) == 2
    assert 'stream:' in capsys.readouterr().err


def test_three_robots_stream_their_parts_of_the_log_at_once(tmp_path: Path, capsys) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=30, n_beams=10)  # 30 scans 1 s apart
    config = stream.session_config('paper', {'resolution': 0.4, 'sampler': 'parallel',
                                             'burn_in': 1, 'min_samples': 2,
                                             'max_iterations': 4, 'tile_size': 8})
    three = stream.stream(str(log), config, speed=20.0, heldout_seed=None, robots=3,
                          show=False)
    # three parts of 10 scans, each from time 0: a third of the stream's length
    assert three['robots'] == 3 and three['scans'] == three['scans_arrived'] == 30
    assert math.isclose(three['stream_s'], 9.0 / 20.0, rel_tol=1e-6)
    assert three['beams_offered'] == three['beams_admitted'] > 0
    assert all(q['scans_never_published'] == 0 for q in three['quarters'])
    assert stream.main([str(log), '--robots', '0', '--quiet']) == 2
    assert 'robots must be' in capsys.readouterr().err


def test_a_laser_standing_still_adds_next_to_nothing_after_its_first_scans(
        tmp_path: Path) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=5, n_beams=60)
    config = stream.session_config('real_laser', {'resolution': 0.4, 'beam_stride': 1,
                                                  'tile_size': 8})
    # 20 s of a 40 Hz laser at 10x: 800 noisy copies of the first scan in 2 s of wall clock
    report = stream.stream(str(log), config, speed=10.0, heldout_seed=0, stand_still=20.0,
                           laser_hz=40.0, show=False)
    assert report['scans'] == report['scans_arrived'] == 800
    assert report['stand_still_s'] == 20.0 and 'heldout_auc' not in report
    quarters = report['quarters']
    per_quarter = quarters[0]['beams_offered']  # 200 scans of the beams with a return
    assert per_quarter > 200 * 50
    assert [q['beams_offered'] for q in quarters] == [per_quarter * k for k in (1, 2, 3, 4)]
    first = quarters[0]['beams_admitted']
    assert first > 0
    # the last three quarters (600 scans) admit under one beam in a hundred offered
    assert quarters[3]['beams_admitted'] - first < 0.01 * 3 * per_quarter
    assert report['beams_admitted'] == quarters[3]['beams_admitted']
    assert all(q['scans_never_published'] == 0 for q in quarters[:3])


def _replay_log(tmp_path: Path, *, max_iterations: int) -> tuple[Path, Any]:
    """Return a simulated log of 24 scans 1 s apart and a small session config for it."""
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=24, n_beams=12)
    return log, stream.session_config('paper', {'resolution': 0.4, 'sampler': 'parallel',
                                                'burn_in': 1, 'min_samples': 2,
                                                'max_iterations': max_iterations,
                                                'tile_size': 8})


def test_a_replay_gives_each_step_the_same_log_and_so_the_same_map_twice(
        tmp_path: Path, capsys) -> None:
    log, config = _replay_log(tmp_path, max_iterations=4)
    runs = [stream.stream(str(log), config, speed=1.0, heldout_seed=None, seed=3,
                          show=False, log_step=2.5) for _ in range(2)]
    for r in runs:
        assert r['log_step_s'] == 2.5 and r['scans_arrived'] == r['scans']
        # each scan joins the step whose 2.5 s of log hold it: lags in the log's seconds
        for q in r['quarters']:
            assert q['scans_never_published'] == 0
            assert 0.0 <= q['lag_s']['p50'] <= q['lag_s']['max'] <= 2.5
    first, second = runs
    assert first['map_sha256'] == second['map_sha256'] is not None
    assert [q['lag_s'] for q in first['quarters']] == [q['lag_s'] for q in second['quarters']]
    assert (first['training_observations'], first['experts']) == (
        second['training_observations'], second['experts'])
    assert stream.main([str(log), '--log-step', '-1', '--quiet']) == 2
    assert 'log_step' in capsys.readouterr().err


def test_the_mixing_after_the_stream_is_reported_apart_from_its_last_quarter(
        tmp_path: Path, monkeypatch) -> None:
    from imgp_mapping.online.session import MappingSession

    log, config = _replay_log(tmp_path, max_iterations=12)
    calls = []
    real = MappingSession.step

    def step(self: MappingSession, **kw):  # noqa: ANN202
        calls.append(self.pending_beams)
        return real(self, **kw)

    monkeypatch.setattr(MappingSession, 'step', step)
    report = stream.stream(str(log), config, speed=1.0, heldout_seed=None, seed=3,
                           show=False, log_step=2.0)
    after = report['after_stream']
    in_quarters = sum(q['steps'] for q in report['quarters'])
    # every step counted once: in the quarter of its newest scan, or after the stream
    assert in_quarters + after['steps'] == len(calls)
    assert after['steps'] >= 1 and report['converged']  # the map mixed on with no new data
    assert 0.0 < after['step_s']['p50'] <= after['step_s']['max']
    assert 'prediction' in after['stage_s']
    # those steps began with nothing buffered: the stream's last scan was in a map by then
    assert calls[-after['steps']:] == [0] * after['steps']


def test_on_the_wall_clock_a_scan_waits_for_the_step_under_way_and_its_lag_says_so(
        tmp_path: Path, monkeypatch) -> None:
    import time

    from imgp_mapping.online.session import MappingSession

    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=40, n_beams=10)  # 40 scans 1 s apart: 0.05 s apart at 20x
    config = stream.session_config('paper', {'resolution': 0.4, 'sampler': 'parallel',
                                             'burn_in': 1, 'min_samples': 2,
                                             'max_iterations': 4, 'tile_size': 8})
    real = MappingSession.step
    took: list[float] = []

    def slow(self, **kwargs):
        # the batch is taken at once, then the step lasts a second more: scans arriving
        # meanwhile wait for the next step. A sleep before the batch was taken let the
        # scans of the sleep join this step: the longest lag, 2 w + 1 for a step's work
        # w, was 1.5 steps (w + 1) only for w >= 1 s (a clean clone saw 2.69 s against a
        # 2.31 s median)
        tic = time.perf_counter()
        out = real(self, **kwargs)
        time.sleep(1.0)
        took.append(time.perf_counter() - tic)
        return out

    monkeypatch.setattr(MappingSession, 'step', slow)
    report = stream.stream(str(log), config, speed=20.0, heldout_seed=None, show=False)
    assert report['scans_arrived'] == 40
    # a step's median over every step, those after the stream too: the quarters hold only
    # the few that integrated, the first and the largest batches (3 steps of 1.0-3.0 s)
    step = float(np.median(took))
    lag = max(q['lag_s']['max'] for q in report['quarters'])
    # Scans keep arriving while a step runs (not only between steps): one that arrives
    # just after a step took the buffer waits for that step and the next.
    assert lag > 1.5 * step
    assert all(q['scans_never_published'] == 0 for q in report['quarters'])
