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

"""Metropolised Gibbs steps with the gate as proposal (``sampler='metropolis'``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from imgp_mapping.models.imgp.likelihood import log_mvn
from imgp_mapping.models.imgp.samplers.base import gate_prior, SAMPLERS
from imgp_mapping.models.imgp.samplers.gibbs import GibbsSampler
import numpy as np

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['MetropolisSampler']


@SAMPLERS.register('metropolis')
class MetropolisSampler(GibbsSampler):
    """Update each unit in turn by Metropolis-Hastings; new units take a Gibbs step."""

    def step(self, model: IMGPMap, u: int) -> tuple[bool, bool, bool]:
        """
        Update the indicator of unit ``u`` by Metropolis-Hastings with the gate as proposal.

        The target is Eq. 17's conditional. The proposal is the gate prior (Eqs. 15-16, the
        new expert included) without the current expert, so the step costs the predictive
        density of one other expert instead of every candidate's; the acceptance probability
        ``min(1, L(c*) (1 - p(c)) / (L(c) (1 - p(c*))))`` keeps Eq. 17 invariant (Liu's
        Metropolised Gibbs sampler). New units (no expert yet) take a Gibbs step.

        Returns
        -------
        moved, created, removed
            as :meth:`GibbsSampler.step`.

        """
        book, lik, rng = model.book, model.likelihoods, model.rng
        assert book.obs is not None
        members = book.units[u]
        m = members.shape[0]
        k0 = book.expert_of(u)
        if k0 < 0:
            return super().step(model, u)
        n_other = book.n_assigned - m
        lone = book.members[k0].shape[0] == m
        experts, existing, p_new = gate_prior(model, u, k0, n_other)
        cands = list(experts) + [-1]
        prior = np.append(existing, p_new)
        current = -1 if lone else k0
        ic = cands.index(current) if current in cands else -1
        p_cur = float(prior[ic]) if ic >= 0 else 0.0
        q = prior.copy()
        if ic >= 0:
            q[ic] = 0.0
        q_sum = float(q.sum())
        if q_sum <= 0:
            return False, False, False
        j = int(np.searchsorted(np.cumsum(q), rng.random() * q_sum, side='right'))
        j = min(j, len(cands) - 1)
        proposal = cands[j]
        y = book.obs.y[members]
        if lone:
            mu_c, cov_c = np.zeros(m), lik.prior_moments(u)
        else:
            mu_c, cov_c = lik.moments_own(k0, members)
        if proposal == -1:
            mu_p, cov_p = np.zeros(m), lik.prior_moments(u)
        else:
            mu_p, cov_p = lik.moments_other(proposal, members)
        log_acc = (log_mvn(y, mu_p, cov_p) - log_mvn(y, mu_c, cov_c)
                   + math.log1p(-min(p_cur, 1.0 - 1e-15))
                   - math.log1p(-min(float(prior[j]), 1.0 - 1e-15)))
        if log_acc < 0 and math.log(max(rng.random(), 1e-300)) >= log_acc:
            return False, False, False
        return book.apply(u, k0, proposal)
