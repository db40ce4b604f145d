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
The suite's own checks (test/conftest.py) fail a run that breaks them, in one process or two.

A small suite in a temporary folder runs under test/conftest.py as a plugin, in a pytest
process of its own, as ``make test`` runs (``-n 2``: pytest-xdist) and without workers: a test
that leaves a child running fails, a module fixture that does fails the run at its end, and a
real-log test skipped for want of the logs is counted in the summary.

"""

import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import uuid

import pytest

_TEST_DIR = pathlib.Path(__file__).resolve().parent

_SUITE = """
import subprocess
import sys

import pytest

CHILD = [sys.executable, '-c', 'import time; time.sleep(120)', {marker!r}]


def test_leaves_a_child():
    subprocess.Popen(CHILD)


@pytest.fixture(scope='module')
def leaky():
    subprocess.Popen(CHILD)
    yield


def test_with_a_leaky_module_fixture(leaky):
    pass


@pytest.mark.data
def test_needs_the_logs():
    pass


def test_clean():
    subprocess.run([sys.executable, '-c', 'pass'], check=True)
"""


def _kill_marked(marker: str) -> None:
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes()
        except OSError:
            continue
        if marker.encode() in cmdline:
            try:
                os.kill(int(entry.name), signal.SIGKILL)
            except OSError:
                pass


@pytest.mark.parametrize('workers', [[], ['-n', '2']], ids=['one process', 'xdist'])
def test_the_suite_checks_fail_the_run(tmp_path: pathlib.Path, workers: list[str]) -> None:
    marker = f'imgp-leak-{uuid.uuid4().hex}'
    (tmp_path / 'test_leaks.py').write_text(textwrap.dedent(_SUITE.format(marker=marker)))
    (tmp_path / 'pytest.ini').write_text('[pytest]\nmarkers =\n    data: needs the logs\n')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(_TEST_DIR), os.environ.get('PYTHONPATH', '')]),
        IMGP_DATA_DIR=str(tmp_path / 'no-logs-here'), COLUMNS='400',  # summaries whole
        IMGP_TEST_CHILD_GRACE='0.5')  # the leaks here never end: no need to wait 5 s
    try:
        run = subprocess.run([sys.executable, '-m', 'pytest', '-p', 'conftest', '-p',
                              'no:cacheprovider', '-p', 'no:randomly', '-rA', *workers,
                              str(tmp_path)], cwd=tmp_path, env=env, capture_output=True,
                             text=True, timeout=300)
    finally:
        _kill_marked(marker)
    out = run.stdout + run.stderr
    assert run.returncode == 1, out
    assert 'test_leaves_a_child left processes running' in out, out
    # reported as an error of the run (a worker's own exit status would not reach the end)
    assert any(line.startswith('ERROR') and 'leftover child processes after the run' in line
               for line in out.splitlines()), out
    assert '1 real-log tests (marker "data") skipped' in out, out
    assert 'PASSED' in out and 'test_clean' in out, out


def test_no_two_test_modules_share_a_name() -> None:
    # The test folders have no __init__.py (pytest's rootdir import mode): two modules of the
    # same name in two folders fail collection with "import file mismatch", which only shows
    # when both are collected in one process (a clean-clone run found test_live_view twice).
    names: dict[str, list[str]] = {}
    for path in sorted(_TEST_DIR.rglob('test_*.py')):
        names.setdefault(path.name, []).append(str(path.relative_to(_TEST_DIR)))
    assert {n: p for n, p in names.items() if len(p) > 1} == {}
