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

from typing import TYPE_CHECKING

from imgp_mapping.models.imgp.samplers.base import (categorical, gate_prior, group_by, Sampler,
                                                    SAMPLERS)
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['conditional', 'GibbsSampler']


def conditional(model: IMGPMap, units: NDArray[np.intp]
                ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
    """
    Return Eq. 17's conditional of each of ``units``, all against the mixture as it stands.

    A unit's own expert scores it by the leave-unit-out moments, any other expert by its
    predictive density, a new expert by the prior; experts whose prior is at most
    ``prior_floor`` times the unit's largest are left out.

    Returns
    -------
    row, candidate, logp
        per candidate (an expert, or -1: new) of each unit (its position in ``units``):
        Eq. 17's unnormalised log weight; by row, the new expert last.

    """
    book, lik = model.book, model.likelihoods
    cfg = model.config
    n_u = units.shape[0]
    pair = book.unit_pair[units]
    own = book.labels[pair[:, 0]]
    size = 1 + (pair[:, 1] >= 0)
    n_other = (book.n_assigned - np.where(own >= 0, size, 0)).astype(float)
    row, expert, prior, p_new = gate_prior(model, units, own, n_other)
    top = np.zeros(n_u)
    np.maximum.at(top, row, prior)
    keep = (prior > 0) & (prior > cfg.prior_floor * top[row])
    row, expert, prior = row[keep], expert[keep], prior[keep]
    logp = np.log(prior)
    for k, rows in group_by(expert, np.arange(row.shape[0])):
        mine = own[row[rows]] == k
        if np.any(mine):
            logp[rows[mine]] += lik.own_logp(k, pair[row[rows[mine]]])
        if not np.all(mine):
            logp[rows[~mine]] += lik.other_logp(k, pair[row[rows[~mine]]])
    # A new expert: the prior predictive under the default hyperparameters.
    reached = np.zeros(n_u, dtype=bool)
    reached[row] = True
    p_new = np.where(reached, p_new, 1.0)
    lp_new = np.log(p_new) + lik.prior_logp(pair)
    row = np.concatenate([row, np.arange(n_u)])
    cand = np.concatenate([expert, np.full(n_u, -1, dtype=np.intp)])
    logp = np.concatenate([logp, lp_new])
    order = np.argsort(row, kind='stable')
    return row[order], cand[order], logp[order]


@SAMPLERS.register('gibbs')
class GibbsSampler(Sampler):
    """
    Resample each unit in turn from Eq. 17's conditional (Alg. 1, line 6).

    A step is a batch of one through the primitives every sampler shares: the gate prior
    and the densities take a batch of units, and :meth:`UnitBook.apply` moves them; at one
    unit each primitive takes its cheap form (the unit's candidates through the gate's tile
    index, a solve for its block of the own expert's inverse, the incremental update of the
    two factors it changes).

    """

    def step(self, model: IMGPMap, units: NDArray[np.intp]) -> NDArray[np.int64]:
        """
        Draw the indicators of ``units`` from Eq. 17, all against the mixture as it stands.

        A sequential sweep passes one unit at a time.

        Returns
        -------
        counts
            ``(3,)`` units moved, experts created, experts removed.

        """
        book = model.book
        n_u: int = units.shape[0]
        row, cand, logp = conditional(model, units)
        top = np.full(n_u, -np.inf)
        np.maximum.at(top, row, logp)
        pick, _ = categorical(row, np.exp(logp - top[row]), n_u, model.rng.random(n_u))
        return book.apply(units, book.labels[book.unit_pair[units, 0]], cand[pick])

    def assign(self, model: IMGPMap, units: NDArray[np.intp]) -> None:
        """Give each new unit in turn an expert by :meth:`step`."""
        for u in units.tolist():
            self.step(model, np.array([u], dtype=np.intp))

    def sweep(self, model: IMGPMap, order: NDArray[np.intp]) -> tuple[int, int, int]:
        """Take :meth:`step` of every unit of ``order`` in turn."""
        totals = np.zeros(3, dtype=np.int64)
        for u in order.tolist():
            totals += self.step(model, np.array([u], dtype=np.intp))
        return int(totals[0]), int(totals[1]), int(totals[2])
