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

"""The spatial hash finds every id near the query points, and few others."""

from imgp_mapping.geometry.spatial_hash import segment_points, SpatialHash
import numpy as np
import pytest


def test_segment_samples_are_at_most_the_spacing_apart_and_keep_the_ends():
    rng = np.random.default_rng(3)
    start = rng.uniform(-5, 5, size=(40, 2))
    end = start + rng.uniform(-8, 8, size=(40, 2))
    end[0] = start[0]  # a point
    points, index = segment_points(start, end, 0.7)
    assert np.array_equal(np.unique(index), np.arange(40))
    for i in range(40):
        p = points[index == i]
        assert np.allclose(p[0], start[i]) and np.allclose(p[-1], end[i])
        assert np.all(np.linalg.norm(np.diff(p, axis=0), axis=1) <= 0.7 + 1e-12)
    assert np.sum(index == 0) == 1


def test_query_holds_every_id_within_the_radius_and_not_the_far_ones():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 50, size=(3000, 2))
    ids = rng.integers(0, 800, size=3000)
    table = SpatialHash(2.0)
    table.add(ids[:1500], pts[:1500])  # in two batches, as units arrive
    table.add(ids[1500:], pts[1500:])
    queries = rng.uniform(0, 50, size=(12, 2))
    found = set(table.query(queries, 2.0).tolist())
    d = np.linalg.norm(pts[:, None, :] - queries[None], axis=2).min(axis=1)
    assert set(ids[d <= 2.0].tolist()) <= found
    # cells within radius: nothing farther than radius + the cell's diagonal, twice
    near_enough = set(ids[d <= 2.0 + 2 * 2.0 * np.sqrt(2)].tolist())
    assert found <= near_enough
    assert len(found) < len(set(ids.tolist()))  # a query is not the whole table
    assert table.query(np.zeros((0, 2)), 2.0).shape == (0,)


def test_a_bad_cell_is_refused():
    with pytest.raises(ValueError, match='cell'):
        SpatialHash(0.0)
