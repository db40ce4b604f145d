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
The offline command line, ``python3 -m imgp_mapping <command>``.

Each command lives in its own module exposing ``main(argv) -> int``; the module is imported
only when its command runs, so ``--help`` works without ROS and the offline commands never
load ``rclpy``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

__all__ = ['COMMANDS', 'main']

#: command -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    'reproduce': ('imgp_mapping.experiments.reproduce',
                  "run the paper's experiments offline and write a report with figures"),
    'map-log': ('imgp_mapping.experiments.maplog',
                'map a CARMEN laser log offline (plain or gzip)'),
    'map-bag': ('imgp_mapping.experiments.mapbag',
                'map a rosbag2 bag (sqlite3 or MCAP) offline: scans, tf or a pose topic'),
    'log-to-bag': ('imgp_mapping.experiments.logtobag',
                   'write a CARMEN log as a rosbag2 bag (scan, tf, tf_static)'),
    'stream': ('imgp_mapping.experiments.stream',
               'stream a log into the online session on the wall clock: lag, step, memory'),
    'bench': ('imgp_mapping.experiments.bench',
              'benchmarks: methods side by side and a scaling series'),
    'params': ('imgp_mapping.ros.params',
               'print the declared options: docs/parameters.md, the default params files'),
    'demo': ('imgp_mapping.ros.demo',
             'start simulator and mapper nodes, wait for the map, save and score it'),
    'mapper': ('imgp_mapping.ros.mapper', 'the mapper ROS 2 node (ROS arguments pass through)'),
    'simulator': ('imgp_mapping.ros.simulator',
                  'the scan-simulator ROS 2 node (ROS arguments pass through)'),
}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='python3 -m imgp_mapping',
        description='Occupancy maps with an infinite mixture of Gaussian-process experts.',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='commands:\n' + '\n'.join(f'  {name:<10} {text}'
                                         for name, (_, text) in COMMANDS.items())
        + "\n\nRun 'python3 -m imgp_mapping <command> --help' for a command's options.")
    parser.add_argument('command', choices=sorted(COMMANDS), metavar='command',
                        help='one of: ' + ', '.join(COMMANDS))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Dispatch to a command's ``main``; return its exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    parser = _parser()
    if not args or args[0] in ('-h', '--help'):
        parser.print_help()
        return 0 if args else 2
    ns = parser.parse_args(args[:1])
    module = importlib.import_module(COMMANDS[ns.command][0])
    return int(module.main(args[1:]) or 0)
