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
The storage of the field gate: every expert's field in one flat pool, and a tile index.

Each expert's field lives in the pool as an ``(H + 2, W + 2)`` block with a zero border
(:func:`~.lattice.bilinear`'s layout), so that a unit's reads in all its candidate experts are
one vectorised gather. The lattice is cut into square tiles of ``TILE`` cells; the index keeps,
per tile, the experts whose window covers it, which is how the gate finds the experts near a
point without visiting the others. The pool knows lattice windows and experts, not units.

"""

from __future__ import annotations

from typing import Iterator

from imgp_mapping.models.imgp.gates.lattice import bilinear, Window
import numpy as np
from numpy.typing import NDArray

__all__ = ['CODE', 'FieldPool', 'TILE', 'tile_codes']

TILE = 16  # lattice cells per side of a tile of the index
CODE = 1 << 31  # a tile's flat code: row * CODE + column


def tile_codes(fr: NDArray[np.float64], fc: NDArray[np.float64]) -> NDArray[np.int64]:
    """Return the flat tile code of every lattice coordinate ``(fr, fc)``."""
    return (np.floor(fr / TILE).astype(np.int64) * CODE
            + np.floor(fc / TILE).astype(np.int64))


class FieldPool:
    """Per-expert lattice fields in one growing pool, with the tile index of their windows."""

    def __init__(self) -> None:
        self._pool = np.zeros(1 << 16)
        self._used = 0
        # Per slot: r0, c0, H, W, block size, pool offset.
        self._meta = np.zeros((64, 6), dtype=np.int64)
        self._n_slots = 0
        self._free: list[int] = []
        self._slot_of: dict[int, int] = {}
        self._tile_experts: dict[tuple[int, int], set[int]] = {}

    def __contains__(self, k: int) -> bool:
        return k in self._slot_of

    def __len__(self) -> int:
        return len(self._slot_of)

    @property
    def experts(self) -> list[int]:
        """Return the experts with a field, in id order."""
        return sorted(self._slot_of)

    def experts_in(self, tiles: tuple[tuple[int, int], ...]) -> list[int]:
        """Return the experts whose window covers any of ``tiles``, in id order."""
        cands: set[int] = set()
        for t in tiles:
            s = self._tile_experts.get(t)
            if s:
                cands |= s
        return sorted(cands)

    # -- blocks ------------------------------------------------------------------------------

    def _alloc(self, size: int) -> int:
        """Return the offset of ``size`` new pool entries (zeroed)."""
        if self._used + size > self._pool.shape[0]:
            live = int(self._meta[list(self._slot_of.values()), 4].sum()) if self._slot_of else 0
            if live + size <= self._pool.shape[0] // 2:
                self._compact()
            if self._used + size > self._pool.shape[0]:
                grown = np.zeros(max(2 * self._pool.shape[0], self._used + size))
                grown[:self._used] = self._pool[:self._used]
                self._pool = grown
        base = self._used
        self._pool[base:base + size] = 0.0
        self._used += size
        return base

    def _compact(self) -> None:
        """Move the live blocks to the front of the pool."""
        pos = 0
        for s in sorted(self._slot_of.values(), key=lambda s: int(self._meta[s, 5])):
            base, size = int(self._meta[s, 5]), int(self._meta[s, 4])
            self._pool[pos:pos + size] = self._pool[base:base + size]
            self._meta[s, 5] = pos
            pos += size
        self._used = pos

    def _block(self, k: int) -> NDArray[np.float64]:
        """Return expert ``k``'s padded ``(H + 2, W + 2)`` block (a view into the pool)."""
        r0, c0, hh, ww, size, base = self._meta[self._slot_of[k]].tolist()
        return self._pool[base:base + size].reshape(hh + 2, ww + 2)

    def field(self, k: int) -> Window:
        """Return a copy of the field of expert ``k``."""
        r0, c0 = (int(v) for v in self._meta[self._slot_of[k], :2])
        return Window(r0, c0, self._block(k)[1:-1, 1:-1].copy())

    def _place(self, k: int, r0: int, c0: int, hh: int, ww: int) -> NDArray[np.float64]:
        """Give expert ``k`` a zeroed block for rows ``r0 ..`` and columns ``c0 ..``."""
        size = (hh + 2) * (ww + 2)
        base = self._alloc(size)
        slot = self._slot_of.get(k)
        if slot is None:
            slot = self._free.pop() if self._free else self._grow_meta()
            self._slot_of[k] = slot
        self._meta[slot] = (r0, c0, hh, ww, size, base)
        return self._pool[base:base + size].reshape(hh + 2, ww + 2)

    def _grow_meta(self) -> int:
        slot = self._n_slots
        if slot >= self._meta.shape[0]:
            self._meta = np.concatenate([self._meta, np.zeros_like(self._meta)])
        self._n_slots += 1
        return slot

    def put(self, k: int, field: Window) -> None:
        """Make ``field`` the field of expert ``k`` (replacing any it had)."""
        self.drop(k)
        hh, ww = field.data.shape
        self._place(k, field.r0, field.c0, hh, ww)[1:-1, 1:-1] = field.data
        self._index(k)

    def drop(self, k: int) -> None:
        """Forget expert ``k``'s field (nothing if it has none)."""
        slot = self._slot_of.pop(k, None)
        if slot is None:
            return
        for t in self._window_tiles(self._meta[slot]):
            s = self._tile_experts.get(t)
            if s is not None:
                s.discard(k)
        self._free.append(slot)

    def add(self, k: int, stamp: Window, sign: float, *, pad: int) -> None:
        """
        Add ``sign`` times ``stamp`` to expert ``k``'s field.

        A stamp beyond the window grows it, with ``pad`` spare lattice steps on the sides it
        grows, so that nearby stamps that follow do not grow it again.

        """
        r0, c0, hh, ww = (int(v) for v in self._meta[self._slot_of[k], :4])
        o0, p0, o1, p1 = stamp.bounds
        if o0 < r0 or p0 < c0 or o1 > r0 + hh or p1 > c0 + ww:
            n0, m0 = min(r0, o0 - pad), min(c0, p0 - pad)
            n1, m1 = max(r0 + hh, o1 + pad), max(c0 + ww, p1 + pad)
            old = self._block(k)[1:-1, 1:-1].copy()
            block = self._place(k, n0, m0, n1 - n0, m1 - m0)
            block[1 + r0 - n0:1 + r0 - n0 + hh, 1 + c0 - m0:1 + c0 - m0 + ww] = old
            self._index(k)
            r0, c0 = n0, m0
        block = self._block(k)
        rs, cs = 1 + o0 - r0, 1 + p0 - c0
        view = block[rs:rs + stamp.data.shape[0], cs:cs + stamp.data.shape[1]]
        if sign > 0:
            view += stamp.data
        else:
            view -= stamp.data

    def _window_tiles(self, meta: NDArray[np.int64]) -> list[tuple[int, int]]:
        r0, c0, hh, ww = (int(v) for v in meta[:4])
        rows = range(r0 // TILE, (r0 + hh - 1) // TILE + 1)
        cols = range(c0 // TILE, (c0 + ww - 1) // TILE + 1)
        return [(r, c) for r in rows for c in cols]

    def _index(self, k: int) -> None:
        for t in self._window_tiles(self._meta[self._slot_of[k]]):
            self._tile_experts.setdefault(t, set()).add(k)

    # -- reads -------------------------------------------------------------------------------

    def gather(self, experts: list[int], fr: NDArray[np.float64], fc: NDArray[np.float64]
               ) -> NDArray[np.float64]:
        """Return ``(K, m)`` fields of ``experts`` at lattice coordinates (bilinear)."""
        slots = np.fromiter((self._slot_of[k] for k in experts), dtype=np.intp,
                            count=len(experts))
        return bilinear(self._pool, self._meta[slots], fr, fc)

    def window_reads(self, fr: NDArray[np.float64], fc: NDArray[np.float64], *, border: int
                     ) -> Iterator[tuple[int, NDArray[np.intp], NDArray[np.float64]]]:
        """
        Yield every expert's positive field at the points in the tiles its window covers.

        The points (lattice coordinates ``fr``, ``fc``) are sorted by tile once; an expert
        reads those in the tiles of its window widened by ``border`` lattice steps.

        Yields
        ------
        expert, points, field
            the expert, the indices of the points where its field is positive, and the field.

        """
        code = tile_codes(fr, fc)
        order = np.argsort(code, kind='stable')
        scode = code[order]
        for k in sorted(self._slot_of):
            slot = self._slot_of[k]
            r0, c0, hh, ww = (int(v) for v in self._meta[slot, :4])
            t_c0, t_c1 = (c0 - border) // TILE, (c0 + ww - 1 + border) // TILE
            sel = []
            for t_r in range((r0 - border) // TILE, (r0 + hh - 1 + border) // TILE + 1):
                i0 = int(np.searchsorted(scode, t_r * CODE + t_c0, side='left'))
                i1 = int(np.searchsorted(scode, t_r * CODE + t_c1, side='right'))
                if i1 > i0:
                    sel.append(order[i0:i1])
            if not sel:
                continue
            idx = np.concatenate(sel)
            val = bilinear(self._pool, self._meta[slot:slot + 1], fr[idx], fc[idx])[0]
            # A window is a box around the expert's nodes; most of it may read 0.
            keep = val > 0
            if np.any(keep):
                yield k, idx[keep], val[keep]

    def lattice_values(self, experts: list[int], lr: NDArray[np.intp], lc: NDArray[np.intp]
                       ) -> NDArray[np.float64]:
        """Return ``(K, m)`` fields of ``experts`` at lattice points (0 beyond a window)."""
        meta = self._meta[[self._slot_of[k] for k in experts]]
        hh, ww = meta[:, 2:3], meta[:, 3:4]
        rr = np.clip(lr[None, :] - meta[:, 0:1] + 1, 0, hh + 1)
        cc = np.clip(lc[None, :] - meta[:, 1:2] + 1, 0, ww + 1)
        value: NDArray[np.float64] = self._pool[meta[:, 5:6] + rr * (ww + 2) + cc]
        return value

    def total(self) -> Window:
        """Return the sum of every expert's field, on the box that holds their windows."""
        if not self._slot_of:
            return Window(0, 0, np.zeros((0, 0)))
        meta = self._meta[sorted(self._slot_of.values())]
        r0, c0 = int(meta[:, 0].min()), int(meta[:, 1].min())
        r1, c1 = int((meta[:, 0] + meta[:, 2]).max()), int((meta[:, 1] + meta[:, 3]).max())
        out = np.zeros((r1 - r0, c1 - c0))
        for m in meta.tolist():
            hh, ww = m[2], m[3]
            block = self._pool[m[5]:m[5] + m[4]].reshape(hh + 2, ww + 2)
            out[m[0] - r0:m[0] - r0 + hh, m[1] - c0:m[1] - c0 + ww] += block[1:-1, 1:-1]
        return Window(r0, c0, out)
