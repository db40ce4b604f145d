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
The mapper node: laser scans and poses in, occupancy and variance grids out.

Subscriptions (relative names, so namespaces and remapping work), per robot namespace in
``robots``: ``<ns>/scan`` (``sensor_msgs/LaserScan``) and ``<ns>/pose`` of the type
``pose_types`` gives the robot (``geometry_msgs/PoseStamped``, the laser's pose, or
``geometry_msgs/PoseWithCovarianceStamped`` or ``nav_msgs/Odometry``, the base's, composed with
``laser_offset``; a pose whose ``frame_id`` is not ``map_frame`` is dropped and counted as
``dropped_pose_frame``, with one warning per robot), both with sensor-data QoS (best effort,
volatile) but depth 50. A scan is paired with the pose of the same stamp, or
interpolated between the poses around it within ``pose_tolerance`` (never extrapolated);
unpaired scans wait ``pose_wait`` seconds, then are dropped and counted. Messages stamped zero
or further than ``max_stamp_skew`` from the node's clock (``/clock`` with ``use_sim_time``)
are dropped and counted; a robot whose stamps jump back by more than ``time_jump`` has its
poses and waiting scans cleared (:class:`~imgp_mapping.online.pairing.ScanPairer`).

Publications (reliable, transient local, depth 1): ``map`` (``nav_msgs/OccupancyGrid``,
``round(100 p)``, -1 where the variance is at least ``unknown_variance``), ``map_variance``
(``round(100 * min(var / variance_scale, 1))``), ``map_metadata`` and ``~/status``
(``std_msgs/String``, JSON counters: scans received and integrated, drops by reason, backlog,
iteration, convergence, timings).

Services: ``~/save_map`` (``std_srvs/Trigger``, nav2 map + variance PGM + ``.npz`` at
``map_save_path``, relative to ``output_dir``, which every file the node writes stays under),
``~/save_state`` (``std_srvs/Trigger``, the whole session to ``state_file``, see
:mod:`imgp_mapping.online.state`; also every ``checkpoint_period`` and at a clean shutdown;
``resume`` starts from it), ``~/reset`` (``std_srvs/Trigger``), ``~/pause``
(``std_srvs/SetBool``; while paused scans are still buffered, nothing is integrated or
iterated). Ctrl-C ends the node within about a second,
abandoning a step in progress.

Callbacks only convert and buffer; a worker thread (not an executor callback) runs
:meth:`imgp_mapping.online.session.MappingSession.step` every ``iteration_period`` seconds and
publishes the result. New scans do not wait for the period: the step that takes them starts
as soon as they are buffered, or as soon as the step in progress ends.

"""

from __future__ import annotations

import collections
import dataclasses
import functools
import json
import math
import os
import pathlib
import sys
import threading
import time
from typing import Any, Sequence

from imgp_mapping.files import maps, paths
from imgp_mapping.files.live_view import LiveView, ViewError
from imgp_mapping.geometry import se2
from imgp_mapping.geometry.observations import ObservationError
from imgp_mapping.online import state
from imgp_mapping.online.pairing import ScanPairer
from imgp_mapping.online.session import MappingSession, SessionError, Snapshot
from imgp_mapping.options import unlimited_as_none
from imgp_mapping.ros import convert, parameters, record
from imgp_mapping.ros.config import MAPPER_PARAMETERS as PARAMETERS, MapperConfig
from imgp_mapping.ros.spin import spin_node
from nav_msgs.msg import MapMetaData, OccupancyGrid
import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.clock import Clock
from rclpy.clock_type import ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String
from std_srvs.srv import SetBool, Trigger

__all__ = ['MapperConfig', 'MapperNode', 'PARAMETERS', 'LATCHED_QOS', 'main']

#: Reliable, transient local, depth 1: late subscribers get the latest map.
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Sensor-data QoS (best effort, volatile) with a deeper queue, so bursts of scans wait for
#: the executor instead of being dropped; best effort also matches reliable publishers.
SENSOR_QOS = QoSProfile(depth=50, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
WARN_PERIOD = 5.0  # [s] between repeated warnings of one kind
STATUS_PERIOD = 0.5  # [s] between ~/status messages (also sent after every map)
SHUTDOWN_WAIT = 1.0  # [s] a shutdown waits for the step in progress, then abandons it
#: [s] how often an idle or paused worker looks again; a scan, a resume, a reset or a
#: parameter change wakes it at once
IDLE_POLL = 1.0
SAVE_WAIT = 2.0  # [s] ~/save_state waits for the step in progress, then answers busy


class MapperNode(Node):
    """The mapper: buffers scans, a worker thread maps and publishes."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('mapper', **kwargs)
        parameters.declare(self, PARAMETERS)
        self.config = MapperConfig.from_values(parameters.values(self, PARAMETERS))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # every file the node writes goes under this folder, fixed now (issue 16)
        self._output_dir = pathlib.Path(self.config.output_dir or os.getcwd()).resolve()
        self._lock = threading.Lock()  # counters and the last step's statistics
        self._counts: collections.Counter[str] = collections.Counter()
        self._resumed_from: dict[str, Any] = {}
        self.session = self._resumed() or MappingSession(
            self.config.session, rng=np.random.default_rng(self.config.seed))
        self._pairer: ScanPairer[str, convert.ScanArrays] = ScanPairer(
            tolerance=self.config.pairing.pose_tolerance, wait=self.config.pairing.pose_wait,
            time_jump=self.config.pairing.time_jump)
        self._publish_lock = threading.Lock()  # map publication vs reset
        self._last_step: dict[str, Any] = {}
        self._last_warn: dict[str, float] = {}
        self._frame_warned: set[str] = set()
        self._state_info: dict[str, Any] = {}  # the last state file written
        self._stop = threading.Event()
        # set by new scans, a resume and the stop: the worker starts its next step at once
        self._wake = threading.Event()
        self._paused = threading.Event()
        self._recorder: record.BagRecorder | None = None
        if self.config.record_bag:
            where = paths.inside(self._output_dir, self.config.record_bag)
            if where.exists():
                msg = f'record_bag {str(where)!r} exists; name a new folder'
                raise ValueError(msg)
            self._recorder = record.BagRecorder(where)
        self._view: LiveView | None = None
        if self.config.foxglove_port:
            try:
                self._view = LiveView.server(self.config.foxglove_port,
                                             self.config.foxglove_host)
            except ViewError as e:
                raise ValueError(str(e)) from None
            self.get_logger().info(f'Foxglove live view on {self._view.where}')

        self._map_pub = self.create_publisher(OccupancyGrid, 'map', LATCHED_QOS)
        self._var_pub = self.create_publisher(OccupancyGrid, 'map_variance', LATCHED_QOS)
        self._meta_pub = self.create_publisher(MapMetaData, 'map_metadata', LATCHED_QOS)
        self._status_pub = self.create_publisher(String, '~/status', LATCHED_QOS)
        self._tf: Any = None  # use_tf: tf2_ros' buffer, and the scans waiting for it
        self._tf_waiting: collections.deque[tuple[str, convert.ScanArrays, float]] = \
            collections.deque()
        if self.config.use_tf:
            self._tf = self._tf_buffer()
        for robot in self.config.robots:
            self.create_subscription(LaserScan, f'{robot}/{self.config.scan_topic}',
                                     functools.partial(self._on_scan, robot), SENSOR_QOS)
            if self._tf is not None:
                continue
            kind = convert.POSE_MESSAGES[self.config.pose_type(robot)]
            self.create_subscription(kind, f'{robot}/{self.config.pose_topic}',
                                     functools.partial(self._on_pose, robot), SENSOR_QOS)
        self.create_service(Trigger, '~/save_map', self._on_save_map)
        self.create_service(Trigger, '~/save_state', self._on_save_state)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self.create_service(SetBool, '~/pause', self._on_pause)
        # Steady timers: on sim time (use_sim_time) a ROS timer would wait for /clock, and
        # pose_wait and ~/status are wall-clock matters.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, self._on_expire_timer, clock=steady)
        self.create_timer(STATUS_PERIOD, self._publish_status, clock=steady)
        if self.session.snapshot is not None:  # resumed: the saved map, before any new data
            self._publish(self.session.snapshot)
        self._worker = threading.Thread(target=self._work, name='mapper-worker', daemon=True)
        self._worker.start()
        self.get_logger().info(
            f'mapping {list(self.config.robots)} with backend {self.config.session.backend!r} '
            f'at {self.config.session.grid.resolution} m, an iteration every '
            f'{self.config.session.online.iteration_period} s')

    # -- parameters -----------------------------------------------------------------------

    def _on_set_parameters(self, changes: list[Parameter]) -> SetParametersResult:
        try:
            config = MapperConfig.from_values(parameters.values(self, PARAMETERS, changes))
        except (ValueError, TypeError) as e:
            return SetParametersResult(successful=False, reason=str(e))
        self.config = config
        pairing = config.pairing
        self._pairer.tolerance, self._pairer.wait = pairing.pose_tolerance, pairing.pose_wait
        self._pairer.time_jump = pairing.time_jump
        self._wake.set()  # a new iteration_period applies from now, not after the old one
        return SetParametersResult(successful=True)

    # -- input callbacks (executor thread): convert and buffer ----------------------------

    def _count(self, key: str, n: int = 1) -> None:
        if n:
            with self._lock:
                self._counts[key] += n

    def _drop(self, reason: str, text: str, n: int = 1) -> None:
        if n <= 0:
            return
        self._count(f'dropped_{reason}', n)
        self._warn(reason, f'dropped {n} message(s) ({reason}): {text}')

    def _warn(self, kind: str, text: str) -> None:
        """Log a warning, at most one of ``kind`` per ``WARN_PERIOD``."""
        now = time.monotonic()
        if now - self._last_warn.get(kind, -math.inf) >= WARN_PERIOD:
            self._last_warn[kind] = now
            self.get_logger().warning(text)

    def _bad_stamp(self, topic: str, stamp_ns: int) -> bool:
        """Drop a message stamped zero or too far from the node's clock; True if dropped."""
        if stamp_ns <= 0:
            self._drop('zero_stamp', f'{topic} stamped {stamp_ns} ns (not set)')
            return True
        skew = self.config.pairing.max_stamp_skew
        now = self.get_clock().now().nanoseconds
        # a node on sim time reads 0 until the first /clock: nothing to compare with yet
        if skew > 0 and now > 0 and abs(stamp_ns - now) > skew * 1e9:
            ahead = (stamp_ns - now) / 1e9
            self._drop('stamp_out_of_range',
                       f'{topic} stamped {ahead:+.6g} s from the node clock, more than '
                       f'max_stamp_skew {skew:g} s (bags: play with --clock and set '
                       'use_sim_time)')
            return True
        return False

    def _paired(self, robot: str, ready: list[tuple[convert.ScanArrays,
                                                    tuple[float, float, float]]],
                dropped: int, jumps: tuple[int, int]) -> None:
        if self._pairer.jumps > jumps[0]:
            self._count('time_jumps', self._pairer.jumps - jumps[0])
            self.get_logger().warning(
                f'{robot}: time jumped back by more than time_jump '
                f'{self._pairer.time_jump:g} s; cleared its poses and waiting scans')
            self._drop('time_jump', f'{robot}/scan waiting for a pose when time jumped back',
                       self._pairer.jump_drops - jumps[1])
        self._drop('no_pose', f'{robot}/scan without a pose to pair with', dropped)
        self._buffer(robot, ready)

    def _on_scan(self, robot: str, msg: LaserScan) -> None:
        self._count('scans_received')
        self._show(f'/{robot}/{self.config.scan_topic}', msg, time.time_ns())
        try:
            scan = convert.laserscan_to_arrays(msg, max_beams=self.config.max_beams)
        except convert.ConversionError as e:
            self._drop('malformed_scan', f'{robot}/scan: {e}')
            return
        if self._bad_stamp(f'{robot}/scan', scan.stamp_ns):
            return
        if self._tf is not None:
            self._tf_waiting.append((robot, scan, time.monotonic()))
            self._tf_retry()
            return
        jumps = self._pairer.jumps, self._pairer.jump_drops
        ready, dropped = self._pairer.add_scan(robot, scan.stamp_ns, scan, time.monotonic())
        self._paired(robot, ready, dropped, jumps)

    def _on_pose(self, robot: str, msg: Any) -> None:
        self._count('poses_received')
        self._show(f'/{robot}/{self.config.pose_topic}', msg, time.time_ns())
        try:
            stamp, pose = convert.pose_to_xyyaw(msg)
        except convert.ConversionError as e:
            self._drop('malformed_pose', f'{robot}/pose: {e}')
            return
        frame = msg.header.frame_id.lstrip('/')
        if frame != self.config.map_frame:
            self._count('dropped_pose_frame')
            if robot not in self._frame_warned:  # once per robot: a setting, not a glitch
                self._frame_warned.add(robot)
                self.get_logger().warning(
                    f'{robot}/{self.config.pose_topic}: poses in frame {frame!r}, not the map '
                    f'frame {self.config.map_frame!r}: dropped (counted as dropped_pose_frame)')
            return
        if self.config.pose_type(robot) != 'PoseStamped':  # the base's: the laser on it
            pose = se2.compose(pose, self.config.laser_offset)
        if self._bad_stamp(f'{robot}/pose', stamp):
            return
        jumps = self._pairer.jumps, self._pairer.jump_drops
        ready, dropped = self._pairer.add_pose(robot, stamp, pose, time.monotonic())
        self._paired(robot, ready, dropped, jumps)

    # -- use_tf: poses from tf2_ros (a full ROS 2 install) -------------------------------

    def _tf_buffer(self) -> Any:
        """Return a tf2_ros buffer with its listener; refuse use_tf where tf2_ros is missing."""
        try:
            import tf2_ros  # type: ignore[import-not-found]  # a full ROS 2 install only
        except ImportError:
            msg = 'use_tf: true needs tf2_ros, which comes with a full ROS 2 install (it is ' \
                  'not on PyPI); without one, publish a pose topic (pose_types)'
            raise ValueError(msg) from None
        buffer = tf2_ros.Buffer()
        self._tf_listener = tf2_ros.TransformListener(buffer, self)
        self._tf_errors = (tf2_ros.LookupException, tf2_ros.ConnectivityException,
                           tf2_ros.ExtrapolationException)
        return buffer

    def _tf_retry(self) -> None:
        """Pair the scans waiting for tf with their transform; drop those that waited too long."""
        from rclpy.time import Time

        wait = self.config.pairing.pose_wait
        now = time.monotonic()
        keep: collections.deque[tuple[str, convert.ScanArrays, float]] = collections.deque()
        while self._tf_waiting:
            robot, scan, since = self._tf_waiting.popleft()
            try:
                t = self._tf.lookup_transform(self.config.map_frame, scan.frame_id,
                                              Time(nanoseconds=scan.stamp_ns))
            except self._tf_errors:
                if now - since > wait:
                    self._drop('no_transform', f'{robot}/scan: no transform from '
                               f'{self.config.map_frame!r} to {scan.frame_id!r} within {wait} s')
                else:
                    keep.append((robot, scan, since))
                continue
            q = t.transform.rotation
            pose = (float(t.transform.translation.x), float(t.transform.translation.y),
                    se2.yaw_of(q.x, q.y, q.z, q.w))
            self._buffer(robot, [(scan, pose)])
        self._tf_waiting = keep

    def _on_expire_timer(self) -> None:
        if self._tf is not None:
            self._tf_retry()
            return
        wait = self.config.pairing.pose_wait
        self._drop('no_pose', f'scan waited more than {wait} s for a pose',
                   self._pairer.expire(time.monotonic()))

    def _buffer(self, robot: str, ready: list[tuple[convert.ScanArrays,
                                                    tuple[float, float, float]]]) -> None:
        # inf: free to the scan's range_max, which add_scan spells None
        seen = self.config.session.observations  # dynamic: the latest parameters
        no_return = unlimited_as_none(seen.no_return_range)
        for scan, pose in ready:
            try:
                n = self.session.add_scan(pose, scan.angles, scan.ranges,
                                          range_min=scan.range_min, range_max=scan.range_max,
                                          stamp_ns=scan.stamp_ns,
                                          beam_stride=seen.beam_stride,
                                          no_return_range=no_return)
            except (ObservationError, SessionError) as e:
                self._drop('malformed_scan', f'{robot}/scan: {e}')
                continue
            self._count('scans_buffered')
            self._count('beams_buffered', n)
            self._wake.set()  # a scan does not wait for the iteration period

    # -- whole state (save, checkpoints, resume) ------------------------------------------

    def _state_path(self) -> pathlib.Path:
        return paths.inside(self._output_dir, self.config.state_file)

    def _resumed(self) -> MappingSession | None:
        """Return the session saved in ``state_file`` with ``resume``, or None."""
        if not self.config.resume:
            return None
        path = self._state_path()
        if not path.exists():
            self.get_logger().info(f'resume: no state file {path}; starting empty')
            return None
        try:
            session = state.read_state(path, self.config.session)
        except OSError as e:
            msg = f'resume: cannot read {path}: {e}'
            raise ValueError(msg) from None
        snap = session.snapshot
        # the counters go on from the saved ones: drops before the stop are not forgotten
        counts = session.notes.get('node_counts')
        if isinstance(counts, dict):
            self._counts.update({str(k): int(v) for k, v in counts.items()})
        self._resumed_from = {'path': str(path),
                              'scans': 0 if snap is None else snap.stats.n_scans}
        self.get_logger().info(
            f'resumed from {path}: {self._resumed_from["scans"]} scans, '
            f'{session.pending_beams} beams buffered')
        return session

    def _save_state(self, why: str, wait: float | None = None) -> tuple[bool, str]:
        """Write the whole state to ``state_file``; return (success, message)."""
        try:
            path = self._state_path()
        except paths.PathError as e:
            return False, f'refused: {e}'
        with self._lock:
            self.session.notes['node_counts'] = dict(self._counts)
        try:
            size = state.write_state(path, self.session, timeout=wait)
        except TimeoutError as e:
            return False, f'busy: {e}; try again (checkpoints and the shutdown wait for it)'
        except OSError as e:
            self._count('state_save_errors')
            return False, f'saving failed: {e}'
        snap = self.session.snapshot
        with self._lock:
            self._counts['states_saved'] += 1
            self._state_info = {'path': str(path), 'bytes': size, 'why': why,
                                'scans': 0 if snap is None else snap.stats.n_scans}
        return True, json.dumps(self._state_info)

    def _on_save_state(self, request: Trigger.Request, response: Trigger.Response
                       ) -> Trigger.Response:
        # The executor's thread: waiting longer for a step would hold the scans back.
        response.success, response.message = self._save_state('service', SAVE_WAIT)
        if response.success:
            self.get_logger().info(f'saved the state: {response.message}')
        return response

    # -- services -------------------------------------------------------------------------

    def _on_save_map(self, request: Trigger.Request, response: Trigger.Response
                     ) -> Trigger.Response:
        snap = self.session.snapshot
        if snap is None:
            response.success, response.message = False, 'no map yet'
            return response
        config = self.config
        try:
            stem = paths.inside(self._output_dir, config.map_save_path)
            for path in dataclasses.astuple(maps.SavedMap.of(stem)):
                paths.inside(self._output_dir, path.relative_to(self._output_dir))
        except paths.PathError as e:
            response.success, response.message = False, f'refused: {e}'
            return response
        try:
            saved = maps.save_map(stem, snap.grid, snap.prob, snap.var,
                                  unknown=snap.var >= config.unknown_variance,
                                  var_max=config.variance_scale)
        except (OSError, maps.MapIOError) as e:
            response.success, response.message = False, f'saving failed: {e}'
            return response
        response.success = True
        response.message = json.dumps({k: str(v) for k, v in
                                       dataclasses.asdict(saved).items()})
        self.get_logger().info(f'saved the map to {saved.yaml}')
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response
                  ) -> Trigger.Response:
        with self._publish_lock:
            old = self.session.snapshot
            self.session.reset()
            self._wake.set()
            self._pairer.clear()
            with self._lock:
                self._last_step = {}
                self._counts['resets'] += 1
            if old is not None:
                # Late subscribers must not get the forgotten map: latch an all-unknown one.
                stamp = self.get_clock().now().nanoseconds
                self._map_pub.publish(convert.grid_to_occupancy(
                    old.grid, np.full(old.grid.shape, -1, dtype=np.int8), stamp_ns=stamp,
                    frame_id=self.config.map_frame))
                self._var_pub.publish(convert.grid_to_occupancy(
                    old.grid, np.full(old.grid.shape, 100, dtype=np.int8), stamp_ns=stamp,
                    frame_id=self.config.map_frame))
        self._publish_status()
        response.success, response.message = True, 'map reset'
        return response

    def _on_pause(self, request: SetBool.Request, response: SetBool.Response
                  ) -> SetBool.Response:
        if request.data:
            self._paused.set()
        else:
            self._paused.clear()
            self._wake.set()
        response.success = True
        response.message = 'paused' if request.data else 'running'
        self._publish_status()
        return response

    # -- the worker thread ----------------------------------------------------------------

    def _work(self) -> None:
        next_start = time.monotonic()
        # publish_period: a step's map waits until the period since the last publication has
        # passed (a converged map goes out at once); a newer step's map replaces it.
        held: Snapshot | None = None
        last_publication = -math.inf
        failures = self.session.failure_counts
        checkpoint_at, checkpointed = time.monotonic(), self.session.snapshot
        while not self._sleep_until(next_start):
            online = self.config.session.online
            next_start = time.monotonic() + online.iteration_period
            period = self.config.checkpoint_period
            if period > 0 and time.monotonic() - checkpoint_at >= period:
                snap = self.session.snapshot
                if snap is not None and snap is not checkpointed:
                    ok, message = self._save_state('checkpoint')
                    if not ok:
                        self._warn('checkpoint', f'checkpoint failed: {message}')
                    checkpointed = snap
                checkpoint_at = time.monotonic()
                next_start = min(next_start, checkpoint_at + period)
            if held is not None and (held.stats.converged or time.monotonic()
                                     - last_publication >= online.publish_period):
                self._publish(held)
                held, last_publication = None, time.monotonic()
            if self._paused.is_set() or self.session.idle:
                # what ends it wakes the worker (a scan, a resume, a reset, a parameter): it
                # only looks again now and then, and does not spin at iteration_period 0
                next_start = time.monotonic() + max(online.iteration_period, IDLE_POLL)
                if held is not None:  # wake when the held map is due
                    next_start = min(next_start, last_publication + online.publish_period)
                if period > 0:
                    next_start = min(next_start, checkpoint_at + period)
                continue
            try:
                snap = self.session.step(should_stop=self._stop.is_set)
                if self._stop.is_set():  # shutting down: the node may be gone already
                    return
                if snap is not None:
                    held = snap
                    if (snap.stats.converged or time.monotonic() - last_publication
                            >= online.publish_period):
                        self._publish(snap)
                        held, last_publication = None, time.monotonic()
            # Keep mapping whatever one iteration raised: the map built so far survives.
            except Exception as e:  # noqa: B902
                if self._stop.is_set() or not rclpy.ok():
                    return
                self._count('iteration_errors')
                self.get_logger().error(f'iteration failed: {type(e).__name__}: {e}; the '
                                        'model is built again from the data at the next step')
            now_failures = self.session.failure_counts
            if now_failures[0] > failures[0]:
                self.get_logger().error(
                    f'dropped {now_failures[0] - failures[0]} scan(s) whose integration failed; '
                    'the rest of their batch is mapped')
            failures = now_failures
            due = self.session.pending_due_at  # scans came during the step: take them
            if due is not None:                 # as soon as they are due
                next_start = min(next_start, due)

    def _sleep_until(self, start: float) -> bool:
        """Wait until ``start`` [monotonic s] or a wake-up; return whether to stop."""
        self._wake.wait(max(0.0, start - time.monotonic()))
        self._wake.clear()  # what woke it is read next (the session's pending beams)
        return self._stop.is_set()

    def _publish(self, snap: Snapshot) -> None:
        config = self.config
        stamp = snap.stamp_ns or self.get_clock().now().nanoseconds
        values = maps.occupancy_values(snap.prob, snap.var >= config.unknown_variance)
        grid_msg = convert.grid_to_occupancy(snap.grid, values, stamp_ns=stamp,
                                             frame_id=config.map_frame)
        var_msg = convert.grid_to_occupancy(
            snap.grid, convert.variance_values(snap.var, var_max=config.variance_scale),
            stamp_ns=stamp, frame_id=config.map_frame)
        stats = snap.stats
        last_step = {
            'iteration': stats.iteration, 'since_data': stats.since_data,
            'scans_integrated': stats.n_scans, 'beams_integrated': stats.n_beams,
            'observations': stats.n_observations, 'experts': stats.n_experts,
            'change': stats.change if math.isfinite(stats.change) else None,
            'converged': stats.converged, 'stamp_ns': stamp,
            'timings': stats.timings, 'units_swept': stats.n_swept,
            'cells_predicted': stats.n_predicted,
            'grid': {'width': snap.grid.width, 'height': snap.grid.height,
                     'origin': [snap.grid.origin_x, snap.grid.origin_y],
                     'resolution': snap.grid.resolution},
        }
        with self._publish_lock:
            # A reset between the step and here made this map stale: never latch it.
            if snap is not self.session.snapshot:
                return
            with self._lock:
                self._last_step = last_step
            self._map_pub.publish(grid_msg)
            self._var_pub.publish(var_msg)
            self._meta_pub.publish(grid_msg.info)
            self._record(stamp, (self._map_pub, grid_msg), (self._var_pub, var_msg))
        self._publish_status()

    def _show(self, topic: str, msg: Any, stamp: int) -> None:
        """Log a message to the Foxglove view (``foxglove_port``), when it is on."""
        view = self._view
        if view is not None:
            view.log_cdr(topic, record.message_type(msg), serialize_message(msg), stamp)

    def _record(self, stamp: int, *published: tuple[Any, Any]) -> None:
        """Write published messages to ``record_bag``; a failed write stops the recording."""
        if self._view is not None:
            for pub, msg in published:
                self._show(pub.topic_name, msg, stamp)
        recorder = self._recorder
        if recorder is None:
            return
        try:
            for pub, msg in published:
                recorder.write(pub.topic_name, msg, stamp)
        except Exception as e:  # noqa: B902 -- a full disk must not stop the mapping
            self._recorder = None
            self._count('record_errors')
            self.get_logger().error(f'record_bag: writing failed, recording stopped: {e}')
            recorder.close()

    def status(self) -> dict[str, Any]:
        """Return the counters published on ``~/status``."""
        with self._lock:
            out: dict[str, Any] = dict(self._counts)
            out.update(self._last_step)
        out.setdefault('scans_integrated', 0)
        out.setdefault('converged', False)
        out['paused'] = self._paused.is_set()
        out['pending_beams'] = self.session.pending_beams
        # the admission rule's counts since the start or the last reset
        (out['beams_offered'], out['beams_admitted'],
         out['beams_rejected']) = self.session.admission_counts
        out['waiting_for_pose'] = self._pairer.waiting
        # scans whose integration failed (dropped alone) and models built again after one
        out['dropped_failed_scan'], out['rebuilds'] = self.session.failure_counts
        out['backend'] = self.config.session.backend
        out['clock_ns'] = self.get_clock().now().nanoseconds  # /clock with use_sim_time
        with self._lock:
            out['state'] = dict(self._state_info)
        out['resumed'] = self._resumed_from  # {} when the session started empty
        return out

    def _publish_status(self) -> None:
        if rclpy.ok(context=self.context):
            msg = String(data=json.dumps(self.status(), sort_keys=True))
            self._status_pub.publish(msg)
            self._show(self._status_pub.topic_name, msg, time.time_ns())

    def close(self, timeout: float = SHUTDOWN_WAIT) -> bool:
        """
        Stop the worker thread; wait at most ``timeout`` [s] for the step it is in.

        A step may run for minutes inside one phase (a large batch joining, experts training)
        where it cannot poll the stop: the node does not wait for it. The worker is a daemon
        thread, so the process ends with it; what the step was doing is lost, what was mapped
        before is not touched (no file is written by a step). Returns False when the step was
        abandoned (:func:`~imgp_mapping.ros.spin.spin_node` then ends the process at once).
        """
        self._stop.set()
        self._wake.set()
        if self._worker.is_alive():
            self._worker.join(timeout)
        if self._recorder is not None:  # the bag is finished even after an abandoned step
            self._recorder.close()
        if self._view is not None:
            self._view.close()
        if self._worker.is_alive():
            self.get_logger().warning('shutting down in the middle of a step: it is '
                                      'abandoned; the state is not saved (the last '
                                      'checkpoint stands)')
            return False
        if self.session.snapshot is not None:  # the state saves on a clean shutdown
            ok, message = self._save_state('shutdown')
            log = self.get_logger().info if ok else self.get_logger().error
            log(f'state at shutdown: {message}')
        return True


def main(argv: Sequence[str] | None = None) -> int:
    """Run the mapper node until Ctrl-C; ROS arguments (``--ros-args ...``) pass through."""
    return spin_node(MapperNode, name='mapper', argv=argv,
                     config_errors=(ValueError,), error_prefix='invalid configuration: ')


if __name__ == '__main__':
    sys.exit(main())
