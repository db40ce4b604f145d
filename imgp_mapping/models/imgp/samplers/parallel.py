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

The step is the ``'metropolis'`` sampler's (:meth:`MetropolisSampler.batch`) with the
configured proposal (:mod:`.proposals`), taken over ``parallel_batches`` batches per sweep
instead of one unit at a time: every unit of a batch is evaluated against the mixture as it
stands and the accepted moves are applied together, one edit per changed expert.

"""

from __future__ import annotations

from typing import TYPE_CHECKING

from imgp_mapping.models.imgp.samplers.base import SAMPLERS
from imgp_mapping.models.imgp.samplers.gibbs import conditional
from imgp_mapping.models.imgp.samplers.metropolis import MetropolisSampler
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.config import IMGPConfig
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['ParallelSampler']


@SAMPLERS.register('parallel')
class ParallelSampler(MetropolisSampler):
    """Batches of simultaneous Metropolis-Hastings steps (``parallel_batches`` per sweep)."""

    def proposal(self, config: IMGPConfig) -> str:
        """Return the proposal the config names."""
        return config.proposal

    def assign(self, model: IMGPMap, units: NDArray[np.intp], *, chunk: int = 8192) -> None:
        """
        Assign new units by Eq. 17, all against the mixture as it stands.

        The vectorised form of the Gibbs step for units without an expert: each draws from
        :func:`~.gibbs.conditional`, and the draws are applied together. Units that draw a
        new expert do not see each other, so instead of one expert each they are partitioned
        like the first batch (k-means, ``initial_expert_size``).

        """
        book = model.book
        for s in range(0, units.shape[0], chunk):
            part = units[s:s + chunk]
            row, cand, logp = conditional(model, part)
            # Gumbel-max: one draw per unit from its candidates' normalised weights.
            score = logp - np.log(-np.log(np.maximum(model.rng.random(row.shape[0]), 1e-300)))
            order = np.lexsort((-score, row))
            first = np.ones(order.shape[0], dtype=bool)
            first[1:] = row[order][1:] != row[order][:-1]
            pick = order[first]
            chosen, target = part[row[pick]], cand[pick]
            joins = target >= 0
            book.apply(chosen[joins], np.full(int(joins.sum()), -1, dtype=np.intp),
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
