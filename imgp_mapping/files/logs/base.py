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
The scan-log interface: what every log reader returns, and the rules that select from a log.

A reader turns a file into a :class:`ScanLog`: its scans in order, each a frozen
:class:`LogScan` (stamp, laser pose, beam angles and readings of that scan, and its range
limits), plus notes on what it found for the report. Nothing here assumes a format: every scan
carries its own angles and limits, as a ``sensor_msgs/LaserScan`` does. Readers are registered
by name in :mod:`imgp_mapping.files.logs.registry`; CARMEN is
:mod:`imgp_mapping.files.logs.carmen`.

The selection rules of ``map-log``, ``demo --log`` and the simulator live here once:
:func:`parse_ranges` reads ``--exclude``, :func:`select_scans` leaves out the excluded (and
held-out) scans and keeps every ``--scan-stride``-th of the rest, :func:`log_beams` turns the
chosen scans into beams under the range limits, every ``--beam-stride``-th beam, and offers
each scan's beams to an :class:`~imgp_mapping.geometry.admission.Admission` rule when given
one (``map-log --admission``), after the strides.

"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Iterable, Mapping, Protocol, Sequence

from imgp_mapping.geometry.admission import Admission
from imgp_mapping.geometry.observations import Beams, concat_beams, scan_to_beams
import numpy as np
from numpy.typing import NDArray

__all__ = ['LogError', 'LogScan', 'ScanLog', 'log_beams', 'parse_ranges', 'select_scans']


class LogError(ValueError):
    """A log that cannot be read, or invalid selection options."""


@dataclass(frozen=True)
class LogScan:
    """
    One laser scan of a log.

    Attributes
    ----------
    index
        0-based position among the log's scans.
    stamp
        time of the scan [s] (the log's clock).
    pose
        laser pose ``(x [m], y [m], theta [rad])`` in the world frame.
    angles
        ``(n,)`` beam angles relative to ``theta`` [rad].
    ranges
        ``(n,)`` readings [m]; ``+inf`` for no return (REP 117).
    range_min
        shortest valid reading [m].
    range_max
        longest valid reading [m]; longer finite readings are dropped.

    """

    index: int
    stamp: float
    pose: tuple[float, float, float]
    angles: NDArray[np.float64] = field(repr=False)
    ranges: NDArray[np.float64] = field(repr=False)
    range_min: float = 0.0
    range_max: float = math.inf

    @property
    def n_beams(self) -> int:
        """Return the number of beams."""
        return int(self.ranges.shape[0])


class ScanLog(Protocol):
    """The scans of a log file, as every reader returns them."""

    @property
    def path(self) -> str:
        """Return the file read."""
        ...

    @property
    def scans(self) -> Sequence[LogScan]:
        """Return the scans, in the log's order."""
        ...

    @property
    def notes(self) -> Mapping[str, Any]:
        """Return what the reader reports about the file (JSON-ready report fields)."""
        ...

    def __len__(self) -> int:
        """Return the number of scans."""
        ...


def parse_ranges(text: str) -> tuple[tuple[int, int], ...]:
    """Parse ``'394-433,864-903,7'`` into inclusive ``(first, last)`` scan-index pairs."""
    out: list[tuple[int, int]] = []
    for part in text.split(','):
        part = part.strip()
        if not part:
            continue
        try:
            if '-' in part:
                a, b = (int(v) for v in part.split('-', 1))
            else:
                a = b = int(part)
        except ValueError:
            msg = f'bad scan range {part!r} (want FIRST-LAST or INDEX)'
            raise LogError(msg) from None
        if a < 0 or b < a:
            msg = f'bad scan range {part!r} (need 0 <= first <= last)'
            raise LogError(msg)
        out.append((a, b))
    return tuple(out)


def select_scans(n_scans: int, *, exclude: Iterable[tuple[int, int]] = (),
                 leave_out: NDArray[np.intp] | Sequence[int] = (),
                 scan_stride: int = 1) -> NDArray[np.intp]:
    """
    Return the ``(k,)`` sorted indices of the scans chosen for mapping.

    Scans in the inclusive ranges ``exclude`` and the indices ``leave_out`` (the held-out
    scans) are left out, then every ``scan_stride``-th of the rest is kept.
    """
    if scan_stride < 1:
        msg = f'scan_stride must be >= 1, got {scan_stride!r}'
        raise LogError(msg)
    keep = np.ones(n_scans, dtype=bool)
    for a, b in exclude:
        keep[a:b + 1] = False
    keep[np.asarray(leave_out, dtype=np.intp)] = False
    return np.flatnonzero(keep)[::scan_stride]


def log_beams(scans: Iterable[LogScan], *, range_min: float, max_range: float | None = None,
              no_return_range: float = 0.0, beam_stride: int = 1,
              admission: Admission | None = None) -> Beams:
    """
    Turn scans into beams (:func:`~imgp_mapping.geometry.observations.scan_to_beams`).

    Parameters
    ----------
    scans
        the chosen scans.
    range_min
        shortest valid reading [m]; a scan's own ``range_min`` wins where it is longer.
    max_range
        longest reading used as a return [m]; None: each scan's ``range_max``.
    no_return_range
        free length of a no-return beam [m]; 0 drops such beams, ``inf`` frees them to the
        range limit (``max_range``, else the scan's ``range_max``).
    beam_stride
        keep every ``beam_stride``-th beam of a scan.
    admission
        offered each scan's beams (after the strides) and keeps those it admits; its
        ``offered`` / ``admitted`` / ``rejected`` counters say how many. None: keep all.

    """
    parts = []
    for scan in scans:
        ranges = scan.ranges
        if no_return_range == 0:
            ranges = np.where(np.isposinf(ranges), np.nan, ranges)
        beams = scan_to_beams(
            scan.pose, scan.angles, ranges, range_min=max(range_min, scan.range_min),
            range_max=float(scan.range_max if max_range is None else max_range),
            no_return_range=(no_return_range if 0 < no_return_range < math.inf
                             else None),
            beam_stride=beam_stride)
        if admission is not None:
            beams = admission.admit(beams)
        parts.append(beams)
    return concat_beams(parts)
