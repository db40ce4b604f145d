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
The input-dependent Dirichlet-process gate (Eqs. 15-16).

The occupation number of expert ``k`` seen from observation ``i`` is a kernel-weighted share of
its neighbours (Eq. 15),

    n_-i,k(X, phi) = (n - 1) * sum_{i' != i} K_phi(x_i, x_i') [c_i' = k]
                             / sum_{i' != i} K_phi(x_i, x_i'),

with a squared-exponential ``K_phi`` of length-scale ``phi``; the prior of joining ``k`` is
``n_-i,k / (n - 1 + alpha)`` and of opening a new expert ``alpha / (n - 1 + alpha)`` (Eq. 16).

Segment locations. A free segment is not a point, so ``K_phi`` between two observations is
the average of ``K_phi`` over their location nodes (``location='nodes'``, the default): a point
has one node, a segment has nodes at the midpoints of equal pieces no longer than
``node_spacing * phi``. ``location='midpoint'`` uses one node at the segment's midpoint instead
(cheaper, but an 8 m beam then gates like a point 4 m from the robot).

Locality. ``K_phi`` is cut off at ``cutoff * phi``: the neighbour graph is a sparse matrix built
with :class:`scipy.spatial.cKDTree`, so the gate of one observation costs in proportion to its
neighbourhood, never to the number of experts or observations. An observation (or test cell)
with no neighbour inside the cut-off falls back to the limit of Eq. 15 as the kernel vanishes:
its weights are rescaled by the nearest neighbour's, so the nearest neighbours dominate.

Growth. Adding a batch evaluates only the pairs with a new observation: the KD trees over the
nodes and the sparse weights are kept as a few parts merged like a binary counter, and only
the fallback rows that a new observation can enter are recomputed, so an add costs about
``O(new * neighbourhood)`` amortised instead of ``O(n)`` (docs/results.md, "Measurements
behind the design choices", "graph growth"). :attr:`DirichletGate.changed` names the older rows
that changed.

"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast, Literal

from imgp_mapping.geometry.observations import Observations
import numpy as np
from numpy.typing import NDArray
from scipy import sparse
from scipy.spatial import cKDTree

__all__ = ['DirichletGate', 'GateConfig', 'GateError', 'location_nodes', 'sample_rows']

LocationMode = Literal['nodes', 'midpoint']
LOCATIONS: tuple[str, ...] = ('nodes', 'midpoint')


class GateError(ValueError):
    """An invalid gate configuration or query."""


@dataclass(frozen=True)
class GateConfig:
    """
    Parameters of the input-dependent Dirichlet process (Eqs. 15-16).

    Attributes
    ----------
    alpha
        concentration parameter (5 in the paper's map experiment).
    phi
        gating length-scale [m] (1 in the paper's map experiment).
    cutoff
        ``K_phi`` is treated as 0 beyond ``cutoff * phi`` (``exp(-cutoff**2 / 2)``).
    location
        ``'nodes'``: average ``K_phi`` over nodes along a segment; ``'midpoint'``: one node.
    node_spacing
        longest piece of a segment per node, in units of ``phi``.

    """

    alpha: float = 5.0
    phi: float = 1.0
    cutoff: float = 3.0
    location: LocationMode = 'nodes'
    node_spacing: float = 1.0

    def __post_init__(self) -> None:
        for name in ('alpha', 'phi', 'cutoff', 'node_spacing'):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                msg = f'{name} must be a finite number > 0, got {value!r}'
                raise GateError(msg)
        if self.location not in LOCATIONS:
            msg = f'location must be one of {LOCATIONS}, got {self.location!r}'
            raise GateError(msg)


def location_nodes(obs: Observations, *, spacing: float,
                   location: LocationMode = 'nodes'
                   ) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.float64]]:
    """
    Return the gating nodes of observations.

    Parameters
    ----------
    obs
        ``n`` observations.
    spacing
        longest piece of a segment per node [m].
    location
        ``'nodes'`` or ``'midpoint'``.

    Returns
    -------
    nodes, owner, weight
        ``(N, 2)`` node positions [m], ``(N,)`` index of the observation each belongs to, and
        ``(N,)`` node weights ``1 / m_i`` (the nodes of one observation sum to 1).

    """
    n = len(obs)
    if location == 'midpoint' or n == 0:
        return obs.midpoints.copy(), np.arange(n, dtype=np.intp), np.ones(n)
    counts = np.maximum(1, np.ceil(obs.lengths / spacing - 1e-9)).astype(np.intp)
    counts[~obs.is_segment] = 1
    owner = np.repeat(np.arange(n, dtype=np.intp), counts)
    first = np.cumsum(counts) - counts
    # Midpoint rule on [0, 1]: node j of m sits at (j + 1/2) / m.
    u = (np.arange(owner.shape[0]) - first[owner] + 0.5) / counts[owner]
    nodes = obs.start[owner] + u[:, None] * (obs.end[owner] - obs.start[owner])
    return nodes, owner, 1.0 / counts[owner]


def sample_rows(weights: sparse.csr_matrix, rng: np.random.Generator) -> NDArray[np.intp]:
    """
    Draw one column per row with probability proportional to the row's entries.

    Parameters
    ----------
    weights
        ``(m, K)`` non-negative sparse weights; every row must have a positive sum.
    rng
        random generator.

    Returns
    -------
    columns
        ``(m,)`` sampled column per row.

    """
    w = sparse.csr_matrix(weights)
    w.sum_duplicates()
    m = w.shape[0]
    lengths = np.diff(w.indptr)
    if np.any(lengths == 0):
        msg = f'rows without weight: {np.flatnonzero(lengths == 0)[:10]!r}'
        raise GateError(msg)
    cum = np.cumsum(w.data)
    row_end = cum[w.indptr[1:] - 1]
    row_start = row_end - np.add.reduceat(w.data, w.indptr[:-1])
    target = row_start + rng.random(m) * (row_end - row_start)
    pos = np.searchsorted(cum, target, side='right')
    pos = np.clip(pos, w.indptr[:-1], w.indptr[1:] - 1)
    columns: NDArray[np.intp] = w.indices[pos].astype(np.intp)
    return columns


def _resized(matrix: sparse.csr_matrix, n: int) -> sparse.csr_matrix:
    """Return a square CSR ``matrix`` padded with empty rows and columns to ``(n, n)``."""
    if matrix.shape == (n, n):
        return matrix
    rows = matrix.shape[0]
    indptr = np.concatenate([matrix.indptr, np.full(n - rows, matrix.indptr[-1])])
    return sparse.csr_matrix((matrix.data, matrix.indices, indptr), shape=(n, n))


class DirichletGate:
    """
    Sparse neighbour weights ``K_phi`` between observations and the gate of Eqs. 15-16.

    Observations are added in batches (:meth:`add`); indices are positions in the order added.

    """

    def __init__(self, config: GateConfig = GateConfig()) -> None:
        self.config = config
        self._nodes = np.zeros((0, 2))
        self._owner = np.zeros(0, dtype=np.intp)
        self._nweight = np.zeros(0)
        # Observation i owns nodes _node_start[i]:_node_start[i + 1] (nodes are added in order).
        self._node_start = np.zeros(1, dtype=np.intp)
        # KD trees over consecutive node ranges (tree, first node), merged like a binary
        # counter so that an add costs O(new log N) and a query visits O(log N) trees.
        self._trees: list[tuple[cKDTree, int]] = []
        self._n = 0
        # Weights inside the cut-off, symmetric, as a few CSR parts: each add contributes the
        # new-new and new-old pairs (rows of old observations included), and parts of similar
        # size are merged, so an add costs O(new * neighbourhood), amortised, not O(nnz).
        self._parts: list[sparse.csr_matrix] = []
        # Rows without a neighbour inside the cut-off: rescaled nearest neighbours (Eq. 15
        # limit) and the nearest distance they were scaled by.
        self._fallback: dict[int, tuple[NDArray[np.intp], NDArray[np.float64], float]] = {}
        self._merged: sparse.csr_matrix | None = sparse.csr_matrix((0, 0))
        self.changed = np.zeros(0, dtype=np.intp)

    @property
    def n(self) -> int:
        """Return the number of observations."""
        return self._n

    @property
    def radius(self) -> float:
        """Cut-off distance [m]."""
        return self.config.cutoff * self.config.phi

    @property
    def weights(self) -> sparse.csr_matrix:
        """``(n, n)`` row weights ``K_phi(x_i, x_i')`` for ``i' != i`` (rows may be rescaled)."""
        if self._merged is None:
            n = self._n
            total = sparse.csr_matrix((n, n))
            for part in self._parts:
                total = total + _resized(part, n)
            if self._fallback:
                rows = [np.full(c.shape[0], i) for i, (c, _, _) in self._fallback.items()]
                cols = [c for c, _, _ in self._fallback.values()]
                vals = [v for _, v, _ in self._fallback.values()]
                total = total + sparse.csr_matrix(
                    (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                    shape=(n, n))
            self._merged = sparse.csr_matrix(total)
        return self._merged

    def add(self, obs: Observations) -> None:
        """
        Add observations and extend the neighbour graph.

        Only the pairs with a new observation are evaluated; :attr:`changed` then holds the
        older observations whose weights changed (new neighbours or a new fallback).

        Parameters
        ----------
        obs
            new observations; they get indices ``n, ..., n + len(obs) - 1``.

        """
        k = len(obs)
        if k == 0:
            self.changed = np.zeros(0, dtype=np.intp)
            return
        cfg = self.config
        nodes, owner, nweight = location_nodes(obs, spacing=cfg.node_spacing * cfg.phi,
                                               location=cfg.location)
        owner = owner + self._n
        n_old, n_new = self._n, self._n + k
        new_tree = cKDTree(nodes)
        # Pairs new-new and new-old only: old-old weights do not change.
        rows_, cols_, vals_ = [], [], []
        i, j, v = self._node_pairs(new_tree, new_tree, nweight, owner, nweight, owner)
        rows_.append(i)
        cols_.append(j)
        vals_.append(v)
        for tree, first in self._trees:
            last = first + tree.n
            i, j, v = self._node_pairs(new_tree, tree, nweight, owner,
                                       self._nweight[first:last], self._owner[first:last])
            rows_ += [i, j]
            cols_ += [j, i]
            vals_ += [v, v]
        r, c, val = np.concatenate(rows_), np.concatenate(cols_), np.concatenate(vals_)
        keep = r != c
        part = sparse.csr_matrix((val[keep], (r[keep], c[keep])), shape=(n_new, n_new))
        part.sum_duplicates()
        changed_old = np.unique(r[keep][r[keep] < n_old])
        self._nodes = np.concatenate([self._nodes, nodes])
        self._owner = np.concatenate([self._owner, owner])
        self._nweight = np.concatenate([self._nweight, nweight])
        counts = np.bincount(owner - n_old, minlength=k)
        self._node_start = np.concatenate([self._node_start,
                                           self._node_start[-1] + np.cumsum(counts)])
        self._add_tree(new_tree, self._nodes.shape[0] - nodes.shape[0])
        self._add_part(part)
        self._n = n_new
        self.changed = np.union1d(changed_old, self._update_fallback(new_tree, n_old,
                                                                     changed_old))
        self._merged = None

    def _add_tree(self, tree: cKDTree, first: int) -> None:
        self._trees.append((tree, first))
        while len(self._trees) >= 2 and self._trees[-1][0].n * 2 >= self._trees[-2][0].n:
            (_, f0), _ = self._trees[-2], self._trees.pop()
            self._trees[-1] = (cKDTree(self._nodes[f0:]), f0)

    def _add_part(self, part: sparse.csr_matrix) -> None:
        self._parts.append(part)
        while len(self._parts) >= 2 and self._parts[-1].nnz * 2 >= self._parts[-2].nnz:
            top = self._parts.pop()
            self._parts[-1] = sparse.csr_matrix(_resized(self._parts[-1], top.shape[0]) + top)

    def _row_nnz(self, rows: NDArray[np.intp]) -> NDArray[np.intp]:
        """Return the within-cut-off neighbour count of observations ``rows``."""
        count = np.zeros(rows.shape[0], dtype=np.intp)
        for part in self._parts:
            inside = rows < part.shape[0]
            r = rows[inside]
            count[inside] += part.indptr[r + 1] - part.indptr[r]
        return count

    def _update_fallback(self, new_tree: cKDTree, n_old: int,
                         changed_old: NDArray[np.intp]) -> NDArray[np.intp]:
        """Refresh the fallback rows the new observations affect; return changed old rows."""
        if self._n < 2:
            return np.zeros(0, dtype=np.intp)
        for i in changed_old.tolist():
            self._fallback.pop(i, None)  # it has neighbours inside the cut-off now
        todo = []
        for i, (_, _, dmin) in self._fallback.items():
            pts = self._nodes[self._node_start[i]:self._node_start[i + 1]]
            d, _ = new_tree.query(pts, k=1)
            if float(np.min(d)) <= dmin + self.radius:
                todo.append(i)  # a new observation is near enough to enter its row
        changed = np.array(todo, dtype=np.intp)
        new_rows = np.arange(n_old, self._n, dtype=np.intp)
        isolated = new_rows[self._row_nnz(new_rows) == 0]
        if n_old == 1 and self._row_nnz(np.zeros(1, dtype=np.intp))[0] == 0:
            todo.append(0)  # the first observation had nobody to fall back on
            changed = np.append(changed, 0)
        for i in todo + isolated.tolist():
            lo, hi = self._node_start[i], self._node_start[i + 1]
            self._fallback[i] = self._fallback_row(self._nodes[lo:hi], self._nweight[lo:hi],
                                                   exclude=int(i))
        return changed

    def _node_pairs(self, tree_a: cKDTree, tree_b: cKDTree, wa: NDArray[np.float64],
                    oa: NDArray[np.intp], wb: NDArray[np.float64], ob: NDArray[np.intp]
                    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """Observation pairs and ``w_a w_b K_phi(a, b)`` of node pairs within the cut-off."""
        pairs = tree_a.sparse_distance_matrix(tree_b, self.radius, output_type='ndarray')
        i, j, d = pairs['i'], pairs['j'], pairs['v']
        value = wa[i] * wb[j] * np.exp(-0.5 * (d / self.config.phi) ** 2)
        return oa[i], ob[j], value

    def _fallback_row(self, points: NDArray[np.float64], pweight: NDArray[np.float64],
                      exclude: int = -1
                      ) -> tuple[NDArray[np.intp], NDArray[np.float64], float]:
        """Weights of the nearest observations, scaled by the nearest distance (Eq. 15 limit)."""
        phi = self.config.phi
        dmin = np.inf
        for tree, first in self._trees:
            kq = min(tree.n, points.shape[0] + 1 + 8)
            d, j = tree.query(points, k=kq)
            d, j = np.atleast_2d(d), np.atleast_2d(j)
            other = self._owner[first + j] != exclude
            dmin = min(dmin, float(np.min(np.where(other, d, np.inf))))
        cols, vals = [], []
        for tree, first in self._trees:
            for a, near in enumerate(tree.query_ball_point(points, dmin + self.radius)):
                near = first + np.asarray(near, dtype=np.intp)
                near = near[self._owner[near] != exclude]
                dist = np.linalg.norm(self._nodes[near] - points[a], axis=1)
                cols.append(self._owner[near])
                vals.append(pweight[a] * self._nweight[near]
                            * np.exp(-0.5 * (dist ** 2 - dmin ** 2) / phi ** 2))
        col = np.concatenate(cols)
        val = np.concatenate(vals)
        uniq, inv = np.unique(col, return_inverse=True)
        # numpy's stub types every bincount as intp; with float weights it is float64.
        return uniq.astype(np.intp), cast('NDArray[np.float64]',
                                          np.bincount(inv, weights=val)), dmin

    def neighbours(self, i: int) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Return the neighbours ``i' != i`` of observation ``i`` and their weights ``(k,)``."""
        if i in self._fallback:
            c, v, _ = self._fallback[i]
            return c, v
        idx, val = [], []
        for part in self._parts:
            if i < part.shape[0]:
                lo, hi = part.indptr[i], part.indptr[i + 1]
                if hi > lo:
                    idx.append(part.indices[lo:hi])
                    val.append(part.data[lo:hi])
        if len(idx) == 1:
            return idx[0], val[0]
        if not idx:
            return np.zeros(0, dtype=np.intp), np.zeros(0)
        return np.concatenate(idx), np.concatenate(val)

    def prior(self, i: int, labels: NDArray[np.intp]
              ) -> tuple[NDArray[np.intp], NDArray[np.float64], float]:
        """
        Return the gate prior of observation ``i`` given the others' experts (Eq. 16).

        Parameters
        ----------
        i
            observation index.
        labels
            ``(n,)`` expert of every observation (entry ``i`` is ignored).

        Returns
        -------
        experts, prob, p_new
            ``(k,)`` experts with non-zero weight near ``i``, their probabilities
            ``n_-i,k(X, phi) / (n - 1 + alpha)`` (Eq. 15), and the new-expert probability
            ``alpha / (n - 1 + alpha)``.

        """
        alpha = self.config.alpha
        n = self._n
        p_new = alpha / (n - 1 + alpha)
        idx, w = self.neighbours(i)
        if idx.size == 0:
            return np.zeros(0, dtype=np.intp), np.zeros(0), 1.0
        experts, inv = np.unique(labels[idx], return_inverse=True)
        share = np.bincount(inv, weights=w)
        prob = share * ((n - 1) / (share.sum() * (n - 1 + alpha)))
        return experts.astype(np.intp), prob, p_new

    def point_weights(self, points: NDArray[np.float64], *, block: int = 8192
                      ) -> sparse.csr_matrix:
        """
        Return ``K_phi`` between test points and every observation.

        Parameters
        ----------
        points
            ``(m, 2)`` test locations [m].
        block
            points per tree query (bounds memory).

        Returns
        -------
        weights
            ``(m, n)`` sparse weights; rows of points beyond the cut-off of every observation
            hold their rescaled nearest neighbours instead, so no row is empty.

        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        m = points.shape[0]
        if not self._trees or self._n == 0:
            msg = f'gate has no observations to weigh {m!r} points against'
            raise GateError(msg)
        parts = []
        for lo in range(0, m, block):
            chunk = points[lo:lo + block]
            tree = cKDTree(chunk)
            ones = np.ones(chunk.shape[0])
            rows = np.arange(chunk.shape[0], dtype=np.intp)
            r, c, v = [], [], []
            for tb, first in self._trees:
                last = first + tb.n
                i, j, w = self._node_pairs(tree, tb, ones, rows, self._nweight[first:last],
                                           self._owner[first:last])
                r.append(i)
                c.append(j)
                v.append(w)
            parts.append(sparse.csr_matrix((np.concatenate(v), (np.concatenate(r),
                                                                np.concatenate(c))),
                                           shape=(chunk.shape[0], self._n)))
        within = sparse.csr_matrix(sparse.vstack(parts)) if parts else sparse.csr_matrix(
            (0, self._n))
        empty = np.flatnonzero(np.diff(within.indptr) == 0)
        if empty.size == 0:
            return within
        # Names of their own: rows, r, c and v above hold the within-cut-off pairs' types.
        near_rows, near_cols, near_vals = [], [], []
        for e in empty:
            near_c, near_v, _ = self._fallback_row(points[e:e + 1], np.ones(1))
            near_rows.append(np.full(near_c.shape[0], e))
            near_cols.append(near_c)
            near_vals.append(near_v)
        extra = sparse.csr_matrix((np.concatenate(near_vals), (np.concatenate(near_rows),
                                                               np.concatenate(near_cols))),
                                  shape=within.shape)
        return sparse.csr_matrix(within + extra)

    def expert_probabilities(self, weights: sparse.csr_matrix, labels: NDArray[np.intp],
                             ) -> tuple[sparse.csr_matrix, NDArray[np.intp]]:
        """
        Return the gate's expert probabilities at test points (Eq. 16, new expert left out).

        Parameters
        ----------
        weights
            ``(m, n)`` from :meth:`point_weights`.
        labels
            ``(n,)`` expert of every observation.

        Returns
        -------
        prob, experts
            ``(m, K)`` sparse row-stochastic probabilities over the ``K`` experts
            ``experts`` (``(K,)`` labels, sorted).

        """
        experts, inv = np.unique(labels, return_inverse=True)
        onehot = sparse.csr_matrix((np.ones(labels.shape[0]), (np.arange(labels.shape[0]),
                                                               inv)),
                                   shape=(labels.shape[0], experts.shape[0]))
        share = sparse.csr_matrix(weights @ onehot)
        total = np.asarray(share.sum(axis=1)).ravel()
        scale = np.divide(1.0, total, out=np.zeros_like(total), where=total > 0)
        prob = sparse.csr_matrix(sparse.diags(scale) @ share)
        prob.eliminate_zeros()
        return prob, experts.astype(np.intp)

    def sample_test(self, weights: sparse.csr_matrix, labels: NDArray[np.intp],
                    rng: np.random.Generator) -> NDArray[np.intp]:
        """
        Draw test indicators ``c*`` from the gate (Alg. 1, line 8; Eq. 16).

        A new expert at a test point has no data and would predict the prior, so the draw is
        over the existing experts (Eq. 16 renormalised without the ``alpha`` term).

        Parameters
        ----------
        weights
            ``(m, n)`` from :meth:`point_weights`.
        labels
            ``(n,)`` expert of every observation.
        rng
            random generator.

        Returns
        -------
        experts
            ``(m,)`` sampled expert label per point.

        """
        prob, experts = self.expert_probabilities(weights, labels)
        return experts[sample_rows(prob, rng)]
