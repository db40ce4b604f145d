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

"""Whole-state save and resume of the session (:mod:`imgp_mapping.online.state`), real files."""

import dataclasses
import json
import os

from imgp_mapping.online import state as state_module
from imgp_mapping.online.session import MappingSession, SessionConfig
from imgp_mapping.online.state import read_state, StateError, write_state
import numpy as np
import pytest
from test_session import ANGLES, hit_points, scans_in_a_box, SEC

CONFIG = SessionConfig.of(resolution=0.4, burn_in=1, min_samples=2, max_iterations=4)


def add(session, scans, ks):
    for k in ks:
        pose, ranges = scans[k]
        session.add_scan(pose, ANGLES, ranges, range_min=0.1, range_max=8.0,
                         stamp_ns=(k + 1) * SEC)


def run_to_idle(session):
    snap = session.snapshot
    for _ in range(40):
        snap = session.step() or snap
        if session.idle:
            return snap
    raise AssertionError('the session did not converge')


@pytest.mark.parametrize('backend', ['imgp', 'ogm'])
def test_a_resumed_session_shows_the_saved_map_and_continues_as_the_original(
        tmp_path, backend):
    config = dataclasses.replace(CONFIG, backend=backend)
    scans = scans_in_a_box(6)
    original = MappingSession(config, rng=np.random.default_rng(3))
    add(original, scans, [0, 1, 2])
    original.step()
    original.step()
    add(original, scans, [3])  # buffered, not yet integrated: data too
    path = tmp_path / 'mapper_state.imgp'
    size = write_state(path, original)
    assert path.stat().st_size == size and not list(tmp_path.glob('.*tmp'))
    saved = original.snapshot
    resumed = read_state(path, config)
    # the first map is the saved one, the buffered scan is still buffered
    np.testing.assert_allclose(resumed.snapshot.prob, saved.prob, rtol=0, atol=1e-9)
    np.testing.assert_allclose(resumed.snapshot.var, saved.var, rtol=0, atol=1e-9)
    assert resumed.pending_beams == original.pending_beams > 0
    assert resumed.admission_counts == original.admission_counts
    # new data joins the old, exactly as in the session that was never stopped
    for session in (original, resumed):
        add(session, scans, [4, 5])
    a, b = run_to_idle(original), run_to_idle(resumed)
    assert b.stats.n_scans == a.stats.n_scans == 6
    assert b.stats.iteration == a.stats.iteration
    np.testing.assert_allclose(b.prob, a.prob, rtol=0, atol=1e-9)
    rows, cols = b.grid.world_to_index(hit_points(6))
    assert b.prob[rows, cols].mean() > 0.6


@pytest.fixture
def saved(tmp_path):
    session = MappingSession(CONFIG, rng=np.random.default_rng(0))
    add(session, scans_in_a_box(2), [0, 1])
    session.step()
    path = tmp_path / 'state.imgp'
    write_state(path, session)
    return path


def test_pace_options_may_change_on_resume_and_others_are_refused_with_what_differs(saved):
    paced = dataclasses.replace(CONFIG, online=dataclasses.replace(
        CONFIG.online, iteration_period=2.0, publish_period=5.0))
    assert read_state(saved, paced).config.online.iteration_period == 2.0
    before = saved.read_bytes()
    other = SessionConfig.of(resolution=0.2, burn_in=1, min_samples=2, max_iterations=4,
                             sampler='parallel')
    with pytest.raises(StateError, match='resolution: saved 0.4, now 0.2; sampler: saved '):
        read_state(saved, other)
    assert saved.read_bytes() == before  # a refusal never touches the file


def test_damaged_truncated_foreign_and_other_format_files_are_refused(saved, tmp_path):
    data = saved.read_bytes()
    cases = {
        'truncated': (data[:len(data) - 100], 'truncated or damaged'),
        'flipped': (data[:-10] + bytes([data[-10] ^ 0xFF]) + data[-9:], 'truncated or damaged'),
        'foreign': (b'P5\n10 10\n255\n' + bytes(100), 'not an imgp_mapping state file'),
        'empty': (b'', 'not an imgp_mapping state file'),
        'header': (state_module.MAGIC + b'{not json\n' + data[-50:], 'header is damaged'),
    }
    magic = state_module.MAGIC
    header_end = data.index(b'\n', len(magic)) + 1
    header = json.loads(data[len(magic):header_end])
    header['format'] = state_module.FORMAT + 1
    cases['format'] = (magic + json.dumps(header).encode() + b'\n' + data[header_end:],
                       f'format {state_module.FORMAT + 1}; this version reads format')
    for name, (content, match) in cases.items():
        path = tmp_path / f'{name}.imgp'
        path.write_bytes(content)
        with pytest.raises(StateError, match=match):
            read_state(path, CONFIG)
        assert path.read_bytes() == content, name


def test_a_write_that_fails_leaves_the_previous_state_file_intact(saved, monkeypatch):
    before = saved.read_bytes()
    session = MappingSession(CONFIG, rng=np.random.default_rng(1))
    add(session, scans_in_a_box(3), [0, 1, 2])
    session.step()

    def disk_full(fd):
        raise OSError(28, 'No space left on device')

    monkeypatch.setattr(os, 'fsync', disk_full)
    with pytest.raises(OSError, match='No space'):
        write_state(saved, session)
    assert saved.read_bytes() == before
    assert sorted(p.name for p in saved.parent.iterdir()) == [saved.name]
    monkeypatch.undo()
    write_state(saved, session)
    assert read_state(saved, CONFIG).snapshot.stats.n_scans == 3


def test_a_save_waits_for_the_step_in_progress_at_most_as_long_as_it_is_told(saved):
    session = MappingSession(CONFIG, rng=np.random.default_rng(2))
    before = saved.read_bytes()
    with session._step_lock:  # a step in progress
        with pytest.raises(TimeoutError, match='a step is in progress'):
            write_state(saved, session, timeout=0.1)
    assert saved.read_bytes() == before
    write_state(saved, session, timeout=0.1)
    assert read_state(saved, CONFIG).snapshot is None
