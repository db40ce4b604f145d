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
Option groups of online mapping (:mod:`imgp_mapping.options`).

:class:`OnlineOptions`: how the online session's grid grows, when buffered scans join the map,
how many maps its median keeps and how often it iterates; :class:`PairingOptions`: how a scan
is paired with the poses around it (:mod:`imgp_mapping.online.pairing`).

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Literal

from imgp_mapping.options import option, OptionGroup

__all__ = ['OnlineOptions', 'PairingOptions', 'UNBOUNDED']

#: ``bounds`` of a grid that grows with the data.
UNBOUNDED = (-math.inf, -math.inf, math.inf, math.inf)


@dataclass(frozen=True)
class OnlineOptions(OptionGroup):
    """
    The online session's grid, batches, median window and pace.

    ``iteration_period`` and ``publish_period`` are read by whatever runs the session's steps
    (the mapper node). ``step='local'``: :mod:`imgp_mapping.models.imgp.local` and
    :mod:`imgp_mapping.online.tiles`.

    """

    bounds: tuple[float, float, float, float] = option(
        UNBOUNDED, '[xmin, ymin, xmax, ymax] covered by the grid [m]; infinite: grow with the '
        'data')
    grow_margin: float = option(1.0, 'free border around the observations when growing [m]',
                                low=0.0, high=100.0)
    max_cells: int = option(4_000_000, 'largest grid allowed [cells]', low=1, high=100_000_000)
    integration_delay: float = option(0.0, 'buffered scans join the map once the oldest has '
                                      'waited this long [s] (0: at the next step)', low=0.0,
                                      high=3600.0)
    median_window: int = option(30, 'most maps in the element-wise median, the latest '
                                '(Alg. 1 line 10)', low=1, high=1000)
    iteration_period: float = option(0.2, 'seconds between the starts of two iterations; new '
                                     'scans do not wait for it (their step starts once they '
                                     'are due)', low=0.0, high=3600.0, dynamic=True)
    publish_period: float = option(0.0, 'least seconds between two publications of map and '
                                   'map_variance (0: after every step that changed the map)',
                                   low=0.0, high=3600.0, dynamic=True)
    step: Literal['local', 'global'] = option(
        'local', "'imgp' steps: 'local' (sweep, train and predict what changed, per-tile "
        "medians) or 'global' (every unit, expert and cell each step)")
    tile_size: int = option(32, "side of a tile of the 'local' step's maps [cells]", low=4,
                            high=4096)
    background_units: int = option(200, "units beyond what changed that a 'local' step "
                                   'sweeps, at random (the whole map keeps mixing)', low=0,
                                   high=10_000_000)
    settle_units: int = option(0, "most units near new data that a 'local' step sweeps, "
                               'those swept least first (0: all of them)', low=0,
                               high=10_000_000)
    new_sweeps: int = option(0, "sweeps a 'local' step owes a new unit (0: burn_in + "
                             'min_samples, as the offline burn-in and median)', low=0,
                             high=1000)
    nearby_sweeps: int = option(0, "sweeps a 'local' step owes a unit within the gate's "
                                'reach of new data that is not new itself (0: as many as a '
                                'new unit)', low=0, high=1000)
    train_experts: int = option(0, "most experts a 'local' step trains, those whose data "
                                'changed longest ago first; the others keep their theta '
                                'until a later step (0: every expert whose data changed)',
                                low=0, high=1_000_000)
    plsc_experts: int = option(0, 'most experts whose moments of the pooled squashing '
                               "(plsc 'pooled') a 'local' step recomputes, those out of date "
                               'longest first; the others keep their last moments in the fit '
                               '(0: every expert whose data or theta changed)', low=0,
                               high=1_000_000)
    restart_radius: float = option(0.0, 'new data restart the tiles within this distance '
                                   '(their median starts again and they are predicted at '
                                   "once) and reopen the rest of the gate's reach (0: restart "
                                   "all of the gate's reach) [m]", low=0.0, high=1000.0)
    restart_cells: bool = option(False, 'a tile new data restart predicts at once only its '
                                 'cells within restart_radius of the new data, and shows its '
                                 'last map elsewhere until it is predicted whole (False: the '
                                 'whole tile at once)')
    keep_free_below: float = option(0.0, 'with restart_cells, a cell that only new free '
                                    'segments reach (no new hit within restart_radius) and '
                                    'that the map shows below this probability keeps it '
                                    "until its tile's turn (0: every cell reached is "
                                    'predicted at once)', low=0.0, high=1.0)
    integrate_last: bool = option(False, "a 'local' step sweeps and trains first, then "
                                  'integrates the scans buffered meanwhile and predicts, so '
                                  'a scan waits for the integration and prediction only '
                                  '(False: integrate, sweep, train, predict)')
    split_step: bool = option(False, "a 'local' step that takes new scans only integrates "
                              'them and predicts the cells they restarted, and the next '
                              'step sweeps, trains and predicts the rest, so a map holds a '
                              'scan without waiting for a sweep (False: one step does all)')
    split_sweep: bool = option(False, 'with split_step, the step after one that integrated '
                               'only sweeps, and the next trains and predicts, unless new '
                               'scans wait: then a step that integrates them comes between, '
                               'so a scan waits for half the mixing work (False: one step '
                               'sweeps, trains and predicts)')
    predict_tiles: int = option(0, "most tiles a 'local' step predicts: every tile new data "
                                'restarted, then those waiting longest (0: every tile not '
                                'settled)', low=0, high=10_000_000)
    join: Literal['conditional', 'gate'] = option(
        'conditional', "how a later batch's units join the mixture: 'conditional' (drawn "
        "from Eq. 17 against the mixture as it stands) or 'gate' (drawn from the gate of "
        'Eq. 16 alone, cheaper; the sweeps then apply Eq. 17)')
    refresh_tiles: int = option(2, "settled tiles a 'local' step predicts again, the oldest "
                                "first (the experts' theta drifts everywhere)", low=0,
                                high=1_000_000)


@dataclass(frozen=True)
class PairingOptions(OptionGroup):
    """How long a scan may wait for, and how far it may be from, the poses it is paired with."""

    pose_tolerance: float = option(0.05, 'largest gap between a scan and the poses it is '
                                   'interpolated from [s]', low=0.0, high=60.0, dynamic=True)
    pose_wait: float = option(2.0, 'how long a scan waits for its pose before it is dropped '
                              '[s]', low=0.0, high=600.0, dynamic=True)
    time_jump: float = option(1.0, "a robot's pose or scan stamped this much before its "
                              'newest one clears its poses and waiting scans, as tf does '
                              '(a bag in a loop, a restarted simulator) [s]; 0: never',
                              low=0.0, high=1e9, dynamic=True)
    max_stamp_skew: float = option(86400.0, 'scans and poses stamped further than this from '
                                   "the node's clock, before or after, are dropped [s]; "
                                   '0: never', low=0.0, high=1e12, dynamic=True)
