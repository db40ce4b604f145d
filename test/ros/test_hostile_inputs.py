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
Property-based tests (hypothesis): hostile messages through conversion into the session.

The path is the mapper node's own, without the graph: a ``LaserScan`` and a ``PoseStamped``
built from any field values a publisher can send are converted
(:mod:`imgp_mapping.ros.convert`), then buffered and integrated by a
:class:`~imgp_mapping.online.session.MappingSession`. Whatever they hold (NaN, +-inf,
subnormal and 1e308-sized floats, zero or many beams, extreme angle fields and quaternions,
stamps in any order), only the documented refusals may be raised, the session stays
consistent, and valid scans sent afterwards are mapped (issue 16, point 3).

"""

import math

from geometry_msgs.msg import PoseStamped
from hypothesis import event, example, given, HealthCheck, settings, strategies as st
from imgp_mapping.geometry.observations import ObservationError
from imgp_mapping.online.session import MappingSession, SessionConfig, SessionError
from imgp_mapping.options.generate import load_profile
from imgp_mapping.ros import convert
import numpy as np
import pytest
from sensor_msgs.msg import LaserScan

pytestmark = pytest.mark.ros

F32_MAX = 3.4028234663852886e38
#: what the message fields can carry: float64 (poses) and float32 (scans), with the values
#: that break arithmetic mixed in often
SPECIAL = [0.0, -0.0, 1e308, -1e308, 5e-324, -5e-324, 1e-310, 1e30, -1e30, math.pi,
           2 * math.pi, 1e6, math.inf, -math.inf, math.nan]
F64 = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True),
                st.floats(-50.0, 50.0))
F32 = st.one_of(st.sampled_from([v for v in SPECIAL if not abs(v) > F32_MAX or
                                 not math.isfinite(v)] + [F32_MAX, -F32_MAX, 1e-45]),
                st.floats(width=32, allow_nan=True, allow_infinity=True),
                st.floats(-10.0, 10.0, width=32))
STAMP = st.one_of(st.sampled_from([0, 1, 2**31 - 1, 10**18]),
                  st.integers(0, 2**31 - 1))


def scan_msgs() -> st.SearchStrategy[LaserScan]:
    """
    Return scans with any field values, of 0 to 3,000 beams (lengths may disagree).

    Each field is plausible or hostile, so that enough scans pass the conversion to reach the
    session with absurd values in them.
    """
    @st.composite
    def build(draw: st.DrawFn) -> LaserScan:
        msg = LaserScan()
        n = draw(st.one_of(st.integers(0, 40), st.sampled_from([0, 1, 2, 3000])))
        if draw(st.integers(0, 3)):  # a consistent angle set, most of the time
            a0 = draw(st.floats(-4.0, 4.0, width=32))
            inc = draw(st.floats(2.0**-13, 0.5, width=32))
            msg.angle_min, msg.angle_increment = a0, inc
            msg.angle_max = float(np.float32(a0 + (max(n, 1) - 1) * np.float32(inc)))
        else:
            msg.angle_min, msg.angle_max = draw(F32), draw(F32)
            msg.angle_increment = draw(F32)
        if draw(st.integers(0, 2)):
            msg.range_min = draw(st.sampled_from([0.0, 0.1, 1e-45]))
            msg.range_max = draw(st.sampled_from([8.0, 30.0, 1e30, F32_MAX]))
        else:
            msg.range_min, msg.range_max = draw(F32), draw(F32)
        fill = draw(st.lists(st.one_of(F32, st.floats(0.0, 40.0, width=32)),
                             min_size=1, max_size=8))
        msg.ranges = np.resize(np.array(fill, dtype=np.float32), n)
        if draw(st.booleans()):
            msg.intensities = np.ones(draw(st.sampled_from([0, n, n + 1])), dtype=np.float32)
        sec, nanosec = divmod(draw(STAMP), 10**9)
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), int(nanosec)
        return msg

    return build()


def pose_msgs() -> st.SearchStrategy[PoseStamped]:
    """Return poses with any position and quaternion (plausible or hostile, field by field)."""
    near = st.floats(-30.0, 30.0)

    @st.composite
    def build(draw: st.DrawFn) -> PoseStamped:
        msg = PoseStamped()
        p, q = msg.pose.position, msg.pose.orientation
        p.x, p.y, p.z = (draw(st.one_of(near, near, F64)) for _ in range(3))
        if draw(st.booleans()):
            yaw = draw(st.one_of(st.floats(-10.0, 10.0), F64))
            q.z, q.w = (math.sin(0.5 * yaw), math.cos(0.5 * yaw)) if math.isfinite(yaw) \
                else (yaw, yaw)
        else:
            q.x, q.y, q.z, q.w = draw(F64), draw(F64), draw(F64), draw(F64)
        sec, nanosec = divmod(draw(STAMP), 10**9)
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), int(nanosec)
        return msg

    return build()


@settings(max_examples=300, deadline=None)
@given(scan_msgs())
def test_a_scan_message_converts_or_is_refused_with_a_reason(msg):
    try:
        scan = convert.laserscan_to_arrays(msg, max_beams=2000)
    except convert.ConversionError as e:
        assert str(e)
        return
    n = scan.ranges.shape[0]
    assert 1 <= n <= 2000 and scan.angles.shape == (n,)
    assert np.isfinite(scan.angles).all()
    assert math.isfinite(scan.range_min) and math.isfinite(scan.range_max)
    assert 0 <= scan.range_min < scan.range_max


@settings(max_examples=300, deadline=None)
@given(pose_msgs())
def test_a_pose_message_converts_or_is_refused_with_a_reason(msg):
    try:
        _, (x, y, yaw) = convert.pose_to_xyyaw(msg)
    except convert.ConversionError as e:
        assert str(e)
        return
    assert math.isfinite(x) and math.isfinite(y) and -math.pi <= yaw <= math.pi


def valid_scans(n=6):
    """Return the paper scenario's first ``n`` scans and the end points of their returns."""
    from imgp_mapping.geometry.observations import scan_to_beams
    from imgp_mapping.sim import world

    scans = world.two_robot_scenario().scans[:n]
    hits = [scan_to_beams(s.pose, s.angles, s.ranges, range_min=s.range_min,
                          range_max=s.range_max) for s in scans]
    return scans, np.concatenate([b.endpoints[b.hit] for b in hits])


def feed(session, scan_msg, pose_msg):
    """
    Do what the node does with a scan and the pose it is paired with.

    Return the beams buffered, or None when the scan was refused (by the conversion or the
    session, the only refusals there are).
    """
    try:
        scan = convert.laserscan_to_arrays(scan_msg, max_beams=2000)
        _, pose = convert.pose_to_xyyaw(pose_msg)
        return session.add_scan(pose, scan.angles, scan.ranges, range_min=scan.range_min,
                                range_max=scan.range_max, stamp_ns=scan.stamp_ns)
    except (convert.ConversionError, ObservationError, SessionError) as e:
        assert str(e)
        return None


def beams_along_a_wall():
    """
    Return a scan and a pose that are hostile in form and plausible in content.

    Six max-range beams from the origin (its quaternion's w is 1e308, which normalises to no
    rotation) run along the scenario's bottom wall and pass through cells the valid scans hit:
    they bring the hit cells' mean to 0.5975, which a fixed bound of 0.6 refused (found by
    hypothesis in CI).
    """
    scan = LaserScan(angle_min=0.0, angle_max=0.0390625, angle_increment=0.0078125,
                     range_max=8.0, ranges=[8.0] * 6)
    pose = PoseStamped()
    pose.pose.orientation.w = 1e308
    return scan, pose


def settle(session):
    """Step ``session`` until it is idle (30 steps at most); return its last map, or None."""
    snap = None
    for _ in range(30):
        snap = session.step() or snap
        if session.idle:
            break
    return snap


def prob_at(snap, points):
    """Return the map's probability at ``points``; 0.5 (unknown) outside it or with no map."""
    out = np.full(len(points), 0.5)
    if snap is not None:
        rows, cols = snap.grid.world_to_index(points)
        inside = snap.grid.contains(rows, cols)
        out[inside] = snap.prob[rows[inside], cols[inside]]
    return out


# 'profile' is OM_IMGP with the real_laser profile's online settings (the split steps and
# halves, admission, bounded local steps), at the scenario's 0.25 m cells.
@pytest.mark.parametrize('backend, bounds, examples', [
    ('ogm', None, 60), ('ogm', (-1.0, -1.0, 23.0, 19.0), 30),
    ('imgp', (-1.0, -1.0, 23.0, 19.0), 12), ('profile', (-1.0, -1.0, 23.0, 19.0), 15)])
def test_hostile_messages_never_break_the_session_and_valid_data_is_mapped_after(
        backend, bounds, examples):
    fixed = {} if bounds is None else {'bounds': bounds}
    if backend == 'profile':
        fixed = {**load_profile('real_laser'), **fixed}
        backend = 'imgp'
    config = SessionConfig.of(**{**fixed, 'backend': backend, 'resolution': 0.25,
                                 'burn_in': 0, 'min_samples': 1, 'max_iterations': 2})

    @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(st.tuples(scan_msgs(), pose_msgs()), min_size=1, max_size=6),
           st.integers(0, 3))
    @example(burst=[beams_along_a_wall()], steps_between=0)
    def run(burst, steps_between):
        session = MappingSession(config, rng=np.random.default_rng(0))
        alone = MappingSession(config, rng=np.random.default_rng(0))  # the burst, nothing else
        buffered = 0
        for scan_msg, pose_msg in burst:
            n = feed(session, scan_msg, pose_msg)
            feed(alone, scan_msg, pose_msg)
            event('a hostile scan refused' if n is None else
                  'a hostile scan buffered with beams' if n else 'a hostile scan without beams')
            buffered += n or 0
        for _ in range(steps_between):
            snap = session.step()  # must not raise
            if snap is not None:
                assert np.isfinite(snap.prob).all() and np.isfinite(snap.var).all()
                assert ((snap.prob >= 0) & (snap.prob <= 1)).all() and (snap.var >= 0).all()
        scans, hits = valid_scans()
        for k, scan in enumerate(scans):
            try:
                buffered += session.add_scan(scan.pose, scan.angles, scan.ranges,
                                             range_min=scan.range_min,
                                             range_max=scan.range_max,
                                             stamp_ns=(k + 1) * 10**9)
            except SessionError as e:
                # A growing grid: a plausible scan far away came first and took what
                # max_cells allows, so the world would outgrow it. Refused by the rule.
                assert bounds is None and 'max_cells' in str(e), e
                event('valid scans refused: the hostile ones took max_cells')
                return
        snap = settle(session)
        assert session.idle and snap is not None
        assert session.pending_beams == 0 and session.failure_counts == (0, 0)
        # every beam buffered was offered to the admission rule; those admitted are mapped
        assert snap.stats.n_offered == buffered
        assert snap.stats.n_beams == snap.stats.n_admitted <= buffered
        assert np.isfinite(snap.prob).all() and ((snap.prob >= 0) & (snap.prob <= 1)).all()
        rows, cols = snap.grid.world_to_index(hits)
        assert snap.grid.contains(rows, cols).all()
        # The valid scans are mapped: their hit cells read occupied, and more so than after
        # the burst alone. Not a fixed bound on their own: a plausible hostile scan (a valid
        # pose, max-range beams along a wall) is data too, and may rightly pass through them.
        mapped, before = snap.prob[rows, cols], prob_at(settle(alone), hits)
        assert mapped.mean() > 0.5 and (mapped - before).mean() > 0.05

    run()
