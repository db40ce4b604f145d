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
Integral covariances of observations over beam segments (Eq. 7), for any point kernel.

Every observation (a hit point or a free segment) is expanded into quadrature nodes with
weights: a point is one node of weight 1; a segment ``l(u) = s + u (e - s)`` of length ``L``
gets the composite Clenshaw-Curtis nodes of :mod:`imgp_mapping.gp.quadrature` with weights
``L w_j`` in the arc-length ('integral') form, ``cov(F(l), f(x)) = L int_0^1 k(l(u), x) du``,
``cov(F(l), F(l')) = L L' int int k(l(u), l'(v)) du dv`` (``docs/design.md``, "Segment labels
and the integral kernel"), or ``w_j`` in the segment-mean ('mean') form. The covariance of
observations is then ``W^T K(nodes, nodes) W``
with the sparse weight matrix ``W``, positive semi-definite by construction because the same
nodes serve every entry. Node blocks are contiguous, so ``W^T A`` is a weighted
``numpy.add.reduceat`` over blocks.

The node-pair work is done in cache-sized tiles (256 x 256 nodes for :func:`unit_covariance`,
2048 nodes x 128 points for :func:`cross_covariance`), each reduced over its rows' nodes by a
cached sparse ``W^T`` and over its columns by ``reduceat``; the distances are recomputed per
tile, which costs less than storing them for a fit (half a gigabyte for a large expert) and
reading them back (docs/results.md, "Implementation timings"). Every observation's row sums
run over the same nodes in the same order whatever the tiling.

"""

from __future__ import annotations

from dataclasses import dataclass
import functools
from typing import cast, Iterator, Literal, overload, TYPE_CHECKING

from imgp_mapping.geometry.observations import Observations
from imgp_mapping.gp.quadrature import QuadratureConfig, segment_rule
import numpy as np
from numpy.typing import NDArray
import scipy.sparse as sp
from scipy.spatial.distance import cdist

if TYPE_CHECKING:
    from imgp_mapping.gp.kernels import Kernel

__all__ = ['NodeSet', 'cross_covariance', 'expand_observations', 'node_cross_covariance',
           'node_distance_blocks', 'observation_covariance', 'self_covariance',
           'unit_covariance', 'unit_covariance_rows']

# Nodes per row block of node-kernel matrices: bounds memory to about
# ``_BLOCK_ROWS * n_nodes`` floats per temporary and keeps the work cache-friendly.
_BLOCK_ROWS = 256
# Row blocks per tile of :func:`unit_covariance`: tiles of 256 x 256 nodes (512 KiB) stay in
# L2 cache and were the fastest of 1, 2, 4 and 8 blocks (docs/results.md, "Implementation
# timings").
_TILE_GROUP = 1
# Entries of a point-to-node kernel matrix computed in one piece; larger ones are tiled by
# about _CROSS_TILE_NODES nodes and _CROSS_TILE_POINTS points.
_BLOCK_ENTRIES = 1 << 20
# A float32 cross-covariance smaller than this many entries is computed in float64: its
# conversions cost more than they save (measured: 376 nodes x 50 points, 0.9x).
_FLOAT32_MIN_ENTRIES = 1 << 16
_CROSS_TILE_NODES = 2048
_CROSS_TILE_POINTS = 128


@dataclass(frozen=True)
class NodeSet:
    """
    Quadrature nodes of observations, in contiguous blocks per observation.

    Attributes
    ----------
    nodes
        ``(N, 2)`` node locations [m].
    weights
        ``(N,)`` weights: a point's ``scale`` (1 unless given); ``L w_j`` (integral form)
            or ``w_j`` (mean form).
    starts
        ``(n,)`` index of each observation's first node.
    counts
        ``(n,)`` nodes per observation (>= 1).

    """

    nodes: NDArray[np.float64]
    weights: NDArray[np.float64]
    starts: NDArray[np.intp]
    counts: NDArray[np.intp]

    def __len__(self) -> int:
        return int(self.counts.shape[0])

    @property
    def n_nodes(self) -> int:
        """Return the number of nodes ``N``."""
        return int(self.weights.shape[0])

    @property
    def owner(self) -> NDArray[np.intp]:
        """``(N,)`` index of the observation each node belongs to."""
        return np.repeat(np.arange(len(self)), self.counts)

    def reduce(self, a: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
        """
        Return ``W^T a`` along ``axis``: the weighted sum over each observation's nodes.

        Parameters
        ----------
        a
            array with ``N`` entries along ``axis``.
        axis
            0 or 1 (or -1).

        Returns
        -------
        reduced
            the array with ``n`` entries along ``axis``.

        """
        shape = [1] * a.ndim
        shape[axis] = -1
        if len(self) == 0:
            out_shape = list(a.shape)
            out_shape[axis] = 0
            return np.zeros(out_shape)
        return np.add.reduceat(a * self.weights.reshape(shape), self.starts, axis=axis)

    def weight_matrix(self, first: int = 0) -> sp.csr_matrix:
        """
        Return ``W^T`` of the observations from ``first`` on, as a sparse matrix.

        Parameters
        ----------
        first
            first observation.

        Returns
        -------
        wt
            ``(n - first, N - starts[first])`` CSR matrix; ``wt @ a`` sums each observation's
            rows of a node-indexed ``a`` with the quadrature weights.

        """
        if first == 0:
            return self._weight_matrix
        return self._make_weight_matrix(first)

    @functools.cached_property
    def _weight_matrix(self) -> sp.csr_matrix:
        return self._make_weight_matrix(0)

    def range_weight_matrix(self, i0: int, i1: int) -> sp.csr_matrix:
        """
        Return ``W^T`` of the observations ``[i0, i1)`` over their own nodes (cached).

        Returns
        -------
        wt
            ``(i1 - i0, a1 - a0)`` CSR matrix for the nodes ``[a0, a1)`` of those
            observations.

        """
        cache = self._range_weights
        wt = cache.get((i0, i1))
        if wt is None:
            a0 = int(self.starts[i0])
            a1 = int(self.starts[i1 - 1] + self.counts[i1 - 1])
            indptr = np.append(self.starts[i0:i1] - a0, a1 - a0)
            wt = sp.csr_matrix((self.weights[a0:a1], np.arange(a1 - a0), indptr),
                               shape=(i1 - i0, a1 - a0))
            cache[(i0, i1)] = wt
        return wt

    @functools.cached_property
    def _range_weights(self) -> dict[tuple[int, int], sp.csr_matrix]:
        return {}

    def _make_weight_matrix(self, first: int) -> sp.csr_matrix:
        n = len(self)
        if first >= n:
            return sp.csr_matrix((0, 0))
        a0 = int(self.starts[first])
        indptr = np.append(self.starts[first:] - a0, self.n_nodes - a0)
        return sp.csr_matrix((self.weights[a0:], np.arange(self.n_nodes - a0), indptr),
                             shape=(n - first, self.n_nodes - a0))

    def subset(self, index: NDArray[np.intp]) -> NodeSet:
        """Return the node blocks of the observations ``index`` (in that order)."""
        index = np.asarray(index, dtype=np.intp)
        counts = self.counts[index]
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
        take = (np.repeat(self.starts[index] - starts, counts)
                + np.arange(int(counts.sum()), dtype=np.intp))
        return NodeSet(self.nodes[take].reshape(-1, 2), self.weights[take], starts, counts)

    @staticmethod
    def concat(a: NodeSet, b: NodeSet) -> NodeSet:
        """Return the node blocks of ``a`` followed by those of ``b``."""
        return NodeSet(np.concatenate([a.nodes, b.nodes]).reshape(-1, 2),
                       np.concatenate([a.weights, b.weights]),
                       np.concatenate([a.starts, b.starts + a.n_nodes]).astype(np.intp),
                       np.concatenate([a.counts, b.counts]).astype(np.intp))

    def row_blocks(self, max_rows: int = _BLOCK_ROWS) -> Iterator[tuple[int, int, int, int]]:
        """
        Yield observation ranges whose node blocks fill about ``max_rows`` rows.

        Yields
        ------
        i0, i1, a0, a1
            observations ``[i0, i1)`` own nodes ``[a0, a1)``.

        """
        n = len(self)
        ends = self.starts + self.counts
        i0 = 0
        while i0 < n:
            a0 = int(self.starts[i0])
            i1 = int(np.searchsorted(ends, a0 + max_rows, side='right'))
            i1 = max(i1, i0 + 1)
            yield i0, i1, a0, int(ends[i1 - 1])
            i0 = i1


def expand_observations(obs: Observations, *, length_scale: float,
                        quadrature: QuadratureConfig = QuadratureConfig()) -> NodeSet:
    """
    Expand observations into quadrature nodes (Eq. 7).

    Parameters
    ----------
    obs
        the observations.
    length_scale
        reference length-scale for the node counts [m].
    quadrature
        node-count rule.

    Returns
    -------
    nodes
        the node set, blocks in the order of ``obs``.

    """
    n = len(obs)
    lengths = obs.lengths
    seg = np.asarray(obs.is_segment, dtype=bool)
    panels = np.where(seg, quadrature.panels(lengths, length_scale), 0)
    m = np.where(seg, quadrature.nodes(lengths, length_scale), 1)
    counts = np.where(seg, panels * (m - 1) + 1, 1).astype(np.intp)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp)
    total = int(counts.sum())
    nodes = np.empty((total, 2))
    weights = np.empty(total)
    pts = np.flatnonzero(~seg)
    nodes[starts[pts]] = obs.start[pts]
    weights[starts[pts]] = 1.0 if obs.scale is None else obs.scale[pts]
    scale = lengths if obs.segment_form == 'integral' else np.ones(n)
    if seg.any():
        key = panels * 1024 + m
        for kk in np.unique(key[seg]):
            p, mm = divmod(int(kk), 1024)
            idx = np.flatnonzero(seg & (key == kk))
            u, w = segment_rule(int(p), int(mm))
            pos = starts[idx, None] + np.arange(u.shape[0])[None, :]
            d = obs.end[idx] - obs.start[idx]
            nodes[pos] = obs.start[idx, None, :] + u[None, :, None] * d[:, None, :]
            weights[pos] = scale[idx, None] * w[None, :]
    return NodeSet(nodes, weights, starts, counts)


def node_distance_blocks(ns: NodeSet) -> list[NDArray[np.float64]]:
    """
    Return the lower block triangle of the node distance matrix, one array per block.

    The distances do not depend on the hyperparameters, so an optimiser computes them once
    and passes them to :func:`observation_covariance` at every step.

    Parameters
    ----------
    ns
        the observations' nodes.

    Returns
    -------
    blocks
        for each block ``(i0, i1, a0, a1)`` of ``ns.row_blocks()``, the ``(N - a0, a1 - a0)``
        distances [m] between the nodes from ``a0`` on and the block's nodes.

    """
    return [cdist(ns.nodes[a0:], ns.nodes[a0:a1]) for _, _, a0, a1 in ns.row_blocks()]


@overload
def observation_covariance(kernel: Kernel, ns: NodeSet, *,
                           distances: list[NDArray[np.float64]] | None = None,
                           eval_gradient: Literal[False] = False) -> NDArray[np.float64]: ...


@overload
def observation_covariance(kernel: Kernel, ns: NodeSet, *,
                           distances: list[NDArray[np.float64]] | None = None,
                           eval_gradient: Literal[True]
                           ) -> tuple[NDArray[np.float64], NDArray[np.float64]]: ...


def observation_covariance(kernel: Kernel, ns: NodeSet, *,
                           distances: list[NDArray[np.float64]] | None = None,
                           eval_gradient: bool = False
                           ) -> NDArray[np.float64] | tuple[NDArray[np.float64],
                                                            NDArray[np.float64]]:
    """
    Return the covariance of observations ``W^T K(nodes, nodes) W`` (Eq. 7).

    Only the lower block triangle is evaluated, in tiles of about 256 x 256 nodes
    (:func:`unit_covariance`).

    Parameters
    ----------
    kernel
        the point kernel.
    ns
        the observations' nodes.
    distances
        the node distances of :func:`node_distance_blocks` to reuse, or ``None`` to compute
        them tile by tile.
    eval_gradient
        also return ``(n, n, 2)`` derivatives w.r.t. ``(log l, log sf2)``.

    Returns
    -------
    K or (K, dK)
        ``(n, n)`` covariance of the observations, and its gradient.

    """
    out, d_l = unit_covariance(kernel, ns, distances=distances, eval_gradient=eval_gradient)
    out *= kernel.signal_var
    if d_l is None:
        return out
    d_l *= kernel.signal_var
    return out, np.stack([d_l, out], axis=-1)


def _symmetrise_blocks(a: NDArray[np.float64],
                       blocks: list[tuple[int, int, int, int]]) -> None:
    """Copy the lower block triangle of ``a`` onto the upper one, in place."""
    for i0, i1, _, _ in blocks:
        diag = a[i0:i1, i0:i1]
        a[i0:i1, i0:i1] = np.tril(diag) + np.tril(diag, -1).T
        a[i0:i1, i1:] = a[i1:, i0:i1].T


def _reduce_tile(wt: sp.csr_matrix, k: NDArray[np.float64], col_w: NDArray[np.float64],
                 col_starts: NDArray[np.intp]) -> NDArray[np.float64]:
    """Return ``W_rows^T k W_cols`` of a node tile: rows by ``wt``, columns by ``reduceat``."""
    red = wt @ k
    red *= col_w
    return np.add.reduceat(red, col_starts, axis=1)


def _kernel_tile(kernel: Kernel, r: NDArray[np.float64],
                 bufs: tuple[NDArray[np.float64], NDArray[np.float64],
                             NDArray[np.float64] | None],
                 wt: sp.csr_matrix, col_w: NDArray[np.float64], col_starts: NDArray[np.intp]
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """
    Return the reduced kernel of a tile of node distances, and of its ``d/dlog l``.

    ``bufs`` are flat buffers of at least ``r.size`` floats for the kernel, its scratch and
    its derivative (``None``: no derivative); the rows are reduced by ``wt``, the columns by
    ``col_w`` and ``col_starts`` (:func:`_reduce_tile`).

    """
    a_buf, e_buf, d_buf = bufs
    shape, cells = r.shape, r.size
    dk = None if d_buf is None else d_buf[:cells].reshape(shape)
    k = kernel.evaluate_unit(r, out=a_buf[:cells].reshape(shape),
                             scratch=e_buf[:cells].reshape(shape), d_length=dk)
    dk_red = None if dk is None else _reduce_tile(wt, dk, col_w, col_starts)
    return _reduce_tile(wt, k, col_w, col_starts), dk_red


def unit_covariance(kernel: Kernel, ns: NodeSet, *,
                    distances: list[NDArray[np.float64]] | None = None,
                    eval_gradient: bool = False
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """
    Return the unit-``sf2`` observation covariance and its ``d/dlog l`` (Eq. 7).

    The node pairs of the lower block triangle are visited in tiles of one column block of
    about 256 nodes (:meth:`NodeSet.row_blocks`) by up to ``_TILE_GROUP`` row blocks, so the
    kernel's temporaries stay in cache; each tile is reduced over its rows' nodes and then its
    columns' (``W^T K W``).

    Parameters
    ----------
    kernel
        the point kernel; its ``signal_var`` is not used.
    ns
        the observations' nodes.
    distances
        the node distances of :func:`node_distance_blocks` to reuse, or ``None`` to compute
        them tile by tile.
    eval_gradient
        also return the derivative.

    Returns
    -------
    K1, dK1
        ``(n, n)`` symmetric covariance at ``sf2 = 1``, and its derivative w.r.t. ``log l``
        (``None`` without ``eval_gradient``); both freshly allocated.

    """
    n = len(ns)
    out = np.zeros((n, n))
    d_l = np.zeros((n, n)) if eval_gradient else None
    if n == 0:
        return out, d_l
    blocks = list(ns.row_blocks(_BLOCK_ROWS))
    nodes, weights, starts = ns.nodes, ns.weights, ns.starts
    cols_max = max(a1 - a0 for _, _, a0, a1 in blocks)
    size = cols_max * min(ns.n_nodes, cols_max * _TILE_GROUP)
    r_buf, a_buf, e_buf = np.empty(size), np.empty(size), np.empty(size)
    d_buf = np.empty(size) if eval_gradient else None
    for b, (i0, i1, a0, a1) in enumerate(blocks):
        ncol = a1 - a0
        col_w = weights[a0:a1]
        col_starts = starts[i0:i1] - a0
        for g in range(b, len(blocks), _TILE_GROUP):
            j0, _, c0, _ = blocks[g]
            _, j1, _, c1 = blocks[min(g + _TILE_GROUP, len(blocks)) - 1]
            wt = ns.range_weight_matrix(j0, j1)
            shape = (c1 - c0, ncol)
            if distances is None:
                r = r_buf[:shape[0] * ncol].reshape(shape)
                cdist(nodes[c0:c1], nodes[a0:a1], out=r)
            else:
                r = distances[b][c0 - a0:c1 - a0]
            k_red, dk_red = _kernel_tile(kernel, r, (a_buf, e_buf, d_buf), wt, col_w,
                                         col_starts)
            if d_l is not None and dk_red is not None:
                d_l[j0:j1, i0:i1] = dk_red
            out[j0:j1, i0:i1] = k_red
    _symmetrise_blocks(out, blocks)
    if d_l is not None:
        _symmetrise_blocks(d_l, blocks)
    return out, d_l


def unit_covariance_rows(kernel: Kernel, ns: NodeSet, first: int, *,
                         eval_gradient: bool = False
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """
    Return the rows of the later observations against the earlier ones in :func:`unit_covariance`.

    Every entry equals the one :func:`unit_covariance` computes for the same pair, bit for bit:
    both sum the later observation's nodes first (by rows of ``W^T``), then the earlier one's
    (by ``reduceat``), over the same node distances. A cache of the covariance of an expert's
    first ``first`` observations is thus extended to new ones without recomputing the old
    pairs (:meth:`imgp_mapping.gp.learning.HyperparameterLearning._unit_covariance`).

    Parameters
    ----------
    first
        observations ``[first, n)`` are the rows, ``[0, first)`` the columns.
    kernel, ns, eval_gradient
        as in :func:`unit_covariance`: the point kernel (its ``signal_var`` unused), the
        observations' nodes in order, and whether to return the derivative too.

    Returns
    -------
    B1, dB1
        ``(n - first, first)`` block at ``sf2 = 1``, and its derivative (``None`` without
        ``eval_gradient``).

    """
    n = len(ns)
    out = np.zeros((n - first, first))
    d_l = np.zeros((n - first, first)) if eval_gradient else None
    if first == 0 or first == n:
        return out, d_l
    old = ns.subset(np.arange(first))
    new = ns.subset(np.arange(first, n))
    col_blocks = list(old.row_blocks(_BLOCK_ROWS))
    row_blocks = list(new.row_blocks(_BLOCK_ROWS))
    cols_max = max(a1 - a0 for _, _, a0, a1 in col_blocks)
    rows_max = max(c1 - c0 for _, _, c0, c1 in row_blocks)
    size = cols_max * rows_max
    r_buf, a_buf, e_buf = np.empty(size), np.empty(size), np.empty(size)
    d_buf = np.empty(size) if eval_gradient else None
    for i0, i1, a0, a1 in col_blocks:
        col_w = old.weights[a0:a1]
        col_starts = old.starts[i0:i1] - a0
        for j0, j1, c0, c1 in row_blocks:
            wt = new.range_weight_matrix(j0, j1)
            r = r_buf[:(c1 - c0) * (a1 - a0)].reshape(c1 - c0, a1 - a0)
            cdist(new.nodes[c0:c1], old.nodes[a0:a1], out=r)
            k_red, dk_red = _kernel_tile(kernel, r, (a_buf, e_buf, d_buf), wt, col_w,
                                         col_starts)
            if d_l is not None and dk_red is not None:
                d_l[j0:j1, i0:i1] = dk_red
            out[j0:j1, i0:i1] = k_red
    return out, d_l


def node_cross_covariance(kernel: Kernel, a: NodeSet, b: NodeSet) -> NDArray[np.float64]:
    """Return the ``(len(a), len(b))`` covariance ``W_a^T K(nodes_a, nodes_b) W_b``."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    return a.reduce(cross_covariance(kernel, a.nodes, b), 0)


def cross_covariance(kernel: Kernel, x: NDArray[np.float64], ns: NodeSet, *,
                     transpose: bool = False) -> NDArray[np.float64]:
    """
    Return the covariance between latent values at points and observations.

    Parameters
    ----------
    kernel
        the point kernel.
    x
        ``(m, 2)`` points [m].
    ns
        the observations' nodes.
    transpose
        return ``(n, m)`` instead.

    Returns
    -------
    K
        ``(m, n)`` covariance ``K(x, nodes) W`` (or its transpose).

    """
    x = np.asarray(x, dtype=float).reshape(-1, 2)
    m = x.shape[0]
    out = np.empty((len(ns), m))
    if len(ns) and m:
        single = (getattr(kernel, 'precision', 'float64') == 'float32'
                  and ns.n_nodes * m >= _FLOAT32_MIN_ENTRIES)
        if not single and ns.n_nodes * m <= _BLOCK_ENTRIES:
            r = cdist(ns.nodes, x)
            k = kernel.evaluate_unit(r, out=r, scratch=np.empty_like(r))
            out[:] = ns.weight_matrix() @ k
        else:
            _cross_tiles(kernel, x, ns, out, single=single)
        out *= kernel.signal_var
    return out if transpose else out.T


def _cross_tiles(kernel: Kernel, x: NDArray[np.float64], ns: NodeSet,
                 out: NDArray[np.float64], *, single: bool) -> None:
    """
    Write ``W^T K(nodes, x) / sf2`` into ``out``, tile by tile.

    Tiles of up to ``_CROSS_TILE_NODES`` nodes (whole observations) by ``_CROSS_TILE_POINTS``
    points, so the kernel's temporaries stay in cache. ``single`` (``kernel.precision``
    float32): the distances, the kernel and the reduction in single precision, the
    coordinates taken relative to the points' centre before they are rounded, so the distances
    keep float32's relative accuracy at the scale of the expert, not of the map.
    """
    m = x.shape[0]
    step = min(m, _CROSS_TILE_POINTS)
    rows = max(a1 - a0 for _, _, a0, a1 in ns.row_blocks(_CROSS_TILE_NODES))
    dtype = np.float32 if single else np.float64
    r_buf, e_buf = np.empty(rows * step, dtype=dtype), np.empty(rows * step, dtype=dtype)
    if single:
        d_buf = np.empty(rows * step, dtype=np.float32)
        centre = x.mean(axis=0)
        px, py = (x - centre).astype(np.float32).T
        nodes = (ns.nodes - centre).astype(np.float32)
    for i0, i1, a0, a1 in ns.row_blocks(_CROSS_TILE_NODES):
        wt = ns.range_weight_matrix(i0, i1)
        if single:
            wt = wt.astype(np.float32)
            nx, ny = nodes[a0:a1, 0:1], nodes[a0:a1, 1:2]
        for j in range(0, m, step):
            j1 = min(j + step, m)
            shape = (a1 - a0, j1 - j)
            r = r_buf[:shape[0] * shape[1]].reshape(shape)
            if single:
                d = d_buf[:r.size].reshape(shape)
                np.subtract(nx, px[None, j:j1], out=r)
                np.multiply(r, r, out=r)
                np.subtract(ny, py[None, j:j1], out=d)
                np.multiply(d, d, out=d)
                r += d
                np.sqrt(r, out=r)
            else:
                cdist(ns.nodes[a0:a1], x[j:j1], out=r)
            k = kernel.evaluate_unit(r, out=r, scratch=e_buf[:r.size].reshape(shape))
            out[i0:i1, j:j1] = wt @ k


def self_covariance(kernel: Kernel, ns: NodeSet) -> NDArray[np.float64]:
    """Return the ``(n,)`` prior variances of the observations (diagonal of Eq. 7)."""
    n = len(ns)
    if n == 0:
        return np.zeros(0)
    # All node pairs within each block, vectorised: pair p of block i is (a, b) with
    # a, b in [starts_i, starts_i + counts_i).
    c2 = ns.counts ** 2
    block = np.repeat(np.arange(n), c2)
    local = np.arange(int(c2.sum())) - np.repeat(np.cumsum(c2) - c2, c2)
    a = ns.starts[block] + local // ns.counts[block]
    b = ns.starts[block] + local % ns.counts[block]
    r = np.linalg.norm(ns.nodes[a] - ns.nodes[b], axis=1)
    vals = ns.weights[a] * ns.weights[b] * kernel.from_distance(r)
    # numpy's stub types every bincount as intp; with float weights it is float64.
    return cast('NDArray[np.float64]', np.bincount(block, weights=vals, minlength=n))
