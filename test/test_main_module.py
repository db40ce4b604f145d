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

"""``python3 -m imgp_mapping`` exits with the command's code; imported, it runs nothing."""

from __future__ import annotations

import importlib
import pathlib
import subprocess
import sys

from imgp_mapping import cli

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _run(*args: str, cwd: pathlib.Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'imgp_mapping', *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def test_imported_it_dispatches_nothing(monkeypatch) -> None:
    calls: list[object] = []
    monkeypatch.setattr(cli, 'main', lambda *a: calls.append(a) or 7)
    monkeypatch.delitem(sys.modules, 'imgp_mapping.__main__', raising=False)
    module = importlib.import_module('imgp_mapping.__main__')
    assert calls == [] and module.main is cli.main


def test_the_exit_code_is_the_command_s(tmp_path) -> None:
    ok = _run('params', '--defaults', 'simulator')
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout == (ROOT / 'config' / 'simulator.yaml').read_text()
    # no command: the usage and 2; an unknown one: argparse's 2
    none = _run()
    assert none.returncode == 2 and none.stdout.startswith('usage: python3 -m imgp_mapping')
    bad = _run('nope')
    assert bad.returncode == 2 and "invalid choice: 'nope'" in bad.stderr
    # a command's own refusal (an output folder that is a file) comes back as its code
    taken = tmp_path / 'taken'
    taken.write_text('a file')
    refused = _run('map-log', str(tmp_path / 'missing.log'), '--out', str(taken))
    assert refused.returncode == 2 and 'map-log:' in refused.stderr
