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
Write a CARMEN log as a rosbag2 bag: ``python3 -m imgp_mapping log-to-bag LOG BAG``.

``LaserScan`` on ``/scan`` in frame ``laser``, ``/tf`` with map -> odom -> base_link at each
scan (the log's odometry and its corrected poses) and ``/tf_static`` with base_link -> laser
(``--laser-offset``), in MCAP or sqlite3 storage (``--storage``). ``map-bag`` maps it as
``map-log`` maps the log; other ROS tools (``ros2 bag play``, Foxglove) read it too.

"""

from __future__ import annotations

import argparse
import pathlib
import sys
from typing import Sequence

from imgp_mapping.experiments.mapbag import parse_offset
from imgp_mapping.files.logs.base import LogError
from imgp_mapping.files.logs.registry import open_log
from imgp_mapping.files.logs.rosbag import STORAGES, write_bag

__all__ = ['main']


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog='python3 -m imgp_mapping log-to-bag',
                                description=__doc__.split('\n\n')[1] if __doc__ else None)
    p.add_argument('log', help='CARMEN log file (plain or gzip)')
    p.add_argument('bag', type=pathlib.Path, help='the bag folder to write (must not exist)')
    p.add_argument('--storage', choices=STORAGES, default='mcap',
                   help='rosbag2 storage (default mcap)')
    p.add_argument('--laser-offset', type=parse_offset, default=(0.1, 0.0, 0.0),
                   metavar='X,Y,YAW', help='base_link -> laser in /tf_static [m, m, rad] '
                   '(default 0.1,0,0)')
    p.add_argument('--angles', choices=('half_open', 'closed'), default='half_open',
                   help="the log's beam angles (default half_open, map-log's)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``log-to-bag``; return the exit code."""
    args = _parser().parse_args(argv)
    if args.bag.exists():
        sys.stderr.write(f'log-to-bag: {args.bag} exists; name a new folder\n')
        return 2
    try:
        log = open_log(args.log, log_format='carmen',
                       options={'carmen': {'convention': args.angles}})
        n = write_bag(log.scans, args.bag, storage=args.storage,
                      laser_offset=args.laser_offset)
    except (LogError, OSError) as err:
        sys.stderr.write(f'log-to-bag: {err}\n')
        return 2
    print(f'wrote {args.bag}: {len(log)} scans, {n} messages ({args.storage})')
    return 0
