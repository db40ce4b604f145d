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
One OGM mapper per test, fed by the test over DDS: what a user sees of each behaviour.

Each test gets a fresh mapper (``fed``), so it runs alone and in any order; counters are read
as differences from the start of the test (:class:`nodes_common.Counts`).

"""

import json
import math
import pathlib
import time

from imgp_mapping.files import maps
from imgp_mapping.ros import convert
from nodes_common import (assert_clean_exit, fan_scan, isclose, occupied_centroid,
                          stamp_of, status_updates, WAIT)
import numpy as np
import pytest
from sensor_msgs.msg import LaserScan

pytestmark = pytest.mark.ros

MS = 1_000_000  # [ns]


def test_malformed_messages_do_not_stop_mapping(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    feeder.good(3)
    assert counts.reach(scans_integrated=3), watcher.mapper_status
    s = feeder.scans[0]
    bad_scans = []
    for field, value in (('angle_increment', 0.0), ('angle_increment', -0.1),
                         ('angle_min', math.nan), ('range_max', math.inf)):
        msg = feeder.scan_msg(s.angles, s.ranges, time.time_ns())
        setattr(msg, field, value)
        bad_scans.append(msg)
    msg = feeder.scan_msg(s.angles, s.ranges, time.time_ns())
    msg.ranges = msg.ranges[:5]  # wrong array length
    bad_scans.append(msg)
    huge = LaserScan()  # absurd size: more beams than max_beams
    huge.angle_min, huge.angle_increment = -math.pi, 2 * math.pi / 5000
    huge.angle_max = huge.angle_min + 4999 * huge.angle_increment
    huge.range_min, huge.range_max = 0.1, 8.0
    huge.ranges = np.ones(5000, dtype=np.float32)
    bad_scans.append(huge)
    bad_poses = []
    for q in ((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, math.nan, 1.0)):
        pose = convert.xyyaw_to_pose((1.0, 1.0, 0.0), stamp_ns=time.time_ns(), frame_id='map')
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = q
        bad_poses.append(pose)
    bad_poses.append(convert.xyyaw_to_pose((math.inf, 1.0, 0.0), stamp_ns=time.time_ns(),
                                           frame_id='map'))
    for msg in bad_scans:
        feeder.scan_pub.publish(msg)
    for msg in bad_poses:
        feeder.pose_pub.publish(msg)
    # Finite but absurd, paired (issue 16): a pose 1e308 m away, beams reaching 1e30 m, a
    # zero stamp and one a year ahead; each is refused alone at the door.
    feeder.send((1e308, 1.0, 0.0), s.angles, s.ranges)
    feeder.send(s.pose, s.angles, np.full(s.angles.shape, 1e30), range_max=1e31)
    year = 365 * 86400 * 1_000_000_000
    for stamp in (0, time.time_ns() + year):
        feeder.send(s.pose, s.angles, s.ranges, stamp_ns=stamp)
    feeder.good(3)
    assert counts.reach(scans_integrated=6, dropped_malformed_scan=len(bad_scans) + 2,
                        dropped_malformed_pose=len(bad_poses), dropped_zero_stamp=2,
                        dropped_stamp_out_of_range=2), watcher.mapper_status
    assert fed.mapper.alive()
    assert counts('iteration_errors') == 0 and counts('dropped_failed_scan') == 0
    grid, values = watcher.map_arrays('map')
    assert (values >= 0).sum() > 1000  # the map built so far survived
    # and the second half is in it: the walls its scans hit are occupied
    second = feeder.scans[3:6]
    hits = np.concatenate([
        np.column_stack([sc.pose[0] + sc.ranges * np.cos(sc.pose[2] + sc.angles),
                         sc.pose[1] + sc.ranges * np.sin(sc.pose[2] + sc.angles)])
        [np.isfinite(sc.ranges) & (sc.ranges <= sc.range_max)] for sc in second])
    rows, cols = grid.world_to_index(hits)
    assert np.mean(values[rows, cols] > 50) > 0.9


def test_pause_holds_integration_and_resume_catches_up(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    assert watcher.pause(True).success
    assert watcher.wait_for(lambda: watcher.mapper_status.get('paused'), WAIT)
    feeder.good(2)
    assert counts.reach(scans_buffered=2), watcher.mapper_status
    # The worker runs every 0.05 s: over the next status messages (0.5 s apart) it would have
    # integrated the scans many times over, were it not paused.
    status_updates(watcher, 3)
    assert counts('scans_integrated') == 0 and watcher.mapper_status['pending_beams'] > 0
    assert watcher.pause(False).success
    assert counts.reach(scans_integrated=2), watcher.mapper_status
    assert not watcher.mapper_status['paused']


def test_reset_forgets_the_map(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    feeder.good(2)
    assert counts.reach(scans_integrated=2), watcher.mapper_status
    assert watcher.call('reset').success
    assert watcher.wait_for(lambda: watcher.mapper_status.get('scans_integrated') == 0
                            and counts('resets') == 1, WAIT), watcher.mapper_status
    assert watcher.wait_for(lambda: (watcher.map_arrays('map')[1] == -1).all(), WAIT)
    assert not watcher.call('save_map').success  # nothing to save
    feeder.good(1)
    assert watcher.wait_for(lambda: watcher.mapper_status.get('scans_integrated') == 1, WAIT), \
        watcher.mapper_status
    assert watcher.wait_for(lambda: (watcher.map_arrays('map')[1] >= 0).any(), WAIT)


def test_parameters_are_validated(fed):
    watcher = fed.watcher
    assert watcher.set_parameter('iteration_period', 0.1).successful
    refused = watcher.set_parameter('iteration_period', -1.0)
    assert not refused.successful and refused.reason
    assert not watcher.set_parameter('backend', 'imgp').successful  # read-only
    for name in ('map_save_path', 'map_frame'):
        refused = watcher.set_parameter(name, '')
        assert not refused.successful and name in refused.reason


def test_save_map_writes_only_under_output_dir_and_reports_what_it_refuses(fed, tmp_path):
    # output_dir is fixed at start-up; any node on the domain may set map_save_path, but
    # only to a name under it (issue 16): absolute paths, '..' and symlinks out are refused.
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    feeder.good(2)
    assert counts.reach(scans_integrated=2), watcher.mapper_status
    assert not watcher.set_parameter('output_dir', str(tmp_path / 'elsewhere')).successful
    outside = tmp_path.parent / f'{tmp_path.name}_outside'
    outside.mkdir()
    for name in (str(outside / 'map'), '../outside/map', 'maps/../../map', '~/map'):
        refused = watcher.set_parameter('map_save_path', name)
        assert not refused.successful and 'map_save_path' in refused.reason, name
    (fed.out / 'link').symlink_to(outside, target_is_directory=True)
    (fed.out / 'trap.yaml').symlink_to(outside / 'trap.yaml')
    for name in ('link/map', 'trap'):
        assert watcher.set_parameter('map_save_path', name).successful
        response = watcher.call('save_map')
        assert not response.success and 'leaves' in response.message, response.message
    assert list(outside.iterdir()) == []
    # A failed write (a file in the way of the folder) answers with the reason ...
    (fed.out / 'a_file').write_text('not a folder')
    assert watcher.set_parameter('map_save_path', 'a_file/map').successful
    response = watcher.call('save_map')
    assert not response.success and 'saving failed' in response.message, response.message
    # ... and the node goes on: the next save to a good name works, in a new folder too.
    assert watcher.set_parameter('map_save_path', 'maps/ok').successful
    response = watcher.call('save_map')
    assert response.success, response.message
    saved = pathlib.Path(json.loads(response.message)['yaml'])
    assert saved == fed.out / 'maps' / 'ok.yaml' and saved.exists()
    assert fed.mapper.alive()


def test_a_scan_that_would_outgrow_max_cells_is_dropped_at_the_door_and_mapping_goes_on(
        start_fed):
    # A scan that would grow the grid past max_cells is refused as it arrives (issue 16):
    # it used to fail the worker's step, taking the good scans of its batch with it.
    fed = start_fed(bounds=[-math.inf, -math.inf, math.inf, math.inf], grow_margin=1.0,
                    max_cells=200)
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    angles, far = fan_scan(r=6.0)
    feeder.send((5.0, 5.0, 0.0), angles, far)
    # (its warning may be throttled behind the fixture's own malformed probe: the count says)
    assert counts.reach(dropped_malformed_scan=1), watcher.mapper_status
    assert fed.mapper.alive() and counts('scans_integrated') == 0
    _, near = fan_scan(r=0.5)
    feeder.send((5.0, 5.0, 0.0), angles, near)
    assert counts.reach(scans_integrated=1, dropped_malformed_scan=1), watcher.mapper_status
    assert watcher.map_arrays('map') is not None
    assert counts('iteration_errors') == 0


def test_map_metadata_describes_the_published_map(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    feeder.good(1)
    assert counts.reach(scans_integrated=1), watcher.mapper_status
    assert watcher.wait_for(lambda: watcher.get('map_metadata') is not None, WAIT)
    assert watcher.wait_for(lambda: watcher.get('map_metadata') == watcher.get('map').info,
                            WAIT), (watcher.get('map_metadata'), watcher.get('map').info)
    meta = watcher.get('map_metadata')
    assert (meta.width, meta.height) == (112, 92)  # bounds [-0.2, 22.2] x [-0.2, 18.2] at 0.2
    assert math.isclose(meta.resolution, 0.2, rel_tol=1e-6)
    assert math.isclose(meta.origin.position.x, -0.2, abs_tol=1e-6)


def test_map_frame_change_reaches_the_next_map(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    feeder.good(1)
    assert counts.reach(scans_integrated=1)
    assert watcher.wait_for(lambda: watcher.get('map') is not None, WAIT)
    assert watcher.get('map').header.frame_id == 'map'
    assert watcher.set_parameter('map_frame', 'world').successful
    feeder.good(1)  # poses still in 'map': dropped, not mapped in the wrong frame
    assert counts.reach(dropped_pose_frame=1)
    feeder.frame = 'world'
    feeder.good(1)
    assert counts.reach(scans_integrated=2)
    assert watcher.wait_for(lambda: watcher.get('map').header.frame_id == 'world'
                            and watcher.get('map_variance').header.frame_id == 'world', WAIT)


def test_a_scan_between_two_poses_takes_the_interpolated_pose(fed):
    """Poses at x = 5 m and 7 m, 400 ms apart; the scan halfway is mapped from x = 6 m."""
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    # 200 ms from each pose: beyond the default tolerance (0.05 s), within the one set here.
    assert watcher.set_parameter('pose_tolerance', 0.3).successful
    angles, ranges = fan_scan(r=3.0)
    t0 = time.time_ns()
    feeder.pose((5.0, 5.0, 0.0), t0)
    feeder.pose((7.0, 5.0, 0.0), t0 + 400 * MS)
    feeder.scan_pub.publish(feeder.scan_msg(angles, ranges, t0 + 200 * MS))
    assert counts.reach(scans_integrated=1), watcher.mapper_status
    assert watcher.wait_for(lambda: watcher.get('map') is not None, WAIT)
    x, y = occupied_centroid(watcher)
    assert isclose(x, 9.0, 0.25) and isclose(y, 5.0, 0.25), (x, y)  # 6 m + the 3 m beams
    assert stamp_of(watcher) == t0 + 200 * MS


def test_pose_tolerance_refuses_poses_too_far_from_the_scan(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    assert watcher.set_parameter('pose_tolerance', 0.01).successful
    assert watcher.set_parameter('pose_wait', 0.5).successful
    angles, ranges = fan_scan()
    t0 = time.time_ns()
    feeder.pose((5.0, 5.0, 0.0), t0)
    feeder.pose((7.0, 5.0, 0.0), t0 + 100 * MS)
    feeder.scan_pub.publish(feeder.scan_msg(angles, ranges, t0 + 50 * MS))
    assert counts.reach(dropped_no_pose=1), watcher.mapper_status
    assert counts('scans_integrated') == 0


def test_pose_wait_is_how_long_a_scan_waits_for_its_pose(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    angles, ranges = fan_scan()
    # pose_wait 600 s (the fixture's): the scan waits until its pose comes.
    t1 = time.time_ns()
    feeder.scan_pub.publish(feeder.scan_msg(angles, ranges, t1))
    assert watcher.wait_for(lambda: watcher.mapper_status.get('waiting_for_pose') == 1, WAIT)
    feeder.pose((5.0, 5.0, 0.0), t1)
    assert counts.reach(scans_integrated=1, dropped_no_pose=0), watcher.mapper_status
    # pose_wait 0: a scan with no pose yet is dropped at once, and its pose comes too late.
    assert watcher.set_parameter('pose_wait', 0.0).successful
    t2 = time.time_ns()
    feeder.scan_pub.publish(feeder.scan_msg(angles, ranges, t2))
    assert counts.reach(dropped_no_pose=1), watcher.mapper_status
    feeder.pose((5.0, 5.0, 0.0), t2)
    # Scan and pose travel on two topics, in either order: with pose_wait 0 a scan that comes
    # first is dropped too, so the marker that the late pose was taken in waits again.
    assert watcher.set_parameter('pose_wait', 600.0).successful
    feeder.good(1)
    assert counts.reach(scans_integrated=2, dropped_no_pose=1), watcher.mapper_status


def test_beam_stride_and_max_beams_apply_to_the_next_scans(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    angles, ranges = fan_scan(n=17)
    feeder.send((5.0, 5.0, 0.0), angles, ranges)
    assert counts.reach(scans_integrated=1, beams_integrated=17), watcher.mapper_status
    assert watcher.set_parameter('beam_stride', 4).successful
    feeder.send((5.0, 5.0, 0.0), angles, ranges)
    assert counts.reach(scans_integrated=2, beams_integrated=17 + 5), watcher.mapper_status
    assert watcher.set_parameter('max_beams', 16).successful
    feeder.send((5.0, 5.0, 0.0), angles, ranges)
    assert counts.reach(dropped_malformed_scan=1), watcher.mapper_status
    assert watcher.set_parameter('max_beams', 17).successful
    feeder.send((5.0, 5.0, 0.0), angles, ranges)
    assert counts.reach(scans_integrated=3, beams_integrated=17 + 5 + 5), watcher.mapper_status


def saved_arrays(fed, name):
    assert fed.watcher.set_parameter('map_save_path', name).successful
    response = fed.watcher.call('save_map')
    assert response.success, response.message
    return maps.load_arrays((fed.out / name).with_suffix('.npz'))


def assert_published_as(watcher, prob, var, *, unknown_variance, variance_scale):
    """
    Check that the grids become round(100 p), -1 exactly where var >= unknown_variance.

    The status that says a scan is integrated and the map that holds it travel on two topics:
    the watcher may read the status first, so the test waits for the map to catch up.
    """
    want = np.where(var >= unknown_variance, -1, np.rint(100 * prob)).astype(np.int8)
    want_var = np.rint(100 * np.minimum(var / variance_scale, 1.0)).astype(np.int8)

    def published():
        grids = [watcher.map_arrays(topic) for topic in ('map', 'map_variance')]
        return [None if grid is None else grid[1] for grid in grids]

    watcher.wait_for(lambda: all(np.array_equal(got, expected) for got, expected
                                 in zip(published(), (want, want_var))), WAIT)
    values, var_values = published()
    np.testing.assert_array_equal(values, want)
    np.testing.assert_array_equal(var_values, want_var)


def test_unknown_cells_and_variance_follow_their_parameters(fed):
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    feeder.good(3)
    assert counts.reach(scans_integrated=3), watcher.mapper_status
    _, prob, var = saved_arrays(fed, 'first')
    assert watcher.wait_for(lambda: watcher.mapper_status.get('converged'), WAIT)
    assert_published_as(watcher, prob, var, unknown_variance=0.9, variance_scale=1.0)
    # Observed cells have p (1 - p) <= 0.25, the rest 1: a threshold between the observed
    # variances and a scale below 1 change both grids at the next map.
    observed = var[var < 1.0]
    threshold = float(np.median(observed))
    assert 0 < threshold < 0.25, threshold
    assert watcher.set_parameter('unknown_variance', threshold).successful
    assert watcher.set_parameter('variance_scale', 0.125).successful
    stamp = stamp_of(watcher)
    feeder.good(1)
    assert counts.reach(scans_integrated=4)
    assert watcher.wait_for(lambda: stamp_of(watcher) > stamp
                            and stamp_of(watcher, 'map_variance') > stamp, WAIT)
    _, prob, var = saved_arrays(fed, 'second')
    assert_published_as(watcher, prob, var, unknown_variance=threshold, variance_scale=0.125)
    _, values = watcher.map_arrays('map')
    assert ((values == -1) & (var < 1.0)).sum() > 0  # observed cells now shown unknown


def test_scan_and_pose_topics_and_remapping(start_fed):
    fed = start_fed(feed_scan='robot1/laser', feed_pose='tracker/pose',
                    extra_args=('-r', 'robot1/odom:=tracker/pose'),
                    scan_topic='laser', pose_topic='odom')
    fed.feeder.good(2)
    assert fed.counts.reach(scans_integrated=2), fed.watcher.mapper_status


def test_fed_mapper_ends_cleanly(fed):
    fed.feeder.good(1)
    assert fed.counts.reach(scans_integrated=1)
    assert_clean_exit(fed.mapper)


def test_new_scans_do_not_wait_for_the_iteration_period(start_fed):
    # An iteration period far longer than the test: the scans still go into the map as soon
    # as they come, to an idle mapper and to one between two steps.
    fed = start_fed(iteration_period=600.0)
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    for k in (1, 2, 3):
        feeder.good(1)
        assert counts.reach(scans_integrated=k), watcher.mapper_status
        assert watcher.wait_for(lambda: stamp_of(watcher) == watcher.mapper_status['stamp_ns'],
                                WAIT), watcher.mapper_status
    assert_clean_exit(fed.mapper)


def test_publish_period_holds_maps_back_but_not_the_converged_one(start_fed):
    # With a period longer than the test, only the first map and the converged one go out.
    fed = start_fed(backend='imgp', publish_period=1000.0, burn_in=1, min_samples=2,
                    max_iterations=8)
    watcher, feeder = fed.watcher, fed.feeder
    feeder.good(2)
    assert watcher.wait_for(lambda: watcher.mapper_status.get('converged')
                            and watcher.mapper_status.get('scans_integrated') == 2, WAIT), \
        watcher.mapper_status
    assert watcher.wait_for(lambda: watcher.counts.get('map', 0) >= 1, WAIT)
    # several steps made a map; the node published two: the first (no map was out yet) and
    # the converged one
    assert watcher.mapper_status['iteration'] >= 3, watcher.mapper_status
    assert watcher.counts['map'] == 2 and watcher.counts['map_variance'] == 2, watcher.counts
    assert_clean_exit(fed.mapper)


def test_sim_time_bad_stamps_and_a_jump_back_in_time(start_fed):
    # use_sim_time: the node's clock is /clock, so scans stamped on the simulated clock are
    # mapped and scans stamped on the wall clock, 56 years away from it, are refused
    # (max_stamp_skew). Zero stamps are refused. A robot whose time jumps back (a bag played
    # in a loop) starts pairing afresh instead of losing every later scan (issue 16).
    from rosgraph_msgs.msg import Clock

    fed = start_fed(use_sim_time=True)
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    clock = watcher.publisher(Clock, '/clock', 10)
    sim = 1_000 * 1_000_000_000

    def tick(ns):
        clock.publish(Clock(clock=convert.ns_to_stamp(ns)))

    angles, ranges = fan_scan(r=3.0)
    assert watcher.wait_for(lambda: clock.get_subscription_count() > 0, WAIT)
    # ~/status shows the node's clock: wait until the simulated one has reached it
    assert watcher.wait_for(lambda: tick(sim) or watcher.mapper_status.get('clock_ns') == sim,
                            WAIT, period=0.5), watcher.mapper_status
    feeder.send((5.0, 5.0, 0.0), angles, ranges, stamp_ns=sim)
    assert counts.reach(scans_integrated=1), watcher.mapper_status
    feeder.send((5.0, 5.0, 0.0), angles, ranges)  # the wall clock
    assert counts.reach(dropped_stamp_out_of_range=2), watcher.mapper_status
    feeder.send((5.0, 5.0, 0.0), angles, ranges, stamp_ns=0)
    assert counts.reach(dropped_zero_stamp=2), watcher.mapper_status
    for k in range(1, 21):  # the first lap runs on for 2 s ...
        tick(sim + k * 100 * MS)
        feeder.send((5.0, 5.0, 0.0), angles, ranges, stamp_ns=sim + k * 100 * MS)
    assert counts.reach(scans_integrated=21), watcher.mapper_status
    assert watcher.call('reset').success
    assert watcher.wait_for(lambda: watcher.mapper_status.get('scans_integrated') == 0, WAIT)
    # ... and a second lap (a restarted simulator) starts at its beginning, 2 m further on.
    # Its scan must not be interpolated between its own first pose and the first lap's next
    # one (which would put it at x = 6.6 m): the jump clears the first lap's poses, so the
    # scan waits for the second lap's next pose.
    lap = sim + 50 * MS
    tick(lap)
    feeder.pose((7.0, 5.0, 0.0), lap)
    feeder.scan_pub.publish(feeder.scan_msg(angles, ranges, lap + 10 * MS))
    assert watcher.wait_for(lambda: watcher.mapper_status.get('waiting_for_pose') == 1
                            and counts('time_jumps') == 1, WAIT), watcher.mapper_status
    feeder.pose((7.0, 5.0, 0.0), lap + 20 * MS)
    assert watcher.wait_for(lambda: watcher.mapper_status.get('scans_integrated') == 1, WAIT)
    assert counts('dropped_no_pose') == 0 and counts('iteration_errors') == 0
    x, y = occupied_centroid(watcher)
    assert isclose(x, 10.0, 0.25) and isclose(y, 5.0, 0.25), (x, y)  # 7 m + the 3 m beams


def test_ctrl_c_ends_the_mapper_quickly_in_the_middle_of_a_long_step(start_fed):
    # One 360-degree scan of 10,000 beams joins the mixture as its first batch: 5 s of
    # integration where calibrate.py prints 1, then k-means and the first sweep, 30 s more.
    # Ctrl-C in the middle of the integration must not wait for it (issue 16 point 5: the
    # node ends within 2 s). Before, it waited for the phase to end (5.6 s with a
    # 6,000-beam scan at calibrate 2.8); the time is printed, the bound asserted is loose.
    fed = start_fed(backend='imgp', step='global', integration_delay=0.0, max_beams=20_000)
    watcher, feeder, counts = fed.watcher, fed.feeder, fed.counts
    angles = np.linspace(-math.pi, math.pi, 10_000, endpoint=False)
    ranges = 4.0 + 0.5 * np.sin(7 * angles)
    feeder.send((11.0, 9.0, 0.0), angles, ranges)
    # the step has taken the scan and not finished: nothing buffered, nothing integrated
    assert watcher.wait_for(lambda: counts('scans_buffered') == 1
                            and watcher.mapper_status.get('pending_beams') == 0, WAIT)
    time.sleep(1.0)
    assert watcher.mapper_status.get('scans_integrated', 0) == 0, watcher.mapper_status
    tic = time.monotonic()
    code = fed.mapper.stop(timeout=WAIT)
    took = time.monotonic() - tic
    print(f'Ctrl-C to exit in the middle of a step: {took:.2f} s')
    out = fed.mapper.output()
    assert code == 0 and 'Traceback' not in out, out[-3000:]
    assert 'in the middle of a step' in out, out[-3000:]  # it did not wait for the step
    assert took < 10.0, (took, out[-3000:])


def test_a_mapper_killed_mid_run_resumes_from_its_checkpoint_and_loses_nothing(start_fed):
    # Issue 16 point 2: checkpoints on, half of the world streamed by each of two robots,
    # SIGKILL, a restart with resume, the rest streamed: the restarted mapper's first map is
    # the first halves', with no new data; the final map holds everything, as an
    # uninterrupted run's does.
    from imgp_mapping.sim import world
    from nodes_common import Feeder, OGM_PARAMS, offline_ogm, running
    from sklearn.metrics import roc_auc_score

    robots = ['robot1', 'robot2']
    fed = start_fed(checkpoint_period=0.3, robots=robots)
    watcher, counts = fed.watcher, fed.counts
    second = Feeder(watcher, scan_topic='robot2/scan', pose_topic='robot2/pose')
    second.scans = [s for s in world.two_robot_scenario().scans if s.robot == 1]
    second.connect()
    feeders = [fed.feeder, second]
    counts = type(counts)(watcher)
    halves = [len(f.scans) // 2 for f in feeders]
    for f, half in zip(feeders, halves):
        f.good(half)
    first = sum(halves)
    assert counts.reach(scans_integrated=first), watcher.mapper_status
    assert watcher.wait_for(lambda: watcher.mapper_status.get('state', {}).get('scans')
                            == first, WAIT), watcher.mapper_status
    _, before = watcher.map_arrays('map')
    fed.mapper.process.kill()  # SIGKILL: no shutdown, no save
    assert fed.mapper.process.wait(WAIT) == -9
    maps_before = watcher.counts.get('map', 0)
    params = {**OGM_PARAMS, 'output_dir': str(fed.out), 'resume': True, 'robots': robots}
    with running('mapper', params, domain_id=fed.domain) as mapper:
        # the new mapper's first status and map: the checkpoint, before any new data; its
        # counters go on from the checkpoint's
        assert watcher.wait_for(lambda: watcher.counts.get('map', 0) > maps_before
                                and watcher.mapper_status.get('resumed'), WAIT), \
            (maps_before, watcher.counts, watcher.mapper_status)
        assert watcher.mapper_status['resumed']['scans'] == first
        assert watcher.mapper_status['scans_integrated'] == first
        assert watcher.mapper_status['scans_received'] >= first  # not 0: restored
        np.testing.assert_array_equal(watcher.map_arrays('map')[1], before)
        for f in feeders:
            f.connect()
        counts = type(counts)(watcher)
        total = sum(len(f.scans) for f in feeders)
        for f, half in zip(feeders, halves):
            f.good(len(f.scans) - half)
        assert counts.reach(scans_integrated=total - first), watcher.mapper_status
        assert watcher.wait_for(lambda: watcher.mapper_status.get('converged'), WAIT)
        grid, final = watcher.map_arrays('map')
        response = watcher.call('save_state')
        assert response.success, response.message
        assert json.loads(response.message)['scans'] == total
        assert_clean_exit(mapper)  # and it saves once more at shutdown
        assert 'state at shutdown' in mapper.output()
    # an uninterrupted session on the same scans
    whole = offline_ogm([s for f in feeders for s in f.scans])
    assert whole.grid.shape == grid.shape  # (the message holds the resolution in float32)
    truth = world.TWO_ROBOT_WORLD.ground_truth(grid).ravel()
    seen = final.ravel() >= 0
    resumed_auc = roc_auc_score(truth[seen], final.ravel()[seen])
    whole_auc = roc_auc_score(truth[seen], whole.prob.ravel()[seen])
    assert abs(resumed_auc - whole_auc) <= 0.005, (resumed_auc, whole_auc)
    # a state saved with other settings is refused at start-up, with what differs
    with running('mapper', {**params, 'resolution': 0.4}, domain_id=fed.domain) as other:
        assert other.wait(WAIT) == 2
        assert 'resolution: saved 0.2, now 0.4' in other.output(), other.output()[-2000:]
