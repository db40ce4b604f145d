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

"""Tests of the CARMEN log reader, on synthetic logs and on the shipped real logs."""

from __future__ import annotations

from collections import Counter
import gzip
import math
from pathlib import Path
import tempfile

from hypothesis import given, settings, strategies as st
from imgp_mapping.files.logs.base import LogError, LogScan
from imgp_mapping.files.logs.carmen import (beam_angles, CarmenError, data_dir, DEFAULT_CAP,
                                            iter_carmen, read_carmen, sniff)
import numpy as np
import pytest

LOGS = {'intel-corrected.log.gz': (910, 180, 81.83),
        'aces-corrected.log.gz': (440, 180, 50.0),
        'freiburg-079-corrected.log.gz': (4791, 360, 81.91)}


def _flaser(ranges: list[float], pose: tuple[float, float, float], stamp: float) -> str:
    x, y, t = pose
    body = ' '.join(f'{r:g}' for r in ranges)
    return (f'FLASER {len(ranges)} {body} {x} {y} {t} {x + 1} {y + 1} {t + 1} '
            f'{stamp} host {stamp + 0.5}\n')


def _write_log(path: Path, *, gz: bool) -> None:
    lines = ['# a comment\n', 'PARAM robot_laser on nohost 0\n',
             'ODOM 0 0 0 0 0 0 1.0 host 1.0\n', 'SYNC x\n', 'NEFF 12\n', '\n',
             _flaser([1.0, 2.0, 50.0], (0.5, -0.5, 0.1), 10.0),
             'FLASER 3 1.0 2.0 0 0 0 0 0 0 1 host 1\n',          # one reading short
             'FLASER x 1 2\n',                                   # bad count
             'FLASER 2 1.0 nan 0 0 0 0 0 0 1 host 1\n',          # non-finite reading
             'RLASER 1 1.0 0 0 0 0 0 0 1 host 1\n',
             _flaser([3.0, 50.0, 49.9], (1.0, 2.0, -0.2), 11.0)]
    lines += [_flaser([50.0, 50.0, 4.0], (0.0, 0.0, 0.0), 12.0 + i) for i in range(8)]
    text = ''.join(lines)
    if gz:
        with gzip.open(path, 'wt') as f:
            f.write(text)
    else:
        path.write_text(text)


@pytest.mark.parametrize('gz', [False, True])
def test_synthetic_log(tmp_path: Path, gz: bool) -> None:
    path = tmp_path / ('log.gz' if gz else 'log')
    _write_log(path, gz=gz)
    log = read_carmen(path)
    assert len(log) == 10
    assert [s.index for s in log] == list(range(10))
    assert log.skipped == {'#': 1, 'PARAM': 1, 'ODOM': 1, 'SYNC': 1, 'NEFF': 1, 'blank': 1,
                           'malformed': 3, 'other': 1}
    # 50.0 occurs 17 times: auto cap; 49.9 stays a return.
    assert log.cap == pytest.approx(49.995)
    first, second = log[0], log[1]
    np.testing.assert_array_equal(first.ranges, [1.0, 2.0, np.inf])
    np.testing.assert_array_equal(second.ranges, [3.0, np.inf, 49.9])
    assert log.max_return == pytest.approx(49.9)
    assert second.pose == (1.0, 2.0, -0.2)
    assert second.odom == (2.0, 3.0, pytest.approx(0.8))
    assert second.ipc_timestamp == 11.0 and second.timestamp == 11.5
    np.testing.assert_allclose(first.angles, [-math.pi / 2, 0.0, math.pi / 2])
    with pytest.raises(ValueError):
        first.ranges[0] = 0.0


def test_cap_options(tmp_path: Path) -> None:
    path = tmp_path / 'log'
    _write_log(path, gz=False)
    assert np.isfinite(read_carmen(path, cap=None)[0].ranges).all()
    low = read_carmen(path, cap=49.0)
    np.testing.assert_array_equal(low[1].ranges, [3.0, np.inf, np.inf])
    counter: Counter[str] = Counter()
    streamed = list(iter_carmen(path, skipped=counter))
    assert len(streamed) == 10 and counter['malformed'] == 3
    for a, b in zip(streamed, read_carmen(path)):
        np.testing.assert_array_equal(a.ranges, b.ranges)
    with pytest.raises(CarmenError):
        read_carmen(path, cap=-1.0)
    with pytest.raises(CarmenError):
        list(iter_carmen(path, cap='auto'))  # type: ignore[arg-type]
    with pytest.raises(CarmenError):
        read_carmen(tmp_path / 'missing.log')


def test_auto_cap_needs_repeats(tmp_path: Path) -> None:
    path = tmp_path / 'log'
    path.write_text(_flaser([1.0, 7.5], (0, 0, 0), 1.0))
    log = read_carmen(path)
    assert log.cap is None
    np.testing.assert_array_equal(log[0].ranges, [1.0, 7.5])


def test_beam_angles() -> None:
    np.testing.assert_allclose(beam_angles(181), np.deg2rad(np.arange(-90, 91)))
    half = beam_angles(180, convention='half_open')
    np.testing.assert_allclose(half, -math.pi / 2 + np.arange(180) * math.pi / 180)
    np.testing.assert_allclose(beam_angles(3, fov=math.pi / 2), [-math.pi / 4, 0, math.pi / 4])
    with pytest.raises(CarmenError):
        beam_angles(0)
    with pytest.raises(CarmenError):
        beam_angles(3, convention='open')  # type: ignore[arg-type]


@pytest.mark.data
@pytest.mark.parametrize('name', sorted(LOGS))
def test_real_logs(name: str) -> None:
    path = data_dir() / name
    if not path.is_file():
        pytest.skip(f'{path} not found (set IMGP_DATA_DIR)')
    scans, beams, cap_reading = LOGS[name]
    log = read_carmen(path)
    assert len(log) == scans
    assert {s.n_beams for s in log} == {beams}
    assert log.skipped.get('malformed', 0) == 0
    assert log.cap is not None and cap_reading - 0.01 < log.cap < cap_reading
    assert log.max_return < log.cap
    n_inf = sum(int(np.isposinf(s.ranges).sum()) for s in log)
    assert n_inf > 0
    # Logger timestamps are finite and span the log (Intel steps back by < 1 s a few times).
    stamps = np.array([s.timestamp for s in log])
    assert np.isfinite(stamps).all() and stamps[-1] > stamps[0]
    # The documented fixed cap agrees with the auto cap on every shipped log.
    fixed = read_carmen(path, cap=DEFAULT_CAP)
    for a, b in zip(log.scans[::50], fixed.scans[::50]):
        np.testing.assert_array_equal(a.ranges, b.ranges)


def test_scans_carry_the_interface_fields_and_the_range_limit(tmp_path: Path) -> None:
    path = tmp_path / 'log'
    _write_log(path, gz=False)
    log = read_carmen(path)
    assert all(isinstance(s, LogScan) for s in log) and issubclass(CarmenError, LogError)
    # readings at the cap are no returns: the cap is every scan's range limit
    assert {s.range_max for s in log} == {log.cap} and {s.range_min for s in log} == {0.0}
    assert log[1].stamp == log[1].timestamp == 11.5
    assert log.notes == {'cap_m': log.cap, 'skipped_lines': log.skipped}
    # without a cap every reading is a return: the limit is the longest one (at least 1 m)
    uncapped = read_carmen(path, cap=None)
    assert uncapped.max_return == 50.0
    assert {s.range_max for s in uncapped} == {50.0}
    assert {s.range_max for s in iter_carmen(path, cap=None)} == {math.inf}
    assert {s.range_max for s in iter_carmen(path, cap=40.0)} == {40.0}


def test_sniff_recognises_carmen_by_its_first_lines(tmp_path: Path) -> None:
    plain, packed, other = tmp_path / 'a.txt', tmp_path / 'b.bin', tmp_path / 'c.txt'
    _write_log(plain, gz=False)
    _write_log(packed, gz=True)
    other.write_text('x,y\n1,2\n')
    assert sniff(plain) and sniff(packed) and not sniff(other)
    assert not sniff(tmp_path / 'missing.log')


_READING = st.floats(0.0, 80.0, allow_nan=False).map(lambda v: round(v, 3))
_POSE = st.tuples(*[st.floats(-1e3, 1e3, allow_nan=False).map(lambda v: round(v, 4))] * 3)


@settings(max_examples=40, deadline=None)
@given(scans=st.lists(st.tuples(st.lists(_READING, min_size=1, max_size=12), _POSE),
                      max_size=6),
       junk=st.lists(st.sampled_from(['ODOM 1 2 3 0 0 0 1 h 1', 'FLASER 2 1', '# c', '']),
                     max_size=4))
def test_round_trip_of_written_scans(scans, junk) -> None:
    lines = [_flaser(r, pose, float(k)) for k, (r, pose) in enumerate(scans)]
    # junk lines go between the scans and must not shift them
    lines = [line for pair in zip(lines, junk + [''] * len(lines)) for line in
             (pair[0], pair[1] + '\n')]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'round.log'
        path.write_text(''.join(lines))
        log = read_carmen(path, cap=None)
    assert len(log) == len(scans)
    for scan, (ranges, pose) in zip(log, scans):
        np.testing.assert_allclose(scan.ranges, ranges)
        assert scan.pose == pytest.approx(pose) and scan.n_beams == len(ranges)
        np.testing.assert_allclose(scan.angles, beam_angles(len(ranges)))
        assert scan.range_max == max(log.max_return, 1.0)
