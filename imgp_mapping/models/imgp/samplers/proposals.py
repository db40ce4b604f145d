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
Proposals of the parallel sampler (``proposal``), registered by name.

A proposal takes a batch of units with their experts and returns, per unit, the proposed
expert (-1: new), the log of the prior and proposal terms of the Metropolis-Hastings
acceptance ratio, and whether there was anything to propose; the likelihood ratio is the
sampler's.

"""

from __future__ import annotations

from typing import Callable, TYPE_CHECKING

from imgp_mapping.models.imgp.config import IMGPError
from imgp_mapping.models.imgp.gates.field import FieldGate
from imgp_mapping.models.imgp.registry import Registry
from imgp_mapping.models.imgp.samplers.base import categorical, gate_prior
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from imgp_mapping.models.imgp.mixture import IMGPMap

__all__ = ['lattice_proposal', 'Proposal', 'PROPOSALS', 'shares_proposal']

Proposal = Callable[['IMGPMap', NDArray[np.intp], NDArray[np.intp], NDArray[np.intp],
                     NDArray[np.float64]],
                    tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]]

PROPOSALS: Registry[Proposal] = Registry('proposal')


@PROPOSALS.register('shares')
def shares_proposal(model: IMGPMap, units: NDArray[np.intp], k0: NDArray[np.intp],
                    current: NDArray[np.intp], n_other: NDArray[np.float64]
                    ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
    """
    Propose from the gate prior without the current expert (the ``'metropolis'`` step's).

    Returns
    -------
    proposal, log_q, valid
        per unit: the proposed expert (-1: new), the log of the prior and proposal terms
        of the acceptance ratio, ``log((1 - p(c)) / (1 - p(c*)))``, and whether there was
        anything to propose.

    """
    n_u: int = units.shape[0]
    row, expert, prior, p_new = gate_prior(model, units, k0, n_other)
    # Candidates: the experts near each unit, then a new expert (-1).
    c_row = np.concatenate([row, np.arange(n_u)])
    c_k = np.concatenate([expert, np.full(n_u, -1, dtype=np.intp)])
    c_p = np.concatenate([prior, p_new])
    order = np.argsort(c_row, kind='stable')
    c_row, c_k, c_p = c_row[order], c_k[order], c_p[order]
    is_cur = c_k == current[c_row]
    p_cur = np.bincount(c_row, weights=np.where(is_cur, c_p, 0.0), minlength=n_u)
    pick, q_sum = categorical(c_row, np.where(is_cur, 0.0, c_p), n_u, model.rng.random(n_u))
    p_prop = c_p[pick]
    log_q = (np.log1p(-np.minimum(p_cur, 1.0 - 1e-15))
             - np.log1p(-np.minimum(p_prop, 1.0 - 1e-15)))
    return c_k[pick], log_q, q_sum > 0


@PROPOSALS.register('lattice')
def lattice_proposal(model: IMGPMap, units: NDArray[np.intp], k0: NDArray[np.intp],
                     current: NDArray[np.intp], n_other: NDArray[np.float64]
                     ) -> tuple[NDArray[np.intp], NDArray[np.float64], NDArray[np.bool_]]:
    """
    Propose from the gate prior by one ancestral draw per unit (``proposal='lattice'``).

    With probability ``p_new = alpha / (n - 1 + alpha)`` (Eq. 16) the proposal is a new
    expert; otherwise expert ``k`` with probability ``A_k(u) / T(u)``, the field gate's
    share with the unit's own stamp ``S_u`` left in (:meth:`FieldGate.draw_experts`), so
    that drawing the current expert means staying. Between existing experts the prior
    and proposal terms of the acceptance ratio cancel exactly, leaving the likelihood
    ratio; to and from a new expert they leave ``(T(u) - S_u) / T(u)``. No candidate's
    share is computed. (The cancellation needs the current expert's share to be positive;
    a unit whose own expert does not reach it, which the simultaneous moves of a batch
    can leave, is moved by the likelihood ratio alone as well, its current state having
    no prior weight.) Units that no other field reaches take :func:`shares_proposal`
    (whose nearest-unit rule covers them); which units those are does not depend on
    the unit's own expert.

    Returns
    -------
    proposal, log_q, valid
        as :func:`shares_proposal`.

    """
    fgate = model.gate
    if not isinstance(fgate, FieldGate):
        msg = f"proposal 'lattice' draws from the field gate, not {type(fgate).__name__!r}"
        raise IMGPError(msg)
    alpha = model.config.alpha
    n_u = units.shape[0]
    lone = current < 0  # the units of a batch all have an expert
    drawn, t_u = fgate.draw_experts(units, model.rng)
    s_u = fgate.self_shares(units)
    others = t_u - s_u
    isolated = ~(others > 1e-6 * s_u)
    go_new = model.rng.random(n_u) < alpha / (n_other + alpha)
    proposal = np.where(go_new, -1, drawn)
    log_q = np.zeros(n_u)
    ratio = np.log(np.where(isolated, 1.0, others) / np.where(t_u > 0, t_u, 1.0))
    # Joining a new expert from a shared one, and joining an expert from being alone.
    log_q[go_new & ~lone] = ratio[go_new & ~lone]
    log_q[~go_new & lone] = -ratio[~go_new & lone]
    valid = np.where(go_new, ~lone, (drawn >= 0) & (drawn != k0))
    if np.any(isolated):
        rows = np.flatnonzero(isolated)
        proposal[rows], log_q[rows], valid[rows] = shares_proposal(
            model, units[rows], k0[rows], current[rows], n_other[rows])
    return proposal, log_q, valid
