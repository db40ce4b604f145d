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
One grid definition shared by every module, laid out like ``nav_msgs/OccupancyGrid``.

Cell ``(row, col)`` covers ``[x0 + col * res, x0 + (col + 1) * res) x
[y0 + row * res, y0 + (row + 1) * res)``; arrays are ``(height, width)`` with row 0 at the
origin's y, and flattening is row-major, as in the ``data`` field of the message.

"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray

__all__ = ['GridSpec', 'GridError']


class GridError(ValueError):
    """An invalid grid definition."""


@dataclass(frozen=True)
class GridSpec:
    """
    A rectangular grid of square cells.

    Attributes
    ----------
    origin_x
        x of the lower-left corner of cell (0, 0) [m].
    origin_y
        y of the lower-left corner of cell (0, 0) [m].
    resolution
        cell edge [m].
    width
        number of columns (along x).
    height
        number of rows (along y).

    """

    origin_x: float
    origin_y: float
    resolution: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            msg = f'resolution must be a finite number > 0, got {self.resolution!r}'
            raise GridError(msg)
        if not (math.isfinite(self.origin_x) and math.isfinite(self.origin_y)):
            msg = f'origin must be finite, got {(self.origin_x, self.origin_y)!r}'
            raise GridError(msg)
        if self.width < 1 or self.height < 1:
            msg = f'grid must have at least one cell, got {self.width!r} x {self.height!r}'
            raise GridError(msg)

    @classmethod
    def covering(cls, xmin: float, ymin: float, xmax: float, ymax: float,
                 resolution: float, *, margin: float = 0.0) -> GridSpec:
        """Smallest grid whose origin sits on multiples of ``resolution`` covering the box."""
        if not (xmax >= xmin and ymax >= ymin):
            msg = f'empty box {(xmin, ymin, xmax, ymax)!r}'
            raise GridError(msg)
        if not (math.isfinite(resolution) and resolution > 0):
            msg = f'resolution must be a finite number > 0, got {resolution!r}'
            raise GridError(msg)
        # The tolerance keeps a corner that already sits on the lattice from moving a cell.
        x0 = math.floor((xmin - margin) / resolution + 1e-9) * resolution
        y0 = math.floor((ymin - margin) / resolution + 1e-9) * resolution
        width = max(1, math.ceil((xmax + margin - x0) / resolution - 1e-9))
        height = max(1, math.ceil((ymax + margin - y0) / resolution - 1e-9))
        return cls(x0, y0, resolution, int(width), int(height))

    @property
    def shape(self) -> tuple[int, int]:
        """Array shape ``(height, width)``."""
        return (self.height, self.width)

    @property
    def size(self) -> int:
        """Return the number of cells."""
        return self.width * self.height

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of the grid [m], as matplotlib's ``extent``."""
        return (self.origin_x, self.origin_x + self.width * self.resolution,
                self.origin_y, self.origin_y + self.height * self.resolution)

    def cell_centers(self) -> NDArray[np.float64]:
        """``(height * width, 2)`` cell centres [m], row-major."""
        xs = self.origin_x + (np.arange(self.width) + 0.5) * self.resolution
        ys = self.origin_y + (np.arange(self.height) + 0.5) * self.resolution
        gx, gy = np.meshgrid(xs, ys)
        return np.column_stack([gx.ravel(), gy.ravel()])

    def world_to_index(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """``(rows, cols)`` of the cells containing the ``(n, 2)`` points; may be out of range."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        cols = np.floor((xy[:, 0] - self.origin_x) / self.resolution).astype(np.intp)
        rows = np.floor((xy[:, 1] - self.origin_y) / self.resolution).astype(np.intp)
        return rows, cols

    def contains(self, rows: NDArray[np.intp], cols: NDArray[np.intp]) -> NDArray[np.bool_]:
        """Mask of the indices that fall inside the grid."""
        return (rows >= 0) & (rows < self.height) & (cols >= 0) & (cols < self.width)

    def grown_to(self, xmin: float, ymin: float, xmax: float, ymax: float) -> GridSpec:
        """Return this grid enlarged (never shrunk) to cover a box, on the same lattice."""
        ox, oy = self.extent[0], self.extent[2]
        ex, ey = self.extent[1], self.extent[3]
        return GridSpec.covering(min(ox, xmin), min(oy, ymin), max(ex, xmax), max(ey, ymax),
                                 self.resolution)
