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
The harness's own behaviour, no node needed.

ROS arguments and parameter values, giving up on absent nodes, and ending a process that
ignores Ctrl-C.
"""

from __future__ import annotations

import math
import subprocess
import sys

from imgp_mapping.ros.harness import NodeProcess, parameter_value, ros_args, Watcher
from nodes_common import reserved_domain, WAIT
import pytest
from rcl_interfaces.msg import ParameterType

pytestmark = pytest.mark.ros


def test_ros_args_spell_values_as_ros_reads_them() -> None:
    args = ros_args({'loop': True, 'wait': False, 'bounds': [0.5, -math.inf, 2, math.inf],
                     'robots': ['robot1', 'robot2'], 'rate': 2.5, 'limit': math.inf,
                     'name': 'map'})
    assert args == ['--ros-args', '-p', 'loop:=true', '-p', 'wait:=false',
                    '-p', 'bounds:=[0.5,-.inf,2,.inf]', '-p', 'robots:=[robot1,robot2]',
                    '-p', 'rate:=2.5', '-p', 'limit:=.inf', '-p', 'name:=map']
    assert ros_args({}) == ['--ros-args']


@pytest.mark.parametrize('value, kind, field, stored', [
    (True, ParameterType.PARAMETER_BOOL, 'bool_value', True),
    (3, ParameterType.PARAMETER_INTEGER, 'integer_value', 3),
    (0.25, ParameterType.PARAMETER_DOUBLE, 'double_value', 0.25),
    ('map', ParameterType.PARAMETER_STRING, 'string_value', 'map'),
    (('a', 'b'), ParameterType.PARAMETER_STRING_ARRAY, 'string_array_value', ['a', 'b']),
    ([1, 2.5], ParameterType.PARAMETER_DOUBLE_ARRAY, 'double_array_value', [1.0, 2.5]),
])
def test_parameter_values_carry_their_ros_type(value, kind, field, stored) -> None:
    got = parameter_value(value)
    assert got.type == kind
    assert list(getattr(got, field)) == stored if isinstance(stored, list) \
        else getattr(got, field) == stored


def test_calls_to_an_absent_mapper_give_up_with_a_timeout() -> None:
    with reserved_domain() as domain, Watcher(domain_id=domain) as watcher:
        assert watcher.mapper_status == {} and watcher.map_arrays() is None
        with pytest.raises(TimeoutError, match="service 'save_map' not available after"):
            watcher.call('save_map', timeout=0.5)
        with pytest.raises(TimeoutError, match="set_parameters of '/mapper' not available"):
            watcher.set_parameter('seed', 1, timeout=0.5)
        assert not watcher.wait_for(lambda: False, 0.1)


def test_a_process_that_ignores_ctrl_c_is_killed_after_the_timeout() -> None:
    with reserved_domain() as domain:
        node = NodeProcess('mapper', {'backend': 'ogm'}, domain_id=domain)
        node.stop()
        # the same object around a process that ignores SIGINT
        node.process = subprocess.Popen(
            [sys.executable, '-c', 'import signal, sys, time\n'
             'signal.signal(signal.SIGINT, signal.SIG_IGN)\n'
             'print("ready", flush=True)\n'
             'time.sleep(600)\n'], stdout=subprocess.PIPE, text=True)
        assert node.process.stdout is not None and node.process.stdout.readline() == 'ready\n'
        assert node.wait(0.2) is None and node.alive()
        assert node.stop(timeout=0.5) == -9 and not node.alive()
        assert node.stop() == -9  # stopping an ended process only reads its code
        node.process.stdout.close()


def test_a_node_process_as_a_context_ends_with_ctrl_c_on_leaving() -> None:
    with reserved_domain() as domain, Watcher(domain_id=domain) as watcher:
        with NodeProcess('mapper', {'backend': 'ogm'}, domain_id=domain) as node:
            # up and spinning (a Ctrl-C during the imports would end it with a traceback)
            assert watcher.wait_for(lambda: bool(watcher.mapper_status), WAIT)
            assert node.wait(0.2) is None and node.alive()
        assert not node.alive() and node.process.returncode == 0
        assert 'Traceback' not in node.output()
