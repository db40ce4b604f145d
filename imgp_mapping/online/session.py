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
Online mapping: scans arrive one by one, the map improves a step at a time.

:class:`MappingSession` is what the mapper node wraps, free of ROS: ``add_scan`` buffers the
beams of a scan (cheap, thread-safe, called from message callbacks) and ``step`` (called from a
worker thread) integrates everything buffered, runs one iteration of the backend and predicts
the whole grid, returning a :class:`Snapshot`.

Backends:

- ``'imgp'``: OM_IMGP, :class:`imgp_mapping.models.imgp.mixture.IMGPMap`. ``step`` is one pass of
  Alg. 1, lines 6-9 (Gibbs sweep, expert training, test indicators and prediction). Line 10,
  the element-wise median over iterations, is taken over the maps made since the newest data
  arrived, after ``burn_in`` iterations, at most the last ``median_window`` of them (new data
  restarts it, as the offline algorithm would on the larger data set). Line 11: the session is
  *converged* when nothing is buffered, at least ``min_samples`` maps are in the median and it
  changed by less than ``tolerance`` (mean absolute change of the probability), or after
  ``max_iterations`` iterations without new data. With ``step='local'`` line 11 is decided per
  tile (:mod:`imgp_mapping.online.tiles`): converged when every tile has settled, or after
  ``max_iterations`` iterations without new data unless ``predict_tiles`` limits the tiles a
  step predicts (a tile then waits its turn, and settles after ``max_iterations`` maps of its
  own at most, not frozen in its burn-in). A converged session stops iterating until
  new data arrives. The defaults follow :class:`imgp_mapping.models.imgp.config.IMGPConfig`.
- ``'ogm'``: the log-odds occupancy grid, :class:`imgp_mapping.models.ogm.OccupancyGridMap`;
  deterministic, converged as soon as everything buffered is integrated. Its variance is the
  Bernoulli variance ``p (1 - p)`` of observed cells and :data:`UNOBSERVED_VARIANCE` elsewhere.

Each scan's beams are offered to the admission rule (:mod:`imgp_mapping.geometry.admission`,
the ``admission*`` options) as they are buffered; only the admitted ones are buffered and
integrated, so a robot that stands still stops adding beams, and :class:`StepStats` counts the
beams offered, admitted and rejected. A scan with no beam admitted still counts in ``n_scans``
and advances the stamp at the next step, but neither restarts the median nor the iterations: a
converged session answers it with its last map (no iteration), so a robot standing still costs
a counter update per scan.

Failures never take good data with them. A scan that would outgrow ``max_cells`` is refused
by ``add_beams``. A batch whose integration still raises is integrated again scan by scan:
the scans that fail are dropped and counted (``n_failed_scans``), the others join; when the
failure reached the model (its state is then unsure), and after an iteration that failed
part-way, the model is built again from every beam integrated so far (``n_rebuilds``), so
nothing mapped is lost and the next step maps as usual.

The grid either covers fixed ``bounds`` or grows with the observations (beam origins and
endpoints plus ``grow_margin``), its origin always on multiples of the resolution. With
``predict_margin`` the GP backend predicts only cells within that distance of a cell a beam
passed through or ended in (as ``map-log --predict-margin``); the others read 0.5 with at least
:data:`UNOBSERVED_VARIANCE`, so they are published as unknown.

"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
import pickle
import threading
import time
from typing import Callable, ClassVar, Literal, TYPE_CHECKING

from imgp_mapping.geometry.admission import Admission, ADMISSION_NAMES, AdmissionOptions
from imgp_mapping.geometry.coverage import near_observed, observed_cells
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import (Beams, beams_to_observations, concat_beams,
                                                Observations, scan_to_beams)
from imgp_mapping.geometry.options import GridOptions, ObservationOptions
from imgp_mapping.geometry.spatial_hash import segment_points
from imgp_mapping.models.base import MapModel
from imgp_mapping.models.imgp.config import IMGPConfig, IMGPError
from imgp_mapping.models.median import MedianMap
from imgp_mapping.models.options import (ConvergenceOptions, ExpertOptions, GateOptions,
                                         SamplerOptions)
from imgp_mapping.models.pipeline import iterate_once
from imgp_mapping.online.backends import make_backend, UNOBSERVED_VARIANCE
from imgp_mapping.online.options import OnlineOptions, UNBOUNDED
from imgp_mapping.online.tiles import TiledMaps
from imgp_mapping.options import Configurable, group, option, unlimited_as_none, validate
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    from imgp_mapping.models.imgp.local import LocalStep, LocalSteps

__all__ = ['BACKENDS', 'SessionConfig', 'SessionError', 'StepStats', 'Snapshot',
           'MappingSession', 'UNBOUNDED', 'UNOBSERVED_VARIANCE']

Backend = Literal['imgp', 'ogm']
BACKENDS: tuple[str, ...] = ('imgp', 'ogm')


class SessionError(ValueError):
    """An invalid session configuration or scan."""


@dataclass(frozen=True)
class SessionConfig(Configurable):
    """
    Configuration of a :class:`MappingSession` (validated on construction).

    It composes the option groups (:mod:`imgp_mapping.options`) of the grid and the
    observations (:mod:`imgp_mapping.geometry.options`), of the online session's growth and
    pace (:mod:`imgp_mapping.online.options`) and of the mixture's experts, gate, sampler and
    convergence (:mod:`imgp_mapping.models.options`), under their flat names:
    ``SessionConfig.of(resolution=0.1, sampler='parallel')``, read as
    ``config.grid.resolution`` and ``config.sampling.sampler``. The mixture's parameters are
    built from them with :meth:`IMGPConfig.from_options
    <imgp_mapping.models.imgp.config.IMGPConfig.from_options>`. ``integration_delay``: a
    burst of scans joins the model as one batch, which is what the batch algorithm sees; the
    mixture's incremental join of many small batches starts from a different partition.

    """

    error: ClassVar[type[ValueError]] = SessionError

    backend: Backend = option('imgp', "'imgp' (OM_IMGP mixture of GP experts) or 'ogm' "
                              '(log-odds grid)')
    grid: GridOptions = group(GridOptions)
    observations: ObservationOptions = group(ObservationOptions)
    online: OnlineOptions = group(OnlineOptions)
    experts: ExpertOptions = group(ExpertOptions)
    gating: GateOptions = group(GateOptions)
    sampling: SamplerOptions = group(SamplerOptions)
    convergence: ConvergenceOptions = group(ConvergenceOptions)
    # Which offered beams join the training set (flat names, as map-log's --admission).
    admission: AdmissionOptions = group(AdmissionOptions, names=ADMISSION_NAMES)

    def __post_init__(self) -> None:
        validate(self, SessionError)
        try:  # the mixture's checks of how options relate
            IMGPConfig.from_options(self)
        except IMGPError as e:
            raise SessionError(str(e)) from None
        b = tuple(float(v) for v in self.online.bounds)
        if b != UNBOUNDED:
            if len(b) != 4 or not all(map(math.isfinite, b)) or b[2] <= b[0] or b[3] <= b[1]:
                msg = f'bounds must be finite (xmin, ymin, xmax, ymax) with max > min, or ' \
                      f'infinite, got {self.online.bounds!r}'
                raise SessionError(msg)
            grid = GridSpec.covering(*b, self.grid.resolution)
            if grid.size > self.online.max_cells:
                msg = f'bounds {self.online.bounds!r} need {grid.size} cells > max_cells ' \
                      f'{self.online.max_cells!r}'
                raise SessionError(msg)

    @property
    def fixed_bounds(self) -> tuple[float, float, float, float] | None:
        """``bounds`` if the grid is fixed, None if it grows with the data."""
        b = tuple(float(v) for v in self.online.bounds)
        return None if b == UNBOUNDED else b  # type: ignore[return-value]


@dataclass(frozen=True)
class StepStats:
    """
    What one :meth:`MappingSession.step` did.

    Attributes
    ----------
    iteration
        steps run since the start or the last reset.
    since_data
        steps run since new data was last integrated (1 on the step that integrated it).
    n_scans, n_beams, n_observations
        scans, beams and training observations integrated so far.
    n_experts
        experts in the mixture (1 for ``'ogm'``).
    pending_beams
        beams buffered but not yet integrated when the step ended.
    change
        mean absolute change of the published probability since the previous step
        (``inf`` when there was none or the grid grew).
    converged
        Alg. 1, line 11: the map has stopped changing and nothing is buffered.
    timings
        seconds spent per stage: ``'integrate'``, ``'clustering'``, ``'learning'``,
        ``'prediction'``.
    n_offered, n_admitted, n_rejected
        beams offered to the admission rule, admitted and rejected so far (since the start or
        the last reset); ``n_beams`` counts the admitted beams integrated.
    n_swept, n_predicted
        units the step's sweep visited and cells it predicted (the work that follows what
        changed with ``step='local'``, the whole map with ``'global'``).
    n_failed_scans, n_rebuilds
        scans dropped because integrating them failed, and times the model was built again
        from the beams integrated after a failure (see :attr:`MappingSession.failure_counts`).

    """

    iteration: int
    since_data: int
    n_scans: int
    n_beams: int
    n_observations: int
    n_experts: int
    pending_beams: int
    change: float
    converged: bool
    timings: dict[str, float] = field(default_factory=dict)
    n_offered: int = 0
    n_admitted: int = 0
    n_rejected: int = 0
    n_swept: int = 0
    n_predicted: int = 0
    n_failed_scans: int = 0
    n_rebuilds: int = 0


@dataclass(frozen=True)
class Snapshot:
    """
    The map after a step.

    Attributes
    ----------
    grid
        the grid the arrays live on.
    prob
        ``(H, W)`` occupancy probability (Eq. 8), median over the window.
    var
        ``(H, W)`` predictive variance of the latent occupancy, median over the window.
    stamp_ns
        stamp of the newest integrated scan [ns].
    stats
        what the step did.

    """

    grid: GridSpec
    prob: NDArray[np.float64]
    var: NDArray[np.float64]
    stamp_ns: int
    stats: StepStats


class MappingSession:
    """
    An incremental mapping session (ROS-free core of the mapper node).

    ``add_scan``, ``add_beams``, ``reset`` and the read-only properties may be called from any
    thread; ``step`` from one thread at a time (the worker). Heavy work in ``step`` runs
    outside the lock, so buffering never waits for an iteration.

    Parameters
    ----------
    config
        the session's configuration.
    rng
        random generator of the Gibbs sampler.

    """

    def __init__(self, config: SessionConfig = SessionConfig(), *,
                 rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._lock = threading.Lock()
        self._step_lock = threading.Lock()  # held by a step; the state is taken between steps
        self._pending: list[Beams] = []
        self._pending_stamp = 0
        self._pending_since = 0.0
        self._reset_requested = False
        self._snapshot: Snapshot | None = None
        self._admission = Admission(config.admission)
        # (lo, hi) corners of every beam buffered since the start or the last reset, with
        # the growth margin: the door refuses a scan that would grow the grid too far
        self._extent: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        #: what the owner keeps with the state (the node: its counters); saved, never read
        self.notes: dict[str, object] = {}
        #: set by an owner that sends no more data (map-log after its last batch): a step
        #: then predicts every tile not settled, whatever ``predict_tiles`` says, since no
        #: scan waits for it; not saved with the state
        self.draining = False
        self._clear()

    def _clear(self) -> None:
        self._backend: MapModel | None = None
        bounds = self.config.fixed_bounds
        self._grid: GridSpec | None = (None if bounds is None else
                                       GridSpec.covering(*bounds, self.config.grid.resolution))
        self._median: MedianMap | None = None  # since the newest data (Alg. 1, line 10)
        self._iteration = 0
        self._since_data = 0
        self._n_scans = 0
        self._n_beams = 0
        self._n_obs = 0
        self._stamp_ns = 0
        self._converged = False
        self._last_prob: NDArray[np.float64] | None = None
        self._seen: NDArray[np.bool_] | None = None  # cells a beam touched (predict_margin)
        self._seen_grid: GridSpec | None = None
        self._mask: NDArray[np.bool_] | None = None
        self._local: LocalSteps | None = None  # step='local' on an 'imgp' backend
        self._tiles: TiledMaps | None = None
        # every beam integrated, to build the model again after a failure
        self._history: list[Beams] = []
        self._touched = False  # a failure reached the model's state
        self._broken = False  # an iteration failed part-way
        self._n_failed_scans = 0
        self._n_rebuilds = 0
        self._mixing_owed = False  # split_step: the last step only integrated
        self._mixing_phase = ''  # split_sweep: the half of the mixing owed ('sweep', 'train')
        #: the stages of the last step that returned no map (split_sweep's sweeping half)
        self.last_timings: dict[str, float] = {}

    # -- buffering (any thread) -----------------------------------------------------------

    def add_scan(self, pose: tuple[float, float, float], angles: NDArray[np.float64],
                 ranges: NDArray[np.float64], *, range_min: float, range_max: float,
                 stamp_ns: int, beam_stride: int = 1,
                 no_return_range: float | None = None) -> int:
        """
        Buffer the beams of one scan (REP 117 ranges, see :func:`scan_to_beams`).

        ``no_return_range`` is the free length of a ``+inf`` reading [m]: None for
        ``range_max``, 0 to drop such beams (as ``map-log --no-return-range 0``).

        Returns
        -------
        int
            number of beams buffered.

        """
        if no_return_range is not None and no_return_range <= 0:
            ranges = np.where(np.isposinf(ranges), np.nan, ranges)
            no_return_range = None
        beams = scan_to_beams(pose, angles, ranges, range_min=range_min, range_max=range_max,
                              no_return_range=no_return_range, beam_stride=beam_stride)
        self.add_beams(beams, stamp_ns=stamp_ns)
        return len(beams)

    def add_beams(self, beams: Beams, *, stamp_ns: int) -> None:
        """Buffer the beams of one scan taken at ``stamp_ns`` [ns]."""
        if not (np.isfinite(beams.origins).all() and np.isfinite(beams.endpoints).all()):
            msg = 'beams must have finite origins and endpoints'
            raise SessionError(msg)
        with self._lock:
            self._check_extent(beams)
            beams = self._admission.admit(beams)
            if not self._pending:
                self._pending_since = time.monotonic()
            self._pending.append(beams)
            self._pending_stamp = max(self._pending_stamp, int(stamp_ns))

    def _check_extent(self, beams: Beams) -> None:
        """
        Refuse a scan that would grow the grid beyond ``max_cells`` (absurd, finite values).

        On fixed ``bounds``, a scan reaching farther outside them than ``max_cells`` cells.

        It is refused here, before it joins a batch, so that it never fails the step that
        would integrate the good scans buffered beside it. The estimate is at least the cells
        the grid would have.

        """
        if len(beams) == 0:
            return
        bounds = self.config.fixed_bounds
        if bounds is not None:
            # A fixed grid does not grow, but no beam of a real laser reaches farther from
            # it than the longest side a map of max_cells could have.
            reach = self.config.online.max_cells * self.config.grid.resolution
            xy = np.concatenate([beams.origins, beams.endpoints])
            lo = np.array(bounds[:2]) - reach
            hi = np.array(bounds[2:]) + reach
            if not ((xy >= lo).all() and (xy <= hi).all()):
                far = xy[np.argmax(np.max(np.maximum(lo - xy, xy - hi), axis=1))]
                msg = f'the scan reaches ({far[0]:.3g}, {far[1]:.3g}) m, more than ' \
                      f'{reach:.3g} m (max_cells x resolution) outside the bounds ' \
                      f'{tuple(bounds)!r}'
                raise SessionError(msg)
            return
        margin = self.config.online.grow_margin
        xy = np.concatenate([beams.origins, beams.endpoints])
        lo, hi = xy.min(axis=0) - margin, xy.max(axis=0) + margin
        if self._extent is not None:
            lo, hi = np.minimum(lo, self._extent[0]), np.maximum(hi, self._extent[1])
        with np.errstate(over='ignore', invalid='ignore'):
            cells = float(np.prod(np.ceil((hi - lo) / self.config.grid.resolution) + 1.0))
        if not cells <= self.config.online.max_cells:
            msg = f'the scan reaches ({xy.min(axis=0)[0]:.3g}, {xy.min(axis=0)[1]:.3g}) to ' \
                  f'({xy.max(axis=0)[0]:.3g}, {xy.max(axis=0)[1]:.3g}) m: the grid would ' \
                  f'grow to about {cells:.3g} cells, more than max_cells ' \
                  f'{self.config.online.max_cells!r}'
            raise SessionError(msg)
        self._extent = (lo, hi)

    def reset(self) -> None:
        """Forget every observation, buffered or integrated, at the next step."""
        with self._lock:
            self._extent = None
            self._pending.clear()
            self._pending_stamp = 0
            self._reset_requested = True
            self._snapshot = None
            self._admission = Admission(self._admission.config)

    @property
    def pending_beams(self) -> int:
        """Return the number of beams buffered and not yet integrated."""
        with self._lock:
            return sum(len(b) for b in self._pending)

    @property
    def pending_due_at(self) -> float | None:
        """
        Return when [``time.monotonic()`` s] the buffered scans are due to join, or None.

        None when nothing is buffered; with ``integration_delay`` 0, the time they came.
        """
        with self._lock:
            if not self._pending:
                return None
            return self._pending_since + self.config.online.integration_delay

    @property
    def admission_counts(self) -> tuple[int, int, int]:
        """Return the beams ``(offered, admitted, rejected)`` since the start or last reset."""
        with self._lock:
            a = self._admission
            return a.offered, a.admitted, a.rejected

    @property
    def failure_counts(self) -> tuple[int, int]:
        """
        Return ``(failed scans, rebuilds)`` since the start or the last reset.

        A scan whose integration raises is dropped alone (the rest of its batch is
        integrated); when the failure had reached the model, or an iteration failed part-way,
        the model is built again from every beam integrated, so nothing mapped is lost.

        """
        return self._n_failed_scans, self._n_rebuilds

    @property
    def snapshot(self) -> Snapshot | None:
        """Return the latest snapshot, None before the first step or after a reset."""
        return self._snapshot

    @property
    def idle(self) -> bool:
        """Return True when a step would do nothing (converged or empty, nothing buffered)."""
        with self._lock:
            if self._reset_requested or self._pending:
                return False
        return self._converged or self._n_obs == 0

    # -- the worker -----------------------------------------------------------------------

    # -- the whole state (imgp_mapping.online.state) ---------------------------------------

    #: attributes that are not state: the locks and the buffer's wall-clock start
    _NOT_STATE = frozenset({'_lock', '_step_lock', '_pending_since', 'draining'})

    def dump_state(self, timeout: float | None = None) -> bytes:
        """
        Return everything the session knows as a pickle, taken between two steps.

        Waits for the step in progress, at most ``timeout`` [s] (None: as long as it takes;
        then ``TimeoutError``); buffering goes on meanwhile. See
        :func:`imgp_mapping.online.state.write_state`.
        """
        if not self._step_lock.acquire(timeout=-1 if timeout is None else timeout):
            msg = f'a step is in progress (waited {timeout} s)'
            raise TimeoutError(msg)
        try:
            with self._lock:
                state = {k: v for k, v in vars(self).items() if k not in self._NOT_STATE}
                return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        finally:
            self._step_lock.release()

    @classmethod
    def from_state(cls, state: dict[str, object], config: SessionConfig) -> MappingSession:
        """Return a session continuing ``state`` (unpickled :meth:`dump_state`)."""
        session = cls.__new__(cls)
        session.notes = {}  # a state saved before notes existed
        session._mixing_owed = False  # nor split_step
        session._mixing_phase = ''  # nor split_sweep
        session.last_timings = {}
        vars(session).update(state)
        session.config = config
        session._lock = threading.Lock()
        session._step_lock = threading.Lock()
        session._pending_since = time.monotonic()
        session.draining = False
        return session

    def step(self, *, should_stop: Callable[[], bool] | None = None) -> Snapshot | None:
        """
        Integrate buffered scans, iterate once and predict the grid (one thread at a time).

        Parameters
        ----------
        should_stop
            polled between the phases (integrate, iterate, predict); when it returns True the
            step ends early without a map (a node shutting down need not wait for all three).

        Returns
        -------
        Snapshot or None
            the new map, or None when there was nothing to do (no data yet, or converged
            with nothing buffered) or the step was stopped.

        """
        with self._step_lock:
            return self._step(should_stop)

    def _step(self, should_stop: Callable[[], bool] | None) -> Snapshot | None:
        stop = should_stop if should_stop is not None else (lambda: False)
        if self._broken and not self._reset_requested:
            # the last step failed part-way: build the mixture again before new data joins
            self._rebuild()
        self.last_timings = {}
        # split_step: after a step that only integrated, this one sweeps whatever waits
        mixing_turn = self._mixing_owed and self._local is not None
        self._mixing_owed = False
        with self._lock:
            due = (not mixing_turn and time.monotonic() - self._pending_since
                   >= self.config.online.integration_delay)
            batch: list[Beams] = []
            stamp = 0
            if due:
                batch, self._pending = self._pending, []
                stamp, self._pending_stamp = self._pending_stamp, 0
            reset, self._reset_requested = self._reset_requested, False
        if reset:
            self._clear()
        timings: dict[str, float] = {}
        split = (self.config.online.split_step and bool(batch) and self._local is not None
                 and not reset)
        # split_sweep: the mixing turn sweeps, and trains and predicts a step later
        half = ''
        if (self.config.online.split_step and self.config.online.split_sweep and not split
                and self._local is not None and not reset):
            if mixing_turn and self._mixing_phase == 'sweep':
                half = 'sweep'
            elif self._mixing_phase == 'train':
                half = 'train'
        swept = None if split or half else self._sweep_first(batch, stop)
        tic = time.perf_counter()
        n_obs = self._n_obs
        if batch:
            self._integrate(batch, stamp)
        timings['integrate'] = time.perf_counter() - tic
        # a split step that added observations predicts what they restarted, and no more
        split = split and self._n_obs > n_obs and self._local is not None
        backend, grid = self._backend, self._grid
        last = self._snapshot
        if batch and self._converged and last is not None and not reset:
            # nothing admitted: the converged map holds these scans already
            return self._restamp(last)
        if (self._n_obs == 0 or backend is None or grid is None or (self._converged and not batch)
                or stop()):
            return None
        if split:  # a step that only integrates is not an iteration of Alg. 1
            self._mixing_owed = True
            if self.config.online.split_sweep and self._mixing_phase != 'train':
                self._mixing_phase = 'sweep'
        elif half != 'sweep':  # nor is the sweep alone: the next step may integrate first
            self._mixing_phase = ''
            self._iteration += 1
            self._since_data += 1
        try:
            if half == 'sweep':
                self._sweep_half(grid, timings)
                return None
            if self._local is not None:
                local = self._local_step(grid, stop, swept, fresh_only=split,
                                         train_only=half == 'train')
                if local is None:
                    return None
                prob, var, change, step_timings, n_swept, n_predicted = local
                timings.update(step_timings)
            else:
                done = iterate_once(backend, grid, median=self._median_map(grid),
                                    iteration=self._iteration, mask=self._prediction_mask(),
                                    should_stop=stop)
                if done is None:
                    return None
                record, prob, var = done
                timings.update(record.timings)
                n_swept = int(record.stats.get('updated', 0))
                mask = self._prediction_mask()
                n_predicted = grid.size if mask is None else int(mask.sum())
                change = (math.inf if self._last_prob is None
                          or self._last_prob.shape != prob.shape
                          else float(np.mean(np.abs(prob - self._last_prob))))
                self._last_prob = prob
        except Exception:  # noqa: B902 -- rebuild the mixture at the next step
            self._broken = True
            raise
        pending = self.pending_beams
        offered, admitted, rejected = self.admission_counts
        if self._tiles is not None:  # Alg. 1, line 11 per tile, as the global rule caps it
            # With a limit on the tiles predicted, a tile may wait several steps for its
            # next map: the cap is then the tiles' own (max_iterations maps each), or the
            # global one would freeze the waiting tiles in their burn-in.
            capped = (self.config.online.predict_tiles == 0
                      and self._since_data >= self.config.convergence.max_iterations)
            self._converged = pending == 0 and (self._tiles.settled or capped)
            if self._converged:
                self._tiles.settle_all()  # the maps shown stay until new data reopens them
        elif backend.deterministic:
            self._converged = pending == 0
        else:
            kept = 0 if self._median is None else self._median.samples
            rule = self.config.convergence
            settled = (kept >= min(rule.min_samples, self.config.online.median_window)
                       and change <= rule.tolerance)
            self._converged = pending == 0 and (settled or
                                                self._since_data >= rule.max_iterations)
        stats = StepStats(iteration=self._iteration, since_data=self._since_data,
                          n_scans=self._n_scans, n_beams=self._n_beams,
                          n_observations=self._n_obs, n_experts=int(backend.n_experts),
                          pending_beams=pending, change=change, converged=self._converged,
                          timings=timings, n_offered=offered, n_admitted=admitted,
                          n_rejected=rejected, n_swept=n_swept, n_predicted=n_predicted,
                          n_failed_scans=self._n_failed_scans, n_rebuilds=self._n_rebuilds)
        snap = Snapshot(grid=grid, prob=prob, var=var, stamp_ns=self._stamp_ns,
                        stats=stats)
        with self._lock:
            if not self._reset_requested:
                self._snapshot = snap
        return snap

    def _sweep_first(self, batch: list[Beams], stop: Callable[[], bool]
                     ) -> tuple[LocalSteps, LocalStep] | None:
        """
        With ``integrate_last``, sweep and train before ``batch`` joins (a local step's half).

        Nothing when the option is off, the session has no mixture or is converged, or the
        step is stopped. A failure puts ``batch`` back in front of the buffer (it is not
        lost) and leaves the mixture to be rebuilt at the next step.

        """
        local = self._local
        if (not self.config.online.integrate_last or local is None or self._converged
                or self._n_obs == 0 or stop()):
            return None
        try:
            return local, local.sweep()
        except Exception:  # noqa: B902 -- rebuild the mixture at the next step
            self._requeue(batch)
            self._broken = True
            raise

    def _sweep_half(self, grid: GridSpec, timings: dict[str, float]) -> None:
        """
        Sweep, as the first half of a split mixing turn (``split_sweep``).

        The tiles near the units that moved are reopened for the training half's prediction;
        no map is made, so nothing is published, and the stages go to :attr:`last_timings`.

        """
        local, tiles = self._local, self._tiles
        assert local is not None and tiles is not None
        fresh = local.take_fresh()
        done = local.sweep('sweep').joined(fresh)
        self._mark(done, local, tiles, grid)
        self._mixing_phase = 'train'
        if done.stats is not None:
            timings.update({k: float(v) for k, v in done.stats.timings.items()})
        self.last_timings = timings

    def _mark(self, done: LocalStep, local: LocalSteps, tiles: TiledMaps,
              grid: GridSpec) -> None:
        """Restart the tiles near ``done``'s new data, reopen those near its region."""
        # New data restart the tiles within restart_radius (an expert's prediction moves as
        # far as its length-scale reaches); the region, which holds the new data's points,
        # reopens the rest of the gate's reach, whose weights they moved by a little.
        radius = min(self.config.online.restart_radius or local.reach, local.reach)
        if self.config.online.restart_cells:
            # The new segments sampled a cell apart: a cell within the radius of them is
            # within radius + half a cell of a sample.
            within = radius + 0.5 * grid.resolution
            keep = self.config.online.keep_free_below
            if keep > 0.0:  # the hits' cells at once, the free segments' where not free
                hit = np.all(done.fresh_start == done.fresh_end, axis=1)
                tiles.mark(done.fresh_start[hit], radius, restart=True, cells=within)
                free, _ = segment_points(done.fresh_start[~hit], done.fresh_end[~hit],
                                         grid.resolution)
                tiles.mark(free, radius, restart=True, cells=within, keep_below=keep)
            else:
                fine, _ = segment_points(done.fresh_start, done.fresh_end, grid.resolution)
                tiles.mark(fine, radius, restart=True, cells=within)
        else:
            tiles.mark(done.fresh, radius, restart=True)
        tiles.mark(done.region, local.reach, restart=False)

    def _local_step(self, grid: GridSpec, stop: Callable[[], bool],
                    swept: tuple[LocalSteps, LocalStep] | None, *, fresh_only: bool = False,
                    train_only: bool = False
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64], float,
                               dict[str, float], int, int] | None:
        """
        Run one local step (``step='local'``) and predict the tiles it made due.

        The units and experts near what changed (:mod:`imgp_mapping.models.imgp.local`), the
        tiles near them (:mod:`imgp_mapping.online.tiles`). With ``integrate_last`` the
        sweep ran before the batch joined (``swept``, by :meth:`_sweep_first`), and this
        step only takes the units added; a mixture rebuilt since drops what it swept.
        ``fresh_only`` (``split_step``): take the units added, sweep nothing, and predict
        only the tiles they restarted (:meth:`TiledMaps.restarted`). ``train_only``
        (``split_sweep``): the second half of a mixing turn whose sweep ran a step before.

        """
        local, tiles = self._local, self._tiles
        assert local is not None and tiles is not None
        if fresh_only:
            done = local.take_fresh()
        elif train_only:
            fresh = local.take_fresh()
            done = local.sweep('train').joined(fresh)
        elif not self.config.online.integrate_last:
            done = local.step()
        else:
            fresh = local.take_fresh()
            done = fresh if swept is None or swept[0] is not local else swept[1].joined(fresh)
        self._mark(done, local, tiles, grid)
        if not fresh_only:
            tiles.refresh(self.config.online.refresh_tiles)
        timings = ({} if done.stats is None
                   else {k: float(v) for k, v in done.stats.timings.items()})
        if stop():
            return None
        t0 = time.perf_counter()
        keys = (tiles.restarted() if fresh_only else
                tiles.due(0 if self.draining else self.config.online.predict_tiles))
        mask = self._prediction_mask()
        parts: list[NDArray[np.float64]] = []
        names: list[NDArray[np.int64]] = []
        picks: list[NDArray[np.bool_]] = []
        gx = int(round(grid.origin_x / grid.resolution))
        gy = int(round(grid.origin_y / grid.resolution))
        t = tiles.tile
        shown: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None] = []
        for key in keys:
            pick = np.ones(t * t, dtype=bool)
            if mask is not None:
                rows = key[1] * t - gy + np.arange(t)
                cols = key[0] * t - gx + np.arange(t)
                rr, cc = np.meshgrid(rows, cols, indexing='ij')
                inside = (rr >= 0) & (rr < grid.height) & (cc >= 0) & (cc < grid.width)
                pick = np.zeros((t, t), dtype=bool)
                pick[inside] = mask[rr[inside], cc[inside]]
                pick = pick.ravel()
            partial = tiles.cells(key)
            if partial is None:
                shown.append(None)
            else:  # a restarted tile: the cells new data reached, the rest as it shows them
                near, prob_shown, var_shown = partial
                pick = pick & near
                shown.append((prob_shown.ravel().copy(), var_shown.ravel().copy()))
            parts.append(tiles.centres(key)[pick])
            names.append(tiles.cell_keys(key)[pick])
            picks.append(pick)
        n_predicted = 0
        if parts:
            points = np.concatenate(parts)
            n_predicted = int(points.shape[0])
            # The cells' world names let the experts keep their cross-covariances: a tile
            # is predicted step after step while it restarts, and each time only the
            # observations that joined its experts cost kernel evaluations.
            prob_all, var_all = (local.model.predict(points, keys=np.concatenate(names))
                                 if points.shape[0] else (np.zeros(0), np.zeros(0)))
            start = 0
            for key, pick, before in zip(keys, picks, shown):
                n = int(pick.sum())
                if before is None:
                    prob_t = np.full(t * t, 0.5)
                    var_t = np.full(t * t, UNOBSERVED_VARIANCE)
                else:
                    prob_t, var_t = before
                prob_t[pick] = prob_all[start:start + n]
                var_t[pick] = var_all[start:start + n]
                start += n
                tiles.update(key, prob_t.reshape(t, t), var_t.reshape(t, t))
        prob, var, change = tiles.compose(grid)
        timings['prediction'] = time.perf_counter() - t0
        n_swept = 0 if done.stats is None else int(done.stats.updated)
        return prob, var, change, timings, n_swept, n_predicted

    def _restamp(self, last: Snapshot) -> Snapshot:
        """Return the last map with the counts and stamp of scans that added no beam."""
        offered, admitted, rejected = self.admission_counts
        stats = dataclasses.replace(last.stats, n_scans=self._n_scans,
                                    pending_beams=self.pending_beams, n_offered=offered,
                                    n_admitted=admitted, n_rejected=rejected)
        snap = dataclasses.replace(last, stamp_ns=self._stamp_ns, stats=stats)
        with self._lock:
            if not self._reset_requested:
                self._snapshot = snap
        return snap

    def _integrate(self, batch: list[Beams], stamp: int) -> None:
        """
        Integrate a batch of scans; a scan that fails is dropped, never the rest with it.

        The batch joins as one (what the batch algorithm sees). When that raises, the model
        is rebuilt from the scans integrated before (if the failure had reached it) and the
        batch's scans join one by one: each that fails is dropped and counted
        (:attr:`failure_counts`), the others are integrated.

        """
        self._stamp_ns = max(self._stamp_ns, stamp)
        try:
            self._commit(concat_beams(batch))
        except Exception:  # noqa: B902 -- any failure: isolate the scans that cause it
            self._isolate(batch)
        else:
            self._n_scans += len(batch)

    def _isolate(self, batch: list[Beams]) -> None:
        """Integrate ``batch`` scan by scan after a failure, dropping those that fail."""
        for i, beams in enumerate(batch):
            try:
                if self._touched:
                    self._rebuild()
            except Exception:  # noqa: B902 -- keep what is left for the next step
                self._requeue(batch[i:])
                raise
            try:
                self._commit(beams)
            except Exception:  # noqa: B902 -- this scan is the one that fails
                self._n_failed_scans += 1
            else:
                self._n_scans += 1
        if self._touched:
            self._rebuild()

    def _requeue(self, batch: list[Beams]) -> None:
        """Put scans back in front of the buffer (a step that could not take them)."""
        with self._lock:
            if not self._pending:
                self._pending_since = time.monotonic()
            self._pending = list(batch) + self._pending

    def _commit(self, beams: Beams) -> None:
        """
        Integrate beams (all or nothing, as far as the session's own state goes).

        Everything that can be checked is done before the model is changed; ``_touched``
        tells whether a failure reached the model (whose state is then not to be trusted).

        """
        if len(beams) == 0:
            # scans whose every beam was refused: counted, nothing to learn from
            return
        obs = self._observations(beams)
        grid = self._grown(beams) if self.config.fixed_bounds is None else self._grid
        backend = self._backend
        if backend is None:
            backend = make_backend(self.config, self._rng)
        self._touched = True
        backend.add(beams, obs)
        self._touched = False
        if self._backend is None:
            self._backend = backend
            self._start_local(backend)
        self._grid = grid
        if math.isfinite(self.config.grid.predict_margin) and self.config.backend == 'imgp':
            self._mark_seen(beams)
        self._history.append(beams)
        self._n_beams += len(beams)
        self._n_obs += len(obs)
        self._since_data = 0
        self._converged = False
        self._median = None

    def _observations(self, beams: Beams) -> Observations:
        """Return the training observations of ``beams`` (the ``observations`` options)."""
        seen = self.config.observations
        return beams_to_observations(beams, stop_short=seen.stop_short,
                                     segment_form=seen.segment_form,
                                     max_segment_length=unlimited_as_none(
                                         seen.max_segment_length),
                                     end_piece_length=seen.end_piece_length)

    def _rebuild(self) -> None:
        """
        Build the model again from every beam integrated (after a failure left it unsure).

        Nothing mapped is lost: the data join a new mixture as one first batch (Alg. 1,
        lines 3-4), and the steps go on from there; the last map stays published until then.

        """
        self._touched = False
        self._broken = True  # until the rebuild is done
        self._n_rebuilds += 1
        self._backend, self._local, self._tiles = None, None, None
        self._median, self._last_prob = None, None
        self._since_data, self._converged = 0, False
        if not self._history:
            self._broken = False
            return
        beams = concat_beams(self._history)
        obs = self._observations(beams)
        backend = make_backend(self.config, self._rng)
        backend.add(beams, obs)
        self._backend = backend
        self._start_local(backend)
        self._n_obs = len(obs)
        self._broken = False

    def _start_local(self, backend: MapModel) -> None:
        """Set up the local steps of an 'imgp' backend (``step='local'``)."""
        if self.config.backend != 'imgp' or self.config.online.step != 'local':
            return
        # Imported here: an 'ogm' session never loads the mixture.
        from imgp_mapping.models.imgp.local import LocalSteps
        from imgp_mapping.models.imgp.mixture import IMGPModel

        assert isinstance(backend, IMGPModel)
        online, rule = self.config.online, self.config.convergence
        self._local = LocalSteps(backend.model, background=online.background_units,
                                 settle=online.new_sweeps or rule.burn_in + rule.min_samples,
                                 limit=online.settle_units, nearby=online.nearby_sweeps,
                                 train_limit=online.train_experts,
                                 plsc_limit=online.plsc_experts)
        self._mixing_phase = ''
        self._tiles = TiledMaps(self.config.grid.resolution, online.tile_size,
                                burn_in=rule.burn_in, tolerance=rule.tolerance,
                                min_samples=rule.min_samples, window=online.median_window,
                                max_iterations=rule.max_iterations)

    def _grown(self, beams: Beams) -> GridSpec | None:
        """Return the grid grown to hold ``beams`` (the session's is left as it is)."""
        if len(beams) == 0:
            return self._grid
        xy = np.concatenate([beams.origins, beams.endpoints])
        m = self.config.online.grow_margin
        lo, hi = xy.min(axis=0) - m, xy.max(axis=0) + m
        if self._grid is None:
            grid = GridSpec.covering(lo[0], lo[1], hi[0], hi[1], self.config.grid.resolution)
        else:
            grid = self._grid.grown_to(lo[0], lo[1], hi[0], hi[1])
        if grid.size > self.config.online.max_cells:
            msg = f'the grid would grow to {grid.width} x {grid.height} cells, more than ' \
                  f'max_cells {self.config.online.max_cells!r}'
            raise SessionError(msg)
        return grid

    def _mark_seen(self, beams: Beams) -> None:
        """Add the cells the new beams touch to the observed mask (re-placed if the grid grew)."""
        grid = self._grid
        if grid is None:
            return
        old, old_grid = self._seen, self._seen_grid
        if old is not None and old_grid is not None and old_grid != grid:
            seen = np.zeros(grid.shape, dtype=bool)
            r0 = int(round((old_grid.origin_y - grid.origin_y) / grid.resolution))
            c0 = int(round((old_grid.origin_x - grid.origin_x) / grid.resolution))
            seen[r0:r0 + old.shape[0], c0:c0 + old.shape[1]] = old
            self._seen = seen
        elif old is None:
            self._seen = np.zeros(grid.shape, dtype=bool)
        self._seen_grid = grid
        if len(beams) and self._seen is not None:
            self._seen |= observed_cells(grid, beams)
        self._mask = None

    def _prediction_mask(self) -> NDArray[np.bool_] | None:
        """``(H, W)`` cells within ``predict_margin`` of an observed one, or None for all."""
        margin = self.config.grid.predict_margin
        if not math.isfinite(margin) or self._seen is None:
            return None
        if self._mask is None:
            self._mask = near_observed(self._seen, self.config.grid.resolution, margin)
        return self._mask

    def _median_map(self, grid: GridSpec) -> MedianMap:
        """
        Return the median of the maps since the newest data (Alg. 1, line 10).

        After ``burn_in`` maps, over at most the latest ``median_window``; in float64, so the
        published map is the median of the maps as predicted.

        """
        if self._median is None:
            self._median = MedianMap(grid.shape, burn_in=self.config.convergence.burn_in,
                                     tolerance=self.config.convergence.tolerance,
                                     min_samples=self.config.convergence.min_samples,
                                     window=self.config.online.median_window, dtype=np.float64)
        return self._median
