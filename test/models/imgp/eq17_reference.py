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
Eq. 17's Gibbs conditional written from scratch, for the mixture's tests.

Nothing here calls the mixture's gate, likelihoods or samplers: the gate prior is Eqs. 15-16
summed over every pair of gate nodes by a plain loop (squared-exponential ``K_phi``, cut off at
``cutoff * phi``, a disk for the graph gate, a box per axis for the field gate), and each
expert's predictive density is a plain Cholesky solve on a covariance built by a naive loop
over quadrature nodes (as ``test/gp/gp_reference.py``). Only the model's state is read: the
observations, every observation's expert, and each expert's hyperparameters, reference
length-scale and jitter. The quadrature nodes come from
:func:`~imgp_mapping.gp.kernels.expand_observations`, which ``test/gp/test_quadrature.py``
checks against scipy.

"""

from __future__ import annotations

import math

from imgp_mapping.gp.kernels import expand_observations
import numpy as np


def matern32(r, length_scale, signal_var):
    """Return Eq. 6's Matern-3/2 ``k(r)`` of a scalar distance, written out."""
    a = math.sqrt(3.0) * r / length_scale
    return signal_var * (1.0 + a) * math.exp(-a)


def node_blocks(obs, length_scale, quadrature):
    """Return ``[(nodes (m, 2), weights (m,))]``, one per observation, for a reference ``l``."""
    ns = expand_observations(obs, length_scale=length_scale, quadrature=quadrature)
    return [(ns.nodes[s:s + c], ns.weights[s:s + c])
            for s, c in zip(ns.starts.tolist(), ns.counts.tolist())]


def covariance(blocks_a, blocks_b, hyper):
    """Naive loop over observation pairs and their node pairs: ``(n_a, n_b)`` covariance."""
    out = np.zeros((len(blocks_a), len(blocks_b)))
    for i, (pa, wa) in enumerate(blocks_a):
        for j, (pb, wb) in enumerate(blocks_b):
            for a in range(pa.shape[0]):
                for b in range(pb.shape[0]):
                    r = math.hypot(*(pa[a] - pb[b]))
                    out[i, j] += wa[a] * wb[b] * matern32(r, hyper.length_scale,
                                                          hyper.signal_var)
    return out


def log_normal(y, mu, cov):
    """Return ``log N(y; mu, cov)`` by a plain Cholesky."""
    chol = np.linalg.cholesky(cov)
    z = np.linalg.solve(chol, y - mu)
    return float(-0.5 * (z @ z) - np.log(np.diag(chol)).sum()
                 - 0.5 * y.shape[0] * math.log(2.0 * math.pi))


def predictive(train, y, unit, hyper, train_noise, unit_noise):
    """
    Return the GP predictive mean and covariance of a unit given training blocks (GPML 2.23).

    ``train_noise`` is the variance on the training diagonal, ``unit_noise`` the one added to
    the unit's covariance.

    """
    k = covariance(train, train, hyper) + train_noise * np.eye(len(train))
    ks = covariance(unit, train, hyper)
    chol = np.linalg.cholesky(k)
    alpha = np.linalg.solve(chol.T, np.linalg.solve(chol, y))
    v = np.linalg.solve(chol, ks.T)
    cov = covariance(unit, unit, hyper) - v.T @ v + unit_noise * np.eye(len(unit))
    return ks @ alpha, cov


def half_octave(length):
    """Return the largest ``2^(j/2) <= length``: the sweep never uses nodes coarser than it."""
    return 2.0 ** (math.floor(2.0 * math.log2(length)) / 2.0)


def gate_nodes(obs, i, spacing):
    """Gate nodes of observation ``i``: a point, or the midpoints of equal pieces <= spacing."""
    if not obs.is_segment[i]:
        return obs.start[i][None, :], np.ones(1)
    m = max(1, math.ceil(obs.lengths[i] / spacing - 1e-9))
    u = (np.arange(m) + 0.5) / m
    return obs.start[i] + u[:, None] * (obs.end[i] - obs.start[i]), np.full(m, 1.0 / m)


def k_phi(a, b, phi, cutoff, box):
    """Eq. 15's ``K_phi`` between two observations' gate nodes, averaged, cut off."""
    (pa, wa), (pb, wb) = a, b
    total = 0.0
    for s in range(pa.shape[0]):
        for t in range(pb.shape[0]):
            d = pa[s] - pb[t]
            inside = (max(abs(d[0]), abs(d[1])) if box else math.hypot(*d)) <= cutoff * phi
            if inside:
                total += wa[s] * wb[t] * math.exp(-0.5 * (d @ d) / phi ** 2)
    return total


def gate_prior(model, u):
    """
    Return Eqs. 15-16's prior of unit ``u``: ``({expert: prior}, p_new)``, or None.

    The unit is one customer of the Dirichlet process: ``n - 1`` of Eq. 16 counts the
    assigned observations outside the unit (``n - m`` for a unit of ``m`` observations).
    None: no observation outside the unit lies within the cut-off (the gate then falls back
    to the nearest one, which this reference does not model).

    """
    cfg = model.config
    obs, labels = model.observations, model.labels
    members = model.book.units[u]
    spacing = cfg.phi  # GateConfig.node_spacing (1) times phi
    box = cfg.gate_backend == 'field'
    share = {}
    others = [j for j in range(len(obs)) if j not in set(members.tolist()) and labels[j] >= 0]
    for i in members.tolist():
        gi = gate_nodes(obs, i, spacing)
        for j in others:
            w = k_phi(gi, gate_nodes(obs, j, spacing), cfg.phi, cfg.gate_cutoff, box)
            if w > 0:
                share[int(labels[j])] = share.get(int(labels[j]), 0.0) + w
    if not share:
        return None
    n_minus = len(others)
    total = sum(share.values())
    prior = {k: s / total * n_minus / (n_minus + cfg.alpha) for k, s in share.items()}
    return prior, cfg.alpha / (n_minus + cfg.alpha)


def conditional(model, u, *, prior_floor=None):
    """
    Return Eq. 17's unnormalised log conditional of unit ``u``: ``{expert (-1: new): log p}``.

    Each expert scores the unit's labels by its GP predictive with the unit left out; the
    new expert by the prior under the default hyperparameters. As in the sampler, the unit
    is put on the sweep's quadrature against another expert (at the half-octave below that
    expert's reference length-scale) and on its own expert's quadrature in its own expert.
    ``prior_floor`` (default: the config's) drops experts whose prior is at most that share
    of the largest. None if the unit has no neighbour inside the cut-off.

    """
    cfg = model.config
    gate = gate_prior(model, u)
    if gate is None:
        return None
    prior, p_new = gate
    floor = (cfg.prior_floor if prior_floor is None else prior_floor) * max(prior.values())
    obs, labels = model.observations, model.labels
    members = model.book.units[u]
    y = obs.y[members]
    out = {}
    for k, pk in prior.items():
        if pk <= floor:
            continue
        expert = model.experts[k]
        hyper = expert.hyper
        idx = np.flatnonzero(labels == k)
        rest = idx[~np.isin(idx, members)]
        if k == labels[members[0]]:
            # The own expert's nodes: its quadrature at its reference length-scale.
            ordered = model.members(k)
            blocks = node_blocks(obs.subset(ordered), expert.reference_length,
                                 cfg.quadrature)
            at = {int(j): b for j, b in zip(ordered.tolist(), blocks)}
            train = [at[j] for j in rest.tolist()]
            unit = [at[j] for j in members.tolist()]
            # Leaving the unit out of K + (sn2 + jitter) I keeps the jitter on its diagonal.
            noise = hyper.noise_var + expert.jitter
            mu, cov = predictive(train, obs.y[rest], unit, hyper, noise, noise)
        else:
            train = node_blocks(obs.subset(idx), expert.reference_length, cfg.quadrature)
            unit = node_blocks(obs.subset(members), half_octave(expert.reference_length),
                               cfg.sweep_quadrature)
            mu, cov = predictive(train, obs.y[idx], unit, hyper,
                                 hyper.noise_var + expert.jitter, hyper.noise_var)
        out[k] = math.log(pk) + log_normal(y, mu, cov)
    hyper = cfg.hyper
    unit = node_blocks(obs.subset(members), half_octave(hyper.length_scale),
                       cfg.sweep_quadrature)
    cov = covariance(unit, unit, hyper) + hyper.noise_var * np.eye(len(unit))
    out[-1] = math.log(p_new if out else 1.0) + log_normal(y, np.zeros(len(unit)), cov)
    return out
