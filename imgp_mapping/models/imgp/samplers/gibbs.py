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

"""The paper's sampler: Gibbs steps over the units, one at a time (``sampler='gibbs'``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from imgp_mapping.models.imgp.likelihood import log_mvn
from imgp_mapping.models.imgp.samplers.base import gate_prior, Sampler, SAMPLERS
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['conditional', 'GibbsSampler']


def conditional(model: IMGPMap, u: int) -> tuple[list[int], list[float]]:
    """Return Eq. 17's candidate experts of unit ``u`` (-1: new) and log weights."""
    book, lik = model.book, model.likelihoods
    assert book.obs is not None
    members = book.units[u]
    m = members.shape[0]
    k0 = book.expert_of(u)
    n_other = book.n_assigned - (m if k0 >= 0 else 0)
    y = book.obs.y[members]
    candidates: list[int] = []
    logp: list[float] = []
    experts, prior, p_new = gate_prior(model, u, k0, n_other)
    if np.any(prior > 0):
        floor = model.config.prior_floor * float(prior.max())
        for k, pk in zip(experts, prior.tolist()):
            if pk <= floor:
                continue
            if k == k0:
                mu, cov = lik.moments_own(k, members)
            else:
                mu, cov = lik.moments_other(k, members)
            candidates.append(k)
            logp.append(math.log(pk) + log_mvn(y, mu, cov))
    p_new = p_new if candidates else 1.0
    candidates.append(-1)
    logp.append(math.log(p_new) + log_mvn(y, np.zeros(m), lik.prior_moments(u)))
    return candidates, logp


@SAMPLERS.register('gibbs')
class GibbsSampler(Sampler):
    """
    Resample each unit in turn from Eq. 17's conditional (Alg. 1, line 6).

    The step scores one unit with the small dense moments of
    :class:`~imgp_mapping.models.imgp.likelihood.Likelihoods` and moves it with the
    incremental factor updates of :meth:`UnitBook.apply`, not as a batch of one through the
    parallel sampler's path: that path's fixed costs (each candidate expert's inverse, the
    block cross-covariance, a refactorisation after every edit) pay off over thousands of
    units and dominate a single one.

    """

    def step(self, model: IMGPMap, u: int) -> tuple[bool, bool, bool]:
        """
        Resample the indicator of unit ``u`` (Eq. 17).

        Returns
        -------
        moved, created, removed
            whether the unit changed expert, opened a new one, emptied its old one.

        """
        candidates, logp = conditional(model, u)
        lp = np.asarray(logp)
        prob = np.cumsum(np.exp(lp - lp.max()))
        pick = int(np.searchsorted(prob, model.rng.random() * prob[-1], side='right'))
        return model.book.apply(u, model.book.expert_of(u),
                                candidates[min(pick, len(candidates) - 1)])

    def assign(self, model: IMGPMap, units: NDArray[np.intp]) -> None:
        """Give each new unit in turn an expert by :meth:`step`."""
        for u in units.tolist():
            self.step(model, u)

    def sweep(self, model: IMGPMap, order: NDArray[np.intp]) -> tuple[int, int, int]:
        """Take :meth:`step` of every unit of ``order`` in turn."""
        moves = created = removed = 0
        for u in order.tolist():
            mv, cr, rm = self.step(model, u)
            moves += mv
            created += cr
            removed += rm
        return moves, created, removed
