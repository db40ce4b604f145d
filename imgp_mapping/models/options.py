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
Option groups of the models (:mod:`imgp_mapping.options`).

:class:`ExpertOptions`: the GP experts (hyperparameters, learning, PLSC, quadrature,
prediction); :class:`GateOptions`: the Dirichlet-process gate of Eq. 15-16;
:class:`SamplerOptions`: the indicator updates of Alg. 1, line 6; :class:`ConvergenceOptions`:
the element-wise median and the stopping rule of Alg. 1, lines 10-11.
:class:`~imgp_mapping.models.imgp.config.IMGPConfig`, the flat parameter object the mixture
reads, shares these declarations and is built from them with
:meth:`~imgp_mapping.models.imgp.config.IMGPConfig.from_options`.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Literal

from imgp_mapping.gp.quadrature import QuadratureConfig
from imgp_mapping.options import option, OptionGroup

__all__ = ['ConvergenceOptions', 'ExpertOptions', 'GateOptions', 'PredictionMode',
           'SamplerName', 'SamplerOptions']

PredictionMode = Literal['median', 'mixture']
SamplerName = Literal['gibbs', 'metropolis', 'parallel']


@dataclass(frozen=True)
class ExpertOptions(OptionGroup):
    """The GP experts: their partition, training, squashing, quadrature and prediction."""

    learn_iters: int = option(2, 'optimiser iterations per expert and iteration (Alg. 1, '
                              'line 7), warm-started', low=0, high=1000)
    initial_learn_iters: int = option(30, 'optimiser iterations of the initial training '
                                      '(Alg. 1, line 4)', low=0, high=10_000)
    min_expert_size: int = option(20, 'experts with fewer observations keep the default '
                                  'hyperparameters', low=0, high=100_000_000)
    max_expert_size: int = option(300, 'an expert larger than this after a sweep is split '
                                  'along its principal axis (0: never)', low=0, high=1_000_000)
    initial_expert_size: int = option(100, 'the first batch is k-means partitioned into '
                                      'ceil(n / initial_expert_size) experts (Alg. 1, line 3)',
                                      low=1, high=1_000_000)
    initial_partition: Literal['endpoints', 'midpoints'] = option(
        'endpoints', "k-means of the first partition on segment 'endpoints' or 'midpoints'")
    plsc: Literal['pooled', 'expert'] = option(
        'pooled', "PLSC squashing (Eq. 8): one 'pooled' over all experts or one per 'expert'")
    plsc_free: Literal['segments', 'points'] = option(
        'segments', "the free class PLSC is fitted to: each free segment's LOO moments "
        "('segments', the paper's reading) or the predictions at points along it, one per 2 m "
        "('points': the kind of point a map is read at)")
    prediction: PredictionMode = option(
        'median', "'median' (sampled test indicators, Alg. 1 line 8) or 'mixture' "
        '(gate-weighted)')
    mixture_threshold: float = option(1e-3, "the 'mixture' prediction leaves out an expert "
                                      'whose gate weight at a point is below this share of '
                                      "the point's largest, and lowers every weight by as "
                                      'much (the map stays continuous)', low=0.0, high=0.95)
    mixture_experts: int = option(0, "the 'mixture' prediction mixes at most this many experts "
                                  'at a point, those of largest gate weight, every weight '
                                  "lowered by the next one's (the map stays continuous); 0: "
                                  'no limit', low=0, high=1000)
    learn_signal_var: bool = option(False, 'learn the signal variance too (the paper learns '
                                    'sn2 and l, sf2 = 1)')
    hyper_sharing: Literal['expert', 'pooled'] = option(
        'expert', "hyperparameters: each 'expert' learns its own, or one 'pooled' theta for "
        'all')
    learn: Literal['all', 'changed'] = option(
        'all', "expert training per iteration: 'all' or 'changed' (experts whose data changed)")
    max_length_scale: float = option(math.inf, "upper bound of the GP experts' length-scale "
                                     "[m]; inf: the model's own (the mixture's 1 m, OM_GP's "
                                     '20 m)', low=1e-3, high=math.inf)
    min_noise_var: float = option(0.0, "lower bound of the GP experts' noise variance sn2 (the "
                                  "noise floor); 0: the model's own (the mixture's 0.1, OM_GP's "
                                  '1e-4)', low=0.0, high=10.0)
    quadrature_panel_length: float = option(2.0, 'Clenshaw-Curtis panel length of the integral '
                                            'kernels, in length-scales (Eq. 7)', low=0.05,
                                            high=100.0)
    quadrature_panel_nodes: int = option(5, 'Clenshaw-Curtis nodes per panel', low=2,
                                         high=1023)
    cross_precision: Literal['float64', 'float32'] = option(
        'float64', "precision of the experts' cross-covariances between points and "
        "observations (prediction, the sweep's predictive densities): 'float32' about halves "
        "their cost at entry errors near 1e-6; 'float64' everywhere")

    def quadrature(self) -> QuadratureConfig:
        """Return the quadrature of the integral kernels these options set."""
        return QuadratureConfig(panel_length=self.quadrature_panel_length,
                                panel_nodes=self.quadrature_panel_nodes)


@dataclass(frozen=True)
class GateOptions(OptionGroup):
    """The gate: Dirichlet-process concentration, gating kernel and its backend."""

    alpha: float = option(5.0, 'Dirichlet-process concentration (Eq. 16; 5 in the paper)',
                          low=1e-12, high=1e12)
    phi: float = option(1.0, 'gating length-scale of Eq. 15 [m] (1 in the paper)',
                        low=1e-3, high=1e3)
    gate_cutoff: float = option(3.0, 'the gate kernel K_phi is cut off beyond gate_cutoff * phi',
                                low=1e-3, high=1e3)
    gate_location: Literal['nodes', 'midpoint'] = option(
        'nodes', "segment location for the gate: 'nodes' (average over quadrature nodes) or "
        "'midpoint'")
    gate_backend: Literal['field', 'graph'] = option(
        'field', "gate: per-expert 'field' on a lattice, or the neighbour 'graph' (memory "
        'grows with the density of the data)')


@dataclass(frozen=True)
class SamplerOptions(OptionGroup):
    """The indicator updates of a sweep (Alg. 1, line 6)."""

    sampler: SamplerName = option(
        'metropolis', "indicator updates: 'gibbs' (Eq. 17 over every candidate expert), "
        "'metropolis' (one expert proposed by the gate; cheaper) or 'parallel' (that step for "
        'all units of a batch at once, vectorised)')
    parallel_batches: int = option(1, "batches per sweep of the 'parallel' sampler", low=1,
                                   high=10_000)
    proposal: Literal['shares', 'lattice'] = option(
        'shares', "how 'parallel' draws from the gate: 'shares' (every nearby expert's share) "
        "or 'lattice' (one draw through the summed field; cheaper where experts overlap)")
    sweep_fraction: float = option(1.0, 'share of the units an iteration updates, at random '
                                   '(new units always); 1: all', low=1e-6, high=1.0)
    prior_floor: float = option(5e-2, 'the sweep skips experts whose gate prior is below this '
                                'fraction of the largest', low=0.0, high=1.0)
    units: Literal['beam', 'observation'] = option(
        'beam', "indicator units: a 'beam' (hit and free segment together) or each "
        "'observation' (Eq. 17 as written)")


@dataclass(frozen=True)
class ConvergenceOptions(OptionGroup):
    """The element-wise median over sampled maps and when it has converged (Alg. 1, 10-11)."""

    max_iterations: int = option(30, 'most iterations (Alg. 1, line 11; 30 in the paper)',
                                 low=1, high=100_000)
    burn_in: int = option(5, 'iterations after new data before maps enter the median '
                          '(Alg. 1, line 10)', low=0, high=1000)
    tolerance: float = option(5e-3, "converged when the median map's mean absolute change "
                              'falls below this (Alg. 1, line 11)', low=0.0, high=1.0)
    min_samples: int = option(10, 'fewest maps in the median before convergence is tested',
                              low=1, high=1000)
