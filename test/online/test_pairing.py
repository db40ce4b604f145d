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

"""Tests of scan/pose pairing."""

import math

from imgp_mapping.online.pairing import interpolate_pose, PairingError, PoseBuffer, ScanPairer
import pytest

SEC = 1_000_000_000


def test_interpolate_yaw_takes_the_shorter_arc():
    x, y, yaw = interpolate_pose((0.0, 0.0, math.pi - 0.1), (2.0, 4.0, -math.pi + 0.1), 0.5)
    assert (x, y) == (1.0, 2.0)
    assert abs(abs(yaw) - math.pi) < 1e-9
    assert interpolate_pose((0, 0, 0.2), (0, 0, 0.6), 0.25)[2] == pytest.approx(0.3)


def test_pose_buffer_exact_interpolated_and_never_extrapolated():
    buf = PoseBuffer()
    buf.add(10 * SEC, (0.0, 0.0, 0.0))
    buf.add(11 * SEC, (1.0, 2.0, 0.4))
    tol = int(0.6 * SEC)
    assert buf.lookup(10 * SEC, tol) == ('ok', (0.0, 0.0, 0.0))
    status, pose = buf.lookup(int(10.5 * SEC), tol)
    assert status == 'ok' and pose == pytest.approx((0.5, 1.0, 0.2))
    # After the newest pose: wait for the next one, never extrapolate.
    assert buf.lookup(int(11.2 * SEC), tol) == ('wait', None)
    # Before the oldest pose: it can never be paired.
    assert buf.lookup(9 * SEC, tol) == ('never', None)
    # Bracketed, but the poses are too far from the stamp.
    assert buf.lookup(int(10.5 * SEC), int(0.4 * SEC)) == ('never', None)


def test_pose_buffer_accepts_out_of_order_poses_and_caps_its_size():
    buf = PoseBuffer(capacity=3)
    for t in (5, 1, 3, 4):
        buf.add(t * SEC, (float(t), 0.0, 0.0))
    assert len(buf) == 3
    assert buf.lookup(1 * SEC, 0) == ('never', None)
    assert buf.lookup(3 * SEC, 0) == ('ok', (3.0, 0.0, 0.0))


def test_scan_pairer_waits_for_the_pose_then_pairs():
    pairer = ScanPairer(tolerance=0.1, wait=1.0)
    pairer.add_pose('r1', 10 * SEC, (0.0, 0.0, 0.0), now=0.0)
    ready, dropped = pairer.add_scan('r1', int(10.05 * SEC), 'scan-a', now=0.0)
    assert ready == [] and dropped == 0 and pairer.waiting == 1
    ready, dropped = pairer.add_pose('r1', int(10.1 * SEC), (1.0, 0.0, 0.0), now=0.1)
    assert [p for p, _ in ready] == ['scan-a'] and ready[0][1][0] == pytest.approx(0.5)
    assert pairer.waiting == 0


def test_scan_pairer_drops_scans_that_wait_too_long_or_cannot_pair():
    pairer = ScanPairer(tolerance=0.1, wait=1.0)
    pairer.add_scan('r2', 5 * SEC, 'lonely', now=0.0)
    assert pairer.expire(now=0.5) == 0
    assert pairer.expire(now=1.5) == 1 and pairer.waiting == 0
    pairer.add_pose('r2', 7 * SEC, (0.0, 0.0, 0.0), now=2.0)
    ready, dropped = pairer.add_scan('r2', 6 * SEC, 'too-old', now=2.0)
    assert ready == [] and dropped == 1
    # Robots do not share poses.
    ready, dropped = pairer.add_scan('r1', 7 * SEC, 'other-robot', now=2.0)
    assert ready == [] and dropped == 0 and pairer.waiting == 1


def test_pose_buffer_needs_room_for_two_poses():
    with pytest.raises(PairingError, match='capacity must be >= 2, got 1'):
        PoseBuffer(capacity=1)


@pytest.mark.parametrize('first', ['pose', 'scan'])
def test_a_jump_back_in_time_clears_the_robot_and_the_new_lap_pairs(first):
    # A bag played in a loop: the second lap's stamps are 100 s earlier than the first's.
    # Without the jump rule its scans would be paired with the first lap's poses or dropped.
    pairer = ScanPairer(tolerance=1.0, wait=60.0, time_jump=1.0)
    for t in (100, 101, 102):
        pairer.add_pose('r1', t * SEC, (float(t), 0.0, 0.0), now=0.0)
    pairer.add_pose('r2', 102 * SEC, (9.0, 0.0, 0.0), now=0.0)
    ready, _ = pairer.add_scan('r1', int(101.5 * SEC), 'lap-1', now=0.0)
    assert [p for p, _ in ready] == ['lap-1']
    pairer.add_scan('r1', int(102.5 * SEC), 'waiting', now=0.0)  # its pose never comes
    assert pairer.jumps == 0 and pairer.waiting == 1
    if first == 'pose':
        ready, dropped = pairer.add_pose('r1', 2 * SEC, (-2.0, 0.0, 0.0), now=1.0)
        assert (pairer.jumps, pairer.jump_drops, dropped, ready) == (1, 1, 0, [])
        ready, dropped = pairer.add_scan('r1', int(2.05 * SEC), 'lap-2', now=1.0)
    else:
        ready, dropped = pairer.add_scan('r1', int(2.05 * SEC), 'lap-2', now=1.0)
        assert (pairer.jumps, pairer.jump_drops, dropped, ready) == (1, 1, 0, [])
        ready, dropped = pairer.add_pose('r1', 2 * SEC, (-2.0, 0.0, 0.0), now=1.0)
    assert ready == [] and dropped == 0 and pairer.jumps == 1  # no second jump
    assert pairer.jump_drops == 1
    ready, _ = pairer.add_pose('r1', int(2.1 * SEC), (-1.0, 0.0, 0.0), now=1.0)
    assert [p for p, _ in ready] == ['lap-2'] and ready[0][1][0] == pytest.approx(-1.5)
    # the other robot kept its poses; a small step back is no jump
    ready, _ = pairer.add_scan('r2', 102 * SEC, 'r2', now=1.0)
    assert [p for p, _ in ready] == ['r2']
    pairer.add_pose('r1', int(1.5 * SEC), (0.0, 0.0, 0.0), now=1.0)
    assert pairer.jumps == 1
    # 0: never a jump
    never = ScanPairer(tolerance=0.1, wait=60.0)
    never.add_pose('r1', 100 * SEC, (0.0, 0.0, 0.0), now=0.0)
    never.add_pose('r1', 1 * SEC, (0.0, 0.0, 0.0), now=0.0)
    assert never.jumps == 0
