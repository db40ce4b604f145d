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
What the node tests share: domains, a scan feeder, counters read as differences, waits.

The tests talk to the nodes only through topics, services and parameters, as a user does.
Every wait polls a condition with a generous timeout (:data:`WAIT`): a slow or busy machine
makes a test slower, never wrong.

"""

from __future__ import annotations

import contextlib
import fcntl
import math
import os
import pathlib
import random
import shutil
import tempfile
import time
from typing import Any, Callable, Iterator

from imgp_mapping.geometry import se2
from imgp_mapping.ros import convert, harness
from imgp_mapping.ros.harness import NodeProcess
from imgp_mapping.sim import world
import numpy as np
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan

#: [s] for anything that is only slow on a loaded machine; ``IMGP_TEST_WAIT`` sets another.
WAIT = float(os.environ.get('IMGP_TEST_WAIT', '90'))
INJECT_QOS = QoSProfile(depth=50, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE)
#: An OGM mapper on fixed bounds: cheap, deterministic, converged after each integration.
#: Scans wait for their poses longer than any wait of a test, so that only a test that sets
#: ``pose_wait`` sees a scan dropped for want of a pose.
OGM_PARAMS = {'backend': 'ogm', 'robots': ['robot1'], 'iteration_period': 0.05,
              'pose_wait': 600.0, 'max_beams': 1000, 'bounds': [-0.2, -0.2, 22.2, 18.2]}


#: ``ROS_DOMAIN_ID`` values the tests take, above the 1..200 that the demo (and older test
#: code) picks at random, so that other test runs on the same machine never meet these.
DOMAIN_RANGE = range(201, 233)


@contextlib.contextmanager
def reserved_domain() -> Iterator[int]:
    """
    Hold a ``ROS_DOMAIN_ID`` that no other test run on this machine holds, for the block.

    An exclusive ``flock`` on ``<tmp>/imgp_mapping_ros_domains/<id>.lock`` is the reservation;
    the kernel drops it when the holder ends, however it ends.
    """
    folder = pathlib.Path(tempfile.gettempdir()) / 'imgp_mapping_ros_domains'
    folder.mkdir(exist_ok=True)
    ids = list(DOMAIN_RANGE)
    random.shuffle(ids)
    deadline = time.monotonic() + 4 * WAIT
    while True:
        for domain in ids:
            handle = open(folder / f'{domain}.lock', 'w')  # noqa: SIM115 (held for the block)
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.close()
                continue
            try:
                yield domain
            finally:
                handle.close()
            return
        if time.monotonic() > deadline:
            msg = f'every ROS_DOMAIN_ID in {DOMAIN_RANGE} is held by other test runs'
            raise TimeoutError(msg)
        time.sleep(0.5)


class Watcher(harness.Watcher):
    """
    The harness's watcher with :data:`WAIT` as the timeout of every service call.

    The harness waits 20 s for a service by default, which a node still importing its
    libraries on a loaded machine can take: the tests wait as long as for anything else.
    """

    def call(self, service: str, request: Any = None, *, timeout: float = WAIT) -> Any:
        """Call ``save_map``, ``reset`` or ``pause`` on the mapper; return the response."""
        return super().call(service, request, timeout=timeout)

    def set_parameter(self, name: str, value: Any, *, node: str | None = None,
                      timeout: float = WAIT) -> Any:
        """Set one parameter of a node (the mapper by default); return the node's answer."""
        return super().set_parameter(name, value, node=node, timeout=timeout)


def assert_clean_exit(process: NodeProcess) -> None:
    """Stop a node with SIGINT and check that it exited with 0 and no traceback."""
    # A kill after the harness's 30 s would show as a failed exit: shutting down is only slow.
    code = process.stop(timeout=WAIT)
    out = process.output()
    assert code == 0, out[-3000:]
    assert 'Traceback' not in out, out[-3000:]


@contextlib.contextmanager
def running(node: str, params: dict[str, Any], *, domain_id: int,
            extra_args: tuple[str, ...] = ()) -> Iterator[NodeProcess]:
    """
    Run a node for the block and always stop it (a kill after 30 s), whatever failed.

    A mapper given no ``output_dir`` writes in a folder of its own, removed afterwards (it
    saves its state at shutdown): never in the working directory.
    """
    own = None
    if node == 'mapper' and 'output_dir' not in params:
        own = tempfile.mkdtemp(prefix='mapper_out_')
        params = {**params, 'output_dir': own}
    process = NodeProcess(node, params, domain_id=domain_id, extra_args=extra_args)
    try:
        yield process
    finally:
        process.stop()
        if own is not None:
            shutil.rmtree(own, ignore_errors=True)


def offline_ogm(scans: Any, pose: Callable[[Any], Any] = lambda s: s.pose) -> Any:
    """
    Return the map an OGM session on ``OGM_PARAMS``' bounds makes of ``scans`` in one step.

    What a mapper fed those scans (each at ``pose(scan)``) publishes, without DDS.
    """
    from imgp_mapping.online.session import MappingSession, SessionConfig

    config = SessionConfig.of(backend='ogm', bounds=tuple(OGM_PARAMS['bounds']))
    session = MappingSession(config, rng=np.random.default_rng(0))
    for k, s in enumerate(scans):
        session.add_scan(pose(s), s.angles, s.ranges, range_min=s.range_min,
                         range_max=s.range_max, stamp_ns=k + 1)
    return session.step()


def fan_scan(n: int = 17, *, r: float = 3.0, half_width: float = 0.2) -> tuple[Any, Any]:
    """Return ``(angles, ranges)`` of ``n`` beams over +-``half_width`` [rad], hits at ``r``."""
    return np.linspace(-half_width, half_width, n), np.full(n, r)


class Feeder:
    """Publish scans and poses of ``robot1`` at a mapper, from the test's own node."""

    def __init__(self, watcher: Watcher, *, scan_topic: str = 'robot1/scan',
                 pose_topic: str = 'robot1/pose', pose_type: str = 'PoseStamped',
                 laser_offset: Any = (0.0, 0.0, 0.0)) -> None:
        self.watcher = watcher
        self.scans = [s for s in world.two_robot_scenario().scans if s.robot == 0]
        self.scan_pub = watcher.publisher(LaserScan, scan_topic, INJECT_QOS)
        self.pose_type = pose_type
        self.pose_pub = watcher.publisher(convert.POSE_MESSAGES[pose_type], pose_topic,
                                          INJECT_QOS)
        self.laser_offset = tuple(float(v) for v in laser_offset)
        self.frame = 'map'
        self.k = 0

    def connect(self) -> None:
        """
        Wait until the mapper receives what this feeder sends, on both topics.

        A matched publisher can still lose its first messages while the subscriber's side of
        discovery finishes, so probes go out until the mapper counts one of each: a malformed
        scan (dropped as such) and a pose far in the past (never paired with a test's scan).
        """
        w = self.watcher
        assert w.wait_for(lambda: self.scan_pub.get_subscription_count() > 0
                          and self.pose_pub.get_subscription_count() > 0, WAIT)

        # Counted as growth from now: a resumed mapper's counters start where it stopped, and
        # another feeder may have sent before.
        start = dict(w.mapper_status)

        def grew(key: str) -> bool:
            return w.mapper_status.get(key, 0) > start.get(key, 0)

        def probed() -> bool:
            if not grew('scans_received'):
                probe = self.scan_msg([0.0, 0.1], [1.0, 1.0], 1)
                probe.angle_increment = 0.0
                self.scan_pub.publish(probe)
            if not grew('poses_received'):
                self.pose_pub.publish(self.pose_msg((1.0, 1.0, 0.0), 1))
            return grew('scans_received') and grew('poses_received')

        assert w.wait_for(probed, WAIT, period=1.0), w.mapper_status
        # A probe sent while the status was on its way counts in a later status: tests read
        # counters as differences from a status that already holds every probe.
        status_updates(w, 2)

    def good(self, n: int = 1) -> None:
        """Publish the next ``n`` scenario scans, each with its pose at the same stamp."""
        for _ in range(n):
            s = self.scans[self.k % len(self.scans)]
            self.k += 1
            self.send(s.pose, s.angles, s.ranges, range_min=s.range_min, range_max=s.range_max)

    def send(self, pose: Any, angles: Any, ranges: Any, *, stamp_ns: int | None = None,
             range_min: float = 0.1, range_max: float = 8.0) -> int:
        """Publish one pose and one scan at the same stamp; return the stamp [ns]."""
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        self.pose(pose, stamp)
        self.scan_pub.publish(self.scan_msg(angles, ranges, stamp, range_min=range_min,
                                            range_max=range_max))
        return stamp

    def pose(self, pose: Any, stamp_ns: int) -> None:
        """Publish the laser's pose ``(x, y, yaw)`` in the map frame, as ``pose_type`` says."""
        self.pose_pub.publish(self.pose_msg(pose, stamp_ns))

    def pose_msg(self, laser: Any, stamp_ns: int) -> Any:
        """
        Return the pose message of the laser at ``laser`` in ``self.frame``.

        ``PoseStamped``: the laser's pose; ``PoseWithCovarianceStamped`` and ``Odometry``:
        the pose of the base the laser sits on at ``laser_offset``, as a robot sends them.
        """
        stamped = convert.xyyaw_to_pose(tuple(laser), stamp_ns=stamp_ns, frame_id=self.frame)
        if self.pose_type == 'PoseStamped':
            return stamped
        base = se2.compose(tuple(laser), se2.inverse(self.laser_offset))
        stamped = convert.xyyaw_to_pose(base, stamp_ns=stamp_ns, frame_id=self.frame)
        msg = convert.POSE_MESSAGES[self.pose_type]()
        msg.header = stamped.header
        msg.pose.pose = stamped.pose
        if self.pose_type == 'Odometry':
            msg.child_frame_id = 'base_link'
        return msg

    @staticmethod
    def scan_msg(angles: Any, ranges: Any, stamp_ns: int, *, range_min: float = 0.1,
                 range_max: float = 8.0) -> LaserScan:
        """Return a LaserScan of evenly spaced ``angles``."""
        return convert.arrays_to_laserscan(np.asarray(angles, dtype=float),
                                           np.asarray(ranges, dtype=float),
                                           range_min=range_min, range_max=range_max,
                                           stamp_ns=stamp_ns, frame_id='robot1/laser')


class Counts:
    """The mapper's ``~/status`` counters as differences from when this object was made."""

    def __init__(self, watcher: Watcher) -> None:
        self.watcher = watcher
        self.base = dict(watcher.mapper_status)

    def __call__(self, key: str) -> Any:
        """Return how much counter ``key`` grew since the start."""
        return self.watcher.mapper_status.get(key, 0) - self.base.get(key, 0)

    def reach(self, timeout: float = WAIT, **want: int) -> bool:
        """Wait until every counter ``key`` grew by exactly ``want[key]``."""
        return self.watcher.wait_for(lambda: all(self(k) == v for k, v in want.items()),
                                     timeout)


#: the longest any one wait_progressing waits in all [s]
PROGRESS_CAP = 900.0


def wait_progressing(done: Callable[[], bool], progress: Callable[[], Any], *,
                     timeout: float = WAIT, period: float = 0.2,
                     cap: float = PROGRESS_CAP) -> bool:
    """
    Wait until ``done()`` holds for as long as ``progress()`` keeps changing.

    For work whose length scales with the machine's speed (a mixture iterating to convergence,
    a log being mapped): the test fails when nothing moved for ``timeout`` [s], a node stuck or
    dead, not when a loaded machine took longer than some total. ``cap`` [s] bounds the
    whole wait all the same: a node whose idle threads keep ``progress`` moving while the
    awaited message never comes (one lost) fails the test instead of hanging the suite.
    """
    last = progress()
    start = time.monotonic()
    deadline = start + timeout
    while not done():
        now = progress()
        if now != last:
            last, deadline = now, time.monotonic() + timeout
        elif time.monotonic() > deadline:
            return bool(done())
        if time.monotonic() - start > cap:
            return bool(done())
        time.sleep(period)
    return True


def cpu_progress(node: NodeProcess, step: float = 2.0) -> frozenset[tuple[int, int]]:
    """
    Return each thread of ``node``'s process with its CPU time in whole ``step`` seconds.

    A progress signal for :func:`wait_progressing` while a node computes between two status
    messages (an OM_IMGP iteration on a loaded machine can take minutes): it changes whenever
    a thread has had ``step`` more seconds of CPU, however long that took. A node that is
    stuck or dead does not change it; idle threads (the executor, DDS) take 2 s of CPU in
    minutes, so a stuck node still fails the wait within about ``WAIT``. Empty once the
    process has ended.
    """
    tick = os.sysconf('SC_CLK_TCK')
    found = set()
    for task in pathlib.Path(f'/proc/{node.process.pid}/task').glob('*'):
        try:
            stat = (task / 'stat').read_text()
        except OSError:
            continue  # the thread has just ended
        # The command name may hold spaces and parentheses: fields start after the last ')'.
        fields = stat[stat.rfind(')') + 2:].split()
        cpu = (int(fields[11]) + int(fields[12])) / tick  # utime + stime
        found.add((int(task.name), int(cpu // step)))
    return frozenset(found)


def status_updates(watcher: Watcher, n: int) -> None:
    """Wait until the mapper has published ``n`` more status messages (it sends one per 0.5 s)."""
    key = '/mapper/status'
    start = watcher.counts.get(key, 0)
    assert watcher.wait_for(lambda: watcher.counts.get(key, 0) >= start + n, WAIT)


def occupied_centroid(watcher: Watcher) -> tuple[float, float]:
    """Return the mean ``(x, y)`` [m] of the occupied (>= 65) cells of the latest map."""
    grid, values = watcher.map_arrays('map')
    xy = grid.cell_centers()[values.ravel() >= 65]
    assert len(xy), 'no occupied cell in the map'
    return float(xy[:, 0].mean()), float(xy[:, 1].mean())


def stamp_of(watcher: Watcher, topic: str = 'map') -> int:
    """Return the header stamp [ns] of the latest message on a grid topic (0 before one)."""
    msg = watcher.get(topic)
    return 0 if msg is None else convert.stamp_to_ns(msg.header.stamp)


def get_parameters(watcher: Watcher, node: str, names: list[str]) -> dict[str, Any]:
    """Return the values of a node's parameters ``names`` over its ``get_parameters`` service."""
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters

    client = watcher.node.create_client(GetParameters, f'{node}/get_parameters')
    assert client.wait_for_service(timeout_sec=WAIT), f'{node}/get_parameters'
    future = client.call_async(GetParameters.Request(names=list(names)))
    assert watcher.wait_for(future.done, WAIT)
    fields = {ParameterType.PARAMETER_BOOL: 'bool_value',
              ParameterType.PARAMETER_INTEGER: 'integer_value',
              ParameterType.PARAMETER_DOUBLE: 'double_value',
              ParameterType.PARAMETER_STRING: 'string_value',
              ParameterType.PARAMETER_STRING_ARRAY: 'string_array_value',
              ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value',
              ParameterType.PARAMETER_INTEGER_ARRAY: 'integer_array_value'}
    out = {}
    for name, value in zip(names, future.result().values):
        got = getattr(value, fields[value.type]) if value.type in fields else None
        out[name] = list(got) if isinstance(got, (list, tuple)) or hasattr(got, 'tolist') \
            else got
    watcher.node.destroy_client(client)
    return out


def isclose(a: float, b: float, tol: float) -> bool:
    """Return ``|a - b| <= tol``."""
    return math.isclose(a, b, rel_tol=0.0, abs_tol=tol)
