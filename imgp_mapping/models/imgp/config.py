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
The parameters of OM_IMGP (:class:`IMGPConfig`) and the mixture's error.

:class:`IMGPConfig` is the flat parameter object the mixture and its strategies read
(``config.alpha``, ``config.sampler``). Its options are declared on the groups of
:mod:`imgp_mapping.models.options` and only linked here (:func:`~imgp_mapping.options.shared`),
so a composed config (the session's, ``map-log``'s) builds it with
:meth:`IMGPConfig.from_options`.

"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
from typing import Any, Iterator, Literal

from imgp_mapping.gp.expert import cap_length_scale, floor_noise_var, HyperBounds, Hyperparameters
from imgp_mapping.gp.quadrature import QuadratureConfig
from imgp_mapping.models.imgp.gates.graph import GateConfig, LocationMode
from imgp_mapping.models.options import (ConvergenceOptions, ExpertOptions, GateOptions,
                                         PredictionMode, SamplerName, SamplerOptions)
from imgp_mapping.options import carry, shared, validate

__all__ = ['IMGPConfig', 'IMGPError', 'PREDICTION_MODES', 'PredictionMode', 'PROPOSALS',
           'SamplerName', 'SAMPLERS']

PREDICTION_MODES: tuple[str, ...] = ('median', 'mixture')

SAMPLERS = ('gibbs', 'metropolis', 'parallel')
PROPOSALS = ('shares', 'lattice')


class IMGPError(ValueError):
    """An invalid mixture configuration or use."""


@dataclass(frozen=True)
class IMGPConfig:
    """
    Parameters of OM_IMGP (Alg. 1).

    The options are those of :class:`~imgp_mapping.models.options.GateOptions`,
    :class:`~imgp_mapping.models.options.ConvergenceOptions`,
    :class:`~imgp_mapping.models.options.ExpertOptions` and
    :class:`~imgp_mapping.models.options.SamplerOptions` (their declarations are shared, not
    repeated); ``hyper``, ``quadrature``, ``bounds``, ``length_prior``, ``sweep_quadrature``
    and ``gate_spacing`` are the model's own parameters, set in code.

    Attributes
    ----------
    alpha
        Dirichlet-process concentration (Eq. 16; 5 in the paper).
    phi
        gating length-scale [m] (Eq. 15; 1 in the paper).
    gate_cutoff
        ``K_phi`` is cut off beyond ``gate_cutoff * phi``.
    gate_location
        segment location for the gate: ``'nodes'`` (average over nodes) or ``'midpoint'``.
    max_iterations
        most Gibbs iterations (Alg. 1, line 11; 30 in the paper).
    burn_in
        iterations left out of the median (Alg. 1, line 10).
    tolerance
        converged when the median map's mean absolute change falls below this.
    min_samples
        fewest maps in the median before convergence is tested.
    learn_iters
        optimiser iterations per expert and Gibbs iteration (Alg. 1, line 7), warm-started.
    initial_learn_iters
        optimiser iterations of the initial training (Alg. 1, line 4).
    min_expert_size
        experts with fewer observations keep ``hyper`` and a default PLSC.
    max_expert_size
        an expert larger than this after a sweep is split along its principal axis
        (0 disables).
    initial_expert_size
        the first batch is k-means partitioned into ``ceil(n / initial_expert_size)`` experts
        (Alg. 1, line 3).
    initial_partition
        k-means on segment end points (``'endpoints'``: each expert starts with a stretch of
        obstacle and the beams that end at it, so it sees both classes) or on midpoints.
    units
        ``'beam'``: a hit and its beam's free segment share one indicator (a blocked Gibbs
        step on both); ``'observation'``: one indicator per observation, as Eq. 17 reads.
    plsc
        ``'pooled'``: one squashing (Eq. 8) fitted to every observation's leave-one-out
        moments in its own expert, so all experts share one threshold; ``'expert'``: one per
        expert (small experts' thresholds scatter and speckle the sampled map).
    prediction
        ``'median'`` (sampled test indicators, Eq. 16) or ``'mixture'`` (gate-weighted;
        lower variance, but it scored lower on the two-robot scenario at a higher prediction
        cost, see docs/results.md, "Measurements behind the design choices", "prediction").
    mixture_threshold
        in the mixture prediction, gate weights below this share of the point's largest are
        left out, and every weight is lowered by as much.
    mixture_experts
        in the mixture prediction, at most this many experts per point (0: any number),
        every weight lowered by the next one's: the prediction's cost per cell stays bounded
        where revisits pile experts up.
    prior_floor
        in the sweep, experts whose gate prior is below this fraction of the largest
        are skipped (their Eq. 17 weight is negligible unless the likelihood is extreme).
    hyper
        default / initial hyperparameters of every expert.
    quadrature
        quadrature of the integral kernels (5 nodes per panel: fewer nodes in every kernel
        matrix than OM_GP's 7, at the same AUC on the two-robot scenario; docs/results.md,
        "Measurements behind the design choices", "quadrature nodes").
    bounds
        hyperparameter bounds. An expert sees a subset, where free segments constrain only
        integrals of ``f``; without bounds its marginal likelihood drives ``l`` to the upper
        bound and ``sn2`` to the lower one and the map degrades. The default bounds (``l`` at
        most 1 m, ``sn2`` at least 0.1) gave the best AUC on the two-robot scenario of the
        bounds tried. Every expert then ends on the bounds: ``sn2`` because the simulated
        labels are exact (OM_GP on all the data also ends on its lower bound), ``l`` because a
        subset's likelihood keeps asking for longer ones. The alternatives (one pooled theta,
        ``hyper_sharing='pooled'``; a log-normal prior on ``l``, ``length_prior``; the
        segment-mean form; learning only large experts) found no interior optimum without
        losing AUC. The figures: docs/results.md, "Measurements behind the design choices",
        "hyperparameter bounds" and "hyperparameter alternatives"; the reasoning:
        docs/design.md, "Hyperparameters".
    learn_signal_var
        learn the signal variance too (the paper's theta is ``{sn2, l}``, ``sf2 = 1``).
    hyper_sharing
        ``'expert'``: every expert learns its own theta on its own data (Section 2.4);
        ``'pooled'``: one theta shared by all experts, learned on the sum of the NLMLs of
        the experts with at least ``min_expert_size`` observations (Eq. 9 given ``c``).
    length_prior
        ``(median [m], sd of log l)``: a log-normal prior on every expert's ``l`` (MAP
        learning; see :class:`~imgp_mapping.gp.expert.GPExpert`), or ``None``.
    sweep_quadrature
        quadrature of the observation being resampled in Eq. 17 against another expert's
        nodes (coarser than ``quadrature``: the sweep needs densities, not maps).
    gate_backend
        ``'field'``: per-expert ``K_phi`` fields on a lattice
        (:mod:`imgp_mapping.models.imgp.gates.field`), whose memory and cost per Gibbs step do not
        grow with the density of the data; ``'graph'``: the observation-by-observation
        neighbour graph of :mod:`imgp_mapping.models.imgp.gates.graph` (exact disk cut-off,
        but its memory grows with the density of the data, to gigabytes on a real log:
        docs/results.md, "Measurements behind the design choices", "field gate vs neighbour
        graph").
    gate_spacing
        lattice spacing of the field gate [m] (default ``phi / 4``).
    sampler
        ``'gibbs'``: every indicator is drawn from Eq. 17 over all candidate experts (Alg. 1,
        line 6, the paper's sampler); ``'metropolis'`` (default): a Metropolis-Hastings step
        proposes one expert from the gate and accepts it by the likelihood ratio. Both keep
        Eq. 17's distribution; Metropolis-Hastings evaluates one expert's predictive density
        per unit instead of every candidate's; it is the default because it scored at least
        as well as Gibbs in a fraction of the time (docs/results.md, "Measurements behind the
        design choices", "Metropolis-Hastings vs Gibbs"). ``'parallel'``: the same
        Metropolis-Hastings proposal and acceptance, but every unit of a batch is evaluated
        against the mixture as it stood at the start of the batch, and the batch's accepted
        moves are applied together. The gate shares, leave-one-out moments and
        cross-covariances are then vectorised per expert, and an expert is edited once per
        batch and refactorised once when it is trained. It is an approximation (moves
        within a batch do not see each other), the one of parallel samplers for mixtures; a
        batch of one unit is exactly the sequential step. It runs faster than
        ``'metropolis'`` at about the same AUC (docs/results.md, "Measurements behind the
        design choices", "parallel sampler").
    parallel_batches
        batches per sweep of the ``'parallel'`` sampler (each sees the moves of the ones
        before it; more batches are closer to the sequential sampler and cost one
        refactorisation of every changed expert per batch).
    proposal
        how the ``'parallel'`` sampler draws from the gate prior. ``'shares'``: Eq. 15's share
        of every expert near the unit, then the Metropolised proposal of ``'metropolis'``
        (the cost per unit grows with the experts whose field reaches it, which grow with the
        density of the data); ``'lattice'``: one ancestral draw through the summed field
        (:meth:`FieldGate.draw_experts`), which reads one lattice point's experts per unit
        and no share at all. Both keep Eq. 17 invariant for a batch of one unit.
    join
        how the units of a later batch join the mixture. ``'conditional'``: each is drawn
        from Eq. 17 against the mixture as it stands (the sampler's ``assign``);
        ``'gate'``: each is drawn from the gate's Eq. 16 at its end point, with no predictive
        density (a unit no expert's gate reaches starts a new expert, partitioned as the
        first batch), and the sweeps that follow apply Eq. 17. The online local step sweeps
        new units first, so their Eq. 17 step is paid once instead of twice.
    sweep_fraction
        share of the units an iteration updates, drawn at random each time (a random-scan
        sampler, with the same stationary distribution); units added since the last
        iteration are always among them. 1: every unit, the paper's sweep.
    learn
        ``'all'``: every expert takes ``learn_iters`` optimiser steps each iteration (Alg. 1,
        line 7); ``'changed'``: only experts whose observations changed since they were last
        trained (the others' marginal likelihood is the one they were trained on), and the
        pooled squashing reuses the unchanged experts' leave-one-out moments.

    """

    alpha: float = shared(GateOptions, 'alpha')
    phi: float = shared(GateOptions, 'phi')
    gate_cutoff: float = shared(GateOptions, 'gate_cutoff')
    gate_location: LocationMode = shared(GateOptions, 'gate_location')
    max_iterations: int = shared(ConvergenceOptions, 'max_iterations')
    burn_in: int = shared(ConvergenceOptions, 'burn_in')
    tolerance: float = shared(ConvergenceOptions, 'tolerance')
    min_samples: int = shared(ConvergenceOptions, 'min_samples')
    learn_iters: int = shared(ExpertOptions, 'learn_iters')
    initial_learn_iters: int = shared(ExpertOptions, 'initial_learn_iters')
    min_expert_size: int = shared(ExpertOptions, 'min_expert_size')
    max_expert_size: int = shared(ExpertOptions, 'max_expert_size')
    initial_expert_size: int = shared(ExpertOptions, 'initial_expert_size')
    initial_partition: Literal['endpoints', 'midpoints'] = shared(ExpertOptions,
                                                                  'initial_partition')
    units: Literal['beam', 'observation'] = shared(SamplerOptions, 'units')
    plsc: Literal['pooled', 'expert'] = shared(ExpertOptions, 'plsc')
    plsc_free: Literal['segments', 'points'] = shared(ExpertOptions, 'plsc_free')
    prediction: PredictionMode = shared(ExpertOptions, 'prediction')
    mixture_threshold: float = shared(ExpertOptions, 'mixture_threshold')
    mixture_experts: int = shared(ExpertOptions, 'mixture_experts')
    prior_floor: float = shared(SamplerOptions, 'prior_floor')
    hyper: Hyperparameters = field(default_factory=Hyperparameters)
    quadrature: QuadratureConfig = field(
        default_factory=lambda: QuadratureConfig(panel_nodes=5))
    bounds: HyperBounds = field(
        default_factory=lambda: HyperBounds(length_scale=(0.05, 1.0), noise_var=(0.1, 10.0)))
    learn_signal_var: bool = shared(ExpertOptions, 'learn_signal_var')
    cross_precision: Literal['float64', 'float32'] = shared(ExpertOptions, 'cross_precision')
    hyper_sharing: Literal['expert', 'pooled'] = shared(ExpertOptions, 'hyper_sharing')
    length_prior: tuple[float, float] | None = None
    sweep_quadrature: QuadratureConfig = field(
        default_factory=lambda: QuadratureConfig(panel_nodes=3, min_nodes=2))
    gate_backend: Literal['field', 'graph'] = shared(GateOptions, 'gate_backend')
    gate_spacing: float | None = None
    sampler: SamplerName = shared(SamplerOptions, 'sampler')
    parallel_batches: int = shared(SamplerOptions, 'parallel_batches')
    proposal: Literal['shares', 'lattice'] = shared(SamplerOptions, 'proposal')
    sweep_fraction: float = shared(SamplerOptions, 'sweep_fraction')
    join: Literal['conditional', 'gate'] = 'conditional'
    learn: Literal['all', 'changed'] = shared(ExpertOptions, 'learn')

    def __post_init__(self) -> None:
        validate(self, IMGPError)
        # The declared ranges and choices are checked by validate; what follows relates options.
        if 0 < self.max_expert_size < 2:
            msg = f'max_expert_size must be 0 or >= 2, got {self.max_expert_size!r}'
            raise IMGPError(msg)
        if self.proposal == 'lattice' and self.gate_backend != 'field':
            msg = "proposal 'lattice' draws from the field gate: it needs gate_backend 'field'"
            raise IMGPError(msg)
        if self.join not in ('conditional', 'gate'):
            msg = f"join must be 'conditional' or 'gate', got {self.join!r}"
            raise IMGPError(msg)
        if self.gate_spacing is not None and not (math.isfinite(self.gate_spacing)
                                                  and self.gate_spacing > 0):
            msg = f'gate_spacing must be None or a finite number > 0, got {self.gate_spacing!r}'
            raise IMGPError(msg)
        self.gate_config()  # validates alpha, phi, cutoff, location

    @classmethod
    def from_options(cls, config: Any, **changes: Any) -> IMGPConfig:
        """
        Return the mixture's parameters from a config that composes the model's groups.

        Every option ``config`` holds (its groups included) is carried
        (:func:`~imgp_mapping.options.carry`); the others keep their defaults. An
        :class:`~imgp_mapping.models.options.ExpertOptions` group also sets ``quadrature``
        and, where finite, ``max_length_scale`` (:meth:`with_max_length_scale`); a
        ``min_noise_var`` above 0 sets the noise floor (:func:`floor_noise_var`).

        """
        experts = next((v for v in _groups_of(config) if isinstance(v, ExpertOptions)), None)
        if experts is not None:
            changes = {'quadrature': experts.quadrature(), **changes}
        mix = carry(config, cls, **changes)
        if experts is not None and math.isfinite(experts.max_length_scale):
            mix = mix.with_max_length_scale(experts.max_length_scale)
        if experts is not None and experts.min_noise_var > 0:
            bounds, hyper = floor_noise_var(mix.bounds, mix.hyper, experts.min_noise_var)
            mix = dataclasses.replace(mix, bounds=bounds, hyper=hyper)
        return mix

    def with_max_length_scale(self, top: float) -> IMGPConfig:
        """
        Return this configuration with the experts' length-scale bounded by ``top`` [m].

        The default length-scale is capped to ``top`` too, and the lower bound to half of it.

        """
        if not (math.isfinite(top) and top > 0):
            msg = f'max length-scale must be a finite number > 0, got {top!r}'
            raise IMGPError(msg)
        bounds, hyper = cap_length_scale(self.bounds, self.hyper, top)
        return dataclasses.replace(self, bounds=bounds, hyper=hyper)

    def gate_config(self) -> GateConfig:
        """Return the gate's configuration."""
        return GateConfig(alpha=self.alpha, phi=self.phi, cutoff=self.gate_cutoff,
                          location=self.gate_location)


def _groups_of(config: Any) -> Iterator[Any]:
    """Yield ``config`` and every dataclass it holds, depth first."""
    yield config
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            yield from _groups_of(value)
