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
Pairing scans with poses: exact stamps, or interpolation between the two poses around a scan.

A scan may arrive before its pose. :class:`ScanPairer` holds it until the poses on both sides
of its stamp are known, each within a tolerance, and never extrapolates; :class:`PoseBuffer`
keeps the recent poses of one robot by stamp. A robot's time that jumps back (a bag played in a
loop, a simulator restarted) clears its poses and waiting scans, as tf clears its buffer, so
that the new stream's scans are not paired with the old one's poses, nor refused for them.

"""

from __future__ import annotations

import bisect
import collections
import math
from typing import Generic, Hashable, Literal, TypeVar

__all__ = ['PairingError', 'PoseBuffer', 'ScanPairer', 'interpolate_pose']


class PairingError(ValueError):
    """Invalid pairing options."""


def interpolate_pose(p0: tuple[float, float, float], p1: tuple[float, float, float],
                     w: float) -> tuple[float, float, float]:
    """Interpolate poses ``(x, y, yaw)`` at weight ``w`` in [0, 1], yaw along the shorter arc."""
    dyaw = math.atan2(math.sin(p1[2] - p0[2]), math.cos(p1[2] - p0[2]))
    yaw = p0[2] + w * dyaw
    return (p0[0] + w * (p1[0] - p0[0]), p0[1] + w * (p1[1] - p0[1]),
            math.atan2(math.sin(yaw), math.cos(yaw)))


class PoseBuffer:
    """
    The recent poses of one robot, by stamp.

    Parameters
    ----------
    capacity
        poses kept; the oldest are dropped first.

    """

    def __init__(self, *, capacity: int = 2000) -> None:
        if capacity < 2:
            msg = f'capacity must be >= 2, got {capacity!r}'
            raise PairingError(msg)
        self._capacity = capacity
        self._stamps: list[int] = []
        self._poses: list[tuple[float, float, float]] = []

    def __len__(self) -> int:
        return len(self._stamps)

    def add(self, stamp_ns: int, pose: tuple[float, float, float]) -> None:
        """Insert a pose (a pose with an existing stamp replaces it)."""
        i = bisect.bisect_left(self._stamps, stamp_ns)
        if i < len(self._stamps) and self._stamps[i] == stamp_ns:
            self._poses[i] = pose
            return
        self._stamps.insert(i, stamp_ns)
        self._poses.insert(i, pose)
        if len(self._stamps) > self._capacity:
            del self._stamps[0], self._poses[0]

    def lookup(self, stamp_ns: int, tolerance_ns: int
               ) -> tuple[Literal['ok', 'wait', 'never'], tuple[float, float, float] | None]:
        """
        Return the pose at ``stamp_ns``: exact, or interpolated between its neighbours.

        Both neighbours must lie within ``tolerance_ns`` of the stamp; nothing is
        extrapolated.

        Returns
        -------
        status, pose
            ``('ok', pose)``; ``('wait', None)`` when a later pose may still make it
            possible; ``('never', None)`` when no later pose can.

        """
        stamps = self._stamps
        i = bisect.bisect_left(stamps, stamp_ns)
        if i < len(stamps) and stamps[i] == stamp_ns:
            return 'ok', self._poses[i]
        if i == len(stamps):
            return 'wait', None
        if i == 0:
            return 'never', None
        t0, t1 = stamps[i - 1], stamps[i]
        if stamp_ns - t0 > tolerance_ns or t1 - stamp_ns > tolerance_ns:
            return 'never', None
        w = (stamp_ns - t0) / (t1 - t0)
        return 'ok', interpolate_pose(self._poses[i - 1], self._poses[i], w)


K = TypeVar('K', bound=Hashable)
P = TypeVar('P')


class ScanPairer(Generic[K, P]):
    """
    Pair scans of several robots with their poses; scans may arrive before their poses.

    Not thread-safe: call from one thread (the executor's).

    Parameters
    ----------
    tolerance
        largest gap between a scan and each pose it is interpolated from [s].
    wait
        how long a scan waits for its pose before it is dropped [s] (wall time).
    max_waiting
        scans held per robot; the oldest is dropped beyond it.
    time_jump
        a pose stamped more than this before the robot's newest pose, or a scan more than
        this before its newest scan [s], is a jump back in time: the robot's poses and
        waiting scans are forgotten, :attr:`jumps` counts it and :attr:`jump_drops` the
        waiting scans it dropped (not in the ``dropped`` that ``add_*`` return); 0: never.

    """

    def __init__(self, *, tolerance: float, wait: float, max_waiting: int = 100,
                 time_jump: float = 0.0) -> None:
        self.tolerance = tolerance
        self.wait = wait
        self.time_jump = time_jump
        self._max_waiting = max_waiting
        self._poses: dict[K, PoseBuffer] = {}
        self._waiting: dict[K, collections.deque[tuple[float, int, P]]] = {}
        self._newest: dict[tuple[K, str], int] = {}
        #: jumps back in time seen so far, and the waiting scans they dropped
        self.jumps = 0
        self.jump_drops = 0

    def _jumped(self, robot: K, kind: str, stamp_ns: int) -> None:
        """Clear ``robot`` if ``stamp_ns`` jumps back (:attr:`jumps`, :attr:`jump_drops`)."""
        newest = self._newest.get((robot, kind))
        self._newest[robot, kind] = stamp_ns if newest is None else max(newest, stamp_ns)
        if newest is None or self.time_jump <= 0 or \
                newest - stamp_ns <= int(round(self.time_jump * 1e9)):
            return
        self.jumps += 1
        self.jump_drops += len(self._waiting.pop(robot, ()))
        self._poses.pop(robot, None)
        for key in ((robot, 'pose'), (robot, 'scan')):
            self._newest.pop(key, None)
        self._newest[robot, kind] = stamp_ns

    def add_pose(self, robot: K, stamp_ns: int, pose: tuple[float, float, float],
                 now: float) -> tuple[list[tuple[P, tuple[float, float, float]]], int]:
        """Store a pose; return the waiting scans it completes and how many were dropped."""
        self._jumped(robot, 'pose', stamp_ns)
        self._poses.setdefault(robot, PoseBuffer()).add(stamp_ns, pose)
        return self._retry(robot, now)

    def add_scan(self, robot: K, stamp_ns: int, payload: P, now: float
                 ) -> tuple[list[tuple[P, tuple[float, float, float]]], int]:
        """Queue a scan; return the scans now paired (payload, pose) and how many were dropped."""
        self._jumped(robot, 'scan', stamp_ns)
        dropped = 0
        queue = self._waiting.setdefault(robot, collections.deque())
        queue.append((now, stamp_ns, payload))
        while len(queue) > self._max_waiting:
            queue.popleft()
            dropped += 1
        ready, more = self._retry(robot, now)
        return ready, dropped + more

    def expire(self, now: float) -> int:
        """Drop scans that waited longer than ``wait``; return how many."""
        dropped = 0
        for robot in list(self._waiting):
            dropped += self._retry(robot, now)[1]
        return dropped

    @property
    def waiting(self) -> int:
        """Return the number of scans waiting for a pose."""
        return sum(len(q) for q in self._waiting.values())

    def clear(self) -> None:
        """Forget waiting scans (poses are kept)."""
        self._waiting.clear()

    def _retry(self, robot: K, now: float
               ) -> tuple[list[tuple[P, tuple[float, float, float]]], int]:
        queue = self._waiting.get(robot)
        if not queue:
            return [], 0
        buffer = self._poses.get(robot)
        tol = int(round(self.tolerance * 1e9))
        ready: list[tuple[P, tuple[float, float, float]]] = []
        keep: collections.deque[tuple[float, int, P]] = collections.deque()
        dropped = 0
        for arrived, stamp, payload in queue:
            status, pose = ('wait', None) if buffer is None else buffer.lookup(stamp, tol)
            if status == 'ok' and pose is not None:
                ready.append((payload, pose))
            elif status == 'never' or now - arrived > self.wait:
                dropped += 1
            else:
                keep.append((arrived, stamp, payload))
        self._waiting[robot] = keep
        return ready, dropped
