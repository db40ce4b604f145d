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

"""ROS parameters generated from the declarations, read through rcl's own params files."""

from __future__ import annotations

import math
import pathlib

from imgp_mapping.options import load_profile
from imgp_mapping.ros import parameters
from imgp_mapping.ros.config import MAPPER_PARAMETERS, MapperConfig, SIMULATOR_PARAMETERS
from imgp_mapping.ros.config import SimulatorConfig
import pytest
from rcl_interfaces.msg import ParameterType
import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter

ROOT = pathlib.Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.ros


def _node(name: str, options, profile: str | None = None):
    args = [] if profile is None else ['--ros-args', '--params-file',
                                       str(ROOT / 'config' / profile)]
    context = rclpy.Context()
    rclpy.init(args=args, context=context)
    node = Node(name, context=context)
    parameters.declare(node, options)
    return node, context


def _close(node, context) -> None:
    node.destroy_node()
    rclpy.shutdown(context=context)


def test_descriptors_carry_meaning_range_choices_and_read_only():
    node, context = _node('mapper', MAPPER_PARAMETERS)
    try:
        by_name = {o.name: o for o in MAPPER_PARAMETERS}
        names = sorted(by_name)
        for name, d in zip(names, node.describe_parameters(names)):
            opt = by_name[name]
            assert d.description == opt.meaning and d.read_only == (not opt.dynamic), name
            if opt.choices:
                assert d.additional_constraints == 'one of ' + ', '.join(opt.choices)
        resolution, = node.describe_parameters(['resolution'])
        r = resolution.floating_point_range[0]
        assert (r.from_value, r.to_value) == (0.005, 10.0)
        stride, = node.describe_parameters(['beam_stride'])
        assert (stride.integer_range[0].from_value, stride.integer_range[0].to_value) == \
            (1, 10_000)
        margin, = node.describe_parameters(['predict_margin'])
        assert margin.floating_point_range[0].to_value == math.inf
        # rcl enforces the declared range and read-only flag itself
        result, = node.set_parameters([Parameter('beam_stride', value=0)])
        assert not result.successful
        result, = node.set_parameters([Parameter('resolution', value=0.1)])
        assert not result.successful and 'read-only' in result.reason
        result, = node.set_parameters([Parameter('pose_wait', value=5.0)])
        assert result.successful
        config = MapperConfig.from_values(parameters.values(node, MAPPER_PARAMETERS))
        assert config.pairing.pose_wait == 5.0
    finally:
        _close(node, context)


def test_the_defaults_round_trip_to_the_config():
    node, context = _node('mapper', MAPPER_PARAMETERS)
    try:
        assert MapperConfig.from_values(parameters.values(node, MAPPER_PARAMETERS)) == \
            MapperConfig()
        bounds = node.get_parameter('bounds')
        assert bounds.type_ == Parameter.Type.DOUBLE_ARRAY
        assert list(bounds.value) == [-math.inf, -math.inf, math.inf, math.inf]
    finally:
        _close(node, context)


@pytest.mark.parametrize('profile', ['paper.yaml', 'real_laser.yaml'])
def test_rcl_reads_the_profiles_as_map_log_does(profile):
    """``--params-file`` (rcl's YAML parser, ``.inf`` included) gives what load_profile does."""
    node, context = _node('mapper', MAPPER_PARAMETERS, profile)
    try:
        got = MapperConfig.from_values(parameters.values(node, MAPPER_PARAMETERS))
        assert got == MapperConfig.from_values(load_profile(ROOT / 'config' / profile))
        if profile == 'paper.yaml':
            assert got == MapperConfig() and math.isinf(got.session.grid.predict_margin)
        else:
            assert got.session.grid.resolution == 0.1
            assert got.session.observations.beam_stride == 3
    finally:
        _close(node, context)


def test_the_simulator_reads_config_simulator_yaml():
    node, context = _node('simulator', SIMULATOR_PARAMETERS, 'simulator.yaml')
    try:
        values = parameters.values(node, SIMULATOR_PARAMETERS)
        assert SimulatorConfig.of(**values) == SimulatorConfig()
        loop = node.get_parameter('loop')
        assert loop.type_ == Parameter.Type.BOOL
        assert node.describe_parameters(['angles'])[0].type == ParameterType.PARAMETER_STRING
    finally:
        _close(node, context)
