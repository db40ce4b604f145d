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
Metropolis-Hastings steps of many units against the same mixture (``sampler='parallel'``).

The proposal and acceptance are the ``'metropolis'`` step's (or another registered proposal,
:mod:`.proposals`), but every unit of a batch is evaluated against the mixture as it stands
and the accepted moves are applied together, one edit per changed expert.

"""

from __future__ import annotations

from typing import TYPE_CHECKING

from imgp_mapping.models.imgp.samplers.base import gate_prior_many, group_by, Sampler, SAMPLERS
from imgp_mapping.models.imgp.samplers.proposals import PROPOSALS
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['conditional_many', 'ParallelSampler']


def conditional_many(model: IMGPMap, units: NDArray[np.intp]
                     ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
    """
    Return Eq. 17's conditional of units without an expert, vectorised.

    Returns
    -------
    row, candidate, logp
        per candidate (an expert, or -1: new) of each unit (its position in ``units``):
        Eq. 17's log weight; by row.

    """
    book, lik = model.book, model.likelihoods
    cfg = model.config
    n_u = units.shape[0]
    pair = book.unit_pair[units]
    row, expert, prior, p_new = gate_prior_many(
        model, units, np.full(n_u, -1, dtype=np.intp), np.full(n_u, float(book.n_assigned)))
    top = np.zeros(n_u)
    np.maximum.at(top, row, prior)
    keep = (prior > 0) & (prior > cfg.prior_floor * top[row])
    row, expert, prior = row[keep], expert[keep], prior[keep]
    logp = np.log(prior)
    for k, rows in group_by(expert, np.arange(row.shape[0])):
        logp[rows] += lik.other_logp(k, pair[row[rows]])
    # A new expert: the prior predictive under the default hyperparameters.
    p_new = np.where(np.isin(np.arange(n_u), row), p_new, 1.0)
    lp_new = np.log(p_new) + lik.prior_logp(pair)
    row = np.concatenate([row, np.arange(n_u)])
    cand = np.concatenate([expert, np.full(n_u, -1, dtype=np.intp)])
    logp = np.concatenate([logp, lp_new])
    order = np.argsort(row, kind='stable')
    return row[order], cand[order], logp[order]


@SAMPLERS.register('parallel')
class ParallelSampler(Sampler):
    """Batches of simultaneous Metropolis-Hastings steps (``parallel_batches`` per sweep)."""

    def assign(self, model: IMGPMap, units: NDArray[np.intp], *, chunk: int = 8192) -> None:
        """
        Assign new units by Eq. 17, all against the mixture as it stands.

        The vectorised form of the Gibbs step for units without an expert: each draws from
        :func:`conditional_many`, and the draws are applied together. Units that draw a new
        expert do not see each other, so instead of one expert each they are partitioned
        like the first batch (k-means, ``initial_expert_size``).

        """
        book = model.book
        for s in range(0, units.shape[0], chunk):
            part = units[s:s + chunk]
            row, cand, logp = conditional_many(model, part)
            # Gumbel-max: one draw per unit from its candidates' normalised weights.
            score = logp - np.log(-np.log(np.maximum(model.rng.random(row.shape[0]), 1e-300)))
            order = np.lexsort((-score, row))
            first = np.ones(order.shape[0], dtype=bool)
            first[1:] = row[order][1:] != row[order][:-1]
            pick = order[first]
            chosen, target = part[row[pick]], cand[pick]
            joins = target >= 0
            book.apply_many(chosen[joins], np.full(int(joins.sum()), -1, dtype=np.intp),
                            target[joins])
            fresh = chosen[~joins]
            if fresh.size:
                book.partition(fresh, book.new_hyper, model.rng)

    def sweep(self, model: IMGPMap, order: NDArray[np.intp]) -> tuple[int, int, int]:
        """
        Update the units ``order`` in ``parallel_batches`` batches.

        Units without an expert yet are assigned first (:meth:`assign`).

        """
        totals = np.zeros(3, dtype=np.int64)
        if order.size == 0:
            return 0, 0, 0
        book = model.book
        new = book.labels[book.unit_pair[order, 0]] < 0
        if np.any(new):
            self.assign(model, order[new])
        rest = order[~new]
        for batch in np.array_split(rest, min(model.config.parallel_batches, max(1, rest.size))):
            if batch.size:
                totals += self.batch(model, batch)
        return int(totals[0]), int(totals[1]), int(totals[2])

    def batch(self, model: IMGPMap, units: NDArray[np.intp], *, chunk: int | None = None
              ) -> NDArray[np.int64]:
        """
        One Metropolis-Hastings step of every unit in ``units`` against the same mixture.

        The likelihoods are evaluated expert by expert for ``chunk`` units at a time (which
        bounds the memory of their candidate lists), and the accepted moves of all of them
        are applied together (:meth:`UnitBook.apply_many`). By default a chunk is 8,192 units
        under the shares proposal and 32,768 under the lattice proposal: a lattice unit has
        one candidate, so bigger chunks cost little memory and give each expert's likelihood
        call more units, which made the sweep faster on Intel; under the shares proposal the
        chunk's size changes the time little and the whole batch at once needs gigabytes
        (docs/results.md, "Measurements behind the design choices", "lattice chunk size").

        Returns
        -------
        counts
            ``(3,)`` units moved, experts created, experts removed.

        """
        if chunk is None:
            chunk = 32768 if model.config.proposal == 'lattice' else 8192
        # Each expert's (K + sn2 I)^-1, once for the batch, which does not change the experts.
        inverses: dict[int, NDArray[np.float64]] = {}
        parts = [self._propose_chunk(model, units[s:s + chunk], inverses)
                 for s in range(0, units.shape[0], chunk)]
        moved = np.concatenate([p[0] for p in parts])
        return model.book.apply_many(moved, np.concatenate([p[1] for p in parts]),
                                     np.concatenate([p[2] for p in parts]))

    def _propose_chunk(self, model: IMGPMap, units: NDArray[np.intp],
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
        propose = PROPOSALS[model.config.proposal]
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
