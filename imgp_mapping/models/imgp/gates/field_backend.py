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

"""The lattice-field gate (:class:`FieldGate`) behind the mixture's gate interface."""

from __future__ import annotations

from typing import Iterator, TYPE_CHECKING

from imgp_mapping.models.imgp.gates.base import Gate, GATES, Shares
from imgp_mapping.models.imgp.gates.field import FieldGate
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.geometry.observations import Observations
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.models.imgp.units import UnitBook

__all__ = ['FieldBackend']


@GATES.register('field')
class FieldBackend(Gate):
    """Eq. 15 from per-expert fields on a lattice (``gate_backend='field'``)."""

    def __init__(self, config: IMGPConfig) -> None:
        super().__init__(config)
        self._gate = FieldGate(config.gate_config(), spacing=config.gate_spacing)

    @property
    def backend(self) -> FieldGate:
        """Return the fields."""
        return self._gate

    def add(self, obs: Observations, groups: list[NDArray[np.intp]], book: UnitBook) -> None:
        """Register the new units' gate nodes and stamps."""
        self._gate.add_units(obs, groups)

    def set_expert(self, k: int, units: NDArray[np.intp]) -> None:
        """Build expert ``k``'s field from ``units``."""
        self._gate.set_expert(k, units)

    def drop_expert(self, k: int) -> None:
        """Free expert ``k``'s field."""
        self._gate.drop_expert(k)

    def move(self, u: int, old: int, new: int) -> None:
        """Move unit ``u``'s stamp from field ``old`` to field ``new``."""
        self._gate.move(u, old, new)

    def shares(self, units: NDArray[np.intp], own: NDArray[np.intp], book: UnitBook
               ) -> Shares:
        """
        Return Eq. 15's shares of the experts whose fields reach each unit.

        A unit with no other observation inside the cut-off takes the expert of the unit
        with the nearest gate node, with share 1 (Eq. 15's limit as the kernel vanishes).

        """
        row, expert, share = self._gate.shares(units, own)
        total = np.bincount(row, weights=share, minlength=units.shape[0])
        lonely = np.flatnonzero(total <= 0)
        if lonely.size == 0:
            return row, expert, share
        near = [self._gate.nearest_unit(int(u)) for u in units[lonely].tolist()]
        k = np.array([book.expert_of(v) if v >= 0 else -1 for v in near], dtype=np.intp)
        found = k >= 0
        row = np.concatenate([row, lonely[found]])
        expert = np.concatenate([expert, k[found]])
        share = np.concatenate([share, np.ones(int(found.sum()))])
        order = np.argsort(row, kind='stable')
        return row[order], expert[order], share[order]

    def _weights(self, points: NDArray[np.float64], book: UnitBook
                 ) -> tuple[list[int], list[NDArray[np.intp]], list[NDArray[np.float64]],
                            NDArray[np.float64]]:
        """Return the fields at the points; a point beyond every window takes its nearest."""
        experts, rows, values, total = self._gate.expert_weights(points)
        lonely = np.flatnonzero(total <= 0)
        if lonely.size:
            # Beyond every expert's window: the expert of the nearest gate node.
            first = np.array([book.units[v][0] for v in
                              self._gate.nearest_units(points[lonely]).tolist()],
                             dtype=np.intp)
            near = book.labels[first]
            for k in np.unique(near).tolist():
                sel = lonely[near == k]
                if k in experts:
                    j = experts.index(k)
                    rows[j] = np.concatenate([rows[j], sel])
                    values[j] = np.concatenate([values[j], np.ones(sel.shape[0])])
                else:
                    experts.append(k)
                    rows.append(sel)
                    values.append(np.ones(sel.shape[0]))
                total[sel] = 1.0
        return experts, rows, values, total

    def sample_experts(self, points: NDArray[np.float64], book: UnitBook,
                       rng: np.random.Generator) -> NDArray[np.intp]:
        """Draw each point's expert in proportion to the fields there (Eq. 16)."""
        experts, rows, values, _ = self._weights(points, book)
        # One categorical draw per point over the experts, streamed expert by expert: the
        # running choice is replaced by expert k with probability F_k / (sum so far).
        chosen = np.full(points.shape[0], -1, dtype=np.intp)
        seen = np.zeros(points.shape[0])
        for k, r, v in zip(experts, rows, values):
            seen[r] += v
            take = rng.random(r.shape[0]) * seen[r] < v
            chosen[r[take]] = k
        return chosen

    def mixing_weights(self, points: NDArray[np.float64], book: UnitBook
                       ) -> Iterator[tuple[int, NDArray[np.intp], NDArray[np.float64]]]:
        """Yield every expert's normalised field at the points it reaches (Eq. 16)."""
        experts, rows, values, total = self._weights(points, book)
        for k, r, v in zip(experts, rows, values):
            yield k, r, v / total[r]
