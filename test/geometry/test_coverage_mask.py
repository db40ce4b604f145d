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
Observed cells and the prediction mask, against references computed here from scratch.

``observed_cells`` samples beams at half-cell steps, so the reference is the exact length of
each beam inside each cell (slab clipping): a cell the beam does not touch is never observed,
and a cell holding at least half a cell of the beam always is (a sample falls in it).
``near_observed`` is checked against brute-force centre-to-centre distances.
"""

from __future__ import annotations

from imgp_mapping.geometry import coverage
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams
import numpy as np
from numpy.typing import NDArray
import pytest

GRID = GridSpec(-1.0, 0.5, 0.25, 14, 11)  # x in [-1, 2.5], y in [0.5, 3.25]


def _chord(o: NDArray[np.float64], e: NDArray[np.float64], lo: NDArray[np.float64],
           hi: NDArray[np.float64]) -> float:
    """Return the length of segment ``o -> e`` inside the box ``[lo, hi]`` (Liang-Barsky)."""
    d = e - o
    t0, t1 = 0.0, 1.0
    for k in range(2):
        if d[k] == 0.0:
            if not lo[k] <= o[k] <= hi[k]:
                return -1.0  # parallel and outside: no contact at all
            continue
        a, b = sorted(((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]))
        t0, t1 = max(t0, a), min(t1, b)
    return (t1 - t0) * float(np.linalg.norm(d)) if t1 >= t0 else -1.0


def _reference(grid: GridSpec, beams: Beams) -> NDArray[np.float64]:
    """``(H, W)`` the longest piece of any beam inside each cell [m]; -1 where none touches."""
    best = np.full(grid.shape, -1.0)
    for o, e in zip(beams.origins, beams.endpoints):
        for r in range(grid.height):
            for c in range(grid.width):
                lo = np.array([grid.origin_x + c * grid.resolution,
                               grid.origin_y + r * grid.resolution])
                best[r, c] = max(best[r, c], _chord(o, e, lo, lo + grid.resolution))
    return best


def _random_beams(n: int, seed: int) -> Beams:
    rng = np.random.default_rng(seed)
    # Some start or end outside the grid: only the part inside counts.
    origins = rng.uniform([-1.5, 0.0], [3.0, 3.8], size=(n, 2))
    endpoints = origins + rng.normal(0.0, 1.2, size=(n, 2))
    return Beams(origins, endpoints, rng.random(n) < 0.5)


def test_observed_cells_are_the_cells_the_beams_pass_through() -> None:
    beams = _random_beams(25, seed=1)
    seen = coverage.observed_cells(GRID, beams)
    chord = _reference(GRID, beams)
    assert seen.shape == GRID.shape and seen.dtype == bool
    # never a cell no beam touches (a boundary contact has length 0)
    assert not (seen & (chord < 0)).any()
    # always a cell holding half a cell of some beam: the half-cell samples cannot skip it
    must = chord >= 0.5 * GRID.resolution * (1 + 1e-9)
    assert (seen | ~must).all(), np.argwhere(must & ~seen)
    assert 0 < must.sum() <= seen.sum()


def test_an_axis_aligned_beam_observes_exactly_its_row_up_to_the_end_cell() -> None:
    row_y = GRID.origin_y + 4.5 * GRID.resolution  # the centre line of row 4
    beams = Beams(np.array([[GRID.origin_x + 1.5 * GRID.resolution, row_y]]),
                  np.array([[GRID.origin_x + 9.2 * GRID.resolution, row_y]]),
                  np.array([True]))
    seen = coverage.observed_cells(GRID, beams)
    want = np.zeros(GRID.shape, dtype=bool)
    want[4, 1:10] = True
    np.testing.assert_array_equal(seen, want)


def test_a_zero_length_beam_observes_its_cell_and_beams_outside_nothing() -> None:
    inside = GRID.origin_x + 3.3 * GRID.resolution, GRID.origin_y + 7.7 * GRID.resolution
    point = Beams(np.array([inside]), np.array([inside]), np.array([True]))
    seen = coverage.observed_cells(GRID, point)
    assert seen.sum() == 1 and seen[7, 3]
    far = Beams(np.array([[10.0, 10.0]]), np.array([[12.0, 11.0]]), np.array([False]))
    assert not coverage.observed_cells(GRID, far).any()
    empty = Beams(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=bool))
    assert not coverage.observed_cells(GRID, empty).any()


def test_beams_in_several_chunks_observe_what_one_chunk_does(monkeypatch) -> None:
    beams = _random_beams(40, seed=2)
    whole = coverage.observed_cells(GRID, beams)
    monkeypatch.setattr(coverage, 'CHUNK', 7)  # 40 beams: 5 full chunks and a short one
    np.testing.assert_array_equal(coverage.observed_cells(GRID, beams), whole)


def _brute_near(seen: NDArray[np.bool_], resolution: float, margin: float) -> NDArray[np.bool_]:
    rows, cols = np.nonzero(seen)
    out = np.zeros(seen.shape, dtype=bool)
    for r in range(seen.shape[0]):
        for c in range(seen.shape[1]):
            d = np.hypot(rows - r, cols - c) * resolution
            out[r, c] = bool(d.size) and bool(d.min() <= margin)
    return out


@pytest.mark.parametrize('margin', [0.1, 0.25, 0.3, 0.6, 1.0, 5.0])
def test_near_observed_is_within_margin_of_an_observed_cell_centre(margin: float) -> None:
    rng = np.random.default_rng(3)
    seen = rng.random((9, 12)) < 0.06
    seen[0, 0] = seen[8, 5] = True
    near = coverage.near_observed(seen, 0.25, margin)
    np.testing.assert_array_equal(near, _brute_near(seen, 0.25, margin))
    assert (near >= seen).all()


def test_a_zero_margin_is_the_observed_cells_and_a_negative_one_is_refused() -> None:
    seen = np.zeros((4, 5), dtype=bool)
    seen[1, 2] = True
    np.testing.assert_array_equal(coverage.near_observed(seen, 0.5, 0.0), seen)
    for bad in (-0.1, float('nan'), -float('inf')):
        with pytest.raises(ValueError, match='margin must be >= 0'):
            coverage.near_observed(seen, 0.5, bad)


def test_nothing_is_near_when_nothing_was_observed() -> None:
    seen = np.zeros((3, 4), dtype=bool)
    assert not coverage.near_observed(seen, 0.5, 1.0).any()


def test_the_prediction_mask_is_every_cell_without_a_margin_else_near_the_beams() -> None:
    beams = _random_beams(6, seed=4)
    for unlimited in (None, -1.0):
        mask = coverage.prediction_mask(GRID, beams, unlimited)
        assert mask.shape == GRID.shape and mask.all()
    seen = coverage.observed_cells(GRID, beams)
    mask = coverage.prediction_mask(GRID, beams, 0.5)
    np.testing.assert_array_equal(mask, _brute_near(seen, GRID.resolution, 0.5))
    assert seen.sum() < mask.sum() < GRID.size
