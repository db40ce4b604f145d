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
The Dirichlet-process gate (Eqs. 15-16) as per-expert fields on a lattice, for large maps.

Eq. 15 needs, for an indicator unit ``u`` and an expert ``k``, the kernel-weighted share

    s_k(u) = sum_{i in u} sum_{i' not in u, c_i' = k} K_phi(x_i, x_i'),

and the sum of those shares over every expert.
:class:`~imgp_mapping.models.imgp.gates.graph.DirichletGate`
stores the observation-by-observation neighbour graph, whose size grows with the density of
the data: a real log has thousands of gate nodes within the cut-off of each observation, and
the graph of a real log takes gigabytes (docs/results.md, "Measurements behind the design
choices", "field gate vs neighbour graph"). Here each expert keeps instead the field

    F_k(x) = sum_{i' : c_i' = k} K_phi(x, x_i')

sampled on a lattice of spacing ``h`` (``phi / 4`` by default) over the expert's window, and
``s_k(u) = sum_{a in u} w_a F_k(a) - [c_u = k] S_u``: the unit's gate nodes read the field by
bilinear interpolation and its own contribution ``S_u`` (read from its own stamp the same way,
so a lone unit's share is exactly 0) is taken out. Eq. 15's denominator is the sum of the
shares over the experts whose windows reach the unit. A move subtracts the unit's stamp from
one field and adds it to another, so a Gibbs step costs in proportion to the unit and its
candidate experts, never to the data near it, and the memory is that of the experts' windows.
The fields themselves live in a :class:`~.pool.FieldPool` (one flat pool of blocks and a tile
index of their windows); this module is the gate over units that reads and moves them.

Differences from the graph (both are measured in the tests): ``K_phi`` is cut off per axis,
``|dx|, |dy| <= cutoff * phi`` (a box instead of a disk), and interpolation changes weights by
at most about 1% at ``h = phi / 4``. Test points beyond every window, and units with no other
observation inside the cut-off, fall back to the expert of their nearest gate node (the limit
of Eq. 15 as the kernel vanishes).

"""

from __future__ import annotations

import math
from typing import cast

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.models.imgp.gates.graph import GateConfig, location_nodes
from imgp_mapping.models.imgp.gates.lattice import Window
from imgp_mapping.models.imgp.gates.pool import CODE, FieldPool, TILE
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

__all__ = ['FieldGate', 'Window']


class FieldGate:
    """
    Per-expert ``K_phi`` fields over indicator units (Eqs. 15-16).

    Parameters
    ----------
    config
        gate parameters (``alpha``, ``phi``, ``cutoff``, ``location``, ``node_spacing``).
    spacing
        lattice spacing [m] (default ``phi / 4``).

    """

    def __init__(self, config: GateConfig = GateConfig(), *, spacing: float | None = None
                 ) -> None:
        self.config = config
        self.h = float(config.phi / 4.0 if spacing is None else spacing)
        if not (math.isfinite(self.h) and self.h > 0):
            msg = f'spacing must be a finite number > 0, got {spacing!r}'
            raise ValueError(msg)
        self._reach = int(math.floor(config.cutoff * config.phi / self.h + 1e-9))
        # Gate nodes grouped by unit: unit u owns nodes _start[u]:_start[u + 1].
        self._nodes = np.zeros((0, 2))
        self._weight = np.zeros(0)
        self._unit = np.zeros(0, dtype=np.intp)
        self._start = np.zeros(1, dtype=np.intp)
        self._self = np.zeros(0)
        self._tiles_of: list[tuple[tuple[int, int], ...]] = []
        self._pool = FieldPool()
        self._tree: cKDTree | None = None
        self._last_stamp: tuple[int, Window] | None = None

    # -- units -------------------------------------------------------------------------------

    @property
    def n_units(self) -> int:
        """Return the number of units."""
        return int(self._start.shape[0] - 1)

    def unit_nodes(self, u: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the ``(m, 2)`` gate nodes [m] and ``(m,)`` weights of unit ``u``."""
        lo, hi = self._start[u], self._start[u + 1]
        return self._nodes[lo:hi], self._weight[lo:hi]

    def add_units(self, obs: Observations, units: list[NDArray[np.intp]]) -> None:
        """
        Register new units: their observations' gate nodes, own stamps and tiles.

        Parameters
        ----------
        obs
            the new observations.
        units
            index arrays into ``obs``, one per new unit.

        """
        cfg = self.config
        nodes, owner, weight = location_nodes(obs, spacing=cfg.node_spacing * cfg.phi,
                                              location=cfg.location)
        unit_of = np.empty(len(obs), dtype=np.intp)
        for g, members in enumerate(units):
            unit_of[members] = g
        uo = unit_of[owner]
        order = np.argsort(uo, kind='stable')
        nodes, weight, uo = nodes[order], weight[order], uo[order]
        counts = np.bincount(uo, minlength=len(units))
        u0 = self.n_units
        self._nodes = np.concatenate([self._nodes, nodes])
        self._weight = np.concatenate([self._weight, weight])
        self._unit = np.concatenate([self._unit, uo + u0])
        self._start = np.concatenate([self._start, self._start[-1] + np.cumsum(counts)])
        self._tree = None
        new_self = np.empty(len(units))
        for g in range(len(units)):
            u = u0 + g
            stamp = self.stamp(u)
            p, w = self.unit_nodes(u)
            new_self[g] = float(w @ stamp.read(p[:, 1] / self.h, p[:, 0] / self.h))
            self._tiles_of.append(self._node_tiles(p))
        self._self = np.concatenate([self._self, new_self])

    def _node_tiles(self, p: NDArray[np.float64]) -> tuple[tuple[int, int], ...]:
        """Tiles of the lattice points that the bilinear reads at ``p`` touch."""
        lat = np.floor(p / self.h).astype(np.intp)
        tiles: set[tuple[int, int]] = set()
        for dc in (0, 1):
            for dr in (0, 1):
                t = (lat + np.array([dc, dr])) // TILE
                tiles.update((int(b), int(a)) for a, b in t.tolist())
        return tuple(tiles)

    def stamp(self, u: int) -> Window:
        """Return unit ``u``'s own field ``sum_a w_a K_phi(., a)`` on its window (box cut-off)."""
        if self._last_stamp is not None and self._last_stamp[0] == u:
            return self._last_stamp[1]
        p, w = self.unit_nodes(u)
        stamp = self._field(p, w)
        self._last_stamp = (u, stamp)
        return stamp

    def _window(self, p: NDArray[np.float64]) -> tuple[int, int, int, int]:
        """Return the lattice rows ``r0:r1`` and columns ``c0:c1`` that nodes ``p`` reach."""
        lat = p / self.h
        reach = self._reach
        return (int(np.floor(lat[:, 1].min())) - reach, int(np.ceil(lat[:, 1].max())) + reach + 1,
                int(np.floor(lat[:, 0].min())) - reach, int(np.ceil(lat[:, 0].max())) + reach + 1)

    def _field(self, p: NDArray[np.float64], w: NDArray[np.float64]) -> Window:
        """Return ``sum_a w_a K_phi(., p_a)`` on the lattice, cut off per axis (separable)."""
        h, phi = self.h, self.config.phi
        r0, r1, c0, c1 = self._window(p)
        dx = (np.arange(c0, c1) * h)[None, :] - p[:, 0:1]
        dy = (np.arange(r0, r1) * h)[None, :] - p[:, 1:2]
        lim = self.config.cutoff * phi + 1e-12
        ex = np.where(np.abs(dx) <= lim, np.exp(-0.5 * (dx / phi) ** 2), 0.0)
        ey = np.where(np.abs(dy) <= lim, np.exp(-0.5 * (dy / phi) ** 2), 0.0)
        return Window(r0, c0, ey.T @ (w[:, None] * ex))

    def field_of(self, units: NDArray[np.intp]) -> Window:
        """Return the summed field of ``units`` (a non-empty index array)."""
        lo, hi = self._start[units], self._start[units + 1]
        sel = np.concatenate([np.arange(a, b) for a, b in zip(lo.tolist(), hi.tolist())])
        p, w = self._nodes[sel], self._weight[sel]
        r0, r1, c0, c1 = self._window(p)
        out = np.zeros((r1 - r0, c1 - c0))
        # Bound the dense product: nodes sorted by y are summed in row blocks.
        order = np.argsort(p[:, 1], kind='stable')
        p, w = p[order], w[order]
        step = max(1, int(4e6 // max(1, 1 + 2 * self._reach) ** 2))
        for s in range(0, p.shape[0], step):
            part = self._field(p[s:s + step], w[s:s + step])
            rs, cs = part.r0 - r0, part.c0 - c0
            out[rs:rs + part.data.shape[0], cs:cs + part.data.shape[1]] += part.data
        return Window(r0, c0, out)

    # -- experts (their fields live in the pool) -------------------------------------------

    def field(self, k: int) -> Window:
        """Return a copy of the field of expert ``k``."""
        return self._pool.field(k)

    def set_expert(self, k: int, units: NDArray[np.intp] | list[int]) -> None:
        """Build expert ``k``'s field from scratch from its units."""
        self._pool.put(k, self.field_of(np.asarray(units, dtype=np.intp)))

    def drop_expert(self, k: int) -> None:
        """Forget expert ``k``."""
        self._pool.drop(k)

    def move(self, u: int, old: int, new: int) -> None:
        """Move unit ``u``'s stamp from expert ``old`` to ``new`` (-1: none)."""
        stamp = self.stamp(u)
        if old >= 0 and old in self._pool:
            self._pool.add(old, stamp, -1.0, pad=self._reach)
        if new >= 0:
            if new not in self._pool:
                self._pool.put(new, stamp)
            else:
                self._pool.add(new, stamp, 1.0, pad=self._reach)

    # -- Eq. 15 ------------------------------------------------------------------------------

    def shares(self, units: NDArray[np.intp], own: NDArray[np.intp]
               ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """
        Return the positive shares ``s_k(u)`` of the experts near each of ``units`` (Eq. 15).

        A few units (no more than there are experts) find their candidates through the tiles
        their reads touch and read all of them in one gather each; many units are read
        expert by expert instead (:meth:`FieldPool.window_reads`: each expert reads the
        units' gate nodes in the tiles of its window, sorted once), so that the cost follows
        the units near each expert and not the experts near each unit. Both give the same
        shares.

        Parameters
        ----------
        units
            ``(U,)`` units.
        own
            ``(U,)`` their current experts (-1: none); a unit's share in its own expert
            leaves the unit itself out.

        Returns
        -------
        rows, experts, share
            one triplet per unit and expert with a positive share: the unit's position in
            ``units``, the expert, and its share; by row, then expert. The shares of a unit
            sum to Eq. 15's denominator over the assigned observations.

        """
        units = np.asarray(units, dtype=np.intp)
        own = np.asarray(own, dtype=np.intp)
        empty = (np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp), np.zeros(0))
        if units.size == 0 or not len(self._pool):
            return empty
        if units.shape[0] <= len(self._pool):
            found = [self._unit_shares(r, u) for r, u in enumerate(units.tolist())]
            row = np.concatenate([f[0] for f in found])
            expert = np.concatenate([f[1] for f in found])
            share = np.concatenate([f[2] for f in found])
        else:
            row, expert, share = self._window_shares(units)
        unit = units[row]
        mine = expert == own[row]
        share[mine] -= self._self[unit[mine]]
        # Interpolation noise of a subtracted stamp: no share below a millionth of the unit.
        keep = (share > 0) & (share >= 1e-6 * self._self[unit])
        row, expert, share = row[keep], expert[keep], share[keep]
        by_row = np.argsort(row, kind='stable')  # experts are in order within a row
        return row[by_row], expert[by_row], share[by_row]

    def _unit_shares(self, r: int, u: int
                     ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """Return unit ``u``'s reads of every expert indexed in its tiles (row ``r``)."""
        experts = self._pool.experts_in(self._tiles_of[u])
        p, w = self.unit_nodes(u)
        share = self._pool.gather(experts, p[:, 1] / self.h, p[:, 0] / self.h) @ w
        return (np.full(len(experts), r, dtype=np.intp), np.asarray(experts, dtype=np.intp),
                share)

    def _window_shares(self, units: NDArray[np.intp]
                       ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """Return the units' reads of every expert whose window reaches them, expert by expert."""
        node_row, node, _ = self._nodes_of(units)
        p = self._nodes[node]
        wt = self._weight[node]
        rows, experts, shares = [], [], []
        # Reads from one lattice step before a window on touch its first row / column.
        fr, fc = p[:, 1] / self.h, p[:, 0] / self.h
        for k, idx, val in self._pool.window_reads(fr, fc, border=1):
            r, inv = np.unique(node_row[idx], return_inverse=True)
            rows.append(r)
            experts.append(np.full(r.shape[0], k, dtype=np.intp))
            # numpy's stub types every bincount as intp; with float weights it is float64.
            shares.append(cast('NDArray[np.float64]', np.bincount(
                inv, weights=val * wt[idx], minlength=r.shape[0])))
        if not rows:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp), np.zeros(0)
        return np.concatenate(rows), np.concatenate(experts), np.concatenate(shares)

    def _nodes_of(self, units: NDArray[np.intp]
                  ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """Return the gate nodes of ``units``: each node's row in ``units``, index, and counts."""
        lo = self._start[units]
        count = self._start[units + 1] - lo
        node_row = np.repeat(np.arange(units.shape[0]), count)
        node = np.repeat(lo - (np.cumsum(count) - count), count) + np.arange(int(count.sum()))
        return node_row, node, count

    # -- Eq. 15 by ancestral sampling (the parallel sampler's 'lattice' proposal) -------------

    def total_field(self) -> Window:
        """Return the sum of every expert's field, on the box that holds their windows."""
        return self._pool.total()

    def self_shares(self, units: NDArray[np.intp]) -> NDArray[np.float64]:
        """Return ``S_u``, each unit's own stamp read at its own gate nodes."""
        return self._self[np.asarray(units, dtype=np.intp)]

    def draw_experts(self, units: NDArray[np.intp], rng: np.random.Generator
                     ) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """
        Draw one expert per unit with probability ``A_k(u) / T(u)``, reading one lattice point.

        ``A_k(u) = sum_a w_a F_k(a)`` is the field of expert ``k`` at the unit's gate nodes
        (its own stamp included, so ``A_k(u) = s_k(u) + [c_u = k] S_u``) and ``T(u)`` their
        sum over the experts, read from the summed field (:meth:`total_field`). The draw is
        ancestral: a gate node ``a`` with probability ``w_a T(a) / T(u)``, one of the four
        lattice points of its bilinear read with probability ``beta_c T(c) / T(a)``, then an
        expert with probability ``F_k(c) / T(c)`` among those indexed in the point's tile.
        Since bilinear reads are linear, the product is ``A_k(u) / T(u)`` exactly; the cost per
        unit is its nodes plus the experts of one tile, not its nodes times the experts.

        Parameters
        ----------
        units
            ``(U,)`` units.
        rng
            source of the draws.

        Returns
        -------
        expert, total
            ``(U,)`` the drawn experts (-1 where no field reaches the unit) and ``T(u)``.

        """
        units = np.asarray(units, dtype=np.intp)
        n_u = units.shape[0]
        drawn = np.full(n_u, -1, dtype=np.intp)
        if n_u == 0 or not len(self._pool):
            return drawn, np.zeros(n_u)
        node_row, node, count = self._nodes_of(units)
        p = self._nodes[node]
        fr, fc = p[:, 1] / self.h, p[:, 0] / self.h
        total = self.total_field()
        th, tw = total.data.shape
        padded = np.pad(total.data, 1)

        def at(r: NDArray[np.intp], c: NDArray[np.intp]) -> NDArray[np.float64]:
            # Lattice values of the summed field, 0 outside its box (the zero border).
            rr = np.clip(r - total.r0 + 1, 0, th + 1)
            cc = np.clip(c - total.c0 + 1, 0, tw + 1)
            return padded[rr, cc]

        ri, ci = np.floor(fr).astype(np.intp), np.floor(fc).astype(np.intp)
        tr, tc = fr - ri, fc - ci
        # Corners (0, 0), (0, 1), (1, 0), (1, 1) of each node's bilinear read.
        corner = np.stack([(1 - tr) * (1 - tc) * at(ri, ci), (1 - tr) * tc * at(ri, ci + 1),
                           tr * (1 - tc) * at(ri + 1, ci), tr * tc * at(ri + 1, ci + 1)], 1)
        node_t = corner.sum(axis=1)
        weight = self._weight[node] * node_t
        # numpy's stub types every bincount as intp; with float weights it is float64.
        t_u = cast('NDArray[np.float64]', np.bincount(node_row, weights=weight, minlength=n_u))
        has = t_u > 0
        if not np.any(has):
            return drawn, t_u
        # A node per unit (rows are contiguous), then a corner of its read.
        cum = np.cumsum(weight)
        start = np.cumsum(count) - count
        end = np.maximum(start + count - 1, start)
        target = cum[start] - weight[start] + rng.random(n_u) * t_u
        pick = np.clip(np.searchsorted(cum, target, side='right'), start, end)[has]
        rows = np.flatnonzero(has)
        c_cum = np.cumsum(corner[pick], axis=1)
        which = (c_cum < rng.random(rows.shape[0])[:, None] * c_cum[:, 3:4]).sum(axis=1)
        which = np.minimum(which, 3)
        lr = ri[pick] + which // 2
        lc = ci[pick] + which % 2
        # An expert per lattice point, among those whose window covers the point's tile.
        u01 = rng.random(rows.shape[0])
        code = (lr // TILE).astype(np.int64) * CODE + (lc // TILE).astype(np.int64)
        order = np.argsort(code, kind='stable')
        bounds = np.flatnonzero(np.diff(code[order])) + 1
        for group in np.split(order, bounds):
            tile = (int(lr[group[0]]) // TILE, int(lc[group[0]]) // TILE)
            experts = self._pool.experts_in((tile,))
            if not experts:
                continue
            value = self._pool.lattice_values(experts, lr[group], lc[group])
            v_cum = np.cumsum(value, axis=0)
            top = v_cum[-1]
            k = (v_cum < (u01[group] * top)[None, :]).sum(axis=0)
            ok = top > 0
            drawn[rows[group[ok]]] = np.asarray(experts, dtype=np.intp)[
                np.minimum(k[ok], len(experts) - 1)]
        return drawn, t_u

    def nearest_unit(self, u: int) -> int:
        """Return the unit with the gate node nearest to unit ``u``'s nodes (not ``u``)."""
        tree = self._kd()
        p, _ = self.unit_nodes(u)
        kq = min(self._nodes.shape[0], p.shape[0] + 1 + 8)
        d, j = tree.query(p, k=kq)
        d, j = np.atleast_2d(d), np.atleast_2d(j)
        other = self._unit[j] != u
        if not np.any(other):
            return -1
        flat = int(np.argmin(np.where(other, d, np.inf)))
        return int(self._unit[j.ravel()[flat]])

    def _kd(self) -> cKDTree:
        if self._tree is None:
            self._tree = cKDTree(self._nodes)
        return self._tree

    # -- test points (Alg. 1, line 8) --------------------------------------------------------

    def expert_weights(self, points: NDArray[np.float64]
                       ) -> tuple[list[int], list[NDArray[np.intp]], list[NDArray[np.float64]],
                                  NDArray[np.float64]]:
        """
        Return every expert's field at the test points it reaches.

        Parameters
        ----------
        points
            ``(m, 2)`` test locations [m].

        Returns
        -------
        experts, rows, values, total
            per expert: the points inside its window and its field there (``(r,)`` each);
            and ``(m,)`` the sum over experts (0 beyond every window).

        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        fr, fc = points[:, 1] / self.h, points[:, 0] / self.h
        experts, rows, values = [], [], []
        total = np.zeros(points.shape[0])
        for k, idx, val in self._pool.window_reads(fr, fc, border=0):
            experts.append(k)
            rows.append(idx)
            values.append(val)
            total[idx] += val
        return experts, rows, values, total

    def nearest_units(self, points: NDArray[np.float64]) -> NDArray[np.intp]:
        """Return the unit of the gate node nearest to each of ``(m, 2)`` points."""
        _, j = self._kd().query(np.asarray(points, dtype=float).reshape(-1, 2), k=1)
        return self._unit[np.asarray(j, dtype=np.intp)]
