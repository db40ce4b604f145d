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

"""Tests of the free-space texture scores (speckles and seams)."""

from imgp_mapping.eval.texture import free_space_texture
import numpy as np
import pytest


def _room():
    occupied = np.zeros((40, 60), dtype=bool)
    occupied[0], occupied[-1], occupied[:, 0], occupied[:, -1] = True, True, True, True
    return occupied


def test_a_smooth_map_has_no_speckles_and_its_roughness_is_its_slope():
    occupied = _room()
    prob = np.where(occupied, 0.9, 0.1) + np.linspace(0.0, 0.059, 60)[None, :]
    scores = free_space_texture(prob, occupied, 0.1, clearance=0.5)
    # the cells 5 or more cells (0.5 m) from the walls: rows 5..34, columns 5..54
    assert scores['cells'] == 30 * 50
    assert scores['speckles'] == 0 and scores['speckle_share'] == 0.0
    # half the pairs are vertical (no step), half horizontal (0.001 each)
    assert scores['roughness'] == pytest.approx(0.0005, rel=0.02)


def test_isolated_dark_cells_and_a_seam_are_counted_walls_are_not():
    occupied = _room()
    prob = np.where(occupied, 0.9, 0.1)
    prob[1:4, 1:-1] = 0.6  # blur along a wall: within the clearance, not scored
    clean = free_space_texture(prob, occupied, 0.1)
    assert clean['speckles'] == 0 and clean['roughness'] == 0.0
    speckled = prob.copy()
    speckled[10, 10] = speckled[20, 30] = speckled[25, 40] = 0.8
    assert free_space_texture(speckled, occupied, 0.1)['speckles'] == 3
    seam = prob.copy()
    seam[:, 30:] += 0.2  # a step between two experts: rough, not speckled
    scores = free_space_texture(seam, occupied, 0.1)
    assert scores['speckles'] == 0 and scores['roughness'] > clean['roughness'] + 1e-3
    # cells the map does not know are left out
    known = np.ones_like(occupied)
    known[:, :20] = False
    assert free_space_texture(speckled, occupied, 0.1, known=known)['speckles'] == 2
    with pytest.raises(ValueError, match='one 2-D shape'):
        free_space_texture(prob[:, :10], occupied, 0.1)
