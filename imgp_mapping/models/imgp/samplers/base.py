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
The sampler interface (Alg. 1, line 6) and the registry of samplers by name.

A sampler gives the units of a new batch an expert (:meth:`Sampler.assign`) and resamples
the indicators of a sweep (:meth:`Sampler.sweep`), both against Eq. 17's conditional: the
gate prior of Eqs. 15-16 (:func:`gate_prior`) times the predictive densities of
:mod:`~imgp_mapping.models.imgp.likelihood`. Every primitive takes a batch of units; a
sequential sampler's step is a batch of one. Samplers register under the name
``IMGPConfig.sampler`` takes (``@SAMPLERS.register(name)``), so a new sampler is one new
module.

"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import cast, Iterator, TYPE_CHECKING

from imgp_mapping.models.imgp.registry import Registry
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['categorical', 'gate_prior', 'group_by', 'make_sampler', 'Sampler', 'SAMPLERS']


class Sampler(ABC):
    """Resamples the indicators of an :class:`~imgp_mapping.models.imgp.mixture.IMGPMap`."""

    @abstractmethod
    def assign(self, model: IMGPMap, units: NDArray[np.intp]) -> None:
        """Give ``units`` (new, without an expert) an expert from Eq. 17."""

    @abstractmethod
    def sweep(self, model: IMGPMap, order: NDArray[np.intp]) -> tuple[int, int, int]:
        """
        Update the indicators of the units ``order`` (Alg. 1, line 6).

        Returns
        -------
        moves, created, removed
            units that changed expert, experts opened, experts emptied.

        """


SAMPLERS: Registry[type[Sampler]] = Registry('sampler')


def make_sampler(config: IMGPConfig) -> Sampler:
    """Return the sampler ``config.sampler`` names."""
    return SAMPLERS[config.sampler]()


def gate_prior(model: IMGPMap, units: NDArray[np.intp], own: NDArray[np.intp],
               n_other: NDArray[np.float64]
               ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64],
                          NDArray[np.float64]]:
    """
    Return Eqs. 15-16's prior of each of ``units`` joining each expert near it, or a new one.

    ``own`` holds each unit's expert (-1: none) and ``n_other`` its count of assigned
    observations besides its own (Eq. 16's ``n - 1``).

    Returns
    -------
    row, expert, prior, p_new
        per unit (its position in ``units``) and assigned expert near it, the prior
        ``n_-i,k(X, phi) / (n - 1 + alpha)`` (a unit's weights summed), by row; and ``(U,)``
        the new expert's ``alpha / (n - 1 + alpha)``, 1 for a unit with no weight near it.

    """
    alpha = model.config.alpha
    row, expert, share = model.gating.shares(units, own, model.book)
    total = np.bincount(row, weights=share, minlength=units.shape[0])
    has = total > 0
    scale = np.where(has, n_other / (np.where(has, total, 1.0) * (n_other + alpha)), 0.0)
    return row, expert, share * scale[row], np.where(has, alpha / (n_other + alpha), 1.0)


def group_by(keys: NDArray[np.intp], rows: NDArray[np.intp]
             ) -> Iterator[tuple[int, NDArray[np.intp]]]:
    """Yield every distinct key with the ``rows`` that carry it."""
    if keys.size == 0:
        return
    if keys.size == 1 or np.all(keys == keys[0]):  # a batch of one unit, or one expert
        yield int(keys[0]), rows
        return
    order = np.argsort(keys, kind='stable')
    keys, rows = keys[order], rows[order]
    cut = np.flatnonzero(np.diff(keys)) + 1
    for part_k, part_r in zip(np.split(keys, cut), np.split(rows, cut)):
        yield int(part_k[0]), part_r


def categorical(row: NDArray[np.intp], weight: NDArray[np.float64], n_rows: int,
                u01: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """
    Draw one entry per row from its entries' ``weight`` by inverting the cumulative sum.

    ``row`` is sorted and holds every row ``0 .. n_rows - 1`` at least once; ``u01`` is one
    uniform per row. A row whose weights are all 0 gets its first entry.

    Returns
    -------
    pick, total
        ``(n_rows,)`` the index of each row's drawn entry, and the row's summed weight.

    """
    # numpy's stub types every bincount as intp; with float weights it is float64.
    total = cast('NDArray[np.float64]', np.bincount(row, weights=weight, minlength=n_rows))
    rows = np.arange(n_rows)
    start = np.searchsorted(row, rows, side='left')
    end = np.searchsorted(row, rows, side='right') - 1
    cum = np.cumsum(weight)
    target = cum[start] - weight[start] + u01 * total
    return np.clip(np.searchsorted(cum, target, side='right'), start, end), total
