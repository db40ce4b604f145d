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
The launch file and ``config/simulator.yaml`` against what the nodes declare.

``launch_ros`` is not on PyPI, so the launch file cannot run here; it is read as Python
source instead: every executable it starts is an entry point, every parameter it sets is one
the node declares, every launch argument is used, and the files it names exist.
"""

import ast
import pathlib

from imgp_mapping.ros.mapper import PARAMETERS
from nodes_common import get_parameters, running, WAIT, Watcher
import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[2]
LAUNCH = ROOT / 'launch' / 'imgp_mapping.launch.py'


def simulator_yaml():
    return yaml.safe_load((ROOT / 'config' / 'simulator.yaml').read_text())['simulator'][
        'ros__parameters']


@pytest.mark.ros
def test_simulator_yaml_repeats_the_declared_defaults(domain):
    values = simulator_yaml()
    with running('simulator', {}, domain_id=domain), Watcher(domain_id=domain) as watcher:
        from rcl_interfaces.srv import ListParameters

        client = watcher.node.create_client(ListParameters, '/simulator/list_parameters')
        assert client.wait_for_service(timeout_sec=WAIT)
        future = client.call_async(ListParameters.Request())
        assert watcher.wait_for(future.done, WAIT)
        # rclpy declares these two on every node.
        declared = set(future.result().result.names) - {'use_sim_time',
                                                        'start_type_description_service'}
        got = get_parameters(watcher, '/simulator', sorted(values))
    assert set(values) == declared, set(values) ^ declared
    assert got == values


def launch_calls():
    """Return the ``Node(...)`` and ``DeclareLaunchArgument(...)`` calls of the launch file."""
    tree = ast.parse(LAUNCH.read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and isinstance(n.func, ast.Name)]
    return ([c for c in calls if c.func.id == 'Node'],
            [c for c in calls if c.func.id == 'DeclareLaunchArgument'])


def keyword(call, name):
    return next(k.value for k in call.keywords if k.arg == name)


def test_the_launch_file_starts_declared_executables_with_declared_parameters():
    nodes, arguments = launch_calls()
    setup = (ROOT / 'setup.py').read_text()
    declared = {'mapper': {p.name for p in PARAMETERS}, 'simulator': set(simulator_yaml())}
    assert sorted(ast.literal_eval(keyword(n, 'executable')) for n in nodes) == sorted(declared)
    for node in nodes:
        executable = ast.literal_eval(keyword(node, 'executable'))
        assert f"'{executable} = imgp_mapping.ros.{executable}:main'" in setup, executable
        overrides = [d for d in keyword(node, 'parameters').elts if isinstance(d, ast.Dict)]
        names = {ast.literal_eval(k) for d in overrides for k in d.keys}
        assert names and names <= declared[executable], names - declared[executable]
    source = LAUNCH.read_text()
    for argument in arguments:
        name = ast.literal_eval(argument.args[0])
        assert f"LaunchConfiguration('{name}')" in source, f'launch argument {name} unused'
    for name in ('paper.yaml', 'simulator.yaml', 'real_laser.yaml'):
        assert (ROOT / 'config' / name).is_file()
        assert f"'{name}'" in source or name in source


def test_the_launch_check_sees_an_undeclared_parameter():
    nodes, _ = launch_calls()
    mapper = next(n for n in nodes if ast.literal_eval(keyword(n, 'executable')) == 'mapper')
    overrides = [d for d in keyword(mapper, 'parameters').elts if isinstance(d, ast.Dict)]
    names = {ast.literal_eval(k) for d in overrides for k in d.keys}
    assert 'backend' in names and 'backend_typo' not in {p.name for p in PARAMETERS}
