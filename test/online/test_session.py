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

"""Tests of the incremental mapping session."""

import math
import pickle
import time
import types

from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.online import session as session_module
from imgp_mapping.online.session import MappingSession, SessionConfig, SessionError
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
        SessionConfig.of(**kwargs)


def test_quadrature_settings_reach_the_mixture():
    from imgp_mapping.online.backends import make_backend

    config = SessionConfig.of(quadrature_panel_length=1.5, quadrature_panel_nodes=9)
    quadrature = make_backend(config, np.random.default_rng(0)).model.config.quadrature
    assert (quadrature.panel_length, quadrature.panel_nodes) == (1.5, 9)


def test_max_segment_length_splits_what_the_session_integrates(ogm):
    counts = {}
    for max_len in (math.inf, 2.0):
        session = MappingSession(SessionConfig.of(backend='ogm', max_segment_length=max_len),
                                 rng=np.random.default_rng(0))
        # One 6 m return: a hit plus a 5.9 m free segment, or the hit plus three pieces.
        session.add_scan((0.0, 0.0, 0.0), np.array([0.0]), np.array([6.0]), range_min=0.1,
                         range_max=8.0, stamp_ns=SEC)
        snap = session.step()
        assert snap is not None
        counts[max_len] = snap.stats.n_observations
    assert counts == {math.inf: 2, 2.0: 4}


def test_session_without_data_does_nothing():
    session = MappingSession(SessionConfig.of(backend='ogm'), rng=np.random.default_rng(0))
    assert session.idle and session.step() is None and session.snapshot is None


def test_bad_beams_are_refused():
    session = MappingSession(SessionConfig.of(backend='ogm'), rng=np.random.default_rng(0))
    with pytest.raises(ValueError):
        session.add_scan((0.0, math.nan, 0.0), ANGLES, np.ones(17), range_min=0.1,
                         range_max=8.0, stamp_ns=1)
    assert session.pending_beams == 0


# -- the OGM backend ------------------------------------------------------------------------

@pytest.fixture
def ogm():
    pytest.importorskip('imgp_mapping.models.ogm')


def test_grid_grows_on_the_lattice_and_stamp_is_the_newest(ogm):
    session = MappingSession(SessionConfig.of(backend='ogm', resolution=0.2, grow_margin=0.5),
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
    session = MappingSession(SessionConfig.of(backend='ogm', bounds=bounds),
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
    session = MappingSession(SessionConfig.of(backend='ogm'), rng=np.random.default_rng(0))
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
    config = SessionConfig.of(backend='imgp', bounds=(-1.0, -1.0, 11.0, 9.0), resolution=0.4,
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


def test_integration_delay_batches_a_burst(ogm, monkeypatch):
    # The session's own clock, moved by the test: a stall of the machine between add_scan and
    # step (a loaded CI runner) cannot make the delay pass early.
    now = [100.0]
    monkeypatch.setattr(session_module, 'time', types.SimpleNamespace(
        monotonic=lambda: now[0], perf_counter=time.perf_counter))
    session = MappingSession(SessionConfig.of(backend='ogm', integration_delay=0.3),
                             rng=np.random.default_rng(0))
    scans = scans_in_a_box(3)
    pose, ranges = scans[0]
    assert session.pending_due_at is None
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    assert not session.idle and session.pending_due_at == 100.3  # when the node steps next
    now[0] += 0.29  # the later scans of the burst come before the delay has passed
    assert session.step() is None and session.pending_beams == 17
    for pose, ranges in scans[1:]:
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    assert session.step() is None and session.pending_beams == 3 * 17
    assert session.pending_due_at == 100.3  # the oldest scan's delay, not the newest's
    now[0] += 0.01  # 0.3 s after the first scan: the whole burst joins the map at once
    snap = session.step()
    assert snap.stats.n_scans == 3 and session.pending_beams == 0
    assert session.pending_due_at is None


def test_a_stopped_step_returns_no_map(ogm):
    session = MappingSession(SessionConfig.of(backend='ogm'), rng=np.random.default_rng(0))
    pose, ranges = scans_in_a_box()[0]
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    assert session.step(should_stop=lambda: True) is None
    assert session.snapshot is None and session.pending_beams == 0
    assert session.step() is not None


def test_no_return_range_zero_drops_beams_without_a_return(ogm):
    session = MappingSession(SessionConfig.of(backend='ogm'), rng=np.random.default_rng(0))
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
    from imgp_mapping.geometry.coverage import prediction_mask
    from imgp_mapping.geometry.observations import concat_beams, scan_to_beams

    # No bounds: the grid grows with each scan, so the observed mask is re-placed too.
    config = SessionConfig.of(backend='imgp', resolution=0.3, grow_margin=3.0,
                              predict_margin=0.8, burn_in=0, min_samples=1, max_iterations=2)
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


def _scenario_session(step, **kw):
    """Map the paper's two-robot scenario to convergence with the ``step`` given."""
    from imgp_mapping.sim import world

    grid = world.TWO_ROBOT_WORLD.grid(0.2)
    x0, x1, y0, y1 = grid.extent
    config = SessionConfig.of(bounds=(x0, y0, x1, y1), resolution=0.2, sampler='parallel',
                              step=step, burn_in=2, min_samples=3, max_iterations=10, **kw)
    session = MappingSession(config, rng=np.random.default_rng(4))
    for i, scan in enumerate(world.two_robot_scenario().scans):
        session.add_scan(scan.pose, scan.angles, scan.ranges, range_min=scan.range_min,
                         range_max=scan.range_max, stamp_ns=(i + 1) * SEC)
    snaps = []
    while not session.idle and len(snaps) < 60:
        snaps.append(session.step())
    assert snaps[-1].stats.converged, len(snaps)
    truth = world.TWO_ROBOT_WORLD.ground_truth(grid)
    from sklearn.metrics import roc_auc_score

    return session, snaps, roc_auc_score(truth.ravel(), snaps[-1].prob.ravel())


def test_the_local_step_maps_the_scenario_as_the_global_one_does(monkeypatch):
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    from imgp_mapping.gp import learning

    _, _, global_auc = _scenario_session('global')
    session, snaps, local_auc = _scenario_session('local', tile_size=8, background_units=20)
    assert local_auc > 0.85 and abs(local_auc - global_auc) <= 0.02, (local_auc, global_auc)
    assert snaps[-1].stats.n_predicted < snaps[-1].grid.size  # the last steps were local
    # The experts' kept unit covariances (training) and cross-covariances of the tiles'
    # cells (prediction) change the cost of a step, not its numbers: every map of the run is
    # the same as with everything recomputed, to rounding only (the kept predictive means
    # answer part of a call, and BLAS may round a point's dot product differently in a
    # block of another size: 1 ulp in one cell of this run). The prediction never feeds back
    # into the sampler, so a rounding difference cannot grow.
    assert any(e._predict_memo is not None for e in session._local.model.book.experts.values())
    monkeypatch.setattr(learning, 'REUSE_COVARIANCES', False)
    plain_session, plain, _ = _scenario_session('local', tile_size=8, background_units=20)
    assert all(e._predict_memo is None and not e._unit_memo
               for e in plain_session._local.model.book.experts.values())
    assert len(plain) == len(snaps)
    for a, b in zip(plain, snaps):
        np.testing.assert_allclose(a.prob, b.prob, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.var, b.var, rtol=0, atol=1e-12)


def test_a_local_step_works_near_new_data_and_leaves_the_rest_of_the_map_alone():
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    # Two rooms 40 m apart (the same room, the robot's poses shifted), then one more scan in
    # the first: the step sweeps and predicts near it, and the second room's map is as it was.
    config = SessionConfig.of(backend='imgp', resolution=0.4, burn_in=1, min_samples=2,
                              max_iterations=6, tile_size=8, background_units=5)
    session = MappingSession(config, rng=np.random.default_rng(3))
    scans = scans_in_a_box(5)
    for k, (pose, ranges) in enumerate(scans[:4]):
        for dx in (0.0, 40.0):
            session.add_scan((pose[0] + dx, pose[1], pose[2]), ANGLES, ranges, range_min=0.1,
                             range_max=8.0, stamp_ns=(k + 1) * SEC)
    while not session.idle:
        before = session.step()
    assert before.stats.converged
    session.add_scan(*scans[4][:1], ANGLES, scans[4][1], range_min=0.1, range_max=8.0,
                     stamp_ns=9 * SEC)
    snap = session.step()
    grid = snap.grid
    assert grid == before.grid
    model = session._local.model
    in_first_room = sum(model.observations.start[model.book.units[u][0], 0] < 20.0
                        for u in range(model.n_units))
    # the first room's units (all within the gate's reach of the new scan) and the background
    assert 0 < snap.stats.n_swept <= in_first_room + 5 < model.n_units, snap.stats
    # no tile beyond the gate's reach of the first room (its beams sampled every 0.1 m)
    obs = model.observations
    first = obs.start[:, 0] < 20.0
    t = np.linspace(0.0, 1.0, 100)[:, None, None]
    points = (obs.start[first] + t * (obs.end[first] - obs.start[first])).reshape(-1, 2)
    near_first = session._tiles.keys_near(points, session._local.reach)
    assert 0 < snap.stats.n_predicted <= 64 * len(near_first) < 64 * session._tiles.n_tiles
    xs = grid.origin_x + (np.arange(grid.width) + 0.5) * grid.resolution
    far = np.broadcast_to(xs > 25.0, grid.shape)
    assert np.array_equal(snap.prob[far], before.prob[far])
    assert not np.array_equal(snap.prob[~far], before.prob[~far])
    while not session.idle:
        snap = session.step()
    assert snap.stats.converged and snap.stamp_ns == 9 * SEC


def test_bounded_local_steps_sweep_and_predict_at_most_their_limits_and_converge():
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    # A scan a step, then steps without data: with limits, each step sweeps at most
    # `settle_units` units and predicts the tiles new data restarted plus `predict_tiles`;
    # the session converges (its tiles settled) on a map like the unbounded one's.
    finals = {}
    for limits in ({}, {'settle_units': 6, 'predict_tiles': 1}):
        config = SessionConfig.of(backend='imgp', resolution=0.4, burn_in=1, min_samples=2,
                                  max_iterations=400, tile_size=8, background_units=0,
                                  refresh_tiles=1, **limits)
        session = MappingSession(config, rng=np.random.default_rng(3))
        snaps = []
        for k, (pose, ranges) in enumerate(scans_in_a_box(4)):
            session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                             stamp_ns=(k + 1) * SEC)
            snaps.append(session.step())
        while not session.idle and len(snaps) < 400:
            snaps.append(session.step())
        assert snaps[-1].stats.converged
        finals[bool(limits)] = snaps[-1]
        if limits:
            assert max(s.stats.n_swept for s in snaps) == 6
            assert all(s.stats.n_predicted <= 64 for s in snaps[4:])  # no new data: one tile
            assert session._tiles.n_tiles > 1
    assert finals[True].grid == finals[False].grid
    assert np.mean(np.abs(finals[True].prob - finals[False].prob)) < 0.05


def test_restart_cells_predicts_the_cells_new_data_reached_and_keeps_the_rest_as_shown(
        monkeypatch):
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    from imgp_mapping.online.tiles import TiledMaps

    # A scan a step into a box of 8-cell (3.2 m) tiles. With restart_cells, a restarted tile
    # that showed a map has the cells within restart_radius of the new data predicted, as
    # the mixture predicts them at that step, and every other cell as the map showed it; the
    # step predicts fewer cells than with whole tiles, and the session converges as closely.
    asked = []
    cells_of = TiledMaps.cells

    def record(self, key):
        out = cells_of(self, key)
        asked[-1].append((key, None if out is None else out[0].copy()))
        return out

    monkeypatch.setattr(TiledMaps, 'cells', record)
    finals, predicted = {}, {}
    for partial in (False, True):
        config = SessionConfig.of(backend='imgp', bounds=(-1.0, -1.0, 11.0, 9.0),
                                  resolution=0.4, burn_in=1, min_samples=2,
                                  max_iterations=60, tile_size=8, background_units=0,
                                  refresh_tiles=0, restart_radius=0.8, predict_tiles=1,
                                  prediction='mixture', restart_cells=partial)
        session = MappingSession(config, rng=np.random.default_rng(3))
        snaps, checked, kept = [], 0, 0
        for k, (pose, ranges) in enumerate(scans_in_a_box(6)):
            session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                             stamp_ns=(k + 1) * SEC)
            asked.append([])
            snaps.append(session.step())
            if not partial or k == 0:
                continue
            before, snap = snaps[-2], snaps[-1]
            assert snap.grid == before.grid
            g, t = snap.grid, 8
            for key, near in asked[-1]:
                if near is None:
                    continue
                rows = key[1] * t - round(g.origin_y / g.resolution) + np.arange(t)
                cols = key[0] * t - round(g.origin_x / g.resolution) + np.arange(t)
                rr, cc = (a.ravel() for a in np.meshgrid(rows, cols, indexing='ij'))
                inside = (rr >= 0) & (rr < g.height) & (cc >= 0) & (cc < g.width)
                near = near & inside
                mask = session._prediction_mask()  # None: every cell is predicted
                reach = near if mask is None else near & mask[np.clip(rr, 0, g.height - 1),
                                                              np.clip(cc, 0, g.width - 1)]
                assert near.any()
                kept += int(not near[inside].all())
                centres = session._tiles.centres(key)[reach]
                prob, _ = session._local.model.predict(centres)
                np.testing.assert_allclose(snap.prob[rr[reach], cc[reach]], prob, atol=1e-9)
                rest = inside & ~near
                assert np.array_equal(snap.prob[rr[rest], cc[rest]],
                                      before.prob[rr[rest], cc[rest]])
                checked += 1
        predicted[partial] = sum(s.stats.n_predicted for s in snaps)
        if partial:
            assert checked > 0 and kept > 0  # tiles restarted in part, and some cells kept
        while not session.idle and len(snaps) < 400:
            snaps.append(session.step())
        assert snaps[-1].stats.converged
        finals[partial] = snaps[-1]
    assert predicted[True] < predicted[False]
    assert finals[True].grid == finals[False].grid
    assert np.mean(np.abs(finals[True].prob - finals[False].prob)) < 0.02


def test_with_a_tile_limit_no_tile_is_frozen_before_it_had_its_maps():
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    # One tile predicted a step and a cap of 3 iterations: the tiles waiting their turn are
    # not settled by the session's cap after 3 steps without data, each has its own 3 maps.
    config = SessionConfig.of(backend='imgp', resolution=0.4, burn_in=1, min_samples=3,
                              max_iterations=3, tile_size=8, background_units=0,
                              refresh_tiles=0, predict_tiles=1)
    session = MappingSession(config, rng=np.random.default_rng(3))
    for k, (pose, ranges) in enumerate(scans_in_a_box(2)):
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                         stamp_ns=(k + 1) * SEC)
    snaps = [session.step()]
    while not session.idle and len(snaps) < 200:
        snaps.append(session.step())
    assert snaps[-1].stats.converged
    tiles = session._tiles._tiles.values()
    assert len(tiles) > 3
    assert len(snaps) > 3 + 1  # more steps than the cap: the tiles took turns
    assert all(t.settled and t.since >= 3 for t in tiles)


def test_a_draining_session_predicts_every_open_tile_and_does_not_save_the_flag():
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    # An owner that sends no more data (map-log after its last batch) lifts predict_tiles.
    config = SessionConfig.of(backend='imgp', resolution=0.4, burn_in=1, min_samples=3,
                              max_iterations=3, tile_size=8, background_units=0,
                              refresh_tiles=0, predict_tiles=1)
    predicted = {}
    for draining in (False, True):
        session = MappingSession(config, rng=np.random.default_rng(3))
        session.draining = draining
        for k, (pose, ranges) in enumerate(scans_in_a_box(2)):
            session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                             stamp_ns=(k + 1) * SEC)
        session.step()
        predicted[draining] = session.step().stats.n_predicted  # no new data
    assert predicted[False] <= 64 < predicted[True]  # one tile of 8 x 8 cells, or all open
    state = pickle.loads(session.dump_state())
    assert 'draining' not in state
    assert MappingSession.from_state(state, config).draining is False


@pytest.mark.parametrize('backend', ['ogm', 'imgp'])
def test_a_scan_that_would_outgrow_max_cells_is_refused_at_the_door_and_the_rest_is_mapped(
        backend):
    # A good scan, then absurd finite poses and a reading far beyond the grid, in one batch:
    # the absurd ones are refused as they arrive, the good one is integrated at the next step.
    config = SessionConfig.of(backend=backend, resolution=0.2, max_cells=20_000,
                              burn_in=0, min_samples=1, max_iterations=2)
    session = MappingSession(config, rng=np.random.default_rng(0))
    (pose, ranges), (pose2, ranges2) = scans_in_a_box(2)
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=SEC)
    for bad in [(1e308, 0.0, 0.0), (-1e308, 1e308, 0.0), (5e3, 0.0, 0.0)]:
        with pytest.raises(SessionError, match='max_cells'):
            session.add_scan(bad, ANGLES, ranges, range_min=0.1, range_max=8.0,
                             stamp_ns=2 * SEC)
    far = np.full(ANGLES.shape, 1e30)
    with pytest.raises(SessionError, match='max_cells'):
        session.add_scan(pose, ANGLES, far, range_min=0.1, range_max=1e31, stamp_ns=2 * SEC)
    assert session.pending_beams == len(ranges)
    snap = session.step()
    assert snap is not None and snap.stats.n_scans == 1 and snap.stats.n_beams == len(ranges)
    session.add_scan(pose2, ANGLES, ranges2, range_min=0.1, range_max=8.0, stamp_ns=3 * SEC)
    while not session.idle:
        snap = session.step()
    assert snap.stats.n_scans == 2 and snap.stamp_ns == 3 * SEC
    assert snap.grid.size <= 20_000


def test_the_session_hands_how_later_batches_join_to_the_mixture():
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    from imgp_mapping.models.imgp.config import IMGPError
    from imgp_mapping.online.backends import imgp_config

    assert imgp_config(SessionConfig()).join == 'conditional'
    assert imgp_config(SessionConfig.of(join='gate')).join == 'gate'
    with pytest.raises(SessionError, match='join'):
        SessionConfig.of(join='nearest')
    with pytest.raises(IMGPError, match='join'):
        imgp_config(SessionConfig()).__class__(join='nearest')


# -- failures: a scan that fails is dropped alone, nothing mapped is lost ---------------------

MARK = 7.77  # x of the pose of the scan whose integration fails


def _fail_on_the_mark(monkeypatch, where):
    """Make integrating beams from the MARK pose raise, in the model or before it."""
    def bad(beams):
        return bool(np.any(np.isclose(beams.origins[:, 0], MARK)))

    if where == 'observations':  # fails before the model is touched
        convert = session_module.beams_to_observations

        def failing_convert(beams, **kw):
            if bad(beams):
                raise RuntimeError('an unforeseen failure')
            return convert(beams, **kw)

        monkeypatch.setattr(session_module, 'beams_to_observations', failing_convert)
        return
    make = session_module.make_backend

    def make_failing(config, rng):
        backend = make(config, rng)
        add = backend.add

        def failing_add(beams, obs):
            add(beams, obs)
            if bad(beams):  # the model has taken the beams when it fails: its state is unsure
                raise RuntimeError('an unforeseen failure')

        backend.add = failing_add
        return backend

    monkeypatch.setattr(session_module, 'make_backend', make_failing)


@pytest.mark.parametrize('backend, where', [('ogm', 'model'), ('imgp', 'model'),
                                            ('imgp', 'observations')])
def test_a_scan_whose_integration_fails_is_dropped_alone_and_nothing_mapped_is_lost(
        monkeypatch, backend, where):
    _fail_on_the_mark(monkeypatch, where)
    config = SessionConfig.of(backend=backend, resolution=0.4, burn_in=0, min_samples=1,
                              max_iterations=3)
    session = MappingSession(config, rng=np.random.default_rng(0))
    scans = scans_in_a_box(5)

    def add(k, pose=None):
        p, r = scans[k]
        return session.add_scan(p if pose is None else pose, ANGLES, r, range_min=0.1,
                                range_max=8.0, stamp_ns=(k + 1) * SEC)

    n_good = add(0) + add(1)
    snap = session.step()
    assert snap is not None and snap.stats.n_scans == 2
    # One batch: a good scan, the failing one, another good scan.
    n_good += add(2)
    add(3, pose=(MARK, 4.0, 0.0))
    n_good += add(4)
    snap = session.step()
    assert snap is not None
    assert session.failure_counts[0] == 1
    # a failure in the model: built again before the next scan joins, and after the batch
    assert session.failure_counts[1] == (2 if where == 'model' else 0)
    assert snap.stats.n_scans == 4 and snap.stats.n_beams == n_good
    assert snap.stats.n_failed_scans == 1
    if backend == 'imgp':  # the mixture holds exactly the good scans' observations
        assert session._backend.model.n_observations == snap.stats.n_observations
    while not session.idle:
        snap = session.step()
    # every good scan is mapped, the first two (mapped before the failure) too
    hits = hit_points(5)
    per_scan = np.cumsum([int(np.isfinite(r).sum()) for _, r in scans])
    good = np.concatenate([hits[:per_scan[2]], hits[per_scan[3]:]])
    r, c = snap.grid.world_to_index(good)
    assert snap.prob[r, c].mean() > 0.6
    # and the next scan maps as usual
    add(1)
    snap = session.step()
    assert snap is not None and snap.stats.n_scans == 5
    assert session.failure_counts[0] == 1


def _fail_once(monkeypatch, cls, name):
    """Make ``cls.name`` break the partition and raise the first time it is called."""
    real = getattr(cls, name)
    calls = []

    def fails_once(self):
        calls.append(1)
        if len(calls) == 1:
            self.model.book.labels[:] = -7  # a sweep cut short: the partition is broken
            raise RuntimeError('an unforeseen failure')
        return real(self)

    monkeypatch.setattr(cls, name, fails_once)


def test_an_iteration_that_fails_part_way_is_rebuilt_from_the_data_at_the_next_step(
        monkeypatch):
    from imgp_mapping.models.imgp import local as local_module

    config = SessionConfig.of(resolution=0.4, burn_in=0, min_samples=1, max_iterations=3)
    session = MappingSession(config, rng=np.random.default_rng(0))
    for k, (pose, r) in enumerate(scans_in_a_box(3)):
        session.add_scan(pose, ANGLES, r, range_min=0.1, range_max=8.0, stamp_ns=(k + 1) * SEC)
    first = session.step()
    assert first is not None
    _fail_once(monkeypatch, local_module.LocalSteps, 'step')
    with pytest.raises(RuntimeError, match='unforeseen'):
        session.step()
    assert session.snapshot is first  # the map shown so far stays
    snap = session.step()
    assert snap is not None and session.failure_counts == (0, 1)
    assert snap.stats.n_beams == first.stats.n_beams and snap.stats.n_scans == 3
    assert (session._backend.model.book.labels >= 0).all()
    while not session.idle:
        snap = session.step()
    r, c = snap.grid.world_to_index(hit_points(3))
    assert snap.prob[r, c].mean() > 0.6


def test_on_fixed_bounds_a_scan_reaching_absurdly_far_outside_them_is_refused():
    config = SessionConfig.of(backend='ogm', bounds=(0.0, 0.0, 10.0, 8.0), resolution=0.2,
                              max_cells=10_000)  # 2 km: no laser reaches farther out
    session = MappingSession(config, rng=np.random.default_rng(0))
    (pose, ranges), = scans_in_a_box(1)
    for bad_pose, bad_ranges in [((1e15, 3.0, 0.0), ranges), ((-2.1e3, 3.0, 0.0), ranges),
                                 (pose, np.full(ANGLES.shape, 1e30))]:
        with pytest.raises(SessionError, match='outside the bounds'):
            session.add_scan(bad_pose, ANGLES, bad_ranges, range_min=0.1, range_max=1e31,
                             stamp_ns=SEC)
    # beams beyond the bounds by what lasers see are kept
    session.add_scan((5.0, 4.0, 0.0), ANGLES, np.full(ANGLES.shape, 25.0), range_min=0.1,
                     range_max=30.0, stamp_ns=SEC)
    session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0, stamp_ns=2 * SEC)
    snap = session.step()
    assert snap.stats.n_scans == 2 and snap.grid == GridSpec.covering(0.0, 0.0, 10.0, 8.0, 0.2)


def _spy_on_the_mixture(monkeypatch):
    """Record the calls of IMGPMap.add and .iterate, in order, into the list's last list."""
    from imgp_mapping.models.imgp.mixture import IMGPMap

    calls = []
    for name in ('add', 'iterate'):
        real = getattr(IMGPMap, name)

        def spy(self, *args, _real=real, _name=name, **kwargs):
            phase = kwargs.get('phase', 'both')  # a half of an iteration (split_sweep)
            calls[-1].append(_name if phase == 'both' else f'{_name}:{phase}')
            return _real(self, *args, **kwargs)

        monkeypatch.setattr(IMGPMap, name, spy)
    return calls


def _order_config(**options):
    """Return the config of a session on the box whose steps' order two tests compare."""
    return SessionConfig.of(backend='imgp', bounds=(-1.0, -1.0, 11.0, 9.0), resolution=0.4,
                            burn_in=1, min_samples=2, max_iterations=60, tile_size=8,
                            background_units=20, restart_radius=0.8, predict_tiles=1,
                            prediction='mixture', restart_cells=True, **options)


def _holds_the_mixtures_prediction(session, snap, hits, *, occupied=True):
    """Assert that the map reads the mixture's prediction now at the cells of ``hits``."""
    r, c = snap.grid.world_to_index(hits)
    g = snap.grid
    centres = np.column_stack([g.origin_x + (c + 0.5) * g.resolution,
                               g.origin_y + (r + 0.5) * g.resolution])
    prob, _ = session._local.model.predict(centres)
    np.testing.assert_allclose(snap.prob[r, c], prob, atol=1e-9)
    assert not occupied or snap.prob[r, c].mean() > 0.6


def test_integrate_last_sweeps_before_the_batch_joins_and_predicts_after_it(monkeypatch):
    pytest.importorskip('imgp_mapping.models.imgp.mixture')

    # With integrate_last, a step with a scan sweeps and trains the mixture as it stood, then
    # the scan joins, then the step predicts: the map it returns is the mixture's prediction
    # after the scan joined (the scan's hits read occupied at once), and nothing runs after.
    # Without it, the scan joins first and the sweep follows. Both converge to the same map.
    calls = _spy_on_the_mixture(monkeypatch)
    finals = {}
    hits = hit_points(6)
    per_scan = np.cumsum([0] + [int(np.isfinite(r).sum()) for _, r in scans_in_a_box(6)])
    for last in (False, True):
        config = _order_config(integrate_last=last)
        session = MappingSession(config, rng=np.random.default_rng(3))
        orders, snap = [], None
        for k, (pose, ranges) in enumerate(scans_in_a_box(6)):
            session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                             stamp_ns=(k + 1) * SEC)
            calls.append([])
            snap = session.step()
            orders.append(calls[-1])
            assert snap.stats.n_scans == k + 1
            _holds_the_mixtures_prediction(session, snap, hits[per_scan[k]:per_scan[k + 1]])
        # the first scan makes the mixture (no sweep before it, one after it either way)
        assert orders[0] == ['add', 'iterate'] if not last else orders[0] == ['add']
        expected = ['iterate', 'add'] if last else ['add', 'iterate']
        assert all(o == expected for o in orders[1:])
        calls.append([])
        while not session.idle and len(calls) < 400:
            snap = session.step()
        assert snap.stats.converged
        finals[last] = snap
    assert finals[True].grid == finals[False].grid
    assert np.mean(np.abs(finals[True].prob - finals[False].prob)) < 0.02


def test_split_step_publishes_a_scan_before_the_sweep_and_sweeps_before_the_next(
        monkeypatch):
    pytest.importorskip('imgp_mapping.models.imgp.mixture')

    # With split_step, a step that takes a scan only joins it and predicts the cells it
    # restarted: the map it returns holds the scan (its hits are the mixture's prediction at
    # once). The next step sweeps and trains, and leaves the scan that came meanwhile in the
    # buffer; the one after takes it. Without the option every step does both. Both end on
    # maps that agree.
    calls = _spy_on_the_mixture(monkeypatch)
    finals = {}
    hits = hit_points(6)
    scans = scans_in_a_box(6)
    per_scan = np.cumsum([0] + [int(np.isfinite(r).sum()) for _, r in scans])
    for split in (False, True):
        config = _order_config(split_step=split)
        session = MappingSession(config, rng=np.random.default_rng(3))
        orders, snap = [], None

        def add(k, session=session):
            pose, ranges = scans[k]
            session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                             stamp_ns=(k + 1) * SEC)

        add(0)
        for k in range(6):
            calls.append([])
            snap = session.step()
            orders.append(calls[-1])
            assert snap.stats.n_scans == k + 1
            _holds_the_mixtures_prediction(session, snap, hits[per_scan[k]:per_scan[k + 1]])
            if k + 1 < 6:
                add(k + 1)  # the next scan waits in the buffer
            if split and k > 0:  # the step after a scan joined sweeps, and takes nothing
                calls.append([])
                mixed = session.step()
                assert calls[-1] == ['iterate'] and mixed.stats.n_scans == k + 1
                assert (session.pending_beams > 0) == (k + 1 < 6)
        assert orders[0] == ['add', 'iterate']  # the first scan makes the mixture
        expected = ['add'] if split else ['add', 'iterate']
        assert all(o == expected for o in orders[1:])
        calls.append([])
        while not session.idle and len(calls) < 400:
            snap = session.step()
        assert snap.stats.converged and snap.stats.n_scans == 6
        finals[split] = snap
    assert finals[True].grid == finals[False].grid
    assert np.mean(np.abs(finals[True].prob - finals[False].prob)) < 0.02


def test_split_sweep_lets_a_waiting_scan_in_between_the_sweep_and_the_training(monkeypatch):
    pytest.importorskip('imgp_mapping.models.imgp.mixture')

    # With split_sweep, the mixing turn after a scan joined only sweeps (no map, nothing
    # published, its stages in last_timings); a scan that waits then joins before the
    # training half, whose map holds both. With nothing waiting the training half follows
    # the sweep at once, and with no half owed a step sweeps and trains as before. The maps
    # end as split_step's alone does.
    calls = _spy_on_the_mixture(monkeypatch)
    hits = hit_points(6)
    scans = scans_in_a_box(6)
    per_scan = np.cumsum([0] + [int(np.isfinite(r).sum()) for _, r in scans])
    finals = {}
    for halves in (False, True):
        session = MappingSession(_order_config(split_step=True, split_sweep=halves),
                                 rng=np.random.default_rng(3))

        def add(k, session=session):
            pose, ranges = scans[k]
            session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                             stamp_ns=(k + 1) * SEC)

        def step(session=session):
            calls.append([])
            return session.step(), calls[-1]

        def joins(k, session=session):
            before = session.snapshot.stats.n_scans
            snap, did = step()
            assert did == ['add'] and snap.stats.n_scans == before + 1
            _holds_the_mixtures_prediction(session, snap, hits[per_scan[k]:per_scan[k + 1]])
            return snap

        add(0)
        assert step()[1] == ['add', 'iterate']  # the first scan makes the mixture
        for k in (1, 4):
            add(k)
            joins(k)
            add(k + 1)  # waits in the buffer
            if not halves:
                snap, did = step()
                assert did == ['iterate'] and session.pending_beams > 0
                joins(k + 1)
                assert step()[1] == ['iterate']
                continue
            iteration = session.snapshot.stats.iteration
            snap, did = step()
            assert snap is None and did == ['iterate:sweep'] and session.pending_beams > 0
            assert 'clustering' in session.last_timings
            joined = joins(k + 1)  # the waiting scan comes before the training half
            snap, did = step()
            assert did == ['iterate:train'] and snap.stats.n_scans == joined.stats.n_scans
            assert snap.stats.iteration == iteration + 1 and session.pending_beams == 0
        if halves:  # nothing waits after the sweep: the training half is the next step
            add(3)
            joins(3)
            assert step()[:1] == (None,) and calls[-1] == ['iterate:sweep']
            assert step()[1] == ['iterate:train']
            assert step()[1] == ['iterate']  # no half owed: a whole mixing step
        else:
            add(3)
            joins(3)
        calls.append([])
        snap = session.snapshot
        while not session.idle and len(calls) < 400:
            snap = session.step() or snap
        assert snap.stats.converged and snap.stats.n_scans == 6
        finals[halves] = snap
    assert finals[True].grid == finals[False].grid
    assert np.mean(np.abs(finals[True].prob - finals[False].prob)) < 0.02


def test_keep_free_below_predicts_the_new_hits_at_once_and_ends_on_the_same_map():
    pytest.importorskip('imgp_mapping.models.imgp.mixture')

    # Cells that only new free segments reach and that read free wait for their tile's
    # turn; the cells of new hits are the mixture's prediction in the step that took them.
    hits = hit_points(6)
    scans = scans_in_a_box(6)
    per_scan = np.cumsum([0] + [int(np.isfinite(r).sum()) for _, r in scans])
    finals = {}
    for keep in (0.0, 0.3):
        session = MappingSession(_order_config(keep_free_below=keep),
                                 rng=np.random.default_rng(3))
        for k, (pose, ranges) in enumerate(scans):
            session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                             stamp_ns=(k + 1) * SEC)
            snap = session.step()
            _holds_the_mixtures_prediction(session, snap, hits[per_scan[k]:per_scan[k + 1]])
        for _ in range(400):
            if session.idle:
                break
            snap = session.step()
        assert snap.stats.converged
        finals[keep] = snap
        # an obstacle where the map read free: its hits' cells are predicted at once
        pose, ranges = scans[5]
        short = np.where(np.arange(ranges.shape[0]) % 4 == 0, 0.5 * ranges, ranges)
        session.add_scan(pose, ANGLES, short, range_min=0.1, range_max=8.0, stamp_ns=7 * SEC)
        new = np.isfinite(short) & (short < ranges)
        angle = pose[2] + ANGLES[new]
        obstacle = np.column_stack([pose[0] + short[new] * np.cos(angle),
                                    pose[1] + short[new] * np.sin(angle)])
        r, c = snap.grid.world_to_index(obstacle)
        assert snap.prob[r, c].max() < keep or keep == 0.0  # it read free
        _holds_the_mixtures_prediction(session, session.step(), obstacle, occupied=False)
    assert np.mean(np.abs(finals[0.3].prob - finals[0.0].prob)) < 0.02


def test_with_integrate_last_a_sweep_that_fails_loses_no_scan(monkeypatch):
    pytest.importorskip('imgp_mapping.models.imgp.mixture')
    from imgp_mapping.models.imgp import local as local_module

    # The sweep runs while the step holds a batch not yet integrated: when it fails, the
    # batch goes back to the buffer, the map shown stays, and the next step rebuilds the
    # mixture and maps every scan.
    config = SessionConfig.of(resolution=0.4, burn_in=0, min_samples=1, max_iterations=3,
                              integrate_last=True)
    session = MappingSession(config, rng=np.random.default_rng(0))
    scans = scans_in_a_box(4)
    for k, (pose, r) in enumerate(scans[:3]):
        session.add_scan(pose, ANGLES, r, range_min=0.1, range_max=8.0, stamp_ns=(k + 1) * SEC)
    first = session.step()
    assert first is not None and first.stats.n_scans == 3
    _fail_once(monkeypatch, local_module.LocalSteps, 'sweep')
    pose, r = scans[3]
    session.add_scan(pose, ANGLES, r, range_min=0.1, range_max=8.0, stamp_ns=4 * SEC)
    with pytest.raises(RuntimeError, match='unforeseen'):
        session.step()
    assert session.snapshot is first  # the map shown so far stays
    assert session.pending_beams == int(np.isfinite(r).sum())  # the scan waits, not lost
    snap = session.step()
    assert snap is not None and session.failure_counts == (0, 1)
    assert snap.stats.n_scans == 4 and session.pending_beams == 0
    assert (session._backend.model.book.labels >= 0).all()
    while not session.idle:
        snap = session.step()
    r, c = snap.grid.world_to_index(hit_points(4))
    assert snap.prob[r, c].mean() > 0.6
