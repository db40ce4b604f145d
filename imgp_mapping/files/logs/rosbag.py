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
rosbag2 bags (sqlite3 or MCAP storage) as scan logs, read and written with ``rosbags``.

No ROS install is needed: `rosbags <https://gitlab.com/ternaris/rosbags>`_ reads and writes
both storages and carries the Jazzy message definitions (``tf2_msgs/msg/TFMessage``
included). A bag is a folder with ``metadata.yaml`` (what ``ros2 bag record`` writes) or a
single ``.mcap`` file.

Reading (:func:`read_bag`): the scans are the ``sensor_msgs/LaserScan`` messages of the
``scan_topics`` (default: every topic of that type; several robots are several topics), in
the order of their stamps. Each scan's pose is the laser's in ``map_frame``, at the scan's
``header.stamp``:

- from ``/tf`` and ``/tf_static`` in the bag (the default): the chain of transforms from
  ``map_frame`` down to the scan's ``header.frame_id`` (e.g. map -> odom -> base_link ->
  laser), each dynamic one interpolated between the two transforms around the stamp (the
  position linearly, the heading along the shorter arc), as ``tf2`` does; a stamp before the
  first or after the last transform of an edge takes that transform when it is within
  ``tolerance``;
- or from ``pose_topics`` (``geometry_msgs/PoseStamped``, ``PoseWithCovarianceStamped`` or
  ``nav_msgs/Odometry``: the base's pose in ``map_frame``, as AMCL's ``amcl_pose`` or
  slam_toolbox's ``pose``), interpolated the same way and composed with the base-to-laser
  transform: ``laser_offset`` ``(x, y, yaw)`` when given, else the chain from ``base_frame``
  (an ``Odometry``'s ``child_frame_id`` when it has one) to the scan's frame in the bag's tf.

The mapping is 2-D: every transform is taken as its projection on the plane (x, y and the
rotation about z). Scans whose pose cannot be found are dropped and counted by reason in the
log's ``notes`` (``no_transform``: the frames are not connected; ``tf_out_of_range``: the
stamp lies outside the transforms by more than ``tolerance``; ``no_pose``: likewise for
``pose_topics``; ``malformed_scan``: fields no laser sends). A topic or frame that is not in
the bag at all is a :class:`BagError` that lists the bag's topics and frames.

Writing (:func:`write_bag`, ``log-to-bag``): a log's scans as ``LaserScan`` on ``/scan`` in
frame ``laser``, ``/tf`` with map -> odom -> base_link at every scan (the log's odometry as
odom -> base_link, and map -> odom such that map -> base_link is the corrected pose) and
``/tf_static`` with base_link -> laser (``laser_offset``).

"""

from __future__ import annotations

import bisect
import collections
from dataclasses import dataclass, field
import functools
import math
import os
import pathlib
from typing import Any, Iterable, Mapping, Sequence

from imgp_mapping.files.logs.base import LogError, LogScan
from imgp_mapping.geometry.se2 import compose, inverse, Pose2, yaw_of
import numpy as np
from numpy.typing import NDArray

__all__ = ['BagError', 'BagLog', 'LASERSCAN', 'POSE_TYPES', 'SUFFIXES', 'TFMESSAGE',
           'Transforms', 'compose', 'inverse', 'read_bag', 'sniff', 'typestore', 'write_bag']

SUFFIXES: tuple[str, ...] = ('.mcap', '.db3')
LASERSCAN = 'sensor_msgs/msg/LaserScan'
TFMESSAGE = 'tf2_msgs/msg/TFMessage'
POSE_TYPES: tuple[str, ...] = ('geometry_msgs/msg/PoseStamped',
                               'geometry_msgs/msg/PoseWithCovarianceStamped',
                               'nav_msgs/msg/Odometry')
STORAGES: tuple[str, ...] = ('mcap', 'sqlite3')


class BagError(LogError):
    """A bag that cannot be read as asked (a missing topic or frame, a foreign file)."""


def sniff(path: str | os.PathLike[str]) -> bool:
    """Return True for a rosbag2 folder (``metadata.yaml``) or a file ending in ``.mcap``."""
    p = pathlib.Path(path)
    return (p.is_dir() and (p / 'metadata.yaml').is_file()) or \
        (p.is_file() and p.suffix == '.mcap')


def _stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _frame(name: str) -> str:
    return name[1:] if name.startswith('/') else name


class _Track:
    """Stamped planar poses of one thing, looked up at a stamp by interpolation."""

    def __init__(self) -> None:
        self._items: list[tuple[int, Pose2]] = []
        self._stamps: list[int] = []

    def add(self, stamp_ns: int, pose: Pose2) -> None:
        self._items.append((stamp_ns, pose))

    def finish(self) -> None:
        self._items.sort(key=lambda item: item[0])
        self._stamps = [s for s, _ in self._items]

    def __len__(self) -> int:
        return len(self._items)

    def at(self, stamp_ns: int, tolerance_ns: int) -> Pose2 | None:
        """Return the pose at ``stamp_ns`` (interpolated), or None outside the track."""
        stamps, items = self._stamps, self._items
        i = bisect.bisect_left(stamps, stamp_ns)
        if i < len(stamps) and stamps[i] == stamp_ns:
            return items[i][1]
        if i == 0 or i == len(stamps):
            if not stamps:
                return None
            near = items[0] if i == 0 else items[-1]
            return near[1] if abs(near[0] - stamp_ns) <= tolerance_ns else None
        (t0, a), (t1, b) = items[i - 1], items[i]
        u = (stamp_ns - t0) / (t1 - t0)
        return (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]),
                math.remainder(a[2] + u * math.remainder(b[2] - a[2], 2 * math.pi),
                               2 * math.pi))


class Transforms:
    """
    A bag's transform tree, projected on the plane: static and dynamic edges.

    Each frame has one parent (tf's rule); :meth:`lookup` chains the edges from a frame up
    to an ancestor at a stamp.
    """

    def __init__(self) -> None:
        self._parent: dict[str, str] = {}
        self._static: dict[str, Pose2] = {}
        self._dynamic: dict[str, _Track] = collections.defaultdict(_Track)

    def add(self, parent: str, child: str, stamp_ns: int, pose: Pose2, *, static: bool) -> None:
        """Add the transform of ``child`` in ``parent`` (a later parent replaces one before)."""
        parent, child = _frame(parent), _frame(child)
        self._parent[child] = parent
        if static:
            self._static[child] = pose
        else:
            self._dynamic[child].add(stamp_ns, pose)

    def finish(self) -> None:
        """Sort the dynamic edges by stamp (call once everything is added)."""
        for track in self._dynamic.values():
            track.finish()

    @property
    def frames(self) -> list[str]:
        """Return every frame named, sorted."""
        return sorted(set(self._parent) | set(self._parent.values()))

    def chain(self, target: str, source: str) -> list[str] | None:
        """Return the frames from ``source`` up to ``target`` (excluded), or None."""
        out: list[str] = []
        frame = _frame(source)
        target = _frame(target)
        while frame != target:
            if frame in out or frame not in self._parent:
                return None
            out.append(frame)
            frame = self._parent[frame]
        return out

    def lookup(self, target: str, source: str, stamp_ns: int, tolerance_ns: int
               ) -> Pose2 | str:
        """
        Return the pose of ``source`` in ``target`` at ``stamp_ns``, or why not.

        Why not: ``'no_transform'`` (``target`` is not above ``source`` in the tree) or
        ``'tf_out_of_range'`` (an edge has no transform within ``tolerance_ns`` of it).
        """
        frames = self.chain(target, source)
        if frames is None:
            return 'no_transform'
        pose: Pose2 = (0.0, 0.0, 0.0)
        for frame in frames:
            edge = self._static.get(frame)
            if edge is None:
                edge = self._dynamic[frame].at(stamp_ns, tolerance_ns)
                if edge is None:
                    return 'tf_out_of_range'
            pose = compose(edge, pose)
        return pose


# -- reading ------------------------------------------------------------------------------

@dataclass
class BagLog:
    """The scans of a bag (:class:`~imgp_mapping.files.logs.base.ScanLog`)."""

    path: str
    scans: Sequence[LogScan]
    notes: Mapping[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        """Return the number of scans."""
        return len(self.scans)


@functools.lru_cache(maxsize=1)
def typestore() -> Any:
    """Return rosbags' typestore of the ROS 2 Jazzy messages (built once)."""
    from rosbags.typesys import get_typestore, Stores

    return get_typestore(Stores.ROS2_JAZZY)


def _pose_of(msg: Any, msgtype: str) -> Pose2:
    # PoseStamped holds a Pose, the other two a PoseWithCovariance
    pose = msg.pose if msgtype == POSE_TYPES[0] else msg.pose.pose
    q = pose.orientation
    return float(pose.position.x), float(pose.position.y), yaw_of(q.x, q.y, q.z, q.w)


def _transform_pose(t: Any) -> Pose2:
    q = t.rotation
    return float(t.translation.x), float(t.translation.y), yaw_of(q.x, q.y, q.z, q.w)


@dataclass
class _RawScan:
    stamp_ns: int
    frame: str
    topic: str
    angle_min: float
    angle_increment: float
    ranges: NDArray[np.float64]
    range_min: float
    range_max: float


def _listing(topics: Mapping[str, str], frames: Iterable[str]) -> str:
    listed = ', '.join(f'{t} ({ty})' for t, ty in sorted(topics.items())) or 'none'
    return f'the bag has the topics {listed}; the frames {sorted(frames) or "none"}'


def read_bag(path: str | os.PathLike[str], *, scan_topics: Sequence[str] = (),
             map_frame: str = 'map', pose_topics: Sequence[str] = (),
             base_frame: str = 'base_link',
             laser_offset: Sequence[float] | None = None, tolerance: float = 0.1) -> BagLog:
    """
    Read the scans of a bag with the laser's pose of each (module docstring).

    Parameters
    ----------
    path
        a rosbag2 folder (sqlite3 or MCAP storage) or a single ``.mcap`` file.
    scan_topics
        the ``LaserScan`` topics; empty: every topic of that type.
    map_frame
        the frame the poses are in.
    pose_topics
        pose topics of a type in :data:`POSE_TYPES` (the base's pose): one for every scan
        topic, or one per scan topic in their order (several robots); empty: tf.
    base_frame
        the frame the pose topic's poses are of, for the base-to-laser chain in tf.
    laser_offset
        ``(x [m], y [m], yaw [rad])`` of the laser in the base frame; None: from tf.
    tolerance
        how far a stamp may lie outside the transforms or poses around it [s].

    Raises
    ------
    BagError
        a file that is not a bag, a topic or frame that is not in it (the message lists
        the bag's topics and frames).

    """
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import ReaderError

    tol = int(round(tolerance * 1e9))
    tf = Transforms()
    tracks: dict[str, _Track] = collections.defaultdict(_Track)
    raw: list[_RawScan] = []
    dropped: collections.Counter[str] = collections.Counter()
    children: dict[str, str] = {}  # an Odometry's child_frame_id, by pose topic
    try:
        reader = AnyReader([pathlib.Path(path)], default_typestore=typestore())
        reader.open()
    except (ReaderError, OSError, ValueError) as e:
        msg = f'cannot read {os.fspath(path)!r} as a rosbag2 bag: {e}'
        raise BagError(msg) from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        wanted = list(scan_topics) or sorted(t for t, ty in topics.items() if ty == LASERSCAN)
        if not wanted:
            msg = f'no sensor_msgs/msg/LaserScan topic: {_listing(topics, ())}'
            raise BagError(msg)
        for topic in wanted:
            if topics.get(topic) != LASERSCAN:
                msg = f'scan topic {topic!r} is not a LaserScan topic of the bag: ' \
                      f'{_listing(topics, ())}'
                raise BagError(msg)
        if len(pose_topics) not in (0, 1, len(wanted)):
            msg = f'give one pose topic for every scan topic, or one per scan topic ' \
                  f'({len(wanted)}: {wanted}), not {len(pose_topics)}'
            raise BagError(msg)
        for pose_topic in pose_topics:
            if topics.get(pose_topic) not in POSE_TYPES:
                msg = f"pose topic {pose_topic!r} is not one of the bag's topics of a type " \
                      f'in {list(POSE_TYPES)}: {_listing(topics, ())}'
                raise BagError(msg)
        pose_of = {scan: pose_topics[0] if len(pose_topics) == 1 else pose_topics[k]
                   for k, scan in enumerate(wanted)} if pose_topics else {}
        tf_topics = {t for t, ty in topics.items()
                     if ty == TFMESSAGE and t in ('/tf', '/tf_static')}
        conns = [c for c in reader.connections
                 if c.topic in wanted or c.topic in tf_topics or c.topic in pose_topics]
        for conn, _, data in reader.messages(connections=conns):
            m: Any = reader.deserialize(data, conn.msgtype)
            if conn.topic in tf_topics:
                for t in m.transforms:
                    tf.add(t.header.frame_id, t.child_frame_id, _stamp_ns(t.header.stamp),
                           _transform_pose(t.transform), static=conn.topic == '/tf_static')
            elif conn.topic in pose_topics:
                if _frame(m.header.frame_id) != _frame(map_frame):
                    dropped['pose_frame_mismatch'] += 1
                    continue
                if getattr(m, 'child_frame_id', ''):
                    children[conn.topic] = _frame(m.child_frame_id)
                tracks[conn.topic].add(_stamp_ns(m.header.stamp), _pose_of(m, conn.msgtype))
            else:
                raw.append(_RawScan(_stamp_ns(m.header.stamp), _frame(m.header.frame_id),
                                    conn.topic, float(m.angle_min),
                                    float(m.angle_increment),
                                    np.asarray(m.ranges, dtype=np.float64),
                                    float(m.range_min), float(m.range_max)))
    finally:
        reader.close()
    tf.finish()
    for track in tracks.values():
        track.finish()
    offset: Pose2 | None = None
    if laser_offset is not None:
        if len(laser_offset) != 3 or not all(math.isfinite(v) for v in laser_offset):
            msg = f'laser_offset must be three finite numbers x,y,yaw, got {laser_offset!r}'
            raise BagError(msg)
        offset = (float(laser_offset[0]), float(laser_offset[1]), float(laser_offset[2]))
    base = {topic: children.get(topic, _frame(base_frame)) for topic in pose_topics}
    frames_seen = {s.frame for s in raw}
    if pose_topics:
        if offset is None:
            missing = sorted({(base[pose_of[s.topic]], s.frame) for s in raw
                              if tf.chain(base[pose_of[s.topic]], s.frame) is None})
            if missing:
                msg = f'no transform from {missing[0][0]!r} to the scan frame(s) ' \
                      f'{sorted({f for _, f in missing})} in /tf_static and no ' \
                      f'--laser-offset: {_listing(topics, tf.frames)}'
                raise BagError(msg)
    else:
        if _frame(map_frame) not in tf.frames:
            msg = f"the map frame {map_frame!r} is not in the bag's tf (give --map-frame " \
                  f'or --pose-topic): {_listing(topics, tf.frames)}'
            raise BagError(msg)
        unlinked = [f for f in sorted(frames_seen) if tf.chain(map_frame, f) is None]
        if unlinked and len(unlinked) == len(frames_seen):
            msg = f'no chain of transforms from {map_frame!r} to the scan frame(s) ' \
                  f'{unlinked}: {_listing(topics, tf.frames)}'
            raise BagError(msg)
    raw.sort(key=lambda s: s.stamp_ns)
    scans: list[LogScan] = []
    for s in raw:
        n = s.ranges.shape[0]
        if n == 0 or not (math.isfinite(s.angle_min) and math.isfinite(s.angle_increment)
                          and s.angle_increment > 0 and math.isfinite(s.range_max)):
            dropped['malformed_scan'] += 1
            continue
        pose: Pose2 | str | None
        if pose_topics:
            at = tracks[pose_of[s.topic]].at(s.stamp_ns, tol)
            if at is None:
                dropped['no_pose'] += 1
                continue
            mount = offset if offset is not None else \
                tf.lookup(base[pose_of[s.topic]], s.frame, s.stamp_ns, tol)
            if isinstance(mount, str):
                dropped[mount] += 1
                continue
            pose = compose(at, mount)
        else:
            pose = tf.lookup(map_frame, s.frame, s.stamp_ns, tol)
            if isinstance(pose, str):
                dropped[pose] += 1
                continue
        angles = s.angle_min + s.angle_increment * np.arange(n, dtype=np.float64)
        angles.setflags(write=False)
        s.ranges.setflags(write=False)
        scans.append(LogScan(index=len(scans), stamp=s.stamp_ns / 1e9, pose=pose,
                             angles=angles, ranges=s.ranges, range_min=s.range_min,
                             range_max=s.range_max))
    notes = {'bag': {'scan_topics': wanted, 'scans_read': len(raw),
                     'pose_source': pose_of or 'tf', 'map_frame': map_frame,
                     'dropped': dict(sorted(dropped.items())),
                     'frames': tf.frames}}
    return BagLog(os.fspath(path), scans, notes)


# -- writing ------------------------------------------------------------------------------

def write_bag(scans: Sequence[LogScan], path: str | os.PathLike[str], *,
              storage: str = 'mcap', laser_offset: Pose2 = (0.1, 0.0, 0.0)) -> int:
    """
    Write scans as a rosbag2 bag folder (module docstring); return the messages written.

    A scan's ``odom`` attribute (CARMEN's odometry), when it has one, is the odom ->
    base_link transform; otherwise odom is the map frame. ``path`` must not exist yet.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        msg = f'storage must be one of {STORAGES}, got {storage!r}'
        raise BagError(msg)
    ts = typestore()
    T = ts.types  # noqa: N806 -- the message classes
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3

    def header(stamp_ns: int, frame: str) -> Any:
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec), frame_id=frame)

    def transform(stamp_ns: int, parent: str, child: str, pose: Pose2) -> Any:
        return T['geometry_msgs/msg/TransformStamped'](
            header=header(stamp_ns, parent), child_frame_id=child,
            transform=T['geometry_msgs/msg/Transform'](
                translation=T['geometry_msgs/msg/Vector3'](x=pose[0], y=pose[1], z=0.0),
                rotation=T['geometry_msgs/msg/Quaternion'](
                    x=0.0, y=0.0, z=math.sin(pose[2] / 2), w=math.cos(pose[2] / 2))))

    count = 0
    with Writer(pathlib.Path(path), version=9, storage_plugin=plugin) as writer:
        scan_c = writer.add_connection('/scan', LASERSCAN, typestore=ts)
        tf_c = writer.add_connection('/tf', TFMESSAGE, typestore=ts)
        static_c = writer.add_connection('/tf_static', TFMESSAGE, typestore=ts)
        unmount = inverse(laser_offset)
        for k, scan in enumerate(scans):
            stamp = max(int(round(scan.stamp * 1e9)), 1)
            if k == 0:
                static = T[TFMESSAGE](transforms=[transform(stamp, 'base_link', 'laser',
                                                            laser_offset)])
                writer.write(static_c, stamp, ts.serialize_cdr(static, TFMESSAGE))
                count += 1
            in_map = compose(scan.pose, unmount)  # the base under the laser
            odom = getattr(scan, 'odom', None)
            in_odom = in_map if odom is None else compose(tuple(odom), unmount)
            map_odom = compose(in_map, inverse(in_odom))
            msg = T[TFMESSAGE](transforms=[transform(stamp, 'map', 'odom', map_odom),
                                           transform(stamp, 'odom', 'base_link', in_odom)])
            writer.write(tf_c, stamp, ts.serialize_cdr(msg, TFMESSAGE))
            ranges = np.asarray(scan.ranges, dtype=np.float32)
            finite = ranges[np.isfinite(ranges)]
            top = scan.range_max if math.isfinite(scan.range_max) else \
                (float(finite.max()) + 1.0 if finite.size else 1.0)
            angles = np.asarray(scan.angles, dtype=np.float64)
            inc = float(angles[1] - angles[0]) if angles.shape[0] > 1 else 0.0
            laser = T[LASERSCAN](
                header=header(stamp, 'laser'), angle_min=float(angles[0]),
                angle_max=float(angles[-1]), angle_increment=inc, time_increment=0.0,
                scan_time=0.0, range_min=float(scan.range_min), range_max=float(top),
                ranges=ranges, intensities=np.zeros(0, dtype=np.float32))
            writer.write(scan_c, stamp, ts.serialize_cdr(laser, LASERSCAN))
            count += 2
    return count
