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
Option group of log reading (:mod:`imgp_mapping.options`): which scans, read how.

``map-log`` and the simulator read a log with the same :class:`LogOptions`, so the simulator's
stream can equal ``map-log``'s training set.

"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from imgp_mapping.options import option, OptionGroup

__all__ = ['LogOptions']


@dataclass(frozen=True)
class LogOptions(OptionGroup):
    """Which scans of a log are read, with which beam angles and shortest valid reading."""

    scan_stride: int = option(1, 'keep every scan_stride-th training scan', low=1,
                              high=100_000)
    angles: Literal['half_open', 'closed'] = option(
        'half_open', "training beam angles: 'half_open' (-pi/2 + i pi/n) or 'closed' "
        '(-pi/2 + i pi/(n-1))')
    range_min: float = option(0.05, 'shortest valid reading [m]', low=0.0, high=1e3)
