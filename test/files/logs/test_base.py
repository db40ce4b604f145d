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

"""Tests of the scan-log interface: the selection rules and the beams of chosen scans."""

from __future__ import annotations

import math

from hypothesis import given, strategies as st
from imgp_mapping.files.logs.base import (log_beams, LogError, LogScan, parse_ranges,
                                          select_scans)
from imgp_mapping.geometry.observations import scan_to_beams
import numpy as np
import pytest


def _scan(i: int, angles: list[float], ranges: list[float], *, range_min: float = 0.0,
          range_max: float = 10.0) -> LogScan:
    return LogScan(index=i, stamp=float(i), pose=(float(i), 0.0, 0.5), angles=np.array(angles),
                   ranges=np.array(ranges), range_min=range_min, range_max=range_max)


def test_parse_ranges() -> None:
    assert parse_ranges('394-433, 864-903,7,') == ((394, 433), (864, 903), (7, 7))
    assert parse_ranges('') == ()
    for bad in ('5-3', 'a-b', '-4'):
        with pytest.raises(LogError, match='bad scan range'):
            parse_ranges(bad)


def test_select_scans_excludes_leaves_out_then_strides() -> None:
    chosen = select_scans(20, exclude=((2, 4), (10, 10)), leave_out=[0, 15], scan_stride=3)
    rest = [i for i in range(20) if i not in (0, 2, 3, 4, 10, 15)]
    assert chosen.tolist() == rest[::3]
    assert select_scans(5).tolist() == [0, 1, 2, 3, 4]
    with pytest.raises(LogError, match='scan_stride must be >= 1, got 0'):
        select_scans(5, scan_stride=0)


@given(n=st.integers(0, 60), stride=st.integers(1, 7),
       ranges=st.lists(st.tuples(st.integers(0, 70), st.integers(0, 10)), max_size=4),
       held=st.lists(st.integers(0, 59), max_size=10))
def test_select_scans_is_the_stride_over_what_is_left(n, stride, ranges, held) -> None:
    exclude = [(a, a + k) for a, k in ranges]
    held = [h for h in held if h < n]
    chosen = select_scans(n, exclude=exclude, leave_out=held, scan_stride=stride)
    left = [i for i in range(n) if i not in held and not any(a <= i <= b for a, b in exclude)]
    assert chosen.tolist() == left[::stride]


def test_log_beams_use_each_scans_own_angles_and_limits() -> None:
    # two scans of different fans and limits, as a bag of LaserScan messages would give
    a = _scan(0, [-0.3, 0.0, 0.3], [1.0, math.inf, 2.0], range_max=5.0)
    b = _scan(1, [0.1, 0.2, 0.4], [0.05, 2.5, 4.0], range_min=0.1, range_max=3.0)
    beams = log_beams([a, b], range_min=0.02)
    ref_a = scan_to_beams(a.pose, a.angles, np.array([1.0, np.nan, 2.0]), range_min=0.02,
                          range_max=5.0)
    # b: its own range_min drops the 0.05 m reading, its range_max the 4 m one
    ref_b = scan_to_beams(b.pose, b.angles, b.ranges, range_min=0.1, range_max=3.0)
    np.testing.assert_allclose(beams.endpoints, np.concatenate([ref_a.endpoints,
                                                                ref_b.endpoints]))
    np.testing.assert_array_equal(beams.hit, np.concatenate([ref_a.hit, ref_b.hit]))
    # no_return_range 0 drops a's no-return beam
    assert len(beams) == 2 + 1 and beams.no_returns == 0
    np.testing.assert_allclose(beams.origins[2], b.pose[:2])


def test_log_beams_no_return_range_max_range_and_beam_stride() -> None:
    a = _scan(0, [-0.3, -0.1, 0.1, 0.3], [1.0, math.inf, 2.0, 6.0], range_max=8.0)
    free = log_beams([a], range_min=0.0, no_return_range=1.5)
    assert len(free) == 4 and free.no_returns == 1
    np.testing.assert_allclose(np.linalg.norm(free.endpoints[1] - free.origins[1]), 1.5)
    # a shorter max_range drops the 6 m reading
    short = log_beams([a], range_min=0.0, max_range=5.0)
    assert len(short) == 2 and short.returns == 2
    assert len(log_beams([a], range_min=0.0, beam_stride=2)) == 2
