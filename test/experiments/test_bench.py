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

"""Tests of the benchmark helpers and a quick end-to-end ``bench`` run."""

from __future__ import annotations

import json
from pathlib import Path

from imgp_mapping.experiments.bench import (discretise_beams, fit_exponent, main, scaling_world,
                                            sklearn_map)
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams
import numpy as np
import pytest


def test_fit_exponent_recovers_power_laws() -> None:
    n = np.array([500, 1000, 4000, 16000])
    assert fit_exponent(n, 3e-4 * n ** 1.0) == pytest.approx(1.0)
    assert fit_exponent(n, 2e-9 * n ** 3.0) == pytest.approx(3.0)
    assert fit_exponent([10], [1.0]) is None


def test_discretise_beams() -> None:
    beams = Beams(origins=np.zeros((2, 2)), endpoints=np.array([[2.1, 0.0], [0.0, 3.0]]),
                  hit=np.array([True, False]))
    x, y = discretise_beams(beams, spacing=0.5, stop_short=0.1)
    # hit: 1 point (+1); free: floor(2.0 / 0.5) + 1 = 5 on beam 0, 7 on beam 1 (-1)
    assert x.shape == (13, 2) and int((y > 0).sum()) == 1
    np.testing.assert_allclose(x[0], [2.1, 0.0])
    on0 = x[1:6]
    np.testing.assert_allclose(on0[:, 1], 0.0)
    assert on0[:, 0].max() <= 2.0 + 1e-12
    np.testing.assert_allclose(x[6:, 0], 0.0)
    assert x[6:, 1].max() <= 3.0 + 1e-12


def test_scaling_world_density_and_geometry() -> None:
    rng = np.random.default_rng(0)
    small = scaling_world(500, rng=rng)
    big = scaling_world(4000, rng=np.random.default_rng(1))
    assert abs(len(small.beams) - 500) <= 17 and abs(len(big.beams) - 4000) <= 17
    assert small.rooms == (1, 1) and big.rooms[0] * big.rooms[1] >= 8
    for sw in (small, big):
        hits = sw.beams.endpoints[sw.beams.hit]
        # every return lies on an obstacle surface; the origins lie in free space
        assert sw.world.occupied(hits + 0.0).mean() > 0.99
        assert not sw.world.occupied(sw.beams.origins).any()
        assert 0.2 < sw.beams.returns / len(sw.beams) < 0.95


def test_sklearn_reference_separates_hits_from_free() -> None:
    beams = Beams(origins=np.zeros((5, 2)),
                  endpoints=np.array([[3.0, y] for y in (-1.0, -0.5, 0.0, 0.5, 1.0)]),
                  hit=np.ones(5, dtype=bool))
    grid = GridSpec.covering(-0.5, -1.5, 3.5, 1.5, 0.25)
    prob, var, extra = sklearn_map(beams, grid, spacing=0.5)
    rows, cols = grid.world_to_index(np.array([[3.0, 0.0], [1.0, 0.0]]))
    assert prob[rows[0], cols[0]] > 0.5 > prob[rows[1], cols[1]]
    assert np.all(var >= 0)
    assert extra['points'] == discretise_beams(beams, spacing=0.5)[0].shape[0]


def test_quick_bench_side_by_side(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # scikit-learn's own fit takes tens of seconds even on coarse points: covered above
    rc = main(['--out', str(tmp_path), '--quick', '--parts', 'a', '--methods', 'ogm',
               '--resolution', '0.4', '--quiet'])
    assert rc == 0
    report = json.loads((tmp_path / 'bench.json').read_text())
    a = report['side_by_side']
    assert a['scenario']['beams'] == 442 and a['scenario']['returns'] == 254
    ogm = a['methods']['ogm']
    assert 0.8 < ogm['auc_observed'] <= 1.0 and ogm['auc'] < ogm['auc_observed']
    assert ogm['time_s']['prediction'] > 0
    assert 'two-robot scenario' in capsys.readouterr().out


def test_scaling_point_with_ogm() -> None:
    from imgp_mapping.experiments.bench import _scaling_point

    point = _scaling_point(600, ('ogm',), 0.4, 1, 0)
    assert abs(point['n_beams'] - 600) <= 17 and point['observations'] > point['n_beams']
    assert point['peak_memory_mb'] >= point['baseline_memory_mb'] > 0
    assert 0.8 < point['ogm']['auc_observed'] <= 1.0


def test_quick_scaling_series(tmp_path: Path) -> None:
    rc = main(['--out', str(tmp_path), '--parts', 'b', '--sizes', '60,120', '--iterations', '1',
               '--resolution', '0.5', '--quiet'])
    assert rc == 0
    b = json.loads((tmp_path / 'bench.json').read_text())['scaling']
    assert [abs(p['n_beams'] - n) <= 17 for p, n in zip(b['points'], (60, 120))] == [True] * 2
    for p in b['points']:
        assert p['imgp']['iterations'] == 1 and p['imgp']['seconds_per_iteration'] > 0
        assert p['imgp']['peak_memory_mb'] > 0 and 'gp' in p
    # The exponent is the log-log slope of the series itself (timings vary, the fit must not).
    sizes = [p['n_beams'] for p in b['points']]
    cost = [p['imgp']['seconds_per_iteration'] for p in b['points']]
    slope = np.log(cost[1] / cost[0]) / np.log(sizes[1] / sizes[0])
    assert b['exponents']['imgp_seconds_per_iteration'] == pytest.approx(slope, rel=1e-9)


def test_split_rows_run_gp_and_imgp_on_split_segments(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import imgp_mapping.experiments.bench as bench

    seen: list[tuple[str, int]] = []

    def fake_run(method, grid, beams, obs, *, config=None, show=False):  # noqa: ANN001, ANN202
        seen.append((method, len(obs)))
        prob = np.full(grid.shape, 0.5)
        return prob, prob, None, {'time_s': {'learning': 0.0, 'prediction': 0.0}}

    monkeypatch.setattr(bench, 'run_method', fake_run)
    rc = main(['--out', str(tmp_path), '--parts', 'a', '--methods', 'gp,imgp',
               '--max-segment-length', '2', '--resolution', '0.5', '--quiet'])
    assert rc == 0
    a = json.loads((tmp_path / 'bench.json').read_text())['side_by_side']
    assert list(a['methods']) == ['gp', 'gp_split2', 'imgp', 'imgp_split2']
    n_obs, n_split = a['scenario']['observations'], a['scenario']['observations_split']
    assert n_split > n_obs and a['scenario']['max_segment_length'] == 2.0
    assert seen == [('gp', n_obs), ('gp', n_split), ('imgp', n_obs), ('imgp', n_split)]
    assert a['methods']['gp_split2']['max_segment_length'] == 2.0
    assert a['methods']['gp']['max_segment_length'] is None
    assert a['methods']['imgp_split2']['observations'] == n_split
    out = capsys.readouterr().out
    assert 'gp_split2' in out and 'at most 2 m' in out
    with pytest.raises(bench.BenchError):
        bench.side_by_side(methods=['gp'], resolution=0.5, sk_spacing=1.0, iterations=1,
                           seed=0, show=False, max_segment_length=0.0)


def test_part_c_runs_every_method_on_the_same_beams_and_averages_the_seeds(
        tmp_path: Path, capsys) -> None:
    from test_maplog import _simulated_log

    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=400, n_beams=30)
    out = tmp_path / 'out'
    code = main(['--out', str(out), '--parts', 'c', '--logs', f'{log},intel-missing.log',
                 '--densities', 'four_percent', '--seeds', '0,3',
                 '--real-methods', 'counts,ogm', '--quiet'])
    assert code == 0
    result = json.loads((out / 'bench.json').read_text())['real_logs']
    rows = result['rows']
    assert [(r['method'], r['seed']) for r in rows] == [
        ('ogm', 0), ('counts', 0), ('ogm', 3), ('counts', 3)]  # the grid first
    for r in rows:
        assert 'error' not in r, r
        assert 0.5 < r['auc'] <= 1.0 and r['peak_memory_mb'] > 0 and r['time_s'] > 0
    # each seed holds out its own scans; within a seed every method maps the same beams
    assert rows[0]['beams'] == rows[1]['beams'] > 0 and rows[2]['beams'] == rows[3]['beams']
    summary = {e['method']: e for e in result['summary']}
    assert summary['ogm']['seeds'] == [0, 3]
    assert summary['ogm']['auc'] == pytest.approx((rows[0]['auc'] + rows[2]['auc']) / 2)
    assert result['missing_logs'] == ['intel-missing.log']
    text = capsys.readouterr().out
    assert '| sim.log | four_percent | counts | 0,3 |' in text and 'missing, not run' in text
    # OM_GP is skipped, not run, when one GP would be too large
    skipped = main(['--out', str(tmp_path / 'o2'), '--parts', 'c', '--logs', str(log),
                    '--densities', 'four_percent', '--seeds', '0', '--real-methods', 'ogm,gp',
                    '--gp-max-observations', '100', '--quiet'])
    assert skipped == 0
    rows = json.loads((tmp_path / 'o2' / 'bench.json').read_text())['real_logs']['rows']
    assert rows[1]['method'] == 'gp' and 'more than 100' in rows[1]['skipped']
    assert main(['--out', str(tmp_path / 'o3'), '--parts', 'c', '--densities', 'half',
                 '--quiet']) == 2


def test_part_c_draws_the_grid_beside_om_imgp_for_each_log_and_density(tmp_path: Path) -> None:
    from test_maplog import _simulated_log

    log = tmp_path / 'sim.log'
    _simulated_log(log, n_scans=400, n_beams=30)
    out = tmp_path / 'out'
    assert main(['--out', str(out), '--parts', 'c', '--logs', str(log), '--densities',
                 'four_percent', '--seeds', '0', '--real-methods', 'ogm,imgp', '--quiet']) == 0
    result = json.loads((out / 'bench.json').read_text())['real_logs']
    assert all('error' not in r for r in result['rows']), result['rows']
    figure = out / 'real_logs' / 'compare-sim-four_percent.png'
    assert result['figures'] == [str(figure)]
    assert figure.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    # no figure without both maps
    assert main(['--out', str(tmp_path / 'o2'), '--parts', 'c', '--logs', str(log),
                 '--densities', 'four_percent', '--seeds', '0', '--real-methods', 'ogm',
                 '--quiet']) == 0
    assert json.loads((tmp_path / 'o2' / 'bench.json').read_text())['real_logs']['figures'] == []
