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
Metropolised Gibbs steps with the gate as proposal (``sampler='metropolis'``).

:meth:`MetropolisSampler.batch` is one Metropolis-Hastings step of every unit of a batch
against the same mixture, with the accepted moves applied together. The ``'metropolis'``
sampler takes it one unit at a time with the ``'shares'`` proposal; the ``'parallel'``
sampler (:mod:`.parallel`) takes it over large batches with the configured proposal.

"""

from __future__ import annotations

from typing import TYPE_CHECKING

from imgp_mapping.models.imgp.samplers.base import group_by, SAMPLERS
from imgp_mapping.models.imgp.samplers.gibbs import GibbsSampler
from imgp_mapping.models.imgp.samplers.proposals import PROPOSALS
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['MetropolisSampler']


@SAMPLERS.register('metropolis')
class MetropolisSampler(GibbsSampler):
    """
    Update each unit in turn by Metropolis-Hastings; new units take a Gibbs step.

    The target is Eq. 17's conditional. The proposal is the gate prior (Eqs. 15-16, the new
    expert included) without the current expert, so a step costs the predictive density of
    one other expert instead of every candidate's; the acceptance probability
    ``min(1, L(c*) (1 - p(c)) / (L(c) (1 - p(c*))))`` keeps Eq. 17 invariant (Liu's
    Metropolised Gibbs sampler, :func:`~.proposals.shares_proposal`).

    """

    def proposal(self, config: IMGPConfig) -> str:
        """Return the name of the proposal of :meth:`batch` (``'shares'``)."""
        return 'shares'

    def step(self, model: IMGPMap, units: NDArray[np.intp]) -> NDArray[np.int64]:
        """
        Update ``units`` by :meth:`batch`; those without an expert take a Gibbs step first.

        Returns
        -------
        counts
            ``(3,)`` units moved, experts created, experts removed.

        """
        book = model.book
        new = book.labels[book.unit_pair[units, 0]] < 0
        counts = np.zeros(3, dtype=np.int64)
        if np.any(new):
            counts += super().step(model, units[new])
        if not np.all(new):
            counts += self.batch(model, units[~new])
        return counts

    def batch(self, model: IMGPMap, units: NDArray[np.intp], *, chunk: int | None = None
              ) -> NDArray[np.int64]:
        """
        One Metropolis-Hastings step of every unit in ``units`` against the same mixture.

        The units must have an expert. The likelihoods are evaluated expert by expert for
        ``chunk`` units at a time (which bounds the memory of their candidate lists), and the
        accepted moves of all of them are applied together (:meth:`UnitBook.apply`). By
        default a chunk is 8,192 units under the shares proposal and 32,768 under the
        lattice proposal: a lattice unit has one candidate, so bigger chunks cost little
        memory and give each expert's likelihood call more units, which made the sweep
        faster on Intel; under the shares proposal the chunk's size changes the time little
        and the whole batch at once needs gigabytes (docs/results.md, "Measurements behind
        the design choices", "lattice chunk size").

        Returns
        -------
        counts
            ``(3,)`` units moved, experts created, experts removed.

        """
        proposal = self.proposal(model.config)
        if chunk is None:
            chunk = 32768 if proposal == 'lattice' else 8192
        # Each expert's (K + sn2 I)^-1, once for the batch, which does not change the experts.
        inverses: dict[int, NDArray[np.float64]] = {}
        parts = [self._propose_chunk(model, units[s:s + chunk], proposal, inverses)
                 for s in range(0, units.shape[0], chunk)]
        moved = np.concatenate([p[0] for p in parts])
        return model.book.apply(moved, np.concatenate([p[1] for p in parts]),
                                np.concatenate([p[2] for p in parts]))

    def _propose_chunk(self, model: IMGPMap, units: NDArray[np.intp], proposal_name: str,
                       inverses: dict[int, NDArray[np.float64]]
                       ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
        """Return the accepted units of a chunk, their current and their new experts."""
        book, lik = model.book, model.likelihoods
        n_u = units.shape[0]
        pair = book.unit_pair[units]
        size = 1 + (pair[:, 1] >= 0)
        k0 = book.labels[pair[:, 0]]
        n_other = (book.n_assigned - size).astype(float)
        count = np.fromiter((book.members[k].shape[0] for k in k0.tolist()), dtype=np.intp,
                            count=n_u)
        lone = count == size
        current = np.where(lone, -1, k0)
        propose = PROPOSALS[proposal_name]
        proposal, log_q, valid = propose(model, units, k0, current, n_other)
        # Log likelihoods of the current and the proposed expert (a lone unit's current one,
        # and a proposed new one, are the prior).
        need = lone | (valid & (proposal == -1))
        lp_prior = np.zeros(n_u)
        if np.any(need):
            lp_prior[need] = lik.prior_logp(pair[need])
        lp_cur = np.where(lone, lp_prior, 0.0)
        lp_prop = np.where(proposal == -1, lp_prior, 0.0)
        own = np.flatnonzero(~lone & valid)
        for k, rows in group_by(k0[own], own):
            lp_cur[rows] = lik.own_logp(k, pair[rows], inverses)
        other = np.flatnonzero(valid & (proposal >= 0))
        for k, rows in group_by(proposal[other], other):
            lp_prop[rows] = lik.other_logp(k, pair[rows])
        log_acc = lp_prop - lp_cur + log_q
        draw = np.log(np.maximum(model.rng.random(n_u), 1e-300))
        accept = valid & ((log_acc >= 0) | (draw < log_acc))
        return units[accept], k0[accept], proposal[accept]
