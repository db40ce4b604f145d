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
Every Python file starts with the package's Apache-2.0 header (what ament_copyright checks).

ament_copyright itself is not on PyPI (neither as ``ament-copyright`` nor as
``ros-jazzy-ament-copyright``), so the test that imported it skipped on every machine this
project runs on. This check runs everywhere: it compares the first lines of each file with the
header of ``setup.py``, word for word, apart from the year.
"""

from __future__ import annotations

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
FOLDERS = ('imgp_mapping', 'launch', 'test')
YEAR = re.compile(r'^# Copyright (\d{4}) The imgp_mapping Authors$')


def header_lines(path: pathlib.Path) -> list[str]:
    """Return the leading comment block of a file (after a shebang), without the year."""
    lines = path.read_text(encoding='utf-8').splitlines()
    if lines and lines[0].startswith('#!'):
        lines = lines[1:]
    block = []
    for line in lines:
        if not line.startswith('#'):
            break
        block.append(YEAR.sub('# Copyright YEAR The imgp_mapping Authors', line))
    return block


def sources() -> list[pathlib.Path]:
    """Return setup.py and every ``.py`` file under the package, launch and test folders."""
    files = [ROOT / 'setup.py']
    for folder in FOLDERS:
        files += sorted((ROOT / folder).rglob('*.py'))
    return [f for f in files if '__pycache__' not in f.parts]


@pytest.mark.copyright
@pytest.mark.linter
def test_copyright():
    want = header_lines(ROOT / 'setup.py')
    assert len(want) == 13 and 'Apache License, Version 2.0' in want[2], want
    wrong = [str(f.relative_to(ROOT)) for f in sources() if header_lines(f)[:len(want)] != want]
    assert not wrong, f'files without the Apache-2.0 header: {wrong}'


def test_the_check_sees_a_missing_header(tmp_path):
    bare = tmp_path / 'bare.py'
    bare.write_text('"""No header."""\n')
    other = tmp_path / 'other.py'
    other.write_text('# Copyright 2026 Someone Else\n#\n# MIT License\n')
    want = header_lines(ROOT / 'setup.py')
    assert header_lines(bare) != want and header_lines(other)[:len(want)] != want
