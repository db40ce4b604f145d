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

"""Tests of ``map-log``: option parsing, and end to end on a simulated and a real log."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

from imgp_mapping.experiments.maplog import (main, map_log, MapLogConfig, MapLogError,
                                             parse_ranges, Progress, write_outputs)
from imgp_mapping.files.logs.carmen import data_dir
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.sim.world import raycast, TWO_ROBOT_WORLD
import numpy as np
import pytest

CAP = 50.0


def _simulated_log(path: Path, n_scans: int = 120, n_beams: int = 90) -> None:
    """Write a CARMEN log of a robot circling the two-robot world (cap 50 m = no return)."""
    rng = np.random.default_rng(0)
    lines = ['# simulated\n', 'PARAM laser_fov 180 nohost 0\n']
    angles = -math.pi / 2 + np.arange(n_beams) * math.pi / (n_beams - 1)
    for k in range(n_scans):
        t = 2 * math.pi * k / n_scans
        x, y = 11.0 + 6.0 * math.cos(t), 9.0 + 5.0 * math.sin(t)
        yaw = t + math.pi / 2 + rng.normal(0, 0.3)
        r = raycast(TWO_ROBOT_WORLD, np.array([x, y]), yaw + angles, 12.0)
        r = np.where(np.isfinite(r), r, CAP)
        body = ' '.join(f'{v:.3f}' for v in r)
        lines.append(f'ODOM {x} {y} {yaw} 0 0 0 {k} host {k}\n')
        lines.append(f'FLASER {n_beams} {body} {x} {y} {yaw} {x} {y} {yaw} {k} host {k}\n')
    path.write_text(''.join(lines))


def test_parse_ranges() -> None:
    assert parse_ranges('394-433,864-903') == ((394, 433), (864, 903))
    assert parse_ranges('7, 9-9,') == ((7, 7), (9, 9))
    for bad in ('5-3', 'a-b', '-4'):
        with pytest.raises(MapLogError):
            parse_ranges(bad)


def test_progress_bar_writes_to_its_stream() -> None:
    stream = io.StringIO()
    bar = Progress('work', 4, stream=stream)
    for _ in range(4):
        bar.update()
    bar.close('done')
    text = stream.getvalue()
    assert '100.0%' in text and 'done' in text and text.endswith('\n')
    quiet = io.StringIO()
    Progress('x', 2, stream=quiet, enabled=False).close()
    assert quiet.getvalue() == ''


def test_config_validation() -> None:
    with pytest.raises(MapLogError):
        MapLogConfig.of(method='svm')
    with pytest.raises(MapLogError):
        MapLogConfig.of(scan_stride=0)


def test_simulated_log_end_to_end(tmp_path: Path) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log)
    out = tmp_path / 'out'
    rc = main([str(log), '--out', str(out), '--method', 'ogm', '--heldout-seed', '1',
               '--exclude', '0-9', '--scan-stride', '2', '--no-return-range', '5',
               '--resolution', '0.2', '--angles', 'closed', '--quiet'])
    assert rc == 0
    for name in ('map.npz', 'map.yaml', 'map.pgm', 'variance.pgm', 'probability.png',
                 'variance.png', 'report.json'):
        assert (out / name).is_file(), name
    report = json.loads((out / 'report.json').read_text())
    # 120 scans: floor(0.1 * 120 / 40) = 0 blocks, so nothing is held out
    assert report['heldout']['blocks'] == [] and report['heldout']['auc'] is None
    assert report['scans'] == {'total': 120, 'excluded': 10, 'heldout': 0, 'used': 55}
    assert report['beams']['available'] == 120 * 90
    # beam stride 3: map-log loads the real_laser profile unless told otherwise
    assert report['beams']['thinning'] == {'scan_stride': 2, 'beam_stride': 3}
    assert report['beams']['no_returns'] > 0
    assert report['peak_memory_mb'] > 0 and report['time_s']['total'] > 0
    arrays = np.load(out / 'map.npz')
    prob, var = arrays['probability'], arrays['variance']
    assert prob.shape == var.shape == (report['grid']['height'], report['grid']['width'])
    assert prob.dtype == np.float64 and np.all((prob >= 0) & (prob <= 1))
    np.testing.assert_allclose(arrays['origin'], report['grid']['origin'])
    assert float(arrays['resolution']) == pytest.approx(0.2)


def test_imgp_options_reach_the_mixture(tmp_path: Path) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=60, n_beams=30)
    # cells within 0.5 m of a beam only: what is checked is the model, not a map of every cell
    result = map_log(log, MapLogConfig.of(method='imgp', resolution=0.2, angles='closed',
                                          scan_stride=3, iterations=3, sampler='metropolis',
                                          predict_margin=0.5,
                                          sweep_fraction=0.5, learn='changed',
                                          max_length_scale=0.3))
    report = result.report
    assert report['config']['sampler'] == 'metropolis'
    hyper = report['expert_hyperparameters']
    assert hyper['length_scale_bounds'][1] == 0.3
    assert hyper['length_scale'][2] <= 0.3 + 1e-12
    assert report['iterations'] == 3
    # OM_GP on a sixth of the scans at 0.4 m: the bound on its length-scale is what is
    # checked, and one GP over every observation costs most of this test otherwise
    gp = map_log(log, MapLogConfig.of(method='gp', resolution=0.4, angles='closed',
                                      scan_stride=6, max_length_scale=0.3,
                                      predict_margin=0.5))
    assert gp.report['hyperparameters']['length_scale'] <= 0.3 + 1e-12
    lattice = map_log(log, MapLogConfig.of(method='imgp', resolution=0.2, angles='closed',
                                           scan_stride=3, iterations=2, sampler='parallel',
                                           predict_margin=0.5,
                                           proposal='lattice'))
    assert lattice.report['config']['proposal'] == 'lattice'
    assert lattice.report['iterations'] == 2 and lattice.report['experts'] >= 1
    with pytest.raises(MapLogError):
        MapLogConfig.of(max_length_scale=0.0)
    with pytest.raises(ValueError):
        map_log(log, MapLogConfig.of(method='imgp', sweep_fraction=1.5, iterations=1))


def test_simulated_log_heldout_auc(tmp_path: Path) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=400, n_beams=60)
    # no-return beams dropped, free segments 5 cm short: the real_laser profile's settings
    result = map_log(log, MapLogConfig.of(method='ogm', heldout_seed=3, resolution=0.1,
                                          angles='closed', no_return_range=0.0, stop_short=0.05))
    held = result.report['heldout']
    assert len(held['blocks']) == 1 and held['test_points'] > 1000
    # a log-odds grid of noiseless scans separates walls from free space on unseen scans
    assert held['auc'] > 0.9
    assert held['auc_by_lookup']['nearest'] > 0.9
    # beside the AUC, the probabilities' own scores: every test point in the reliability
    # table, a grid of noiseless scans well calibrated
    assert sum(r['count'] for r in held['reliability']) == held['test_points']
    assert 0.0 < held['brier'] < 0.1 and 0.0 < held['nll'] < 0.5 and 0.0 <= held['ece'] < 0.2
    assert sum(b['count'] for b in held['variance_error']) > 0.5 * held['test_points']
    write_outputs(result, tmp_path / 'out')
    for name in ('reliability.png', 'variance_error.png'):
        assert (tmp_path / 'out' / name).stat().st_size > 1000, name
    # row 0 at the origin's y: the row of the bottom wall's surface (y = 0.125) reads occupied
    grid = result.grid
    assert isinstance(grid, GridSpec)
    seen = result.observed
    assert seen is not None
    r0, _ = grid.world_to_index(np.array([[0.0, 0.125]]))
    band = result.probability[r0[0]][seen[r0[0]]]
    assert band.size > 20 and np.mean(band > 0.5) > 0.8
    assert np.mean(result.probability[seen] < 0.5) > 0.5


@pytest.mark.parametrize('method', ['counts', 'tiled'])
def test_the_baselines_map_a_log(tmp_path: Path, method: str) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=400, n_beams=20)
    result = map_log(log, MapLogConfig.of(method=method, heldout_seed=3, resolution=0.1,
                                          angles='closed', no_return_range=0.0))
    held = result.report['heldout']
    assert held['auc'] > 0.8 and held['brier'] < 0.2  # 20 beams a scan: sparse
    assert result.report['method'] == method and result.observed is not None
    assert result.probability.shape == result.variance.shape == result.grid.shape
    if method == 'tiled':
        assert result.report['tiles'] > 0 and result.report['settings']['length_scale'] == 0.4


def test_bad_exclude_reports_error(tmp_path: Path) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=20, n_beams=10)
    assert main([str(log), '--out', str(tmp_path / 'o'), '--method', 'ogm',
                 '--exclude', '30-40', '--quiet']) == 2


@pytest.mark.data
def test_aces_thinned_ogm(tmp_path: Path) -> None:
    path = data_dir() / 'aces-corrected.log.gz'
    if not path.is_file():
        pytest.skip(f'{path} not found (set IMGP_DATA_DIR)')
    result = map_log(path, MapLogConfig.of(method='ogm', heldout_seed=0, scan_stride=4,
                                           beam_stride=4, resolution=0.2))
    r = result.report
    assert r['scans']['total'] == 440 and r['scans']['heldout'] == 40
    assert r['beams']['available'] == 440 * 180
    assert r['beams']['used'] <= 100 * 45
    assert r['heldout']['auc'] > 0.8


@pytest.mark.parametrize('command', ['map-log', 'bench', 'reproduce', 'demo'])
def test_unwritable_output_is_refused_before_any_work(tmp_path: Path, command: str,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    from imgp_mapping.cli import main as cli_main

    blocker = tmp_path / 'a_file'
    blocker.write_text('not a folder')
    out = str(blocker / 'out')
    # map-log is given a log that does not exist: the folder is checked first, so no map
    # is computed only to be lost when it is written.
    extra = {'map-log': [str(tmp_path / 'missing.log')], 'bench': ['--quick']}.get(command, [])
    assert cli_main([command, *extra, '--out', out]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f'{command}: cannot create the output folder'), err
    assert 'Traceback' not in err and not (blocker / 'out').exists()


def _unwritable_folder(tmp_path: Path) -> Path:
    """Return an existing folder this process may not write to."""
    import os
    import stat

    folder = tmp_path / 'read_only'
    folder.mkdir()
    folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
    if not os.access(folder, os.W_OK):
        return folder
    # root writes to any mode: Linux's /proc refuses a process's own folder even to root.
    folder.chmod(stat.S_IRWXU)
    proc = Path('/proc/self')
    if proc.is_dir() and not os.access(proc, os.W_OK):
        return proc
    pytest.skip('no folder this process cannot write to (root without /proc)')


@pytest.mark.parametrize('command', ['map-log', 'reproduce'])
def test_existing_read_only_output_is_refused_before_any_work(
        tmp_path: Path, command: str, capsys: pytest.CaptureFixture[str]) -> None:
    from imgp_mapping.cli import main as cli_main

    folder = _unwritable_folder(tmp_path)
    before = sorted(p.name for p in folder.iterdir())
    extra = {'map-log': [str(tmp_path / 'missing.log')]}.get(command, [])
    assert cli_main([command, *extra, '--out', str(folder)]) == 2
    err = capsys.readouterr().err
    assert err == f'{command}: the output folder {str(folder)!r} is not writable\n', err
    assert sorted(p.name for p in folder.iterdir()) == before


def test_failed_write_is_reported(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=20, n_beams=10)
    out = tmp_path / 'o'
    (out / 'map.npz').mkdir(parents=True)  # a folder where the map file should go
    assert main([str(log), '--out', str(out), '--method', 'ogm', '--quiet']) == 2
    err = capsys.readouterr().err
    assert err.startswith('map-log: mapped, but could not write'), err


def test_map_files_are_written_without_matplotlib(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=20, n_beams=10)
    for name in [m for m in sys.modules if m == 'matplotlib' or m.startswith('matplotlib.')]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, 'matplotlib', None)  # import matplotlib now fails
    out = tmp_path / 'o'
    assert main([str(log), '--out', str(out), '--method', 'ogm', '--quiet']) == 0
    report = json.loads((out / 'report.json').read_text())
    assert 'matplotlib' in report['figures_skipped']
    assert {'map.yaml', 'map.pgm', 'map.npz', 'variance.pgm'} <= set(report['files'])
    assert not list(out.glob('*.png'))
