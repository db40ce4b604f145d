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

"""The median of sampled maps (Alg. 1, lines 10-11): burn-in, median, convergence."""

from imgp_mapping.models.median import MedianError, MedianMap
import numpy as np
import pytest


def test_median_map_burn_in_median_and_convergence():
    rng = np.random.default_rng(0)
    acc = MedianMap((3, 4), burn_in=2, tolerance=1e-3, min_samples=3)
    maps = [rng.random((3, 4)) for _ in range(7)]
    for m in maps:
        acc.update(m, 2 * m)
    np.testing.assert_allclose(acc.probability, np.median(np.stack(maps[2:]), axis=0),
                               atol=1e-6)
    np.testing.assert_allclose(acc.variance, np.median(2 * np.stack(maps[2:]), axis=0),
                               atol=1e-6)
    assert acc.samples == 5 and not acc.converged
    steady = MedianMap((2, 2), burn_in=1, tolerance=1e-3, min_samples=3)
    for _ in range(5):
        steady.update(np.full((2, 2), 0.3), np.ones((2, 2)))
    assert steady.converged and steady.change == 0.0
    with pytest.raises(MedianError, match='no map yet'):
        _ = MedianMap((1, 1)).probability
    with pytest.raises(MedianError, match='no map yet'):
        _ = MedianMap((1, 1)).variance


def test_the_latest_map_stands_in_during_the_burn_in():
    acc = MedianMap((2,), burn_in=3)
    acc.update(np.array([0.1, 0.9]), np.array([1.0, 2.0]))
    acc.update(np.array([0.2, 0.8]), np.array([3.0, 4.0]))
    np.testing.assert_allclose(acc.probability, [0.2, 0.8])
    np.testing.assert_allclose(acc.variance, [3.0, 4.0])
    assert acc.samples == 0 and acc.change == float('inf')


def test_a_window_keeps_the_latest_maps_in_the_precision_asked_for() -> None:
    maps = [np.array([0.1, 0.7]), np.array([0.3, 0.2]), np.array([0.9, 0.4]),
            np.array([1 / 3, 0.5])]
    acc = MedianMap((2,), burn_in=0, window=2, dtype=np.float64)
    for m in maps:
        acc.update(m, m)
    assert acc.samples == 2
    # float64: the median of the last two maps to the bit, not through float32.
    np.testing.assert_array_equal(acc.probability, np.median(np.stack(maps[-2:]), axis=0))
    single = MedianMap((2,), burn_in=0, dtype=np.float64)
    single.update(maps[3], maps[3])
    np.testing.assert_array_equal(single.probability, maps[3])
    default = MedianMap((2,), burn_in=0)
    default.update(maps[3], maps[3])
    assert default.probability[0] == float(np.float32(1 / 3)) != 1 / 3  # stored in float32
    with pytest.raises(MedianError, match='window'):
        MedianMap((2,), window=0)
