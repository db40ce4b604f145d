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
:mod:`~imgp_mapping.models.imgp.likelihood`. Samplers register under the name
``IMGPConfig.sampler`` takes (``@SAMPLERS.register(name)``), so a new sampler is one new
module.

"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Iterator, TYPE_CHECKING

from imgp_mapping.models.imgp.registry import Registry
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['gate_prior', 'gate_prior_many', 'group_by', 'make_sampler', 'Sampler', 'SAMPLERS']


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


def gate_prior(model: IMGPMap, u: int, k0: int, n_other: int
               ) -> tuple[list[int], NDArray[np.float64], float]:
    """
    Return Eqs. 15-16's prior of unit ``u`` joining each expert near it, or a new one.

    Returns
    -------
    experts, prior, p_new
        the assigned experts near ``u``, ``(K,)`` their priors
        ``n_-i,k(X, phi) / (n - 1 + alpha)`` (a unit's weights summed), and the new
        expert's ``alpha / (n - 1 + alpha)``; with no weight near ``u``, zeros and 1.

    """
    alpha = model.config.alpha
    experts, share = model.gating.shares(u, k0, model.book)
    if not (share.size and share.sum() > 0):
        return experts, np.zeros(len(experts)), 1.0
    prior = share * (n_other / (share.sum() * (n_other + alpha)))
    return experts, prior, alpha / (n_other + alpha)


def gate_prior_many(model: IMGPMap, units: NDArray[np.intp], own: NDArray[np.intp],
                    n_other: NDArray[np.float64]
                    ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64],
                               NDArray[np.float64]]:
    """
    Return :func:`gate_prior` of many units: (row, expert, prior) triplets and p_new.

    ``n_other`` is each unit's count of assigned observations besides its own.

    """
    alpha = model.config.alpha
    row, expert, share = model.gating.shares_many(units, own, model.book)
    total = np.bincount(row, weights=share, minlength=units.shape[0])
    has = total > 0
    scale = np.where(has, n_other / (np.where(has, total, 1.0) * (n_other + alpha)), 0.0)
    return row, expert, share * scale[row], np.where(has, alpha / (n_other + alpha), 1.0)


def group_by(keys: NDArray[np.intp], rows: NDArray[np.intp]
             ) -> Iterator[tuple[int, NDArray[np.intp]]]:
    """Yield every distinct key with the ``rows`` that carry it."""
    if keys.size == 0:
        return
    order = np.argsort(keys, kind='stable')
    keys, rows = keys[order], rows[order]
    cut = np.flatnonzero(np.diff(keys)) + 1
    for part_k, part_r in zip(np.split(keys, cut), np.split(rows, cut)):
        yield int(part_k[0]), part_r
