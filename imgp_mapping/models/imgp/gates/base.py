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
The gate interface the mixture uses (Eqs. 15-16), and the registry of gates by name.

A gate answers two questions: Eq. 15's share ``n_-i,k(X, phi)`` of every expert near each
of a batch of indicator units (for the sampler; a single unit is a batch of one), and Eq. 16's
choice or weights of the experts at test points (for the prediction). It follows the experts'
membership through :meth:`Gate.set_expert`, :meth:`Gate.drop_expert` and :meth:`Gate.move`.
Gates register under the name ``IMGPConfig.gate_backend`` takes (``@GATES.register(name)``),
so a new gate is one new module (imported by the package's ``__init__``).

"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Iterable, TYPE_CHECKING

from imgp_mapping.models.imgp.registry import Registry
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # config imports the gates: no import of it at run time
    from imgp_mapping.geometry.observations import Observations
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.models.imgp.units import UnitBook

__all__ = ['Gate', 'GATES', 'make_gate', 'Shares']

# Eq. 15's shares of many units: (row in the units, expert, share), sorted by row.
Shares = tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]


class Gate(ABC):
    """
    A Dirichlet-process gate over the indicator units of a :class:`UnitBook`.

    Parameters
    ----------
    config
        mixture parameters (``alpha``, ``phi``, the gate's own options).

    """

    def __init__(self, config: IMGPConfig) -> None:
        self.config = config

    @property
    @abstractmethod
    def backend(self) -> Any:
        """Return the gate's own structure (what :attr:`IMGPMap.gate` shows)."""

    @abstractmethod
    def add(self, obs: Observations, groups: list[NDArray[np.intp]], book: UnitBook) -> None:
        """Register new observations ``obs`` grouped into units ``groups``, once in ``book``."""

    def set_expert(self, k: int, units: NDArray[np.intp]) -> None:
        """Follow expert ``k``, now exactly ``units`` (a gate that reads labels ignores it)."""

    def drop_expert(self, k: int) -> None:
        """Forget expert ``k``."""

    def move(self, u: int, old: int, new: int) -> None:
        """Follow unit ``u`` from expert ``old`` (-1: none) to ``new`` (-1: a new one)."""

    @abstractmethod
    def shares(self, units: NDArray[np.intp], own: NDArray[np.intp], book: UnitBook) -> Shares:
        """
        Return Eq. 15's positive shares of the assigned experts near each of ``units``.

        ``own`` holds each unit's expert (-1: none), whose share leaves the unit out. A unit
        with no other observation near it takes the expert of the nearest one (Eq. 15's limit
        as the kernel vanishes) where the gate can find it. One unit is a batch of one.

        Returns
        -------
        row, expert, share
            one triplet per unit and expert: the unit's position in ``units``, the expert
            and its share; sorted by row, then expert.

        """

    @abstractmethod
    def sample_experts(self, points: NDArray[np.float64], book: UnitBook,
                       rng: np.random.Generator) -> NDArray[np.intp]:
        """Return ``(m,)`` experts drawn for ``(m, 2)`` test points from Eq. 16."""

    @abstractmethod
    def mixing_weights(self, points: NDArray[np.float64], book: UnitBook
                       ) -> Iterable[tuple[int, NDArray[np.intp], NDArray[np.float64]]]:
        """Yield ``(expert, rows, g)``: Eq. 16's probability ``g`` of the expert at its rows."""


GATES: Registry[type[Gate]] = Registry('gate_backend')


def make_gate(config: IMGPConfig) -> Gate:
    """Return the gate ``config.gate_backend`` names."""
    return GATES[config.gate_backend](config)
