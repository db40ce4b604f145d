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
A node's ``main()`` (:func:`spin_node`): its exit codes, what it prints, what it cleans up.

Each case runs ``spin_node`` in this process with a node whose timer ends the spin the way
the case needs (Ctrl-C, a shutdown, an error), on a domain reserved for the test.
"""

from __future__ import annotations

import os
import signal
import time
from typing import Any, Callable, Iterator

from imgp_mapping.ros.spin import spin_node
from nodes_common import reserved_domain
import pytest
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.node import Node

pytestmark = pytest.mark.ros


@pytest.fixture(autouse=True)
def _own_domain(monkeypatch) -> Iterator[None]:
    with reserved_domain() as domain:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
        yield
    assert not rclpy.ok(), 'spin_node left the default context running'


class _Ends(Node):
    """A node whose first timer tick runs ``end``; remembers whether it was closed."""

    closed: list[str] = []

    def __init__(self, end: Callable[[], None]) -> None:
        super().__init__('spin_probe')
        self.create_timer(0.01, end)

    def close(self) -> None:
        _Ends.closed.append(self.get_name())


def _raise(error: BaseException) -> Callable[[], None]:
    def end() -> None:
        raise error
    return end


def test_ctrl_c_ends_with_0_and_closes_the_node() -> None:
    _Ends.closed.clear()
    assert spin_node(lambda: _Ends(_raise(KeyboardInterrupt())), name='probe', argv=[]) == 0
    assert _Ends.closed == ['spin_probe']


def test_a_shutdown_from_outside_ends_with_0() -> None:
    assert spin_node(lambda: _Ends(rclpy.shutdown), name='probe', argv=[]) == 0


def test_a_runtime_error_during_the_shutdown_is_the_shutdown() -> None:
    def end() -> None:
        rclpy.shutdown()
        raise RuntimeError('failed to take a message: the context is invalid')

    assert spin_node(lambda: _Ends(end), name='probe', argv=[]) == 0


def test_a_runtime_error_while_running_is_raised_after_the_cleanup() -> None:
    _Ends.closed.clear()
    with pytest.raises(RuntimeError, match='a real bug'):
        spin_node(lambda: _Ends(_raise(RuntimeError('a real bug'))), name='probe', argv=[])
    assert _Ends.closed == ['spin_probe']


@pytest.mark.parametrize('error', [ValueError('bounds must be finite'),
                                   ParameterException('bounds must be finite', ['bounds'])])
def test_a_configuration_error_prints_its_reason_and_ends_with_2(error, capsys) -> None:
    def factory() -> Node:
        raise error

    assert spin_node(factory, name='mapper', argv=[], error_prefix='config: ') == 2
    err = capsys.readouterr().err
    assert err.startswith('mapper: config: ') and 'bounds must be finite' in err
    assert 'Traceback' not in err


def test_an_error_outside_the_configuration_errors_is_not_swallowed(capsys) -> None:
    def factory() -> Node:
        raise KeyError('not a configuration error')

    with pytest.raises(KeyError):
        spin_node(factory, name='mapper', argv=[], config_errors=(OSError,))
    assert capsys.readouterr().err == ''


def test_a_node_without_close_is_destroyed_all_the_same() -> None:
    from rclpy._rclpy_pybind11 import InvalidHandle

    seen: list[Any] = []

    def factory() -> Node:
        node = Node('plain_probe')
        seen.append(node.get_namespace())  # the ROS arguments reached the node
        node.create_timer(0.01, _raise(KeyboardInterrupt()))
        seen.append(node)
        return node

    assert spin_node(factory, name='probe', argv=['--ros-args', '-r', '__ns:=/probe']) == 0
    namespace, node = seen
    assert namespace == '/probe'
    with pytest.raises(InvalidHandle):
        node.get_name()  # destroyed


class _Interrupted(Node):
    """A node whose first timer tick sends itself ``count`` signals, then works ~0.3 s."""

    def __init__(self, signum: int, count: int, finished: list[bool]) -> None:
        super().__init__('signal_probe')
        self.signum, self.count, self.finished = signum, count, finished
        self.timer = self.create_timer(0.01, self.tick)

    def tick(self) -> None:
        self.timer.cancel()
        for _ in range(self.count):
            os.kill(os.getpid(), self.signum)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            sum(range(1000))  # Python bytecode, where a KeyboardInterrupt would land
        self.finished.append(rclpy.ok())  # the context works till the callback ends


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM])
def test_the_first_ctrl_c_or_sigterm_lets_the_callback_in_progress_finish(signum) -> None:
    handlers = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)]
    finished: list[bool] = []
    start = time.monotonic()
    assert spin_node(lambda: _Interrupted(signum, 1, finished), name='probe', argv=[]) == 0
    assert finished == [True]  # a KeyboardInterrupt would have stopped it half-way
    assert time.monotonic() - start < 10  # the spin saw the request (no timer wakes it)
    assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == handlers


def test_a_second_ctrl_c_interrupts_a_callback_that_goes_on() -> None:
    finished: list[bool] = []
    assert spin_node(lambda: _Interrupted(signal.SIGINT, 2, finished), name='probe',
                     argv=[]) == 0
    assert finished == []
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
