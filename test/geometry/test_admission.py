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

"""Admission (issue 14, point 1): which offered beams join the training set."""

from __future__ import annotations

import json
import os
import pathlib

from imgp_mapping.experiments import maplog
from imgp_mapping.geometry.admission import (Admission, AdmissionError, AdmissionOptions,
                                             CellCounts, RULES)
from imgp_mapping.online.session import MappingSession, SessionConfig
import numpy as np
import pytest

RULED = ('endpoints', 'coverage', 'both')
DATA = pathlib.Path(os.environ.get('IMGP_DATA_DIR', pathlib.Path(__file__).resolve().parents[3]
                                   / 'shared' / 'data'))


def _room_scan(pose, room=(0.0, 0.0, 4.0, 3.0), n=90, noise=0.0, rng=None):
    """Return ``(origin, end points, hit)`` of a 180-degree scan inside a rectangular room."""
    x, y, yaw = pose
    theta = yaw + np.linspace(-np.pi / 2, np.pi / 2, n, endpoint=False)
    u = np.column_stack([np.cos(theta), np.sin(theta)])
    with np.errstate(divide='ignore'):
        tx = np.where(u[:, 0] > 0, (room[2] - x) / u[:, 0], (room[0] - x) / u[:, 0])
        ty = np.where(u[:, 1] > 0, (room[3] - y) / u[:, 1], (room[1] - y) / u[:, 1])
    r = np.minimum(np.abs(tx), np.abs(ty))
    if noise:
        r = r + rng.normal(0.0, noise, r.shape)
    return np.array([x, y]), np.array([x, y]) + r[:, None] * u, np.ones(n, dtype=bool)


# -- the counters ----------------------------------------------------------------------------

def test_cell_counts_match_a_dictionary():
    rng = np.random.default_rng(3)
    counts, ref = CellCounts(), {}
    for _ in range(50):
        keys = rng.integers(-40, 40, size=rng.integers(0, 30)).astype(np.int64)
        uniq, inc = np.unique(keys, return_counts=True)
        probe = np.unique(rng.integers(-50, 50, size=20).astype(np.int64))
        np.testing.assert_array_equal(counts.get(probe), [ref.get(int(k), 0) for k in probe])
        counts.add(uniq, inc)
        for k, v in zip(uniq.tolist(), inc.tolist()):
            ref[k] = ref.get(k, 0) + v
    assert len(counts) == len(ref)
    assert counts.keys.tolist() == sorted(ref) and counts.counts.tolist() == [
        ref[k] for k in sorted(ref)]


# -- the rules -------------------------------------------------------------------------------

def test_endpoints_admit_at_most_hits_per_cell_in_order():
    a = Admission(AdmissionOptions(rule='endpoints', cell=1.0, hits=2))
    # five beams end in cell (3, 0), one in (0, 3), one more in (3, 0) out of order
    end = np.array([[3.2, 0.5], [3.5, 0.5], [0.5, 3.5], [3.9, 0.1], [3.1, 0.9], [3.3, 0.3]])
    got = a.offer([0.5, 0.5], end, np.ones(6, dtype=bool))
    np.testing.assert_array_equal(got, [True, True, True, False, False, False])
    # (3, 0) is full; (0, 3) holds one of two
    got = a.offer([0.5, 0.5], [[3.4, 0.4], [0.2, 3.2], [0.3, 3.3]], np.ones(3, dtype=bool))
    np.testing.assert_array_equal(got, [False, True, False])
    assert (a.offered, a.admitted, a.rejected, a.invalid) == (9, 4, 5, 0)


@pytest.mark.parametrize('rule', ['endpoints', 'both'])
def test_an_admitted_hit_stands_for_the_hits_its_cell_refused(rule):
    a = Admission(AdmissionOptions(rule=rule, cell=1.0, hits=2, max_hit_weight=4.0))
    # cell (3, 0) is offered 7 hits over two scans and keeps 2; cell (0, 3) one of one
    a.offer([0.5, 0.5], [[3.2, 0.5], [3.5, 0.5], [0.5, 3.5], [3.9, 0.1], [3.1, 0.9]],
            np.ones(5, dtype=bool))
    a.offer([0.5, 0.5], [[3.4, 0.4], [3.3, 0.2], [3.6, 0.6]], np.ones(3, dtype=bool))
    np.testing.assert_allclose(a.hit_weights([[3.2, 0.5], [3.5, 0.5], [0.5, 3.5]]),
                               [3.5, 3.5, 1.0])
    # up to max_hit_weight; no-return beams are never counted as hits
    a.offer([0.5, 0.5], [[3.5, 0.5]] * 3 + [[30.0, 0.5]], [True, True, True, False])
    np.testing.assert_allclose(a.hit_weights([[3.2, 0.5], [0.5, 3.5]]), [4.0, 1.0])
    assert a.weighs_hits
    # off by default, and under 'none' and 'coverage', which judge no end points
    for off in (AdmissionOptions(rule=rule, cell=1.0, hits=2),
                AdmissionOptions(rule='coverage', max_hit_weight=4.0),
                AdmissionOptions(rule='none', max_hit_weight=4.0)):
        b = Admission(off)
        b.offer([0.5, 0.5], [[3.2, 0.5]] * 5, np.ones(5, dtype=bool))
        assert not b.weighs_hits and np.array_equal(b.hit_weights([[3.2, 0.5]]), [1.0])


def test_coverage_counts_the_cells_a_segment_crosses():
    # a returned beam along x from the centre of cell 0 to the centre of cell 10: its
    # segment stops half a cell short, so it crosses cells 0-9 (the end point's is not)
    end = np.array([[10.5, 0.5]])
    assert Admission(AdmissionOptions(rule='coverage', cell=1.0, fresh_cells=10)).offer(
        [0.5, 0.5], end, [True]).tolist() == [True]
    assert Admission(AdmissionOptions(rule='coverage', cell=1.0, fresh_cells=11)).offer(
        [0.5, 0.5], end, [True]).tolist() == [False]
    # a no-return beam crosses its end cell too
    assert Admission(AdmissionOptions(rule='coverage', cell=1.0, fresh_cells=11)).offer(
        [0.5, 0.5], end, [False]).tolist() == [True]
    a = Admission(AdmissionOptions(rule='coverage', cell=1.0, crossings=2, fresh_cells=3))
    assert a.offer([0.5, 0.5], end, [True]).tolist() == [True]
    # cells 0-9 crossed once: a pass over cells 0-5 is admitted, a second is not; a longer
    # beam is admitted once it crosses three cells crossed fewer than twice (6, 7, 8)
    assert a.offer([0.5, 0.5], [[6.5, 0.5]], [True]).tolist() == [True]
    assert a.offer([0.5, 0.5], [[6.5, 0.5]], [True]).tolist() == [False]
    assert a.offer([0.5, 0.5], [[8.5, 0.5]], [True]).tolist() == [False]
    assert a.offer([0.5, 0.5], [[9.5, 0.5]], [True]).tolist() == [True]
    assert a.offer([0.5, 0.5], [[9.5, 0.5]], [True]).tolist() == [False]


def test_diagonal_traversal_is_a_connected_run_of_cells():
    a = Admission(AdmissionOptions(rule='coverage', cell=0.1))
    org = np.array([[0.03, 0.07], [1.0, 1.0]])
    end = np.array([[2.71, 1.13], [-0.4, 3.3]])
    beam, keys = a._segment_cells(org, end, np.array([False, False]))
    for b in range(2):
        k = keys[beam == b]
        ij = np.column_stack([k >> 32, k & 0xFFFFFFFF]) - 2**30
        assert len(set(k.tolist())) == k.size  # no cell twice
        assert np.abs(np.diff(ij, axis=0)).max() == 1  # 8-connected steps
        first, last = np.floor(org[b] / 0.1), np.floor(end[b] / 0.1)
        np.testing.assert_array_equal(ij[0], first)
        assert np.abs(ij[-1] - last).max() <= 1
        assert k.size == np.abs(last - first).max() + 1 or k.size == np.abs(
            last - first).max()


def test_no_return_beams_are_judged_by_coverage_under_endpoints():
    a = Admission(AdmissionOptions(rule='endpoints', cell=0.5, fresh_cells=2))
    end = np.array([[5.0, 0.0], [5.0, 0.0]])
    # the hit is admitted by its end point; the no-return beam along it crosses no new cell
    # but its end cell, so it is refused; the same no-return beam alone is admitted
    assert a.offer([0.0, 0.0], end, [True, False]).tolist() == [True, False]
    b = Admission(AdmissionOptions(rule='endpoints', cell=0.5, fresh_cells=2))
    assert b.offer([0.0, 0.0], end[:1], [False]).tolist() == [True]


def test_within_one_offer_earlier_beams_count():
    end = np.tile([[3.0, 1.0]], (4, 1))
    for rule in RULED:
        got = Admission(AdmissionOptions(rule=rule)).offer([0.0, 0.0], end, np.ones(4, bool))
        assert got.tolist() == [True, False, False, False], rule


@pytest.mark.parametrize('rule', RULED)
def test_offering_the_same_scan_again_admits_nothing_new(rule):
    origin, end, hit = _room_scan((1.0, 1.2, 0.3))
    a = Admission(AdmissionOptions(rule=rule))
    first = a.offer(origin, end, hit)
    assert first.sum() > 0.8 * hit.size
    cells = a.cells
    assert not a.offer(origin, end, hit).any()
    assert a.cells == cells
    # with room for three, the scan fills it in at most three offers
    b = Admission(AdmissionOptions(rule=rule, hits=3, crossings=3))
    for _ in range(3):
        b.offer(origin, end, hit)
    assert not b.offer(origin, end, hit).any()


def test_rule_none_admits_every_finite_beam():
    origin, end, hit = _room_scan((1.0, 1.2, 0.3))
    a = Admission()
    for _ in range(3):
        assert a.offer(origin, end, hit).all()
    assert (a.offered, a.admitted, a.rejected, a.cells) == (270, 270, 0, 0)


@pytest.mark.parametrize('rule', RULED)
def test_standing_still_ten_minutes_at_40_hz_admits_next_to_nothing(rule):
    # 24,000 scans of 30 beams in a 3 m x 2 m room, 1 cm range noise and 2 mm pose jitter,
    # offered a second (40 scans) at a time
    rng = np.random.default_rng(7)
    a = Admission(AdmissionOptions(rule=rule))
    per_second = []
    room = (0.0, 0.0, 3.0, 2.0)
    for _ in range(600):
        parts = [_room_scan((1.0 + rng.normal(0, 0.002), 1.2 + rng.normal(0, 0.002), 0.3),
                            room=room, n=30, noise=0.01, rng=rng) for _ in range(40)]
        origin = np.concatenate([np.broadcast_to(p[0], p[1].shape) for p in parts])
        before = a.admitted
        a.offer(origin, np.concatenate([p[1] for p in parts]),
                np.concatenate([p[2] for p in parts]))
        per_second.append(a.admitted - before)
        if len(per_second) == 60:
            cells_at_one_minute = a.cells
    offered = 40 * 30
    assert a.offered == 600 * offered
    assert per_second[0] >= 25  # the first scans are admitted
    # after the first ten seconds, under one beam in a thousand offered; the last five
    # minutes next to nothing, and the counters stop growing
    assert sum(per_second[10:]) < 0.001 * 590 * offered
    assert sum(per_second[300:]) <= 0.0002 * 300 * offered
    assert a.cells <= 1.02 * cells_at_one_minute


@pytest.mark.parametrize('rule', RULED)
def test_a_new_room_admits(rule):
    a = Admission(AdmissionOptions(rule=rule))
    for yaw in np.linspace(0, 2 * np.pi, 16, endpoint=False):
        a.offer(*_room_scan((1.0, 1.2, yaw)))
    assert not a.offer(*_room_scan((1.0, 1.2, 0.0))).any()
    got = a.offer(*_room_scan((11.0, 1.5, 0.0), room=(10.0, 0.0, 14.0, 3.0)))
    assert got.mean() > 0.8


def test_hostile_values_are_rejected_and_counted():
    a = Admission(AdmissionOptions(rule='both'))
    end = np.array([[np.nan, 1.0], [np.inf, 0.0], [1.0, -np.inf], [1e300, 0.0], [2.0, 1.0],
                    [1.0, 1.0]])
    org = np.array([[0.0, 0.0]] * 5 + [[np.nan, 0.0]])
    got = a.offer(org, end, [True, False, True, True, True, False])
    assert got.tolist() == [False, False, False, False, True, False]
    assert (a.offered, a.admitted, a.rejected, a.invalid) == (6, 1, 5, 5)
    # rule 'none' rejects them too
    b = Admission()
    assert b.offer([0.0, 0.0], end, np.ones(6, bool)).tolist() == [False] * 4 + [True] * 2
    assert b.invalid == 4
    # nothing offered, nothing counted
    assert a.offer([0.0, 0.0], np.zeros((0, 2)), np.zeros(0, bool)).shape == (0,)
    assert a.offered == 6


@pytest.mark.parametrize('args, match', [
    (([0.0, 0.0], np.zeros((3, 3)), np.ones(3, bool)), 'end_points must be'),
    (([0.0, 0.0], np.zeros((3, 2)), np.ones(2, bool)), 'hit_mask must be'),
    (([0.0, 0.0, 0.0], np.zeros((3, 2)), np.ones(3, bool)), 'origin must be'),
])
def test_wrong_shapes_are_a_clear_error(args, match):
    with pytest.raises(AdmissionError, match=match):
        Admission(AdmissionOptions(rule='both')).offer(*args)


@pytest.mark.parametrize('changes, match', [
    ({'rule': 'most'}, 'rule must be one of'),
    ({'cell': 0.0}, 'cell must be in'),
    ({'hits': 0}, 'hits must be in'),
    ({'fresh_cells': 1.5}, 'fresh_cells must be an integer'),
])
def test_bad_options_are_refused(changes, match):
    with pytest.raises(AdmissionError, match=match):
        AdmissionOptions(**changes)


def test_rules_are_the_declared_choices():
    from imgp_mapping.options import declarations
    opt = {o.name: o for o in declarations(AdmissionOptions)}['rule']
    assert opt.choices == RULES and opt.default == 'none'


# -- the session -----------------------------------------------------------------------------

def _add(session, pose, **room):
    origin, end, _ = _room_scan(pose, **room)
    d = end - origin
    angles = np.arctan2(d[:, 1], d[:, 0]) - pose[2]
    return session.add_scan(pose, angles, np.hypot(d[:, 0], d[:, 1]), range_min=0.05,
                            range_max=30.0, stamp_ns=1)


def test_session_buffers_only_admitted_beams_and_counts_them():
    session = MappingSession(SessionConfig.of(backend='ogm', resolution=0.1,
                                              admission='endpoints'),
                             rng=np.random.default_rng(0))
    _add(session, (1.0, 1.2, 0.3))
    first = session.pending_beams
    assert 0.8 * 90 < first <= 90
    for _ in range(5):
        _add(session, (1.0, 1.2, 0.3))
    assert session.pending_beams == first
    snap = session.step()
    assert snap is not None
    s = snap.stats
    assert (s.n_offered, s.n_admitted, s.n_rejected) == (540, first, 540 - first)
    # the five scans that added nothing count as scans
    assert s.n_beams == first and s.n_scans == 6 and s.converged
    # a scan that adds nothing is answered with the converged map, restamped, no iteration
    origin, end, _ = _room_scan((1.0, 1.2, 0.3))
    d = end - origin
    session.add_scan((1.0, 1.2, 0.3), np.arctan2(d[:, 1], d[:, 0]) - 0.3,
                     np.hypot(d[:, 0], d[:, 1]), range_min=0.05, range_max=30.0,
                     stamp_ns=9)
    assert not session.idle
    again = session.step()
    assert again is not None and again.prob is snap.prob and again.stamp_ns == 9
    assert (again.stats.iteration, again.stats.n_scans, again.stats.n_beams) == (
        s.iteration, 7, first)
    assert again.stats.converged and session.snapshot is again and session.idle
    assert session.admission_counts == (630, first, 630 - first)
    assert (again.stats.n_offered, again.stats.n_rejected) == (630, 630 - first)
    # a reset forgets the counters with the map
    session.reset()
    _add(session, (1.0, 1.2, 0.3))
    assert session.admission_counts == (90, first, 90 - first)


def test_session_rule_none_admits_everything():
    session = MappingSession(SessionConfig(backend='ogm'), rng=np.random.default_rng(0))
    for _ in range(3):
        _add(session, (1.0, 1.2, 0.3))
    snap = session.step()
    assert snap is not None and snap.stats.n_beams == 270
    assert (snap.stats.n_offered, snap.stats.n_admitted, snap.stats.n_rejected) == (270, 270, 0)


# -- map-log ---------------------------------------------------------------------------------

def test_map_log_flag_is_generated_from_the_declaration():
    action = {a.dest: a for a in maplog._parser()._actions}['admission']
    assert action.option_strings == ['--admission'] and tuple(action.choices) == RULES


@pytest.mark.data
def test_map_log_reports_offered_admitted_rejected(tmp_path, capsys):
    log = DATA / 'intel-corrected.log.gz'
    counts = {}
    for rule in ('none', 'endpoints'):
        out = tmp_path / rule
        assert maplog.main([str(log), '--out', str(out), '--method', 'ogm', '--quiet',
                            '--exclude', '100-909', '--beam-stride', '1',
                            '--admission', rule]) == 0
        r = json.loads((out / 'report.json').read_text())
        assert r['beams_offered'] == r['beams_admitted'] + r['beams_rejected']
        assert r['beams_admitted'] == r['beams']['used'] == r['observations']['points']
        assert r['admission']['rule'] == rule
        assert f"{r['beams_offered']} offered" in capsys.readouterr().out
        counts[rule] = r
    assert counts['none']['beams_rejected'] == 0
    assert counts['endpoints']['beams_offered'] == counts['none']['beams_offered']
    # a robot that drove 100 scans sees the same walls again and again
    assert counts['endpoints']['beams_admitted'] < 0.5 * counts['none']['beams_admitted']
    assert counts['endpoints']['admission']['hit_weights']['at_most'] == 1.0


@pytest.mark.data
def test_map_log_weighs_the_admitted_hits_by_the_refused_ones(tmp_path):
    # with every beam offered first, each kept hit of a wall seen again and again stands for
    # the hits its cell refused: its observation is scaled (Observations.scale)
    log = DATA / 'intel-corrected.log.gz'
    out = tmp_path / 'w'
    assert maplog.main([str(log), '--out', str(out), '--method', 'ogm', '--quiet',
                        '--exclude', '100-909', '--beam-stride', '1',
                        '--admission', 'endpoints', '--admission-max-hit-weight', '8']) == 0
    w = json.loads((out / 'report.json').read_text())['admission']['hit_weights']
    assert w['at_most'] == 8.0 and w['above_one'] > 0 and 1.0 < w['mean'] < 8.0
