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

"""The neighbour-graph gate (:class:`DirichletGate`) behind the mixture's gate interface."""

from __future__ import annotations

from typing import cast, Iterator, TYPE_CHECKING

from imgp_mapping.models.imgp.gates.base import Gate, GATES, Shares
from imgp_mapping.models.imgp.gates.graph import DirichletGate
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.geometry.observations import Observations
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.models.imgp.units import UnitBook

__all__ = ['GraphBackend']


@GATES.register('graph')
class GraphBackend(Gate):
    """Eq. 15 from the observation-by-observation neighbour graph (``gate_backend='graph'``)."""

    def __init__(self, config: IMGPConfig) -> None:
        super().__init__(config)
        self._gate = DirichletGate(config.gate_config())
        self._unit_gate: dict[int, tuple[NDArray[np.intp], NDArray[np.float64]]] = {}
        self._point_cache: tuple[int, bytes, object] | None = None

    @property
    def backend(self) -> DirichletGate:
        """Return the neighbour graph."""
        return self._gate

    def add(self, obs: Observations, groups: list[NDArray[np.intp]], book: UnitBook) -> None:
        """Add the observations to the graph; forget the neighbours of units it changed."""
        self._gate.add(obs)
        self._point_cache = None
        for u in np.unique(book.unit_of[self._gate.changed]).tolist():
            self._unit_gate.pop(u, None)

    def _unit_neighbours(self, u: int, book: UnitBook
                         ) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Gate neighbours of unit ``u``'s observations outside the unit, and weights."""
        cached = self._unit_gate.get(u)
        if cached is not None:
            return cached
        members = book.units[u]
        if members.shape[0] == 1:
            idx, w = self._gate.neighbours(int(members[0]))
        else:
            parts = [self._gate.neighbours(int(i)) for i in members]
            idx = np.concatenate([p[0] for p in parts])
            w = np.concatenate([p[1] for p in parts])
            keep = book.unit_of[idx] != u
            idx, w = idx[keep], w[keep]
        self._unit_gate[u] = (idx, w)
        return idx, w

    def shares(self, units: NDArray[np.intp], own: NDArray[np.intp], book: UnitBook
               ) -> Shares:
        """Return the experts of each unit's neighbours and their summed weights (Eq. 15)."""
        found = [self._unit_neighbours(u, book) for u in np.asarray(units).tolist()]
        count = np.fromiter((f[0].shape[0] for f in found), dtype=np.intp, count=len(found))
        empty = np.zeros(0, dtype=np.intp)
        idx = np.concatenate([f[0] for f in found]) if found else empty
        w = np.concatenate([f[1] for f in found]) if found else np.zeros(0)
        node_row = np.repeat(np.arange(len(found)), count)
        lab = book.labels[idx]
        assigned = lab >= 0
        if not np.any(assigned):
            return empty, empty, np.zeros(0)
        node_row, lab = node_row[assigned], lab[assigned]
        # One key per (unit, expert), sorted by row, then expert.
        span = int(lab.max()) + 1
        keys, inv = np.unique(node_row * span + lab, return_inverse=True)
        # numpy's stub types every bincount as intp; with float weights it is float64.
        share = cast('NDArray[np.float64]', np.bincount(inv, weights=w[assigned]))
        return keys // span, keys % span, share

    def _point_weights(self, points: NDArray[np.float64]) -> object:
        key = points.tobytes()
        if (self._point_cache is not None and self._point_cache[0] == points.shape[0]
                and self._point_cache[1] == key):
            return self._point_cache[2]
        weights = self._gate.point_weights(points)
        self._point_cache = (points.shape[0], key, weights)
        return weights

    def sample_experts(self, points: NDArray[np.float64], book: UnitBook,
                       rng: np.random.Generator) -> NDArray[np.intp]:
        """Draw each point's expert from its neighbours' weights (Eq. 16)."""
        return self._gate.sample_test(self._point_weights(points), book.labels, rng)

    def mixing_weights(self, points: NDArray[np.float64], book: UnitBook
                       ) -> Iterator[tuple[int, NDArray[np.intp], NDArray[np.float64]]]:
        """Yield every expert's gate probability at the points it reaches (Eq. 16)."""
        gate_prob, experts = self._gate.expert_probabilities(self._point_weights(points),
                                                             book.labels)
        gate_prob = gate_prob.tocsc()
        for col, k in enumerate(experts.tolist()):
            lo, hi = gate_prob.indptr[col], gate_prob.indptr[col + 1]
            yield k, gate_prob.indices[lo:hi], gate_prob.data[lo:hi]
