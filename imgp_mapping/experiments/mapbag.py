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
Map a rosbag2 bag offline: ``python3 -m imgp_mapping map-bag BAG --out DIR``.

The bag (a folder with ``metadata.yaml``, sqlite3 or MCAP storage, or a single ``.mcap``
file) is read by :func:`imgp_mapping.files.logs.rosbag.read_bag`: the ``LaserScan`` topics
(every one unless ``--scan-topic`` names them), each scan's laser pose in ``--map-frame``
from the bag's ``/tf`` and ``/tf_static`` or from ``--pose-topic``; scans without a pose are
dropped and counted by reason (``report.json``: ``bag.dropped``). Then it is mapped exactly
as ``map-log`` maps a log, with the same options, outputs and report (method, admission or
thinning, held-out evaluation, ``--engine session`` with ``--save-state`` / ``--resume``).
A missing topic or frame exits with code 2 and lists the bag's topics and frames.

"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from imgp_mapping.experiments import maplog
from imgp_mapping.files.logs.registry import detect_format
from imgp_mapping.files.logs.rosbag import BagError

__all__ = ['main', 'parse_offset']


def parse_offset(text: str) -> tuple[float, float, float]:
    """Parse ``--laser-offset x,y,yaw`` [m, m, rad]."""
    try:
        values = tuple(float(v) for v in text.split(','))
    except ValueError:
        values = ()
    if len(values) != 3:
        msg = f'want x,y,yaw (three numbers), got {text!r}'
        raise argparse.ArgumentTypeError(msg)
    return values[0], values[1], values[2]


def _parser() -> argparse.ArgumentParser:
    p = maplog._parser('map-bag', __doc__.split('\n\n')[1] if __doc__ else None,
                       'a rosbag2 bag: its folder (metadata.yaml) or a single .mcap file')
    bag = p.add_argument_group('the bag: scans, frames and poses')
    bag.add_argument('--scan-topic', action='append', default=[], metavar='TOPIC',
                     help='a LaserScan topic to map (again for several robots; default: '
                          'every LaserScan topic)')
    bag.add_argument('--map-frame', default='map',
                     help='the frame the map is in: the root of the poses (default map)')
    bag.add_argument('--pose-topic', action='append', default=[], metavar='TOPIC',
                     help='poses of the base from this topic (PoseStamped, '
                          'PoseWithCovarianceStamped or Odometry in --map-frame) instead of '
                          'tf; again for several robots, one per --scan-topic in order')
    bag.add_argument('--base-frame', default='base_link',
                     help="the pose topic's frame, for the base-to-laser transform in "
                          "/tf_static (default base_link; an Odometry's child_frame_id wins)")
    bag.add_argument('--laser-offset', type=parse_offset, default=None, metavar='X,Y,YAW',
                     help='the laser in the base frame [m, m, rad], with --pose-topic '
                          '(default: from /tf_static)')
    bag.add_argument('--tf-tolerance', type=float, default=0.1, metavar='S',
                     help='how far a scan may lie before the first or after the last '
                          'transform or pose [s] (default 0.1)')
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``map-bag``; return the exit code."""
    args = _parser().parse_args(argv)
    try:
        kind = detect_format(args.log)
    except (BagError, ValueError) as err:
        kind = str(err)
    if kind != 'rosbag2':
        sys.stderr.write(f'map-bag: {args.log} is not a rosbag2 bag (a folder with '
                         f'metadata.yaml or a .mcap file); map-log reads logs\n')
        return 2
    formats = {'rosbag2': {'scan_topics': tuple(args.scan_topic), 'map_frame': args.map_frame,
                           'pose_topics': tuple(args.pose_topic),
                           'base_frame': args.base_frame,
                           'laser_offset': args.laser_offset, 'tolerance': args.tf_tolerance}}
    return maplog.run(args, 'map-bag', formats)
