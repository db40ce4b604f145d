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
Which cells of a grid the beams observed, and which cells a GP map should predict.

A cell is *observed* when a beam passes through it or ends in it, found by sampling every beam
at half-cell steps. A GP map need only be predicted near what was observed: the cells within
``margin`` metres of an observed cell (``map-log --predict-margin``, the session's
``predict_margin``); the rest stays unknown.

"""

from __future__ import annotations

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams
import numpy as np
from numpy.typing import NDArray

__all__ = ['near_observed', 'observed_cells', 'prediction_mask']

#: beams sampled per chunk (bounds the memory of the sample points)
CHUNK = 20000


def observed_cells(grid: GridSpec, beams: Beams) -> NDArray[np.bool_]:
    """``(H, W)`` True for the cells a beam passes through or ends in (half-cell sampling)."""
    seen = np.zeros(grid.shape, dtype=bool)
    for s in range(0, len(beams), CHUNK):
        o, e = beams.origins[s:s + CHUNK], beams.endpoints[s:s + CHUNK]
        d = e - o
        steps = np.maximum(1, np.ceil(np.linalg.norm(d, axis=1) / (0.5 * grid.resolution)))
        steps = steps.astype(np.intp)
        beam = np.repeat(np.arange(o.shape[0]), steps)
        k = np.arange(beam.shape[0]) - np.repeat(np.cumsum(steps) - steps, steps)
        pts = np.concatenate([o[beam] + (k / steps[beam])[:, None] * d[beam], e])
        r, c = grid.world_to_index(pts)
        ok = grid.contains(r, c)
        seen[r[ok], c[ok]] = True
    return seen


def near_observed(seen: NDArray[np.bool_], resolution: float,
                  margin: float) -> NDArray[np.bool_]:
    """
    ``(H, W)`` True for the cells within ``margin`` [m] of a True cell of ``seen``.

    Distances run between cell centres (Euclidean, in cells times ``resolution`` [m]);
    ``margin = 0`` gives ``seen`` itself.
    """
    if not margin >= 0:
        msg = f'margin must be >= 0, got {margin!r}'
        raise ValueError(msg)
    if margin == 0:
        return seen
    if not seen.any():
        # distance_transform_edt measures to a background outside the array then.
        return np.zeros_like(seen)
    from scipy.ndimage import distance_transform_edt

    return np.asarray(distance_transform_edt(~seen) * resolution <= margin)


def prediction_mask(grid: GridSpec, beams: Beams, margin: float | None) -> NDArray[np.bool_]:
    """``(H, W)`` cells to predict: within ``margin`` m of an observed cell (None, < 0: all)."""
    if margin is None or margin < 0:
        return np.ones(grid.shape, dtype=bool)
    return near_observed(observed_cells(grid, beams), grid.resolution, margin)
