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
The demo's flags that need DDS, each run end to end: it changes what its help says.

:data:`FLAGS` maps each flag to the demo runs it needs (:data:`RUNS`, run once per module
and shared) and a check of their ``report.json`` and saved map, mostly against a baseline run
without the flag. The scenario runs map the two-robot world with the grid; the log runs
stream a simulated CARMEN log (40 scans, 30 beams) to the grid, or to OM_IMGP (``--seed``).
What the nodes did is read from their own statuses (the simulator's ``total_scans``,
``published`` and ``last_index``, the log index of its last scan; the mapper's
``scans_integrated``, ``iteration`` and ``since_data``), not from what the demo meant to ask.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
import io
import json
from pathlib import Path
import shlex
from typing import Any, Callable

from experiments.test_maplog import _simulated_log
from imgp_mapping.files.maps import load_arrays
from imgp_mapping.ros import demo
from nodes_common import reserved_domain
import numpy as np
from numpy.typing import NDArray
import pytest

pytestmark = pytest.mark.ros


@dataclass
class Run:
    """One demo run: exit code, stdout, output folder and report."""

    rc: int
    stdout: str
    out: Path
    report: dict[str, Any]

    def probability(self) -> NDArray[np.float64]:
        """Return the saved map's probability grid."""
        return load_arrays(self.out / 'map.npz')[1]

    @property
    def mapper(self) -> dict[str, Any]:
        """Return the mapper's last status."""
        return dict(self.report['mapper_status'])

    @property
    def simulator(self) -> dict[str, Any]:
        """Return the simulator's last status."""
        return dict(self.report['simulator_status'])


Get = Callable[[str], Run]

_LOG = ['--backend', 'ogm', '--log', '{small}', '--time-scale', '40', '--iterations', '1',
        '--resolution', '0.5']
# One robot and a 5 s integration delay (the 40 scans take 1 s): OM_IMGP gets them as one
# batch in their order. (Two robots' scans, as in the scenario, reach the mapper in an order
# DDS decides, and the mixture's draw depends on it.)
_SAMPLED = ['--backend', 'imgp', '--log', '{small}', '--time-scale', '40', '--iterations', '2',
            '--resolution', '0.5', '--param', 'integration_delay:=5']
RUNS: dict[str, list[str]] = {
    'sampled': _SAMPLED,
    'sampled-again': _SAMPLED,
    'seed1': _SAMPLED + ['--seed', '1'],
    # 26 scans at 50 Hz take 0.5 s, far inside the default 4 s integration delay: one batch
    'scenario': ['--backend', 'ogm', '--rate', '50'],
    # 10 Hz: the 26 scans take 2.6 s, so the mapper integrates the first before the last came
    'delay0': ['--backend', 'ogm', '--integration-delay', '0'],
    'log': _LOG,
    'exclude': _LOG + ['--exclude', '30-39'],
    'stride': _LOG + ['--scan-stride', '2'],
    # 400 scans: map-log holds out one 40-scan block; 30 training scans are streamed, and
    # map-log maps all 360 offline (OM_IMGP, one iteration, every second beam)
    'offline': ['--backend', 'ogm', '--log', '{big}', '--time-scale', '40', '--iterations', '1',
                '--beam-stride', '2', '--max-scans', '30', '--heldout-seed', '3',
                '--resolution', '0.5', '--offline'],
}


def _ok(*runs: Run) -> None:
    for r in runs:
        assert r.rc == 0, r.stdout[-3000:]
        assert r.report['converged'] and r.report['clean_exit'], r.report.get('exit_codes')


def _seed(get: Get) -> None:
    a, again, other = get('sampled'), get('sampled-again'), get('seed1')
    _ok(a, again, other)
    assert a.report['mapper_parameters']['seed'] == 0
    assert other.report['mapper_parameters']['seed'] == 1
    # one batch, the same iterations: the same seed draws the same map, another seed another
    for r in (a, again, other):
        assert r.mapper['scans_integrated'] == 40
        assert r.mapper['iteration'] == r.mapper['since_data'] == 2
    np.testing.assert_array_equal(again.probability(), a.probability())
    assert np.abs(other.probability() - a.probability()).max() > 0.05


def _integration_delay(get: Get) -> None:
    waited, prompt = get('scenario'), get('delay0')
    _ok(waited, prompt)
    assert waited.report['mapper_parameters']['integration_delay'] == 4.0
    assert prompt.report['mapper_parameters']['integration_delay'] == 0.0
    # The grid converges on each batch it counts. 4 s: the 26 scans joined as one batch, one
    # iteration; 0: the mapper counted the first scans before the last arrived.
    assert waited.mapper['scans_integrated'] == prompt.mapper['scans_integrated'] == 26
    assert waited.mapper['iteration'] == waited.mapper['since_data'] == 1
    assert prompt.mapper['iteration'] > prompt.mapper['since_data'] == 1


def _streamed(r: Run, n: int, last: int) -> None:
    """Check that the simulator published ``n`` scans ending at index ``last``, all mapped."""
    assert r.simulator['total_scans'] == r.simulator['published'] == n
    assert r.simulator['last_index'] == last
    assert r.mapper['scans_received'] == r.mapper['scans_integrated'] == n
    assert r.report['scans']['streamed'] == n
    assert r.report['stream']['scans_seen_by_demo'] == n


def _exclude(get: Get) -> None:
    r, base = get('exclude'), get('log')
    _ok(r, base)
    _streamed(base, 40, 39)
    # scans 30-39 left out: 30 published, the last of them scan 29
    _streamed(r, 30, 29)
    assert r.report['scans']['excluded_ranges'] == [[30, 39]]
    assert base.report['scans']['excluded_ranges'] == []


def _scan_stride(get: Get) -> None:
    r, base = get('stride'), get('log')
    _ok(r, base)
    # every second scan: 0, 2, ..., 38
    _streamed(r, 20, 38)
    _streamed(base, 40, 39)
    assert r.report['thinning']['scan_stride'] == 2
    assert r.mapper['beams_integrated'] < 0.6 * base.mapper['beams_integrated']


def _offline(get: Get, tmp: Path) -> None:
    from imgp_mapping.experiments import maplog

    r = get('offline')
    _ok(r)
    assert 'offline' not in get('log').report
    off = r.report['offline']
    # "map-log with the same settings": the command the report gives maps to the same figures
    words = shlex.split(off['command'])
    assert words[:4] == ['python3', '-m', 'imgp_mapping', 'map-log']
    argv = [str(tmp / 'maplog') if w == 'DIR' else w for w in words[4:]]
    assert maplog.main(argv + ['--quiet']) == 0
    ref = json.loads((tmp / 'maplog' / 'report.json').read_text())
    assert off['heldout_auc'] == ref['heldout']['auc']
    assert (off['experts'], off['iterations'], off['beams_used']) == (
        ref['experts'], ref['iterations'], ref['beams']['used'])
    # the settings are the demo's: its held-out blocks, its thinning and the whole training set
    assert ref['heldout']['blocks'] == r.report['heldout']['blocks']
    assert ref['config']['beam_stride'] == 2 and ref['iterations'] == 1
    assert ref['scans']['used'] == 360 > r.report['scans']['streamed']
    # "and compare": the node's held-out AUC minus map-log's
    assert r.report['auc_difference_node_minus_offline'] == pytest.approx(
        r.report['heldout']['auc'] - off['heldout_auc'], abs=1e-12)
    assert f", offline {off['heldout_auc']:.4f}" in r.stdout


#: flag -> its check (``check(get)`` or ``check(get, tmp_path)``)
FLAGS: dict[str, Callable[..., None]] = {
    '--seed': _seed,
    '--integration-delay': _integration_delay,
    '--exclude': _exclude,
    '--scan-stride': _scan_stride,
    '--offline': _offline,
}


class Runner:
    """Runs each demo run once per module, in-process on a reserved domain."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.done: dict[str, Run] = {}
        small, big = root / 'small.log', root / 'big.log'
        _simulated_log(small, n_scans=40, n_beams=30)
        _simulated_log(big, n_scans=400, n_beams=12)
        self.paths = {'{small}': str(small), '{big}': str(big)}

    def get(self, name: str) -> Run:
        """Return run ``name``, running it the first time."""
        if name not in self.done:
            out = self.root / name
            argv = [self.paths.get(a, a) for a in RUNS[name]]
            stdout = io.StringIO()
            with reserved_domain() as domain, contextlib.redirect_stdout(stdout):
                rc = demo.main(argv + ['--out', str(out), '--domain-id', str(domain),
                                       '--timeout', '300'])
            report = json.loads((out / 'report.json').read_text())
            self.done[name] = Run(rc, stdout.getvalue(), out, report)
        return self.done[name]


@pytest.fixture(scope='module')
def runner(tmp_path_factory: pytest.TempPathFactory) -> Runner:
    return Runner(tmp_path_factory.mktemp('demo_flags'))


def test_these_are_the_flags_the_flag_table_sends_here() -> None:
    from experiments.test_cli_flags import DEMO

    here = {flag for flag, row in DEMO.items() if 'test_demo_flags.py' in row.elsewhere}
    assert here == set(FLAGS)


@pytest.mark.parametrize('flag', sorted(FLAGS))
def test_demo_flag_does_what_it_says(runner: Runner, flag: str, tmp_path: Path) -> None:
    check = FLAGS[flag]
    if flag == '--offline':
        check(runner.get, tmp_path)
    else:
        check(runner.get)
