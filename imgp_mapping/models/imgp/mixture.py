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
OM_IMGP: occupancy maps with an infinite mixture of Gaussian-process experts (Alg. 1).

Every training observation carries an indicator ``c_i`` naming its expert; each expert is a
:class:`~imgp_mapping.gp.expert.GPExpert` on its own observations with its own hyperparameters.

- Line 3: the first batch is partitioned by k-means on the units' end points.
- Line 6: a Gibbs sweep resamples every indicator from Eq. 17,
  ``p(c_i = k | ...) ~ N(y_i; mu_k(x_i), var_k(x_i) + sn2_k) n_-i,k(X, phi) / (n - 1 + alpha)``,
  with the gate of :mod:`imgp_mapping.models.imgp.gates.graph`; an observation's own expert
  contributes its
  closed-form leave-one-out moments, a new expert the prior predictive under the default
  hyperparameters with weight ``alpha / (n - 1 + alpha)``. A move updates the two experts'
  factorisations incrementally (``append`` / ``remove``); an emptied expert is dropped.
- Line 7: experts with at least ``min_expert_size`` observations take ``learn_iters``
  warm-started optimiser steps on their marginal likelihood; smaller ones keep the defaults.
- Lines 8-9: test indicators are drawn from the gate (Eq. 16) per cell and each cell is
  predicted by its expert through Eq. 8 (``prediction='median'``, the paper's way), or the
  experts' probabilities are mixed with the gate's weights (``prediction='mixture'``).
- Lines 10-11: :class:`~imgp_mapping.models.median.MedianMap` keeps the element-wise median
  after a burn-in and tests convergence.

Choices beyond the paper, each an option of :class:`IMGPConfig` whose default rests on the
two-robot scenario's AUC (``docs/results.md``, "Measurements behind the design choices"):

- Indicator units (``units``). Per observation, Eq. 17 can sort the data by class: an expert
  of hits alone (a constant +1) or of free segments alone explains its labels almost exactly,
  and a cell gated to a hits-only expert reads occupied (with unbounded expert learning the
  map degrades badly). A beam's hit and free segment therefore share one indicator and are
  resampled together (a blocked Gibbs step with their joint predictive density); beams
  without return are units of one segment. With the default bounds the per-observation
  sampler does almost as well.
- Segment location in the gate (``gate_location``): the average of ``K_phi`` over nodes along
  the segment, which maps better than its midpoint at some extra cost.
- Initial partition (``initial_partition``): k-means on segment end points, so each expert
  starts with a stretch of obstacle and the beams that see it.
- Squashing (``plsc``): one PLSC fitted to the pooled leave-one-out moments of all experts, so
  the sampled experts share one decision threshold.
- At scale: an expert that grows past ``max_expert_size`` after a sweep is split in two at the
  median of its units' locations along its principal axis, both halves keeping its
  hyperparameters, so the cost per iteration stays near linear in the number of observations.

Where each part lives: the units and the experts they are in, :mod:`.units`; Eq. 17's
densities, :mod:`.likelihood`; the gates behind one interface, :mod:`.gates`; the samplers,
:mod:`.samplers`; expert training, :mod:`.training`; test points, :mod:`.prediction`. This
module holds the state and runs Alg. 1.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time
from typing import Literal

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import Beams, Observations
from imgp_mapping.gp.expert import GPExpert
from imgp_mapping.gp.linalg import single_blas
from imgp_mapping.models.base import cell_centres
from imgp_mapping.models.imgp.config import IMGPConfig, IMGPError, PREDICTION_MODES, PredictionMode
from imgp_mapping.models.imgp.gates import Gate, make_gate
from imgp_mapping.models.imgp.gates.field import FieldGate
from imgp_mapping.models.imgp.gates.graph import DirichletGate
from imgp_mapping.models.imgp.likelihood import Likelihoods
from imgp_mapping.models.imgp.prediction import predict_points
from imgp_mapping.models.imgp.samplers import make_sampler, Sampler
from imgp_mapping.models.imgp.training import split_large, Trainer
from imgp_mapping.models.imgp.units import beam_units, UnitBook
from imgp_mapping.models.median import MedianMap
from imgp_mapping.models.pipeline import run_pipeline
import numpy as np
from numpy.typing import NDArray

__all__ = ['beam_units', 'IMGPConfig', 'IMGPError', 'IMGPMap', 'IMGPModel', 'IMGPResult',
           'IterationStats', 'MedianMap', 'run_imgp']


@dataclass(frozen=True)
class IterationStats:
    """
    What one Gibbs iteration (Alg. 1, lines 6-7) did.

    Attributes
    ----------
    timings
        ``{'clustering', 'learning'}`` seconds of the sweep and of expert training.
    n_experts
        experts after the iteration.
    moves
        observations that changed expert.
    created
        experts opened by the sweep (Eq. 16's new expert).
    removed
        experts emptied by the sweep.
    splits
        experts split for exceeding ``max_expert_size``.
    updated
        units the sweep visited (all of them unless ``sweep_fraction`` < 1).

    """

    timings: dict[str, float]
    n_experts: int
    moves: int
    created: int
    removed: int
    splits: int
    updated: int = 0


class IMGPMap:
    """
    The infinite mixture of GP experts over a growing set of observations (Alg. 1).

    The parts are strategies chosen by the config: :attr:`gating` (``gate_backend``, Eqs.
    15-16), :attr:`sampler` (``sampler``, line 6); :attr:`book` holds the units and experts,
    :attr:`likelihoods` Eq. 17's densities, :attr:`trainer` the training of lines 4 and 7.

    Parameters
    ----------
    config
        mixture parameters.
    rng
        the only source of randomness: the same seed gives the same map.

    """

    def __init__(self, config: IMGPConfig = IMGPConfig(), *, rng: np.random.Generator) -> None:
        self.config = config
        self.rng = rng
        self.gating: Gate = make_gate(config)
        self.book = UnitBook(config, self.gating)
        self.likelihoods = Likelihoods(config, self.book)
        self.trainer = Trainer(config, self.book)
        self.sampler: Sampler = make_sampler(config)
        self._fresh_units: list[int] = []
        self.iterations = 0
        #: experts whose observations changed in the last iteration (before its training)
        self.changed: set[int] = set()

    # -- state -------------------------------------------------------------------------------

    @property
    def n_experts(self) -> int:
        """Return the number of experts."""
        return len(self.book.experts)

    @property
    def n_observations(self) -> int:
        """Return the number of training observations."""
        return int(self.book.labels.shape[0])

    @property
    def n_units(self) -> int:
        """Return the number of indicator units (beams, or observations)."""
        return self.book.n_units

    @property
    def observations(self) -> Observations:
        """All training observations, in the order added."""
        if self.book.obs is None:
            return Observations.empty()
        return self.book.obs

    @property
    def labels(self) -> NDArray[np.intp]:
        """``(n,)`` expert id of every observation (ids are not contiguous)."""
        return self.book.labels.copy()

    @property
    def experts(self) -> dict[int, GPExpert]:
        """Return the experts by id (do not modify)."""
        return dict(self.book.experts)

    @property
    def gate(self) -> DirichletGate | FieldGate:
        """Return the gate over the training observations (its backend's class)."""
        gate: DirichletGate | FieldGate = self.gating.backend
        return gate

    def expert_sizes(self) -> NDArray[np.intp]:
        """``(K,)`` observations per expert, in id order."""
        members = self.book.members
        return np.array([members[k].shape[0] for k in sorted(members)], dtype=np.intp)

    def members(self, k: int) -> NDArray[np.intp]:
        """Return the observations of expert ``k``, in the expert's order."""
        return self.book.members[k].copy()

    # -- Alg. 1 ------------------------------------------------------------------------------

    @single_blas
    def add(self, obs: Observations) -> None:
        """
        Add training observations (Alg. 1, lines 3-4 on the first call).

        The first batch is partitioned by k-means and its experts are trained. Later batches
        join the existing mixture by the Gibbs conditional (Eq. 17), as the sampler assigns
        new units, or by the gate alone (``join='gate'``), and are swept with the rest by
        :meth:`iterate`.

        Parameters
        ----------
        obs
            new observations, in the segment form of earlier batches. With
            ``units='beam'`` a hit and the free segment of the same beam (found by
            :func:`beam_units`) share one indicator.

        """
        if len(obs) == 0:
            return
        book = self.book
        first = book.obs is None or len(book.obs) == 0
        if not first:
            assert book.obs is not None
            if obs.segment_form != book.obs.segment_form:
                msg = (f'segment form {obs.segment_form!r} differs from the map form '
                       f'{book.obs.segment_form!r}')
                raise IMGPError(msg)
        u_old = self.n_units
        if self.config.units == 'beam':
            groups = beam_units(obs)
        else:
            groups = [np.array([i], dtype=np.intp) for i in range(len(obs))]
        book.add(obs, groups)
        self.gating.add(obs, groups, book)
        self.likelihoods.add(obs)
        if first:
            # K-means on locations (Alg. 1, line 3), then train the experts (line 4).
            book.partition(np.arange(self.n_units), self.config.hyper, self.rng)
            self.trainer.train(self.config.initial_learn_iters, all_experts=True)
            return
        new = np.arange(u_old, self.n_units)
        if self.config.join == 'gate':
            self._join_by_gate(new)
        else:
            self.sampler.assign(self, new)
        self._fresh_units.extend(range(u_old, self.n_units))

    def _join_by_gate(self, units: NDArray[np.intp]) -> None:
        """Give new ``units`` the experts drawn by the gate at their end points (Eq. 16)."""
        book = self.book
        assert book.obs is not None
        first = np.fromiter((book.units[u][0] for u in units.tolist()), dtype=np.intp,
                            count=units.shape[0])
        target = self.gating.sample_experts(book.obs.end[first], book, self.rng)
        joins = target >= 0
        book.apply(units[joins], np.full(int(joins.sum()), -1, dtype=np.intp), target[joins])
        if not joins.all():  # beyond every expert's gate: new experts, as the first batch
            book.partition(units[~joins], book.new_hyper, self.rng)

    @single_blas
    def iterate(self, order: NDArray[np.intp] | None = None, *,
                changed_only: bool | None = None, train_limit: int = 0,
                plsc_limit: int = 0, phase: Literal['both', 'sweep', 'train'] = 'both'
                ) -> IterationStats:
        """
        Run one sweep over the training indicators and train the experts (lines 6-7).

        Parameters
        ----------
        order
            the units to update, in this order; None: every unit (or a random
            ``sweep_fraction`` of them, the new ones always), in random order.
        changed_only
            train only the experts whose observations changed; None: as ``learn`` says.
        train_limit
            with ``changed_only``, train at most this many of them, those waiting longest
            first (:meth:`Trainer.train <imgp_mapping.models.imgp.training.Trainer.train>`;
            0: all).
        plsc_limit
            with ``changed_only``, recompute the pooled squashing's moments of at most this
            many experts, those out of date longest first (0: all that changed).
        phase
            ``'sweep'``: line 6 only (``order`` as above); ``'train'``: line 7 only, the
            experts changed since the last training (the sweep's and any joins since), and
            the iteration counts. ``'both'``: the two, as one iteration.

        Returns
        -------
        stats
            timings, experts and moves of the iteration; :attr:`changed` holds the experts
            whose observations changed in it (and since the last training).

        """
        if self.n_observations == 0:
            msg = f'no observations to iterate over (n={self.n_observations!r})'
            raise IMGPError(msg)
        t0 = time.perf_counter()
        moves = created = removed = splits = updated = 0
        if phase != 'train':
            if order is None:
                order = self._sweep_order()
            moves, created, removed = self.sampler.sweep(self, order)
            splits = split_large(self.book)
            updated = int(order.shape[0])
        self.changed = set(self.book.dirty) & self.book.experts.keys()
        t1 = time.perf_counter()
        timings = {} if phase == 'train' else {'clustering': t1 - t0}
        if phase != 'sweep':
            self.trainer.train(self.config.learn_iters, all_experts=self.iterations == 0,
                               changed_only=changed_only, limit=train_limit,
                               plsc_limit=plsc_limit)
            timings['learning'] = time.perf_counter() - t1
            self.iterations += 1
        return IterationStats(timings=timings, n_experts=self.n_experts, moves=moves,
                              created=created, removed=removed, splits=splits,
                              updated=updated)

    def take_fresh_units(self) -> NDArray[np.intp]:
        """Return the units added since the last sweep (sorted) and forget them."""
        fresh = np.unique(np.asarray(self._fresh_units, dtype=np.intp))
        self._fresh_units = []
        return fresh

    def _sweep_order(self) -> NDArray[np.intp]:
        """Return the units this iteration updates, in random order (``sweep_fraction``)."""
        n = self.n_units
        fresh = self.take_fresh_units()
        frac = self.config.sweep_fraction
        if frac >= 1.0 or n == 0:
            return self.rng.permutation(n)
        size = min(n, max(1, math.ceil(frac * n)))
        chosen = np.union1d(self.rng.choice(n, size=size, replace=False), fresh)
        return self.rng.permutation(chosen)

    @single_blas
    def predict_latent(self, points: NDArray[np.float64], *, mode: PredictionMode | None = None,
                       keys: NDArray[np.int64] | None = None
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                  NDArray[np.float64]]:
        """
        Return one sample of the mixture's prediction at points (Alg. 1, lines 8-9).

        Parameters
        ----------
        points
            ``(m, 2)`` test locations [m].
        mode
            ``'median'``: each point's expert is drawn from the gate (Eq. 16);
            ``'mixture'``: the experts are mixed with the gate's weights. Default: the
            config's ``prediction``.
        keys
            ``(m,)`` distinct names of the points (the online session's world cell
            indices): the experts keep the points' cross-covariances for the next call, so
            that cells predicted again cost the observations that joined only.

        Returns
        -------
        mean, var, prob
            ``(m,)`` latent mean and variance of ``f`` (no noise) and the occupancy
            probability of Eq. 8.

        """
        points = np.ascontiguousarray(points, dtype=float).reshape(-1, 2)
        mode = self.config.prediction if mode is None else mode
        if mode not in PREDICTION_MODES:
            msg = f'mode must be one of {PREDICTION_MODES}, got {mode!r}'
            raise IMGPError(msg)
        if self.n_experts == 0:
            msg = f'no experts to predict with ({self.n_observations!r} observations)'
            raise IMGPError(msg)
        return predict_points(self, points, mode, keys)

    def predict(self, points: NDArray[np.float64], keys: NDArray[np.int64] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """
        Return one sample of the occupancy map at points (Alg. 1, lines 8-9; Eq. 8).

        Parameters
        ----------
        points
            ``(m, 2)`` test locations [m].
        keys
            their names, as :meth:`predict_latent` takes them.

        Returns
        -------
        prob, var
            ``(m,)`` occupancy probability and latent variance.

        """
        _, var, prob = self.predict_latent(points, keys=keys)
        return prob, var


class IMGPModel:
    """
    OM_IMGP (:class:`IMGPMap`) as a map model of :mod:`imgp_mapping.models.pipeline`.

    Parameters
    ----------
    config
        mixture parameters (None: the defaults).
    rng
        the mixture's only source of randomness.

    """

    deterministic = False

    def __init__(self, config: IMGPConfig | None = None, *, rng: np.random.Generator) -> None:
        self.model = IMGPMap(IMGPConfig() if config is None else config, rng=rng)
        self._stats: dict[str, int] = {}

    @property
    def n_experts(self) -> int:
        """Return the number of experts."""
        return self.model.n_experts

    @property
    def stats(self) -> dict[str, int]:
        """Return the last iteration's counts (:class:`IterationStats` without timings)."""
        return dict(self._stats)

    def add(self, beams: Beams | None, observations: Observations) -> None:
        """Add the observations (Alg. 1, lines 3-4 on the first call; Eq. 17 later)."""
        self.model.add(observations)

    def iterate(self) -> dict[str, float]:
        """Run a sweep and train the experts (lines 6-7); return their seconds."""
        stats = self.model.iterate()
        self._stats = {'moves': stats.moves, 'created': stats.created,
                       'removed': stats.removed, 'splits': stats.splits,
                       'updated': stats.updated}
        return {k: float(v) for k, v in stats.timings.items()}

    def predict(self, grid: GridSpec, cells: NDArray[np.intp] | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return one sample of the map at cells (every cell if None), flat (lines 8-9)."""
        return self.model.predict(cell_centres(grid, cells))


@dataclass(frozen=True)
class IMGPResult:
    """
    Outcome of :func:`run_imgp`.

    Attributes
    ----------
    probability
        ``(H, W)`` median occupancy probability.
    variance
        ``(H, W)`` median latent variance.
    iterations
        Gibbs iterations run.
    experts
        experts at the end.
    converged
        whether the median map converged before ``max_iterations``.
    timings
        mean seconds per iteration ``{'clustering', 'learning', 'prediction', 'total'}``.
    setup_s
        seconds of the initial partition and training (Alg. 1, lines 3-4).
    history
        per iteration: experts, moves, median change.
    model
        the fitted mixture.

    """

    probability: NDArray[np.float64]
    variance: NDArray[np.float64]
    iterations: int
    experts: int
    converged: bool
    timings: dict[str, float]
    setup_s: float
    history: list[dict[str, float]]
    model: IMGPMap


def run_imgp(obs: Observations, grid: GridSpec, config: IMGPConfig = IMGPConfig(), *,
             rng: np.random.Generator) -> IMGPResult:
    """
    Build an OM_IMGP occupancy map (Alg. 1) on a grid.

    Parameters
    ----------
    obs
        training observations.
    grid
        map grid; cells are predicted at their centres.
    config
        mixture parameters.
    rng
        random generator.

    Returns
    -------
    result
        median maps, iterations, experts and mean seconds per iteration and phase.

    """
    median = MedianMap(grid.shape, burn_in=config.burn_in, tolerance=config.tolerance,
                       min_samples=config.min_samples)
    adapter = IMGPModel(config, rng=rng)
    run = run_pipeline(adapter, grid, obs, median=median, max_iterations=config.max_iterations)
    history = [{'experts': float(r.n_experts), 'moves': float(r.stats['moves']),
                'change': r.change} for r in run.history]
    return IMGPResult(probability=run.probability, variance=run.variance,
                      iterations=run.iterations, experts=adapter.n_experts,
                      converged=run.converged,
                      timings=run.per_iteration(('clustering', 'learning', 'prediction')),
                      setup_s=run.setup_s, history=history, model=adapter.model)
