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

"""Fields sampled on a square lattice and read by bilinear interpolation (the field gate's)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ['bilinear', 'bilinear_at', 'Window']


class Window:
    """
    A field sampled on lattice rows ``r0 .. r0 + H - 1`` and columns ``c0 .. c0 + W - 1``.

    Lattice point ``(r, c)`` sits at ``(c h, r h)`` [m].

    """

    __slots__ = ('r0', 'c0', 'data')

    def __init__(self, r0: int, c0: int, data: NDArray[np.float64]) -> None:
        self.r0 = r0
        self.c0 = c0
        self.data = data

    @property
    def bounds(self) -> tuple[int, int, int, int]:
        """Return ``(r0, c0, r1, c1)``, the last row and column exclusive."""
        return self.r0, self.c0, self.r0 + self.data.shape[0], self.c0 + self.data.shape[1]

    def read(self, fr: NDArray[np.float64], fc: NDArray[np.float64]) -> NDArray[np.float64]:
        """
        Return the field at fractional lattice coordinates by bilinear interpolation.

        Parameters
        ----------
        fr, fc
            ``(m,)`` row and column coordinates (``y / h``, ``x / h``); outside the window
            the field is 0.

        Returns
        -------
        value
            ``(m,)`` interpolated field.

        """
        h, w = self.data.shape
        padded = np.pad(self.data, 1)
        meta = np.array([[self.r0, self.c0, h, w, padded.size, 0]], dtype=np.int64)
        read: NDArray[np.float64] = bilinear(padded.ravel(), meta, fr, fc)[0]
        return read


def bilinear(flat: NDArray[np.float64], meta: NDArray[np.int64], fr: NDArray[np.float64],
             fc: NDArray[np.float64]) -> NDArray[np.float64]:
    """
    Return ``(K, m)`` bilinear reads of ``K`` zero-bordered blocks stored in ``flat``.

    Row ``k`` of ``meta`` is ``(r0, c0, H, W, size, offset)``: block ``k`` is the
    ``(H + 2, W + 2)`` array at ``flat[offset:offset + size]`` holding lattice rows
    ``r0 .. r0 + H - 1`` and columns ``c0 .. c0 + W - 1`` inside a border of zeros, so that
    coordinates clipped onto the border read 0 beyond the window.

    """
    return bilinear_at(flat, meta[:, None, :], fr[None, :], fc[None, :])


def bilinear_at(flat: NDArray[np.float64], meta: NDArray[np.int64], fr: NDArray[np.float64],
                fc: NDArray[np.float64]) -> NDArray[np.float64]:
    """
    Return bilinear reads at ``(fr, fc)`` of the blocks that ``meta[..., :]`` describe.

    ``meta[..., j]`` broadcasts against ``fr`` and ``fc``: one block per read
    (:meth:`~.pool.FieldPool.window_reads`), or every block at every point (:func:`bilinear`).

    """
    hh, ww = meta[..., 2], meta[..., 3]
    q_r = np.clip(fr - meta[..., 0] + 1.0, 0.0, hh + 1.0)
    q_c = np.clip(fc - meta[..., 1] + 1.0, 0.0, ww + 1.0)
    ri = np.minimum(q_r.astype(np.intp), hh)
    ci = np.minimum(q_c.astype(np.intp), ww)
    tr = q_r - ri
    tc = q_c - ci
    stride = ww + 2
    idx = meta[..., 5] + ri * stride + ci
    top = flat[idx] * (1.0 - tc) + flat[idx + 1] * tc
    bottom = flat[idx + stride] * (1.0 - tc) + flat[idx + stride + 1] * tc
    read: NDArray[np.float64] = top * (1.0 - tr) + bottom * tr
    return read
