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
Option groups of the grid and of the observations (:mod:`imgp_mapping.options`).

:class:`GridOptions`: the cells a map is predicted on. :class:`ObservationOptions`: how a
scan's beams become the training observations of Alg. 1, lines 1-2
(:func:`~imgp_mapping.geometry.observations.scan_to_beams`,
:func:`~imgp_mapping.geometry.observations.beams_to_observations`).

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Literal

from imgp_mapping.options import option, OptionGroup

__all__ = ['GridOptions', 'ObservationOptions']


@dataclass(frozen=True)
class GridOptions(OptionGroup):
    """The map's grid: its cell edge and which cells are predicted."""

    resolution: float = option(0.2, 'grid cell edge [m]', low=0.005, high=10.0)
    predict_margin: float = option(math.inf, "'imgp' predicts only cells within this distance "
                                   'of a cell a beam touched [m], the others unknown (as '
                                   'map-log); inf: every cell', low=0.0, high=math.inf)


@dataclass(frozen=True)
class ObservationOptions(OptionGroup):
    """
    From beams to observations: which beams, where a free segment ends, how it is labelled.

    ``beam_stride`` and ``no_return_range`` are dynamic: a node may change them between two
    scans.

    """

    beam_stride: int = option(1, 'keep every beam_stride-th beam of a scan', low=1,
                              high=10_000, dynamic=True)
    no_return_range: float = option(math.inf, 'free length of a no-return (+inf) reading [m]; '
                                    "0: drop such beams; inf: to the scan's range_max (a "
                                    "log's cap)", low=0.0, high=math.inf, dynamic=True)
    stop_short: float = option(0.1, 'free segment of a returned beam stops this far before the '
                               'hit [m]', low=0.0, high=10.0)
    segment_form: Literal['integral', 'mean'] = option(
        'integral', "free segments: 'integral' (label -length, Eq. 7) or 'mean'")
    max_segment_length: float = option(math.inf, 'split free segments into pieces no longer '
                                       'than this [m] (an extension); inf: one segment per '
                                       "beam, the paper's model", low=1e-3, high=math.inf)
    end_piece_length: float = option(0.0, "a returned beam's free segment ends in a piece of "
                                     'this length [m], its own observation, so that free '
                                     'space is pinned just before the wall; 0: no end piece, '
                                     "the paper's model", low=0.0, high=100.0)
