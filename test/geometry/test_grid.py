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

"""Tests of the shared grid definition."""

from imgp_mapping.geometry.grid import GridError, GridSpec
import numpy as np
import pytest


def test_cell_centres_are_row_major_from_the_origin():
    grid = GridSpec(origin_x=-1.0, origin_y=2.0, resolution=0.5, width=3, height=2)
    centres = grid.cell_centers()
    assert centres.shape == (6, 2)
    np.testing.assert_allclose(centres[0], [-0.75, 2.25])
    np.testing.assert_allclose(centres[1], [-0.25, 2.25])   # next column: x grows
    np.testing.assert_allclose(centres[3], [-0.75, 2.75])   # next row: y grows
    rows, cols = grid.world_to_index(centres)
    np.testing.assert_array_equal(rows * grid.width + cols, np.arange(6))


def test_covering_puts_origin_on_the_lattice_and_covers_the_box():
    grid = GridSpec.covering(-1.03, -2.0, 21.0, 16.01, 0.2)
    assert np.isclose(grid.origin_x / 0.2, round(grid.origin_x / 0.2))
    assert np.isclose(grid.origin_y / 0.2, round(grid.origin_y / 0.2))
    xmin, xmax, ymin, ymax = grid.extent
    assert xmin <= -1.03 and xmax >= 21.0 and ymin <= -2.0 and ymax >= 16.01
    assert xmax - 0.2 < 21.0 and ymax - 0.2 < 16.01   # no spare column or row
    assert GridSpec.covering(0.0, 0.0, 1.0, 1.0, 0.2).origin_x == 0.0


def test_growing_keeps_the_lattice_and_never_shrinks():
    grid = GridSpec.covering(0.0, 0.0, 2.0, 2.0, 0.1)
    bigger = grid.grown_to(-0.55, 0.5, 1.0, 3.33)
    assert bigger.extent[0] <= -0.55 and bigger.extent[3] >= 3.33
    assert bigger.extent[1] >= grid.extent[1] and bigger.extent[2] <= grid.extent[2]
    shift = (grid.origin_x - bigger.origin_x) / 0.1
    assert np.isclose(shift, round(shift))


def test_contains_masks_out_of_range_indices():
    grid = GridSpec(0.0, 0.0, 1.0, 4, 3)
    rows, cols = grid.world_to_index(np.array([[0.5, 0.5], [-0.1, 0.5], [3.9, 2.9], [4.0, 1.0]]))
    np.testing.assert_array_equal(grid.contains(rows, cols), [True, False, True, False])


@pytest.mark.parametrize('kwargs', [{'resolution': 0.0}, {'resolution': float('nan')},
                                    {'width': 0}, {'origin_x': float('inf')}])
def test_invalid_grids_are_refused_with_the_value(kwargs):
    base = {'origin_x': 0.0, 'origin_y': 0.0, 'resolution': 0.1, 'width': 2, 'height': 2}
    base.update(kwargs)
    with pytest.raises(GridError, match='got'):
        GridSpec(**base)
