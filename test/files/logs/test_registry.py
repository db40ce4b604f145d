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

"""Tests of the log registry: the format picked by the file, options by format name."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from imgp_mapping.files.logs import registry
from imgp_mapping.files.logs.base import LogError, LogScan
from imgp_mapping.files.logs.registry import detect_format, LogFormat, open_log
import numpy as np
import pytest

FLASER = 'FLASER 3 1.0 2.0 3.0 0.5 -0.5 0.1 0.5 -0.5 0.1 10.0 host 10.5\n'


@dataclass(frozen=True)
class _CsvLog:
    path: str
    scans: Sequence[LogScan]
    notes: Mapping[str, Any]

    def __len__(self) -> int:
        return len(self.scans)


def _read_csv(path: str, **options: Any) -> _CsvLog:
    rows = [list(map(float, line.split(','))) for line in Path(path).read_text().splitlines()]
    scans = [LogScan(index=i, stamp=r[0], pose=(r[1], r[2], r[3]), angles=np.array([0.0]),
                     ranges=np.array([r[4]]), range_max=options.get('range_max', 30.0))
             for i, r in enumerate(rows)]
    return _CsvLog(path, scans, {'rows': len(rows)})


def test_format_by_suffix_or_by_content(tmp_path: Path) -> None:
    named, unnamed, other = tmp_path / 'a.clf', tmp_path / 'a.txt', tmp_path / 'b.txt'
    named.write_text('')
    unnamed.write_text('# a log\n' + FLASER)
    other.write_text('hello\n')
    assert detect_format(named) == 'carmen' and detect_format(unnamed) == 'carmen'
    with pytest.raises(LogError, match='cannot tell the format'):
        detect_format(other)
    with pytest.raises(LogError, match='no such log file'):
        open_log(tmp_path / 'missing.log')
    with pytest.raises(LogError, match="got 'bag'"):
        open_log(unnamed, log_format='bag')


def test_options_go_to_the_files_format_only(tmp_path: Path) -> None:
    path = tmp_path / 'a.txt'
    path.write_text(FLASER)
    closed = open_log(path, options={'carmen': {'convention': 'closed'}, 'csv': {'x': 1}})
    half = open_log(path, options={'carmen': {'convention': 'half_open'}})
    np.testing.assert_allclose(closed.scans[0].angles, [-np.pi / 2, 0.0, np.pi / 2])
    np.testing.assert_allclose(half.scans[0].angles, [-np.pi / 2, -np.pi / 6, np.pi / 6])
    assert len(closed) == 1 and closed.notes['cap_m'] is None


def test_a_new_format_is_one_entry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.FORMATS, 'csv', LogFormat('csv', ('.csv',), lambda p: False,
                                                           _read_csv))
    path = tmp_path / 'scans.csv'
    path.write_text('0.0,1,2,0.5,3.0\n0.1,1,2,0.6,4.0\n')
    log = open_log(path, options={'csv': {'range_max': 5.0}, 'carmen': {'convention': 'x'}})
    assert len(log) == 2 and log.notes == {'rows': 2}
    assert [s.range_max for s in log.scans] == [5.0, 5.0]
