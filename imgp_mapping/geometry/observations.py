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
Laser scans to training observations (Alg. 1, lines 1-2).

A beam with a return at range ``r`` gives a hit point ``o + r d`` labelled +1 and a free
segment from ``o`` to ``stop_short`` metres before the hit; a beam with no return gives a free
segment of the maximum free range. In the paper's integral form a segment is labelled
``-length`` and its covariances carry length factors (``docs/design.md``, "Segment labels and
the integral kernel"); in the mean form it is labelled -1 and the kernel averages over the
segment instead.

Non-finite ranges follow REP 117: ``+inf`` is a beam with no return, ``-inf`` and NaN are
skipped; finite readings outside ``[range_min, range_max]`` are skipped.

"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
from numpy.typing import NDArray

#: how far off its beam's line a hit's second point sits [m] (``hit_weight``)
_BESIDE = 1e-6

__all__ = ['Beams', 'Observations', 'ObservationError', 'SegmentForm', 'scan_to_beams',
           'beams_to_observations', 'concat_beams']

SegmentForm = Literal['integral', 'mean']
SEGMENT_FORMS: tuple[str, ...] = ('integral', 'mean')


class ObservationError(ValueError):
    """Scan data that cannot become observations."""


@dataclass(frozen=True)
class Beams:
    """
    Laser beams in the world frame.

    Attributes
    ----------
    origins
        ``(n, 2)`` sensor positions [m].
    endpoints
        ``(n, 2)`` hit points, or the end of the free range for no return [m].
    hit
        ``(n,)`` True where the beam returned.

    """

    origins: NDArray[np.float64]
    endpoints: NDArray[np.float64]
    hit: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.hit.shape[0])

    @property
    def returns(self) -> int:
        """Return the number of beams with a return."""
        return int(np.count_nonzero(self.hit))

    @property
    def no_returns(self) -> int:
        """Return the number of beams without a return."""
        return len(self) - self.returns


def _empty_beams() -> Beams:
    return Beams(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=bool))


def concat_beams(parts: Sequence[Beams]) -> Beams:
    """Concatenate beams of several scans."""
    if not parts:
        return _empty_beams()
    return Beams(np.concatenate([b.origins for b in parts]).reshape(-1, 2),
                 np.concatenate([b.endpoints for b in parts]).reshape(-1, 2),
                 np.concatenate([b.hit for b in parts]).astype(bool))


def scan_to_beams(pose: tuple[float, float, float], angles: NDArray[np.float64],
                  ranges: NDArray[np.float64], *, range_min: float, range_max: float,
                  no_return_range: float | None = None, beam_stride: int = 1) -> Beams:
    """
    Beams of one scan.

    Parameters
    ----------
    pose
        laser pose ``(x [m], y [m], yaw [rad])`` in the world frame.
    angles
        ``(n,)`` beam angles relative to the laser's x axis [rad].
    ranges
        ``(n,)`` readings [m]; ``+inf`` means no return (REP 117).
    range_min
        shortest valid reading [m].
    range_max
        longest valid reading [m].
    no_return_range
        length of the free segment of a beam with no return [m]
            (default ``range_max``).
    beam_stride
        keep every ``beam_stride``-th beam.

    """
    angles = np.asarray(angles, dtype=float).ravel()
    ranges = np.asarray(ranges, dtype=float).ravel()
    if angles.shape != ranges.shape:
        msg = f'angles and ranges differ in length: {angles.shape[0]} != {ranges.shape[0]}'
        raise ObservationError(msg)
    x, y, yaw = (float(v) for v in pose)
    if not all(np.isfinite([x, y, yaw])):
        msg = f'pose must be finite, got {pose!r}'
        raise ObservationError(msg)
    if not (np.isfinite(range_min) and np.isfinite(range_max) and 0 <= range_min < range_max):
        msg = f'need 0 <= range_min < range_max, got {range_min!r}, {range_max!r}'
        raise ObservationError(msg)
    if beam_stride < 1:
        msg = f'beam_stride must be >= 1, got {beam_stride!r}'
        raise ObservationError(msg)
    free_range = range_max if no_return_range is None else float(no_return_range)
    angles, ranges = angles[::beam_stride], ranges[::beam_stride]
    hit = np.isfinite(ranges) & (ranges >= range_min) & (ranges <= range_max)
    no_return = np.isposinf(ranges)
    keep = hit | no_return
    theta = yaw + angles[keep]
    length = np.where(hit[keep], ranges[keep], free_range)
    direction = np.column_stack([np.cos(theta), np.sin(theta)])
    origins = np.broadcast_to(np.array([x, y]), direction.shape).copy()
    return Beams(origins, origins + length[:, None] * direction, hit[keep].copy())


@dataclass(frozen=True)
class Observations:
    """
    Training observations: points and line segments with labels.

    A point has ``start == end``. Points come first, then segments.

    Attributes
    ----------
    start
        ``(n, 2)`` point locations or segment starts [m].
    end
        ``(n, 2)`` point locations or segment ends [m].
    y
        ``(n,)`` labels: +1 for a hit point; ``-length`` [m] (integral form) or -1
            (mean form) for a free segment.
    is_segment
        ``(n,)`` True for segments.
    segment_form
        ``'integral'`` or ``'mean'``, how segments are labelled and covaried.
    scale
        ``(n,)`` or None (every one 1): a point's weight ``c``. The point observes
        ``c f(x)``, its label is ``c`` times the class (``y`` holds it scaled), with noise
        ``sn2``: that is ``f(x)`` with noise ``sn2 / c^2``, ``c^2`` identical observations in
        one. Segments keep 1 (their lengths weigh them in the integral form).

    """

    start: NDArray[np.float64]
    end: NDArray[np.float64]
    y: NDArray[np.float64]
    is_segment: NDArray[np.bool_]
    segment_form: SegmentForm = 'integral'
    scale: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        n = self.y.shape[0]
        if self.start.shape != (n, 2) or self.end.shape != (n, 2) or self.is_segment.shape != (n,):
            msg = (f'inconsistent shapes: start {self.start.shape}, end {self.end.shape}, '
                   f'y {self.y.shape}, is_segment {self.is_segment.shape}')
            raise ObservationError(msg)
        if self.segment_form not in SEGMENT_FORMS:
            msg = f'segment_form must be one of {SEGMENT_FORMS}, got {self.segment_form!r}'
            raise ObservationError(msg)
        if self.scale is not None and (self.scale.shape != (n,)
                                       or not np.all(self.scale > 0)
                                       or np.any(self.scale[self.is_segment] != 1.0)):
            msg = 'scale must be (n,) positive, and 1 for segments'
            raise ObservationError(msg)

    def __len__(self) -> int:
        return int(self.y.shape[0])

    @property
    def lengths(self) -> NDArray[np.float64]:
        """``(n,)`` segment lengths [m]; 0 for points."""
        lengths: NDArray[np.float64] = np.linalg.norm(self.end - self.start, axis=1)
        return lengths

    @property
    def midpoints(self) -> NDArray[np.float64]:
        """``(n,)`` locations of the observations: points, or segment midpoints [m]."""
        return 0.5 * (self.start + self.end)

    @property
    def n_points(self) -> int:
        """Return the number of point observations."""
        return int(np.count_nonzero(~self.is_segment))

    @property
    def n_segments(self) -> int:
        """Return the number of segment observations."""
        return int(np.count_nonzero(self.is_segment))

    @property
    def scales(self) -> NDArray[np.float64]:
        """``(n,)`` every observation's weight ``c`` (``scale``, or ones)."""
        return np.ones(len(self)) if self.scale is None else self.scale

    def subset(self, index: NDArray[np.intp] | NDArray[np.bool_]) -> Observations:
        """Return the observations selected by an index array or mask."""
        return Observations(self.start[index], self.end[index], self.y[index],
                            self.is_segment[index], self.segment_form,
                            None if self.scale is None else self.scale[index])

    @staticmethod
    def empty(segment_form: SegmentForm = 'integral') -> Observations:
        """Return no observations."""
        return Observations(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                            np.zeros(0, dtype=bool), segment_form)

    @staticmethod
    def concat(parts: Sequence[Observations]) -> Observations:
        """Concatenate observations of one segment form, in order."""
        if not parts:
            return Observations.empty()
        forms = {p.segment_form for p in parts}
        if len(forms) != 1:
            msg = f'cannot mix segment forms {sorted(forms)!r}'
            raise ObservationError(msg)
        scaled = any(p.scale is not None for p in parts)
        return Observations(np.concatenate([p.start for p in parts]).reshape(-1, 2),
                            np.concatenate([p.end for p in parts]).reshape(-1, 2),
                            np.concatenate([p.y for p in parts]),
                            np.concatenate([p.is_segment for p in parts]).astype(bool),
                            parts[0].segment_form,
                            np.concatenate([p.scales for p in parts]) if scaled else None)


def beams_to_observations(beams: Beams, *, stop_short: float = 0.1,
                          segment_form: SegmentForm = 'integral',
                          min_segment: float = 1e-6,
                          max_segment_length: float | None = None,
                          end_piece_length: float = 0.0,
                          hit_weight: float | NDArray[np.float64] = 1.0) -> Observations:
    """
    Training observations of beams (Alg. 1, lines 1-2).

    Parameters
    ----------
    beams
        the beams.
    stop_short
        a free segment of a returned beam ends this far before the hit [m]
            (about half a cell, so the free segment does not reach the occupied cell).
    segment_form
        ``'integral'`` (label ``-length``) or ``'mean'`` (label -1).
    min_segment
        segments shorter than this are dropped [m].
    max_segment_length
        split each free segment into equal pieces no longer than this [m], each its own
        observation (labelled ``-piece length`` in the integral form). ``None``: one segment
        per beam, the paper's model. An extension: one integral over a whole beam pins only
        the beam's average, and the latent function drifts up along its far part; the
        pieces' integrals sum to the beam's, so splitting only adds what the laser says.
    end_piece_length
        a returned beam's free segment, when longer than this [m] (> 0), is cut in two: its
        last ``end_piece_length`` before the hit, and the rest (then split by
        ``max_segment_length``, as is any segment). An extension: one integral over the whole
        beam pins only its average, so free space just before a wall reads as occupied as the
        wall's hit makes it; the end piece pins it at one observation more per beam, where
        ``max_segment_length`` would add one per length. 0: no end piece.
    hit_weight
        how many hits each hit stands for (a number, or one per returned beam in order). A
        hit of weight ``w > 1`` stays the beam's own hit of weight 1 and gets a second point
        beside it standing for the other ``w - 1`` (``Observations.scale``
        ``sqrt(w - 1)``, label ``sqrt(w - 1)``: noise ``sn2 / (w - 1)``), after the hits and
        before the segments. The second point sits 1 um off the beam's line, so that
        :func:`~imgp_mapping.models.imgp.units.beam_units` pairs the beam's segment with its
        own hit and leaves the second point a unit of its own (the weight inside the beam's
        unit measured worse, ``docs/results.md``). 1: the paper's model (no ``scale``). An
        extension.

    """
    if segment_form not in SEGMENT_FORMS:
        msg = f'segment_form must be one of {SEGMENT_FORMS}, got {segment_form!r}'
        raise ObservationError(msg)
    if stop_short < 0:
        msg = f'stop_short must be >= 0, got {stop_short!r}'
        raise ObservationError(msg)
    if max_segment_length is not None and not (np.isfinite(max_segment_length)
                                               and max_segment_length > 0):
        msg = f'max_segment_length must be a finite number > 0, got {max_segment_length!r}'
        raise ObservationError(msg)
    if not (np.isfinite(end_piece_length) and end_piece_length >= 0):
        msg = f'end_piece_length must be a finite number >= 0, got {end_piece_length!r}'
        raise ObservationError(msg)
    weight = np.broadcast_to(np.asarray(hit_weight, dtype=float), (beams.returns,))
    if not np.all(np.isfinite(weight) & (weight > 0)):
        msg = 'hit_weight must be finite and > 0'
        raise ObservationError(msg)
    delta = beams.endpoints - beams.origins
    full = np.linalg.norm(delta, axis=1)
    seg_len = np.where(beams.hit, full - stop_short, full)
    keep = seg_len > min_segment
    unit = delta[keep] / np.maximum(full[keep], 1e-12)[:, None]
    seg_start = beams.origins[keep]
    lengths = seg_len[keep]
    if end_piece_length > 0 and lengths.size:
        two = beams.hit[keep] & (lengths > end_piece_length + min_segment)
        pieces = np.where(two, 2, 1)
        owner = np.repeat(np.arange(lengths.size), pieces)
        last = np.zeros(owner.size, dtype=bool)
        last[(np.cumsum(pieces) - 1)[two]] = True  # the end piece of a cut segment
        rest = lengths - np.where(two, end_piece_length, 0.0)
        offset = np.where(last, rest[owner], 0.0)
        seg_start = seg_start[owner] + offset[:, None] * unit[owner]
        lengths = np.where(last, end_piece_length, rest[owner])
        unit = unit[owner]
    if max_segment_length is not None and lengths.size:
        pieces = np.maximum(np.ceil(lengths / max_segment_length - 1e-9), 1).astype(np.intp)
        owner = np.repeat(np.arange(lengths.size), pieces)
        first = np.repeat(np.cumsum(pieces) - pieces, pieces)
        frac0 = (np.arange(owner.size) - first) / pieces[owner]
        piece = lengths[owner] / pieces[owner]
        seg_start = seg_start[owner] + (frac0 * lengths[owner])[:, None] * unit[owner]
        unit, lengths = unit[owner], piece
    seg_end = seg_start + lengths[:, None] * unit
    labels = -lengths if segment_form == 'integral' else -np.ones(lengths.size)
    hits = beams.endpoints[beams.hit]
    scale = None
    more = weight > 1.0
    if more.any():
        d = delta[beams.hit][more]
        side = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(
            full[beams.hit][more], 1e-12)[:, None]
        n_hits = hits.shape[0]
        hits = np.concatenate([hits, hits[more] + _BESIDE * side])
        scale = np.concatenate([np.ones(n_hits), np.sqrt(weight[more] - 1.0),
                                np.ones(seg_start.shape[0])])
    n_p, n_s = hits.shape[0], seg_start.shape[0]
    return Observations(
        start=np.concatenate([hits, seg_start]).reshape(-1, 2),
        end=np.concatenate([hits, seg_end]).reshape(-1, 2),
        y=np.concatenate([np.ones(n_p) if scale is None else scale[:n_p], labels]),
        is_segment=np.concatenate([np.zeros(n_p, dtype=bool), np.ones(n_s, dtype=bool)]),
        segment_form=segment_form, scale=scale)
