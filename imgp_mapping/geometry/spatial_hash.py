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
Ids of things by where they are: a hash of square cells, for "what lies near these points".

:class:`SpatialHash` files ids under the cells their points fall in and answers which ids have
a point in the cells within a radius of query points: a superset of the ids within that
radius, at a cost that follows the query, not the number of ids filed.
:func:`segment_points` samples observations' segments so that every point of a segment lies
within half the spacing of a sample.

"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ['SpatialHash', 'segment_points']


def segment_points(start: NDArray[np.float64], end: NDArray[np.float64], spacing: float
                   ) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """
    Sample segments ``start -> end`` (``(n, 2)`` each; a point where they are equal).

    Returns
    -------
    points, index
        ``(m, 2)`` samples, the ends included and at most ``spacing`` apart along each
        segment, and ``(m,)`` the segment each belongs to.

    """
    start = np.asarray(start, dtype=float).reshape(-1, 2)
    end = np.asarray(end, dtype=float).reshape(-1, 2)
    length = np.linalg.norm(end - start, axis=1)
    count = np.ceil(length / spacing).astype(np.intp) + 1
    index = np.repeat(np.arange(start.shape[0], dtype=np.intp), count)
    first = np.cumsum(count) - count
    step = np.arange(index.shape[0], dtype=np.intp) - first[index]
    t = step / np.maximum(count[index] - 1, 1)
    points = start[index] + t[:, None] * (end[index] - start[index])
    return points, index


class SpatialHash:
    """
    Ids filed under the square cells (side ``cell`` [m]) that their points fall in.

    Parameters
    ----------
    cell
        side of a cell [m]; queries of a radius near it touch 9 cells per query cell.

    """

    def __init__(self, cell: float) -> None:
        if not (math.isfinite(cell) and cell > 0):
            msg = f'cell must be a finite number > 0, got {cell!r}'
            raise ValueError(msg)
        self.cell = float(cell)
        self._cells: dict[tuple[int, int], list[NDArray[np.intp]]] = {}

    def __len__(self) -> int:
        """Return the number of occupied cells."""
        return len(self._cells)

    def _keys(self, points: NDArray[np.float64]) -> NDArray[np.int64]:
        keys: NDArray[np.int64] = np.floor(
            np.asarray(points, dtype=float).reshape(-1, 2) / self.cell).astype(np.int64)
        return keys

    def add(self, ids: NDArray[np.intp], points: NDArray[np.float64]) -> None:
        """File ``ids[j]`` under the cell of ``points[j]`` (``(m,)`` and ``(m, 2)``)."""
        ids = np.asarray(ids, dtype=np.intp).ravel()
        if ids.shape[0] == 0:
            return
        keys = self._keys(points)
        order = np.lexsort((keys[:, 1], keys[:, 0]))
        keys, ids = keys[order], ids[order]
        cuts = np.flatnonzero(np.any(np.diff(keys, axis=0) != 0, axis=1)) + 1
        for part, key in zip(np.split(ids, cuts), keys[np.concatenate([[0], cuts])].tolist()):
            self._cells.setdefault((key[0], key[1]), []).append(np.unique(part))

    def query(self, points: NDArray[np.float64], radius: float) -> NDArray[np.intp]:
        """
        Return the sorted ids with a point in a cell within ``radius`` of ``points``.

        Every id with a point within ``radius`` of a query point is among them.

        """
        keys = self._keys(points)
        if keys.shape[0] == 0 or not self._cells:
            return np.zeros(0, dtype=np.intp)
        keys = np.unique(keys, axis=0)
        r = max(0, math.ceil(radius / self.cell))
        offsets = np.arange(-r, r + 1, dtype=np.int64)
        dx, dy = np.meshgrid(offsets, offsets, indexing='ij')
        ring = np.column_stack([dx.ravel(), dy.ravel()])
        near = np.unique((keys[:, None, :] + ring[None, :, :]).reshape(-1, 2), axis=0)
        found = [part for key in near.tolist() for part in self._cells.get((key[0], key[1]), ())]
        if not found:
            return np.zeros(0, dtype=np.intp)
        return np.unique(np.concatenate(found))
