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
Suite-wide checks: no test leaves a child process behind, and real-log skips are counted.

The real CARMEN logs live outside the repository (``../shared/data`` or ``$IMGP_DATA_DIR``);
CI has them. Where they are absent every ``data``-marked test is skipped up front with one
reason, and the terminal summary says how many were, so a clean clone never hides it.

"""

from __future__ import annotations

import os
import pathlib
import sys
import time
from typing import Iterator

import pytest

# ``python -m pytest`` from the worktree root and ``colcon test`` from the build folder both
# import the package from this source tree and the helpers (``golden_cases``) from test/.
_TEST_DIR = pathlib.Path(__file__).resolve().parent
for _path in (str(_TEST_DIR.parent), str(_TEST_DIR)):
    if _path not in sys.path:
        sys.path.insert(0, _path)

DATA_SKIP = 'real CARMEN logs not found'


def _children(pid: int) -> set[int]:
    """Return the pids of every live descendant of ``pid`` (from ``/proc``)."""
    parents: dict[int, int] = {}
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
        except OSError:
            continue
        # The command name may hold spaces and parentheses: fields start after the last ')'.
        fields = stat[stat.rfind(')') + 2:].split()
        if fields[0] != 'Z':  # a zombie has ended; only its exit status is left
            parents[int(entry.name)] = int(fields[1])
    # multiprocessing's resource tracker lives as long as the interpreter that started it,
    # by design; it ends with the test process.
    helpers = {pid for pid in parents if 'multiprocessing.resource_tracker' in _command(pid)}
    parents = {c: p for c, p in parents.items() if c not in helpers}
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {c for c, p in parents.items() if p in frontier} - found
        found |= frontier
    return found


def _command(pid: int) -> str:
    try:
        raw = pathlib.Path(f'/proc/{pid}/cmdline').read_bytes()
    except OSError:
        return '?'
    return raw.replace(b'\0', b' ').decode(errors='replace').strip()


#: how long [s] a test's children may take to end after it; the suite's own checks
#: (test_suite_checks.py) run their small suite with less, to spend less time sleeping
CHILD_GRACE = float(os.environ.get('IMGP_TEST_CHILD_GRACE', '5.0'))


@pytest.fixture(autouse=True)
def no_leftover_processes(request: pytest.FixtureRequest) -> Iterator[None]:
    """Fail a test after which a child process is still running that was not there before."""
    before = _children(os.getpid())
    yield
    # Module-scoped fixtures own their processes until the module ends: their children were
    # there before the test started, so only what the test itself started counts here.
    deadline = time.monotonic() + CHILD_GRACE
    left = _children(os.getpid()) - before
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = _children(os.getpid()) - before
    if left:
        listing = '; '.join(f'{pid}: {_command(pid)}' for pid in sorted(left))
        pytest.fail(f'{request.node.nodeid} left processes running: {listing}')


@pytest.fixture(scope='session', autouse=True)
def no_leftover_processes_at_the_end() -> Iterator[None]:
    """
    Fail the run when anything the suite started (e.g. a fixture's node) is still alive.

    A session fixture, torn down after every module fixture: its error is reported with the
    last test, which fails the run under pytest-xdist as well (a worker's exit status is not
    passed on to the controller, so a ``pytest_sessionfinish`` check would go unseen there).

    """
    yield
    deadline = time.monotonic() + CHILD_GRACE
    left = _children(os.getpid())
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = _children(os.getpid())
    if left:
        listing = '; '.join(f'{pid}: {_command(pid)}' for pid in sorted(left))
        pytest.fail(f'leftover child processes after the run: {listing}')


def _data_dir() -> pathlib.Path:
    from imgp_mapping.files.logs.carmen import data_dir

    return data_dir()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip every ``data`` test up front where the real logs are absent."""
    folder = _data_dir()
    if folder.is_dir():
        return
    marker = pytest.mark.skip(reason=f'{DATA_SKIP} in {folder} (set IMGP_DATA_DIR)')
    for item in items:
        if item.get_closest_marker('data') is not None:
            item.add_marker(marker)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    """Fail a test that skips for want of the real logs but lacks the ``data`` marker."""
    outcome = yield
    report = outcome.get_result()
    if report.skipped and item.get_closest_marker('data') is None \
            and isinstance(report.longrepr, tuple) and 'IMGP_DATA_DIR' in report.longrepr[2]:
        report.outcome = 'failed'
        report.longrepr = (f'{item.nodeid} skips without the real logs but has no '
                           f'@pytest.mark.data: {report.longrepr[2]}')


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    """Say how many real-log tests did not run, and where the logs were looked for."""
    # Counted from the reports, which reach the controller under pytest-xdist too (the
    # collection hook above runs in the workers there).
    skipped = [r for r in terminalreporter.stats.get('skipped', [])
               if isinstance(r.longrepr, tuple) and DATA_SKIP in str(r.longrepr[2])]
    if skipped:
        terminalreporter.write_line(
            f'{len(skipped)} real-log tests (marker "data") skipped: {DATA_SKIP} in '
            f'{_data_dir()}; CI runs them', yellow=True, bold=True)
