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
Run the nodes as separate processes and watch them over DDS (used by the demo and the tests).

:class:`NodeProcess` starts ``python -m imgp_mapping <node> --ros-args ...`` in its own process
(with a chosen ``ROS_DOMAIN_ID``) and ends it with SIGINT, as Ctrl-C would. :class:`Watcher` is
a small rclpy node that keeps the latest ``map``, ``map_variance``, ``map_metadata``,
``ground_truth_map`` and the ``~/status`` JSON of both nodes, calls the mapper's services and
sets node parameters.

"""

from __future__ import annotations

import functools
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any, Callable, Sequence

from imgp_mapping.ros import convert
from imgp_mapping.ros.mapper import LATCHED_QOS
from nav_msgs.msg import MapMetaData, OccupancyGrid
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue, SetParametersResult
from rcl_interfaces.srv import SetParameters
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

__all__ = ['NodeProcess', 'Watcher', 'parameter_value', 'ros_args']

STREAM_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)


def ros_args(params: dict[str, Any]) -> list[str]:
    """Return ``--ros-args -p name:=value ...`` for a parameter dict."""
    out = ['--ros-args']
    for name, value in params.items():
        if isinstance(value, bool):
            text = 'true' if value else 'false'
        elif isinstance(value, (list, tuple)):
            text = '[' + ','.join(_yaml_scalar(v) for v in value) + ']'
        else:
            text = _yaml_scalar(value)
        out += ['-p', f'{name}:={text}']
    return out


def _yaml_scalar(value: Any) -> str:
    # ROS reads '-p' values as YAML, where infinity ("no limit") is spelled .inf, not inf.
    if isinstance(value, float) and math.isinf(value):
        return '.inf' if value > 0 else '-.inf'
    return str(value)


def parameter_value(value: Any) -> ParameterValue:
    """Return the ``rcl_interfaces/ParameterValue`` of a bool, int, float, str or list."""
    if isinstance(value, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    if isinstance(value, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    if isinstance(value, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    if isinstance(value, str):
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    items = list(value)
    if all(isinstance(v, str) for v in items):
        return ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY,
                              string_array_value=items)
    return ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                          double_array_value=[float(v) for v in items])


class NodeProcess:
    """
    One node in its own process.

    Parameters
    ----------
    node
        ``'mapper'`` or ``'simulator'``.
    params
        ROS parameters of the node.
    domain_id
        ``ROS_DOMAIN_ID`` of the process.
    extra_args
        more ROS arguments (e.g. remappings), after the parameters.

    """

    def __init__(self, node: str, params: dict[str, Any], *, domain_id: int,
                 extra_args: Sequence[str] = ()) -> None:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED='1')
        # The child imports this very package, wherever it was imported from here.
        root = str(pathlib.Path(__file__).resolve().parents[2])
        env['PYTHONPATH'] = os.pathsep.join(p for p in (root, env.get('PYTHONPATH')) if p)
        self._log = tempfile.TemporaryFile(mode='w+')
        self.args = [sys.executable, '-m', 'imgp_mapping', node, *ros_args(params),
                     *extra_args]
        self.process = subprocess.Popen(self.args, env=env, stdout=self._log,
                                        stderr=subprocess.STDOUT, text=True)

    def alive(self) -> bool:
        """Return True while the process runs."""
        return self.process.poll() is None

    def output(self) -> str:
        """Return what the process printed so far (stdout and stderr)."""
        self._log.flush()
        self._log.seek(0)
        text = self._log.read()
        self._log.seek(0, os.SEEK_END)
        return text

    def stop(self, timeout: float = 30.0) -> int:
        """End the process with SIGINT (Ctrl-C); kill it after ``timeout``; return its code."""
        if self.alive():
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return int(self.process.returncode)

    def wait(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` [s] for the process to end by itself; return its code or None."""
        try:
            return int(self.process.wait(timeout))
        except subprocess.TimeoutExpired:
            return None

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class Watcher:
    """
    An rclpy node in a private context, spun in a background thread.

    Parameters
    ----------
    domain_id
        ``ROS_DOMAIN_ID`` to join.
    mapper
        the mapper's node name (for its services and status).
    simulator
        the simulator's node name.
    record
        topics whose every message is kept in :attr:`history` with its arrival wall time
        (``time.time()`` [s]): ``(t, header stamp [ns])`` for grids and scans, ``(t, dict)``
        for a status (``'/mapper/status'``).
    streams
        ``(topic, message type)`` of sensor streams to watch too (e.g.
        ``('robot1/scan', LaserScan)``), best effort, depth 100.

    """

    def __init__(self, *, domain_id: int, mapper: str = '/mapper',
                 simulator: str = '/simulator', record: Sequence[str] = (),
                 streams: Sequence[tuple[str, Any]] = ()) -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node('imgp_watcher', context=self.context)
        self._lock = threading.Lock()
        self.latest: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.history: dict[str, list[tuple[float, Any]]] = {k: [] for k in record}
        for topic, msg_type in streams:
            self.node.create_subscription(msg_type, topic, functools.partial(self._store, topic),
                                          STREAM_QOS)
        for topic in ('map', 'map_variance', 'ground_truth_map'):
            self.node.create_subscription(OccupancyGrid, topic,
                                          functools.partial(self._store, topic), LATCHED_QOS)
        self.node.create_subscription(MapMetaData, 'map_metadata',
                                      lambda m: self._store('map_metadata', m), LATCHED_QOS)
        for name in (mapper, simulator):
            self.node.create_subscription(
                String, f'{name}/status',
                functools.partial(self._store_status, f'{name}/status'), LATCHED_QOS)
        self._mapper, self._simulator = mapper, simulator
        self._clients = {
            'save_map': self.node.create_client(Trigger, f'{mapper}/save_map'),
            'save_state': self.node.create_client(Trigger, f'{mapper}/save_state'),
            'reset': self.node.create_client(Trigger, f'{mapper}/reset'),
            'pause': self.node.create_client(SetBool, f'{mapper}/pause'),
        }
        self._stop = threading.Event()
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=0.05)

    def _store_status(self, key: str, msg: String) -> None:
        self._store(key, json.loads(msg.data))

    def _store(self, key: str, value: Any) -> None:
        arrived = time.time()
        with self._lock:
            self.latest[key] = value
            self.counts[key] = self.counts.get(key, 0) + 1
            if key in self.history:
                header = getattr(value, 'header', None)
                self.history[key].append(
                    (arrived, value if header is None else convert.stamp_to_ns(header.stamp)))

    def recorded(self, key: str) -> list[tuple[float, Any]]:
        """Return a copy of the recorded ``(arrival time [s], stamp or status)`` of a topic."""
        with self._lock:
            return list(self.history.get(key, ()))

    def get(self, key: str) -> Any:
        """Return the latest message (or status dict) of a topic, or None."""
        with self._lock:
            return self.latest.get(key)

    @property
    def mapper_status(self) -> dict[str, Any]:
        """Return the mapper's latest status ({} before the first)."""
        return self.get(f'{self._mapper}/status') or {}

    @property
    def simulator_status(self) -> dict[str, Any]:
        """Return the simulator's latest status ({} before the first)."""
        return self.get(f'{self._simulator}/status') or {}

    def map_arrays(self, topic: str = 'map') -> Any:
        """Return ``(grid, (H, W) int8 values)`` of the latest grid on a topic, or None."""
        msg = self.get(topic)
        return None if msg is None else convert.occupancy_to_grid(msg)

    def wait_for(self, predicate: Callable[[], bool], timeout: float,
                 *, period: float = 0.05) -> bool:
        """Poll ``predicate`` until it holds or ``timeout`` [s] passes; return whether it held."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return True
            time.sleep(period)
        return bool(predicate())

    def call(self, service: str, request: Any = None, *, timeout: float = 20.0) -> Any:
        """Call ``save_map``, ``save_state``, ``reset`` or ``pause``; return the response."""
        client = self._clients[service]
        if not client.wait_for_service(timeout_sec=timeout):
            msg = f'service {service!r} not available after {timeout} s'
            raise TimeoutError(msg)
        if request is None:
            # rclpy types srv_type as the bare SrvType protocol, without its Request class
            request = client.srv_type.Request()  # type: ignore[attr-defined]
        future = client.call_async(request)
        end = time.monotonic() + timeout
        while not future.done() and time.monotonic() < end:
            time.sleep(0.02)
        if not future.done():
            msg = f'service {service!r} did not answer within {timeout} s'
            raise TimeoutError(msg)
        return future.result()

    def pause(self, paused: bool) -> Any:
        """Pause or resume the mapper."""
        return self.call('pause', SetBool.Request(data=paused))

    def set_parameter(self, name: str, value: Any, *, node: str | None = None,
                      timeout: float = 20.0) -> SetParametersResult:
        """Set one parameter of a node (the mapper by default); return the node's answer."""
        client = self.node.create_client(SetParameters,
                                         f'{node or self._mapper}/set_parameters')
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                msg = f'set_parameters of {node or self._mapper!r} not available'
                raise TimeoutError(msg)
            request = SetParameters.Request(parameters=[Parameter(name=name,
                                                                  value=parameter_value(value))])
            future = client.call_async(request)
            if not self.wait_for(future.done, timeout, period=0.02):
                msg = f'set_parameters {name}={value!r} got no answer within {timeout} s'
                raise TimeoutError(msg)
            return future.result().results[0]
        finally:
            self.node.destroy_client(client)

    def publisher(self, msg_type: Any, topic: str, qos: Any) -> Any:
        """Return a publisher on the watcher's node (for injecting messages)."""
        return self.node.create_publisher(msg_type, topic, qos)

    def close(self) -> None:
        """Stop spinning and shut the private context down."""
        self._stop.set()
        self._thread.join()
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()

    def __enter__(self) -> Watcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
