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
A reader for CARMEN laser logs (plain text or gzip), the format of the Radish datasets.

Only ``FLASER`` lines become scans::

    FLASER n r_1 ... r_n x y theta odom_x odom_y odom_theta ipc_timestamp ipc_hostname
        logger_timestamp

with ranges in metres and ``x y theta`` the (scan-matched) laser pose in the world frame.
Lines starting with ``#``, ``PARAM``, ``ODOM``, ``SYNC``, ``NEFF`` (and any other message
type) are skipped, and so are malformed ``FLASER`` lines; :class:`CarmenLog` counts both.

Conventions
-----------
Beam angles
    the line does not carry the field of view. The default convention ``'closed'`` spreads
    ``n`` beams over a closed 180-degree fan, beam ``i`` at ``-pi/2 + i * pi / (n - 1)``
    relative to ``theta`` (first and last beam at -90 and +90 degrees, 1 degree steps for
    ``n = 181``, 180/179 degrees for ``n = 180``). ``'half_open'`` puts beam ``i`` at
    ``-pi/2 + i * pi / n``, the convention of the Hilbert-maps code used by the held-out
    protocol (:mod:`imgp_mapping.eval.heldout`). ``fov`` changes the fan's width.
No return
    each site's laser reports a fixed cap reading (ACES 50.0 m, Intel 81.83 m, Freiburg 079
    81.91 m) when a beam returns nothing. Readings ``>= cap`` become ``+inf`` (REP 117: no
    return). ``cap='auto'`` (the default) takes the log's maximum reading as the cap if it
    occurs at least ``AUTO_CAP_MIN_COUNT`` times (a real return is not repeated to the
    centimetre that often), minus ``CAP_TOLERANCE``; otherwise the log has no cap. A fixed cap
    is a float; ``DEFAULT_CAP`` = 49.95 m gives the same result as ``'auto'`` on the three
    shipped logs (ACES has genuine returns up to 49.91 m, so 49.9 would be too low).
    ``cap=None`` keeps every reading finite.
Timestamps
    ``stamp`` is the logger timestamp (the last field, seconds since the log started or
    Unix time, depending on the site); ``ipc_timestamp`` is kept too.
Range limits
    the line carries none. ``range_min`` is 0; ``range_max`` is the cap (readings at it are
    already ``+inf``), or without one the longest reading of the log (at least 1 m), so that
    every finite reading is a return.

The reader implements :class:`~imgp_mapping.files.logs.base.ScanLog` and is registered as
``'carmen'`` in :mod:`imgp_mapping.files.logs.registry`.

"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
import gzip
import math
import os
from pathlib import Path
from typing import Any, Iterator, Literal, Mapping, Sequence

from imgp_mapping.files.logs.base import LogError, LogScan
import numpy as np
from numpy.typing import NDArray

__all__ = ['AUTO_CAP_MIN_COUNT', 'AngleConvention', 'CAP_TOLERANCE', 'CarmenError', 'CarmenLog',
           'CarmenScan', 'DEFAULT_CAP', 'SUFFIXES', 'beam_angles', 'data_dir', 'iter_carmen',
           'read_carmen', 'sniff']

AngleConvention = Literal['closed', 'half_open']
ANGLE_CONVENTIONS: tuple[str, ...] = ('closed', 'half_open')

#: fixed cap that separates no-return readings from returns on the shipped logs [m]
DEFAULT_CAP = 49.95
#: the auto cap sits this far below the log's maximum reading [m]
CAP_TOLERANCE = 0.005
#: the maximum reading must occur this often to count as a cap under ``cap='auto'``
AUTO_CAP_MIN_COUNT = 10

#: message types that are not scans; counted under their own name
KNOWN_SKIPPED: tuple[str, ...] = ('#', 'PARAM', 'ODOM', 'SYNC', 'NEFF')
#: message types that mark a file as a CARMEN log when one opens it
SNIFF_TYPES: tuple[str, ...] = KNOWN_SKIPPED[1:] + (
    'FLASER', 'RLASER', 'TRUEPOS', 'ROBOTLASER1', 'RAWLASER1')
#: file names of CARMEN logs (plain or gzip)
SUFFIXES: tuple[str, ...] = ('.log', '.clf', '.log.gz', '.clf.gz')


class CarmenError(LogError):
    """A CARMEN log that cannot be read, or invalid reader options."""


@dataclass(frozen=True)
class CarmenScan(LogScan):
    """
    One ``FLASER`` scan: a :class:`~imgp_mapping.files.logs.base.LogScan` and what else it logs.

    ``index`` counts the log's valid ``FLASER`` lines, ``pose`` is the corrected laser pose,
    ``stamp`` the logger timestamp [s] and ``ranges`` are ``+inf`` at or above the cap.

    Attributes
    ----------
    ipc_timestamp
        IPC timestamp [s].
    odom
        odometry pose ``(x [m], y [m], theta [rad])`` as logged (uncorrected).

    """

    ipc_timestamp: float = math.nan
    odom: tuple[float, float, float] = (math.nan, math.nan, math.nan)

    @property
    def timestamp(self) -> float:
        """Return the logger timestamp [s] (the ``stamp``)."""
        return self.stamp


@dataclass(frozen=True)
class CarmenLog:
    """
    The scans of a log and what was skipped.

    Iterating, indexing and ``len`` act on the scans.

    Attributes
    ----------
    path
        the file read.
    scans
        the scans in ``FLASER`` order.
    cap
        no-return threshold used [m] (``None``: no cap).
    skipped
        number of lines skipped per message type (``'malformed'`` for bad ``FLASER`` lines,
        ``'other'`` for unknown message types, ``'blank'`` for empty lines).
    max_return
        longest finite reading kept [m] (0 without scans).

    """

    path: str
    scans: tuple[CarmenScan, ...]
    cap: float | None
    skipped: dict[str, int]
    max_return: float

    def __len__(self) -> int:
        return len(self.scans)

    def __iter__(self) -> Iterator[CarmenScan]:
        return iter(self.scans)

    def __getitem__(self, i: int) -> CarmenScan:
        return self.scans[i]

    @property
    def notes(self) -> Mapping[str, Any]:
        """Return the cap used [m] and the skipped-line counts, as report fields."""
        return {'cap_m': self.cap, 'skipped_lines': self.skipped}

    @property
    def n_beams(self) -> int:
        """Return the number of beams over all scans."""
        return sum(s.n_beams for s in self.scans)


def data_dir() -> Path:
    """
    Return the folder of the real logs.

    ``$IMGP_DATA_DIR`` if set, else ``../shared/data`` relative to the source tree's root
    (the folder above the ``imgp_mapping`` package). The folder may not exist.
    """
    env = os.environ.get('IMGP_DATA_DIR')
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3].parent / 'shared' / 'data'


def beam_angles(n: int, *, fov: float = math.pi,
                convention: AngleConvention = 'closed') -> NDArray[np.float64]:
    """
    Return the ``(n,)`` beam angles of a fan centred on the laser's x axis [rad].

    ``'closed'``: beam ``i`` at ``-fov/2 + i * fov / (n - 1)``; ``'half_open'``: at
    ``-fov/2 + i * fov / n``.
    """
    if n < 1:
        msg = f'need at least one beam, got {n!r}'
        raise CarmenError(msg)
    if not (math.isfinite(fov) and 0 < fov <= 2 * math.pi):
        msg = f'fov must be in (0, 2 pi], got {fov!r}'
        raise CarmenError(msg)
    if convention not in ANGLE_CONVENTIONS:
        msg = f'convention must be one of {ANGLE_CONVENTIONS}, got {convention!r}'
        raise CarmenError(msg)
    step = fov / n if convention == 'half_open' or n == 1 else fov / (n - 1)
    return np.asarray(-0.5 * fov + np.arange(n) * step, dtype=np.float64)


def _open_text(path: str | os.PathLike[str]) -> Iterator[str]:
    with open(path, 'rb') as raw:
        magic = raw.read(2)
    if magic == b'\x1f\x8b':
        with gzip.open(path, 'rt', encoding='ascii', errors='replace') as f:
            yield from f
    else:
        with open(path, encoding='ascii', errors='replace') as f:
            yield from f


def _parse_flaser(tokens: list[str]) -> tuple[NDArray[np.float64], tuple[float, ...],
                                              float, float] | None:
    """Return ``(ranges, pose + odom, ipc_timestamp, logger_timestamp)`` or None if malformed."""
    try:
        n = int(tokens[1])
    except (IndexError, ValueError):
        return None
    # n readings, 6 pose values, ipc timestamp, hostname, logger timestamp
    if n < 1 or len(tokens) != n + 11:
        return None
    try:
        ranges = np.array(tokens[2:2 + n], dtype=float)
        poses = tuple(float(t) for t in tokens[2 + n:8 + n])
        ipc = float(tokens[8 + n])
        logger = float(tokens[10 + n])
    except ValueError:
        return None
    if not (np.all(np.isfinite(ranges)) and all(math.isfinite(v) for v in poses[:3])):
        return None
    return ranges, poses, ipc, logger


def _raw_scans(path: str | os.PathLike[str], skipped: Counter[str]) -> Iterator[
        tuple[NDArray[np.float64], tuple[float, ...], float, float]]:
    for line in _open_text(path):
        tokens = line.split()
        if not tokens:
            skipped['blank'] += 1
            continue
        head = tokens[0]
        if head.startswith('#'):
            skipped['#'] += 1
            continue
        if head != 'FLASER':
            skipped[head if head in KNOWN_SKIPPED else 'other'] += 1
            continue
        parsed = _parse_flaser(tokens)
        if parsed is None:
            skipped['malformed'] += 1
            continue
        yield parsed


def _check_cap(cap: float | str | None) -> None:
    if cap is None or cap == 'auto':
        return
    if isinstance(cap, str) or not (math.isfinite(cap) and cap > 0):
        msg = f"cap must be a float > 0, 'auto' or None, got {cap!r}"
        raise CarmenError(msg)


def _make_scan(index: int, raw: tuple[NDArray[np.float64], tuple[float, ...], float, float],
               cap: float | None, fov: float, convention: AngleConvention,
               range_max: float) -> CarmenScan:
    ranges, poses, ipc, logger = raw
    if cap is not None:
        ranges = np.where(ranges >= cap, np.inf, ranges)
    ranges.setflags(write=False)
    angles = beam_angles(ranges.shape[0], fov=fov, convention=convention)
    angles.setflags(write=False)
    return CarmenScan(index=index, stamp=logger, pose=(poses[0], poses[1], poses[2]),
                      angles=angles, ranges=ranges, range_max=range_max, ipc_timestamp=ipc,
                      odom=(poses[3], poses[4], poses[5]))


def iter_carmen(path: str | os.PathLike[str], *, cap: float | None = DEFAULT_CAP,
                fov: float = math.pi, convention: AngleConvention = 'closed',
                skipped: Counter[str] | None = None) -> Iterator[CarmenScan]:
    """
    Yield the scans of a log one by one, with a fixed cap (streaming; no ``'auto'``).

    Parameters
    ----------
    path
        a CARMEN log, plain or gzip (detected from the content).
    cap
        readings ``>= cap`` become ``+inf`` [m]; ``None`` keeps them.
    fov
        field of view of the fan [rad].
    convention
        ``'closed'`` or ``'half_open'`` beam angles (module docstring).
    skipped
        if given, counts skipped lines per message type.

    Streaming, the log's longest reading is not known: ``range_max`` is the cap, or ``inf``
    without one.

    """
    _check_cap(cap)
    if isinstance(cap, str):
        msg = "iter_carmen streams and cannot use cap='auto'; use read_carmen"
        raise CarmenError(msg)
    beam_angles(1, fov=fov, convention=convention)
    counter: Counter[str] = Counter() if skipped is None else skipped
    used = None if cap is None else float(cap)
    for index, raw in enumerate(_raw_scans(path, counter)):
        yield _make_scan(index, raw, used, fov, convention, math.inf if used is None else used)


def _auto_cap(ranges: Sequence[NDArray[np.float64]]) -> float | None:
    if not ranges:
        return None
    top = max(float(r.max()) for r in ranges)
    count = sum(int(np.count_nonzero(r == top)) for r in ranges)
    return top - CAP_TOLERANCE if count >= AUTO_CAP_MIN_COUNT else None


def read_carmen(path: str | os.PathLike[str], *, cap: float | str | None = 'auto',
                fov: float = math.pi, convention: AngleConvention = 'closed') -> CarmenLog:
    """
    Read every scan of a CARMEN log.

    Parameters
    ----------
    path
        a CARMEN log, plain or gzip (detected from the content).
    cap
        ``'auto'`` (the log's repeated maximum reading), a threshold [m] (readings ``>= cap``
        become ``+inf``), or ``None`` (no cap); see the module docstring.
    fov
        field of view of the fan [rad].
    convention
        ``'closed'`` (beam ``i`` at ``-fov/2 + i fov/(n-1)``) or ``'half_open'``
        (``-fov/2 + i fov/n``).

    Returns
    -------
    CarmenLog
        the scans, the cap used and the skipped-line counts.

    """
    _check_cap(cap)
    beam_angles(1, fov=fov, convention=convention)
    if not os.path.isfile(path):
        msg = f'no such log file: {os.fspath(path)!r}'
        raise CarmenError(msg)
    skipped: Counter[str] = Counter()
    raws = list(_raw_scans(path, skipped))
    used: float | None
    if cap == 'auto':
        used = _auto_cap([r[0] for r in raws])
    else:
        used = None if cap is None else float(cap)
    kept = [r[0] if used is None else r[0][r[0] < used] for r in raws]
    max_return = max((float(r.max()) for r in kept if r.size), default=0.0)
    # the range-limit rule: readings at the cap are no returns; without a cap all are returns
    range_max = used if used is not None else max(max_return, 1.0)
    scans = tuple(_make_scan(i, raw, used, fov, convention, range_max)
                  for i, raw in enumerate(raws))
    return CarmenLog(path=os.fspath(path), scans=scans, cap=used, skipped=dict(skipped),
                     max_return=max_return)


def sniff(path: str | os.PathLike[str], *, lines: int = 20) -> bool:
    """Return True if one of the first non-blank ``lines`` of the file is a CARMEN message."""
    try:
        seen = 0
        for line in _open_text(path):
            tokens = line.split()
            if not tokens:
                continue
            if tokens[0] in SNIFF_TYPES:
                return True
            seen += 1
            if seen >= lines:
                break
    except (OSError, EOFError, UnicodeDecodeError):
        return False
    return False
