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
Speckles and seams: how a map's free space looks, against a ground truth.

A map's AUC does not show what a user sees first: dark cells sprinkled over open free space
(salt and pepper) and steps in the grey level where two experts meet. Over the ground truth's
free cells at least ``clearance`` metres from any occupied cell (so that walls and their
blur do not count), and that the map knows:

- **speckles**: the cells whose probability is more than ``jump`` above the median of their
  5 x 5 neighbourhood (an isolated dark cell);
- **roughness**: the mean absolute difference of probability between a cell and its right
  and upper neighbours, both such cells (a seam or noise raises it; a smooth map has it near
  0).

"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ['free_space_texture']


def free_space_texture(prob: NDArray[np.float64], occupied: NDArray[np.bool_],
                       resolution: float, *, known: NDArray[np.bool_] | None = None,
                       clearance: float = 0.5, jump: float = 0.2) -> dict[str, float]:
    """
    Return the speckles and roughness of ``prob`` in the open free space of ``occupied``.

    Parameters
    ----------
    prob
        ``(h, w)`` occupancy probabilities on the ground truth's cells.
    occupied
        ``(h, w)`` the ground truth.
    resolution
        cell size [m].
    known
        ``(h, w)`` cells the map knows (all when None).
    clearance
        free cells nearer than this to an occupied one [m] are left out.
    jump
        a cell this far above its neighbourhood's median is a speckle.

    Returns
    -------
    scores
        ``cells`` (the open free cells scored), ``speckles`` (their count), ``speckle_share``
        and ``roughness``.

    """
    from scipy.ndimage import distance_transform_edt, median_filter

    prob = np.asarray(prob, dtype=float)
    occupied = np.asarray(occupied, dtype=bool)
    if prob.shape != occupied.shape or prob.ndim != 2:
        msg = f'prob {prob.shape!r} and occupied {occupied.shape!r} must be one 2-D shape'
        raise ValueError(msg)
    open_free = distance_transform_edt(~occupied) * resolution >= clearance
    if known is not None:
        open_free &= np.asarray(known, dtype=bool)
    cells = int(open_free.sum())
    speckles = int((open_free & (prob - median_filter(prob, size=5) > jump)).sum())
    pairs = [np.abs(np.diff(prob, axis=a))[(open_free[1:] & open_free[:-1]) if a == 0
                                           else (open_free[:, 1:] & open_free[:, :-1])]
             for a in (0, 1)]
    steps = np.concatenate(pairs)
    return {'cells': cells, 'speckles': speckles,
            'speckle_share': speckles / cells if cells else float('nan'),
            'roughness': float(steps.mean()) if steps.size else float('nan')}
