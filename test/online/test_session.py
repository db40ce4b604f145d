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

"""Tests of the incremental mapping session and of scan/pose pairing."""

import math
import time

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.online.session import (interpolate_pose, MappingSession, PoseBuffer, ScanPairer,
                                         SessionConfig, SessionError)
import numpy as np
import pytest

SEC = 1_000_000_000
ANGLES = np.linspace(-math.pi / 2, math.pi / 2, 17)


def scans_in_a_box(n=6):
    """Return scans from inside a 10 m x 8 m room (walls at x=0,10 and y=0,8)."""
    out = []
    for k in range(n):
        x, y, yaw = 2.0 + 1.2 * k, 3.0 + 0.3 * (k % 2), 0.4 * k
        theta = yaw + ANGLES
        c, s = np.cos(theta), np.sin(theta)
        with np.errstate(divide='ignore'):
            tx = np.where(c > 0, (10 - x) / c, np.where(c < 0, -x / c, np.inf))
            ty = np.where(s > 0, (8 - y) / s, np.where(s < 0, -y / s, np.inf))
        r = np.minimum(tx, ty)
        out.append(((x, y, yaw), np.where(r < 8.0, r, np.inf)))
    return out


def hit_points(n=6):
    """Return the ``(m, 2)`` end points of the returned beams of :func:`scans_in_a_box`."""
    pts = []
    for (x, y, yaw), r in scans_in_a_box(n):
        ok = np.isfinite(r)
        theta = yaw + ANGLES[ok]
        pts.append(np.column_stack([x + r[ok] * np.cos(theta), y + r[ok] * np.sin(theta)]))
    return np.concatenate(pts)


# -- pose pairing ---------------------------------------------------------------------------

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


# -- configuration --------------------------------------------------------------------------

@pytest.mark.parametrize('kwargs, match', [
    ({'backend': 'nope'}, 'backend'),
    ({'resolution': 0.0}, 'resolution'),
    ({'resolution': math.nan}, 'resolution'),
    ({'bounds': (0.0, 0.0, -1.0, 5.0)}, 'bounds'),
    ({'bounds': (0.0, 0.0, 1e5, 1e5)}, 'max_cells'),
    ({'median_window': 0}, 'median_window'),
    ({'alpha': -1.0}, 'alpha'),
    ({'prediction': 'mean'}, 'prediction'),
    ({'quadrature_panel_nodes': 1}, 'quadrature_panel_nodes'),
    ({'quadrature_panel_length': 0.0}, 'quadrature_panel_length'),
    ({'max_segment_length': 0.0}, 'max_segment_length'),
])
def test_invalid_configuration_is_refused_with_the_value(kwargs, match):
    with pytest.raises(SessionError, match=match):
        SessionConfig(**kwargs)


def test_quadrature_settings_reach_the_mixture():
    from imgp_mapping.online.session import _ImgpBackend

    config = SessionConfig(quadrature_panel_length=1.5, quadrature_panel_nodes=9)
    quadrature = _ImgpBackend(config, np.random.default_rng(0))._model.config.quadrature
    assert (quadrature.panel_length, quadrature.panel_nodes) == (1.5, 9)


def test_max_segment_length_splits_what_the_session_integrates(ogm):
    counts = {}
    for max_len in (math.inf, 2.0):
        session = MappingSession(SessionConfig(backend='ogm', max_segment_length=max_len),
                                 rng=np.random.default_rng(0))
        # One 6 m return: a hit plus a 5.9 m free segment, or the hit plus three pieces.
        session.add_scan((0.0, 0.0, 0.0), np.array([0.0]), np.array([6.0]), range_min=0.1,
                         range_max=8.0, stamp_ns=SEC)
        snap = session.step()
        assert snap is not None
        counts[max_len] = snap.stats.n_observations
    assert counts == {math.inf: 2, 2.0: 4}


def test_session_without_data_does_nothing():
    session = MappingSession(SessionConfig(backend='ogm'), rng=np.random.default_rng(0))
    assert session.idle and session.step() is None and session.snapshot is None


def test_bad_beams_are_refused():
    session = MappingSession(SessionConfig(backend='ogm'), rng=np.random.default_rng(0))
    with pytest.raises(ValueError):
        session.add_scan((0.0, math.nan, 0.0), ANGLES, np.ones(17), range_min=0.1,
                         range_max=8.0, stamp_ns=1)
    assert session.pending_beams == 0


# -- the OGM backend ------------------------------------------------------------------------

@pytest.fixture
def ogm():
    pytest.importorskip('imgp_mapping.models.ogm')


def test_grid_grows_on_the_lattice_and_stamp_is_the_newest(ogm):
    session = MappingSession(SessionConfig(backend='ogm', resolution=0.2, grow_margin=0.5),
                             rng=np.random.default_rng(0))
    scans = scans_in_a_box()
    for k, (pose, ranges) in enumerate(scans[:2]):
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                         stamp_ns=(k + 1) * SEC)
    first = session.step()
    assert first is not None and first.stamp_ns == 2 * SEC
    assert first.prob.shape == first.grid.shape == first.var.shape
    for pose, ranges in scans[2:]:
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    snap = session.step()
    g0, g1 = first.grid, snap.grid
    assert snap.stamp_ns == 2 * SEC  # older stamps never move it back
    assert g1.width >= g0.width and g1.height >= g0.height
    for grid in (g0, g1):
        assert math.isclose(grid.origin_x / 0.2, round(grid.origin_x / 0.2), abs_tol=1e-6)
        assert math.isclose(grid.origin_y / 0.2, round(grid.origin_y / 0.2), abs_tol=1e-6)
    # The room's walls lie inside the grid, with the margin.
    assert g1.extent[0] <= -0.5 + 1e-9 and g1.extent[1] >= 10.5 - 1e-9
    assert snap.stats.n_scans == len(scans) and snap.stats.converged
    assert session.idle and session.step() is None


def test_ogm_snapshot_marks_walls_free_space_and_unobserved(ogm):
    bounds = (-1.0, -1.0, 11.0, 9.0)
    session = MappingSession(SessionConfig(backend='ogm', bounds=bounds),
                             rng=np.random.default_rng(0))
    for pose, ranges in scans_in_a_box():
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    snap = session.step()
    assert snap.grid == GridSpec.covering(*bounds, 0.2)
    rows, cols = snap.grid.world_to_index(hit_points())
    assert snap.prob[rows, cols].mean() > 0.6
    rows, cols = snap.grid.world_to_index(np.array([[5.0, 4.0], [-0.7, -0.7]]))
    p, v = snap.prob[rows, cols], snap.var[rows, cols]
    assert p[0] < 0.5 and v[0] <= 0.25
    assert p[1] == 0.5 and v[1] == 1.0


def test_reset_forgets_everything(ogm):
    session = MappingSession(SessionConfig(backend='ogm'), rng=np.random.default_rng(0))
    pose, ranges = scans_in_a_box()[0]
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    assert session.step() is not None
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    session.reset()
    assert session.snapshot is None and session.pending_beams == 0
    assert session.step() is None
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=3 * SEC)
    snap = session.step()
    assert snap.stats.n_scans == 1 and snap.stats.iteration == 1 and snap.stamp_ns == 3 * SEC


# -- the IMGP backend -----------------------------------------------------------------------

def test_imgp_session_converges_to_a_map():
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    config = SessionConfig(backend='imgp', bounds=(-1.0, -1.0, 11.0, 9.0), resolution=0.4,
                           burn_in=1, min_samples=2, max_iterations=6)
    session = MappingSession(config, rng=np.random.default_rng(1))
    for k, (pose, ranges) in enumerate(scans_in_a_box(4)):
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                         stamp_ns=(k + 1) * SEC)
    snaps = []
    while not session.idle:
        snaps.append(session.step())
    assert 1 < len(snaps) <= 6 and snaps[-1].stats.converged
    assert snaps[-1].stats.n_experts >= 1 and snaps[-1].stamp_ns == 4 * SEC
    snap = snaps[-1]
    rows, cols = snap.grid.world_to_index(hit_points(4))
    assert snap.prob[rows, cols].mean() > 0.6
    rows, cols = snap.grid.world_to_index(np.array([[5.0, 4.0]]))
    assert snap.prob[rows, cols][0] < 0.5
    assert np.all((snap.prob >= 0) & (snap.prob <= 1)) and np.all(snap.var >= 0)


def test_integration_delay_batches_a_burst(ogm):
    session = MappingSession(SessionConfig(backend='ogm', integration_delay=0.3),
                             rng=np.random.default_rng(0))
    scans = scans_in_a_box(3)
    pose, ranges = scans[0]
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    assert not session.idle
    assert session.step() is None and session.pending_beams == 17
    for pose, ranges in scans[1:]:
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    time.sleep(0.35)
    snap = session.step()
    assert snap.stats.n_scans == 3 and session.pending_beams == 0


def test_a_stopped_step_returns_no_map(ogm):
    session = MappingSession(SessionConfig(backend='ogm'), rng=np.random.default_rng(0))
    pose, ranges = scans_in_a_box()[0]
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    assert session.step(should_stop=lambda: True) is None
    assert session.snapshot is None and session.pending_beams == 0
    assert session.step() is not None


def test_no_return_range_zero_drops_beams_without_a_return(ogm):
    session = MappingSession(SessionConfig(backend='ogm'), rng=np.random.default_rng(0))
    pose, ranges = scans_in_a_box()[0]
    n_inf = int(np.isposinf(ranges).sum())
    assert 0 < n_inf < ranges.shape[0]
    kept = session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC,
                            no_return_range=0.0)
    assert kept == ranges.shape[0] - n_inf
    assert session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                            stamp_ns=SEC) == ranges.shape[0]


def test_predict_margin_predicts_only_near_observed_cells_as_map_log_does():
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    from imgp_mapping.experiments.maplog import prediction_mask
    from imgp_mapping.geometry.observations import concat_beams, scan_to_beams

    # No bounds: the grid grows with each scan, so the observed mask is re-placed too.
    config = SessionConfig(backend='imgp', resolution=0.3, grow_margin=3.0, predict_margin=0.8,
                           burn_in=0, min_samples=1, max_iterations=2)
    session = MappingSession(config, rng=np.random.default_rng(2))
    scans = scans_in_a_box(3)
    for k, (pose, ranges) in enumerate(scans):
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                         stamp_ns=(k + 1) * SEC)
        snap = session.step()
    beams = concat_beams([scan_to_beams(p, ANGLES, r, range_min=0.1, range_max=8.0)
                          for p, r in scans])
    expected = prediction_mask(snap.grid, beams, 0.8)
    assert 0 < expected.sum() < expected.size
    far = ~expected
    assert np.all(snap.prob[far] == 0.5) and np.all(snap.var[far] >= 1.0)
    assert np.all(snap.prob[expected] != 0.5)
