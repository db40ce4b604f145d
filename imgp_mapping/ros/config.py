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
The nodes' configurations, free of ROS: their parameters are these declared options.

:mod:`imgp_mapping.ros.parameters` turns the declarations into ROS parameters; here they can
be listed (``python3 -m imgp_mapping params``) and checked against ``config/*.yaml`` without
``rclpy``.

"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
import os
import pathlib
from typing import Any, Mapping

from imgp_mapping.files.logs.options import LogOptions
from imgp_mapping.online.options import PairingOptions
from imgp_mapping.online.session import SessionConfig
from imgp_mapping.options import build, Configurable, declarations, group, Option, option, validate

__all__ = ['MAPPER_PARAMETERS', 'MapperConfig', 'SIMULATOR_PARAMETERS', 'SimulatorConfig']


@dataclass(frozen=True)
class MapperConfig(Configurable):
    """
    The mapper's validated configuration (built from the ROS parameters).

    It composes the online session's configuration (:class:`SessionConfig`, itself composed
    of option groups) and the scan/pose pairing group, flat, and declares the node's own
    options (topics, publication); the node's parameters are all of them under their flat
    names (:data:`MAPPER_PARAMETERS`).

    """

    session: SessionConfig = group(SessionConfig)
    robots: tuple[str, ...] = option(('robot1', 'robot2'), 'robot namespaces; each has '
                                     '<ns>/scan and <ns>/pose')
    scan_topic: str = option('scan', 'scan topic name relative to each robot namespace')
    pose_topic: str = option('pose', 'pose topic name relative to each robot namespace')
    pose_types: tuple[str, ...] = option(
        ('PoseStamped',), 'message type of the pose topic, one for every robot or one per '
        "robot: 'PoseStamped' (the laser's pose), 'PoseWithCovarianceStamped' or 'Odometry' "
        "(the base's, as AMCL, slam_toolbox or odometry publish it; composed with "
        'laser_offset); each in map_frame')
    use_tf: bool = option(False, "look each scan's laser pose up in tf (map_frame to the scan's "
                          'frame_id at its stamp) instead of a pose topic; needs tf2_ros, '
                          'which comes with a full ROS 2 install')
    laser_offset: tuple[float, float, float] = option(
        (0.0, 0.0, 0.0), 'the laser in the base frame [x m, y m, yaw rad], for the base pose '
        'types (the static base-to-laser transform)')
    map_frame: str = option('map', 'frame_id of the published grids', dynamic=True)
    seed: int = option(0, 'seed of the Gibbs sampler', low=0, high=2**31 - 1)
    pairing: PairingOptions = group(PairingOptions)
    max_beams: int = option(20_000, 'scans with more beams are dropped as malformed', low=1,
                            high=10_000_000, dynamic=True)
    unknown_variance: float = option(0.9, 'cells whose variance is at least this are published '
                                     'as -1', low=0.0, high=1e6, dynamic=True)
    variance_scale: float = option(1.0, 'variance shown as 100 in map_variance and white in '
                                   'the variance PGM', low=1e-9, high=1e6, dynamic=True)
    output_dir: str = option('', 'folder every file the node writes goes under, fixed at '
                             'start-up (empty: the working directory)')
    map_save_path: str = option('map', 'path stem of ~/save_map (.yaml, .pgm, _variance.pgm, '
                                '.npz), relative to output_dir', dynamic=True)
    state_file: str = option('mapper_state.imgp', 'whole-state file of ~/save_state, the '
                             'checkpoints, the save at shutdown and resume, relative to '
                             'output_dir', dynamic=True)
    resume: bool = option(False, 'start from state_file when it exists (empty, saying so, '
                          'when it does not)')
    foxglove_port: int = option(0, 'serve a Foxglove WebSocket live view (maps, poses, scans, '
                                'status) on this port; 0: off (needs foxglove-sdk)', low=0,
                                high=65535)
    foxglove_host: str = option('127.0.0.1', 'address the Foxglove view listens on (0.0.0.0: '
                                'every interface)')
    record_bag: str = option('', 'write every map and map_variance published to this rosbag2 '
                             'bag folder (MCAP), relative to output_dir; it must not exist '
                             '(empty: off)')
    checkpoint_period: float = option(0.0, 'write state_file every this many seconds while '
                                      'the map changes [s]; 0: never', low=0.0, high=1e6,
                                      dynamic=True)

    def __post_init__(self) -> None:
        validate(self)
        robots = self.robots
        if not robots or any(not r or r.startswith('/') for r in robots) \
                or len(set(robots)) != len(robots):
            msg = f'robots must be distinct non-empty relative namespaces, got {robots!r}'
            raise ValueError(msg)
        kinds = ('PoseStamped', 'PoseWithCovarianceStamped', 'Odometry')
        if len(self.pose_types) not in (1, len(robots)) or \
                any(t not in kinds for t in self.pose_types):
            msg = f'pose_types must hold one of {kinds} for every robot, or one per robot ' \
                  f'({len(robots)}), got {self.pose_types!r}'
            raise ValueError(msg)
        if len(self.laser_offset) != 3 or not all(map(math.isfinite, self.laser_offset)):
            msg = f'laser_offset must be three finite numbers [x, y, yaw], got ' \
                  f'{self.laser_offset!r}'
            raise ValueError(msg)
        for name in ('scan_topic', 'pose_topic', 'map_frame', 'map_save_path', 'state_file'):
            if not getattr(self, name):
                msg = f'{name} must not be empty'
                raise ValueError(msg)
        for name in ('map_save_path', 'state_file', 'record_bag'):
            value = getattr(self, name)
            if not value:
                continue
            rel = pathlib.PurePath(value)
            if rel.is_absolute() or rel.anchor or '..' in rel.parts or value.startswith('~'):
                msg = f"{name} must be a relative path under output_dir without '..', " \
                      f'got {value!r}'
                raise ValueError(msg)

    def pose_type(self, robot: str) -> str:
        """Return the message type of ``robot``'s pose topic."""
        types = self.pose_types
        return types[0] if len(types) == 1 else types[self.robots.index(robot)]

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> MapperConfig:
        """Build and validate the configuration; raise ``ValueError`` with a reason."""
        config = build(cls, values)
        return dataclasses.replace(config, output_dir=os.path.expanduser(config.output_dir))


#: Every parameter of the mapper node, declared once on the groups :class:`MapperConfig`
#: composes and on it; ``config/paper.yaml`` repeats the defaults (a test checks it).
MAPPER_PARAMETERS: tuple[Option, ...] = tuple(declarations(MapperConfig))


@dataclass(frozen=True)
class SimulatorConfig(Configurable):
    """The scan simulator's configuration (its ROS parameters), with map-log's log reading."""

    rate: float = option(10.0, 'scans published per second (time_scale 0)', low=1e-3,
                         high=1e4)
    time_scale: float = option(0.0, 'pace a log by its timestamps this many times faster than '
                               'real time (0: use rate)', low=0.0, high=1e6)
    loop: bool = option(False, 'start again after the last scan')
    log_path: str = option('', "CARMEN log to stream as robot1 (empty: the paper's two-robot "
                           'scenario)')
    noise_std: float = option(0.0, 'range noise of the scenario [m]', low=0.0, high=10.0)
    seed: int = option(0, 'seed of the range noise', low=0, high=2**31 - 1)
    ground_truth_resolution: float = option(0.2, 'cell edge of ground_truth_map [m]',
                                            low=0.005, high=10.0)
    map_frame: str = option('map', 'frame of the poses and the ground truth')
    exclude: str = option('', "log scan index ranges left out, e.g. '394-433,864-903' "
                          "(0-based, inclusive: map-log's --exclude plus held-out blocks)")
    # The log is read as map-log reads it, so the stream can equal its training set.
    log: LogOptions = group(LogOptions)
    max_scans: int = option(0, 'publish at most the first max_scans scans (0: all)', low=0,
                            high=100_000_000)
    wait_for_subscribers: bool = option(True, 'start once every scan and pose topic has '
                                        'min_subscribers subscribers')
    start_delay: float = option(1.0, 'seconds between the subscribers matching and the first '
                                'scan', low=0.0, high=3600.0)
    record_bag: str = option('', 'write every scan and pose published to this rosbag2 bag '
                             'folder (MCAP; must not exist; empty: off)')
    min_subscribers: int = option(1, 'with wait_for_subscribers, the subscribers each scan and '
                                  'pose topic needs first', low=1, high=1000)

    def __post_init__(self) -> None:
        validate(self)
        if self.time_scale > 0 and not self.log_path:
            msg = f'time_scale {self.time_scale!r} needs a log_path (the scenario has no ' \
                  'timestamps)'
            raise ValueError(msg)


#: Every parameter of the simulator node; ``config/simulator.yaml`` repeats the defaults.
SIMULATOR_PARAMETERS: tuple[Option, ...] = tuple(declarations(SimulatorConfig))
