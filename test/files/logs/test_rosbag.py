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

"""rosbag2 bags as scan logs: log-to-bag, map-bag, tf chains and pose topics (issue 15)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from experiments.test_maplog import _simulated_log
from imgp_mapping.experiments.logtobag import main as log_to_bag
from imgp_mapping.experiments.mapbag import main as map_bag
from imgp_mapping.experiments.maplog import main as map_log
from imgp_mapping.files.logs.carmen import data_dir, read_carmen
from imgp_mapping.files.logs.registry import open_log
from imgp_mapping.files.logs.rosbag import (BagError, compose, inverse, LASERSCAN, read_bag,
                                            TFMESSAGE, Transforms)
import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
OFFSET = (0.25, -0.1, 0.3)  # the laser on the base: not zero, so that a wrong chain shows


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.remainder(a + np.pi, 2 * np.pi) - np.pi


def _poses(scans: Any) -> np.ndarray:
    return np.array([s.pose for s in scans])


def assert_same_poses(got: Any, want: Any) -> None:
    a, b = _poses(got), _poses(want)
    np.testing.assert_allclose(a[:, :2], b[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(_wrap(a[:, 2] - b[:, 2]), 0.0, rtol=0, atol=1e-9)


@pytest.fixture(scope='module')
def sim(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp('sim') / 'sim.log'
    _simulated_log(path, n_scans=40, n_beams=30)
    return path


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_log_written_as_a_bag_reads_back_with_its_poses_through_the_tf_chain(
        tmp_path: Path, sim: Path, storage: str) -> None:
    log = read_carmen(sim, convention='half_open')
    bag = tmp_path / 'bag'
    assert log_to_bag([str(sim), str(bag), '--storage', storage, '--laser-offset',
                       ','.join(map(str, OFFSET))]) == 0
    assert (bag / 'metadata.yaml').is_file()
    back = open_log(bag)  # by the folder: the registry sniffs metadata.yaml
    assert len(back) == len(log) and back.notes['bag']['dropped'] == {}
    assert back.notes['bag']['frames'] == ['base_link', 'laser', 'map', 'odom']
    # map -> odom -> base_link -> laser gives the log's laser pose again
    assert_same_poses(back.scans, log.scans)
    for a, b in zip(back.scans, log.scans):
        np.testing.assert_allclose(a.angles, b.angles, rtol=0, atol=1e-6)  # float32 fields
        np.testing.assert_array_equal(a.ranges, b.ranges.astype(np.float32))  # inf kept
        assert a.stamp == pytest.approx(b.stamp, abs=1e-9)
    if storage == 'mcap':  # a single .mcap file is a bag too
        (single,) = bag.glob('*.mcap')
        assert_same_poses(open_log(single).scans, log.scans)
    # the odometry is what odom -> base_link holds: the chain to odom is the odometry's laser
    odom = read_bag(bag, map_frame='odom')
    assert_same_poses(odom.scans, [type('S', (), {'pose': s.odom}) for s in log.scans])


def test_transforms_interpolate_chain_and_say_why_not() -> None:
    tf = Transforms()
    tf.add('map', 'odom', 0, (0.0, 0.0, math.pi - 0.1), static=False)
    tf.add('/map', 'odom', 10, (2.0, 4.0, -math.pi + 0.1), static=False)  # across +-pi
    tf.add('odom', 'base_link', 0, (1.0, 0.0, 0.0), static=True)
    tf.add('base_link', 'laser', 0, OFFSET, static=True)
    tf.add('elsewhere', 'other', 0, (0.0, 0.0, 0.0), static=True)
    tf.finish()
    mid = tf.lookup('map', 'laser', 5, tolerance_ns=0)
    assert isinstance(mid, tuple)
    want = compose(compose((1.0, 2.0, math.pi), (1.0, 0.0, 0.0)), OFFSET)
    np.testing.assert_allclose(_wrap(np.subtract(mid, want)), 0.0, atol=1e-12)
    assert tf.lookup('map', 'laser', 12, tolerance_ns=1) == 'tf_out_of_range'
    assert isinstance(tf.lookup('map', 'laser', 12, tolerance_ns=5), tuple)  # the last one
    assert tf.lookup('map', 'other', 5, tolerance_ns=0) == 'no_transform'
    assert tf.lookup('map', 'nowhere', 5, tolerance_ns=0) == 'no_transform'
    p = (1.0, -2.0, 0.7)
    np.testing.assert_allclose(compose(p, inverse(p)), 0.0, atol=1e-12)


def _header(ns: int, frame: str) -> Any:
    return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
        sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)


def _pose_msg(pose: tuple[float, float, float]) -> Any:
    return T['geometry_msgs/msg/Pose'](
        position=T['geometry_msgs/msg/Point'](x=pose[0], y=pose[1], z=0.0),
        orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=math.sin(pose[2] / 2),
                                                      w=math.cos(pose[2] / 2)))


def _with_covariance(pose: tuple[float, float, float]) -> Any:
    return T['geometry_msgs/msg/PoseWithCovariance'](pose=_pose_msg(pose),
                                                     covariance=np.zeros(36))


def _pose_message(kind: str, ns: int, pose: tuple[float, float, float], frame: str) -> Any:
    if kind == 'geometry_msgs/msg/PoseStamped':
        return T[kind](header=_header(ns, frame), pose=_pose_msg(pose))
    if kind == 'geometry_msgs/msg/PoseWithCovarianceStamped':
        return T[kind](header=_header(ns, frame), pose=_with_covariance(pose))
    zero = T['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
    twist = T['geometry_msgs/msg/TwistWithCovariance'](
        twist=T['geometry_msgs/msg/Twist'](linear=zero, angular=zero), covariance=np.zeros(36))
    return T[kind](header=_header(ns, frame), child_frame_id='base_footprint',
                   pose=_with_covariance(pose), twist=twist)


def _scan_message(scan: Any, ns: int, frame: str) -> Any:
    return T[LASERSCAN](header=_header(ns, frame), angle_min=float(scan.angles[0]),
                        angle_max=float(scan.angles[-1]),
                        angle_increment=float(scan.angles[1] - scan.angles[0]),
                        time_increment=0.0, scan_time=0.0, range_min=0.0, range_max=60.0,
                        ranges=scan.ranges.astype(np.float32),
                        intensities=np.zeros(0, dtype=np.float32))


def _static(ns: int, parent: str, child: str, pose: tuple[float, float, float]) -> Any:
    return T[TFMESSAGE](transforms=[T['geometry_msgs/msg/TransformStamped'](
        header=_header(ns, parent), child_frame_id=child,
        transform=T['geometry_msgs/msg/Transform'](
            translation=T['geometry_msgs/msg/Vector3'](x=pose[0], y=pose[1], z=0.0),
            rotation=_pose_msg(pose).orientation))])


@pytest.mark.parametrize('kind', ['geometry_msgs/msg/PoseStamped',
                                  'geometry_msgs/msg/PoseWithCovarianceStamped',
                                  'nav_msgs/msg/Odometry'])
def test_a_pose_topic_of_the_base_with_the_static_laser_transform_gives_the_laser_pose(
        tmp_path: Path, sim: Path, kind: str) -> None:
    # AMCL's amcl_pose, slam_toolbox's pose or an odometry: the base's pose in map at 20 Hz,
    # the scans between them; the laser's mount from /tf_static or from laser_offset.
    log = read_carmen(sim, convention='half_open')
    base_frame = 'base_footprint' if kind.endswith('Odometry') else 'base_link'
    unmount = inverse(OFFSET)
    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        scans = w.add_connection('/scan', LASERSCAN, typestore=TS)
        poses = w.add_connection('/robot_pose', kind, typestore=TS)
        static = w.add_connection('/tf_static', TFMESSAGE, typestore=TS)
        w.write(static, 1, TS.serialize_cdr(_static(1, base_frame, 'laser', OFFSET),
                                            TFMESSAGE))
        w.write(poses, 2, TS.serialize_cdr(_pose_message(kind, 2, (0.0, 0.0, 0.0), 'odom'),
                                           kind))  # another frame: dropped and counted
        for k, s in enumerate(log.scans):
            ns = (k + 1) * 10**9
            for dt in (-50_000_000, 50_000_000):  # the base's poses around the scan
                here = compose(s.pose, unmount)
                w.write(poses, ns + dt, TS.serialize_cdr(
                    _pose_message(kind, ns + dt, here, 'map'), kind))
            w.write(scans, ns, TS.serialize_cdr(_scan_message(s, ns, 'laser'), LASERSCAN))
        w.write(scans, 100 * 10**9, TS.serialize_cdr(
            _scan_message(log.scans[0], 100 * 10**9, 'laser'), LASERSCAN))  # no pose near
    got = read_bag(bag, pose_topics=['/robot_pose'])
    assert len(got) == len(log)
    assert_same_poses(got.scans, log.scans)
    assert got.notes['bag']['dropped'] == {'no_pose': 1, 'pose_frame_mismatch': 1}
    # the mount given instead of tf: the same poses
    given = read_bag(bag, pose_topics=['/robot_pose'], laser_offset=OFFSET,
                     base_frame='not_in_tf')
    assert_same_poses(given.scans, log.scans)
    if not kind.endswith('Odometry'):  # an Odometry names its frame: base_frame is unused
        with pytest.raises(BagError, match=r"no transform from 'nowhere'.*frames \['"):
            read_bag(bag, pose_topics=['/robot_pose'], base_frame='nowhere')


def test_two_robots_two_scan_topics_each_through_its_own_tf_chain(tmp_path: Path,
                                                                  sim: Path) -> None:
    log = read_carmen(sim, convention='half_open')
    bag = tmp_path / 'bag'
    shift = (30.0, -5.0, 1.0)  # robot2 maps the same walls from another map origin
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {r: w.add_connection(f'/{r}/scan', LASERSCAN, typestore=TS)
                 for r in ('robot1', 'robot2')}
        tf = w.add_connection('/tf', TFMESSAGE, typestore=TS)
        for k, s in enumerate(log.scans[:20]):
            ns = (k + 1) * 10**8
            for r, root in (('robot1', (0.0, 0.0, 0.0)), ('robot2', shift)):
                laser = compose(inverse(root), s.pose)
                w.write(tf, ns, TS.serialize_cdr(_static(ns, 'map', f'{r}/laser', laser),
                                                 TFMESSAGE))
                w.write(conns[r], ns + k, TS.serialize_cdr(
                    _scan_message(s, ns, f'{r}/laser'), LASERSCAN))
    both = read_bag(bag)
    assert both.notes['bag']['scan_topics'] == ['/robot1/scan', '/robot2/scan']
    assert len(both) == 40 and both.notes['bag']['dropped'] == {}
    one = read_bag(bag, scan_topics=['/robot2/scan'])
    want = [type('S', (), {'pose': compose(inverse(shift), s.pose)}) for s in log.scans[:20]]
    assert_same_poses(one.scans, want)


def test_map_bag_maps_a_bag_as_map_log_maps_its_log_and_refuses_what_is_missing(
        tmp_path: Path, sim: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = tmp_path / 'bag'
    assert log_to_bag([str(sim), str(bag)]) == 0
    flags = ['--method', 'ogm', '--resolution', '0.2', '--quiet']
    assert map_log([str(sim), '--out', str(tmp_path / 'log'), *flags]) == 0
    assert map_bag([str(bag), '--out', str(tmp_path / 'bag_out'), *flags]) == 0
    a = np.load(tmp_path / 'log' / 'map.npz')
    b = np.load(tmp_path / 'bag_out' / 'map.npz')
    np.testing.assert_allclose(b['origin'], a['origin'], atol=1e-9)
    # the same scans: the ranges in float32 are all that differs
    assert np.mean(np.abs(b['probability'] - a['probability'])) < 1e-3
    report = json.loads((tmp_path / 'bag_out' / 'report.json').read_text())
    assert report['bag']['pose_source'] == 'tf' and report['scans']['used'] == 40
    capsys.readouterr()
    cases = [(['--scan-topic', '/front/scan'], "scan topic '/front/scan'"),
             (['--map-frame', 'world'], "map frame 'world' is not in the bag's tf"),
             (['--pose-topic', '/amcl_pose'], "pose topic '/amcl_pose'")]
    for k, (more, why) in enumerate(cases):
        assert map_bag([str(bag), '--out', str(tmp_path / f'e{k}'), *more, *flags]) == 2
        err = capsys.readouterr().err
        assert why in err and '/scan (sensor_msgs/msg/LaserScan)' in err, err
        assert 'Traceback' not in err
    assert map_bag([str(sim), '--out', str(tmp_path / 'x'), *flags]) == 2
    assert 'is not a rosbag2 bag' in capsys.readouterr().err
    assert log_to_bag([str(sim), str(bag)]) == 2  # never over a bag that exists


@pytest.mark.data
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_intel_through_log_to_bag_and_map_bag_scores_as_map_log(
        tmp_path: Path, storage: str) -> None:
    # Issue 15 point 2: the held-out AUC of the bag's map within 0.002 of the log's.
    log = data_dir() / 'intel-corrected.log.gz'
    if not log.is_file():
        pytest.skip(f'{log} is not there (IMGP_DATA_DIR)')
    bag = tmp_path / 'intel'
    assert log_to_bag([str(log), str(bag), '--storage', storage]) == 0
    flags = ['--method', 'ogm', '--heldout-seed', '0', '--quiet']
    assert map_log([str(log), '--out', str(tmp_path / 'log'), *flags]) == 0
    assert map_bag([str(bag), '--out', str(tmp_path / 'bag_out'), *flags]) == 0
    a, b = (json.loads((tmp_path / d / 'report.json').read_text())
            for d in ('log', 'bag_out'))
    assert b['scans'] == a['scans'] and b['bag']['dropped'] == {}
    assert abs(b['heldout']['auc'] - a['heldout']['auc']) <= 0.002, \
        (a['heldout'], b['heldout'])
