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
Simulator + OM_IMGP mapper over real DDS, each in its own process, and the pure helpers.

The two-robot scenario is buffered whole while the mapper is paused, then joins the mixture as
one batch, as in the offline algorithm: the online and offline maps are comparable however
slowly the scans arrive. The fixture's processes live until the module ends; no test stops
them, so the tests run alone and in any order.

"""

import json
import math
import pathlib

from imgp_mapping.files import maps
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import beams_to_observations
from imgp_mapping.online.session import SessionConfig
from imgp_mapping.ros import convert
from imgp_mapping.ros.demo import score_map
from imgp_mapping.ros.mapper import PARAMETERS
from imgp_mapping.ros.parameters import ros_value
from imgp_mapping.sim import world
from nodes_common import (assert_clean_exit, reserved_domain, running, WAIT, wait_progressing,
                          Watcher)
import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.ros

RESOLUTION = 0.2
# Fewer iterations than the paper's 30 keep the test short; the offline reference uses the same.
# The vectorised sampler, not the default Metropolis one: these tests check the node against the
# batch algorithm, not a sampler (test_log_streaming streams with Metropolis), and it costs a
# quarter of the CPU time of the two runs (27 s -> 7.5 s for the offline one here, factor 4).
IMGP = {'burn_in': 3, 'min_samples': 3, 'max_iterations': 12, 'seed': 3, 'sampler': 'parallel'}
N_SCANS = 26  # both robots of the scenario


@pytest.fixture(scope='module')
def mapped(tmp_path_factory):
    """Run simulator + mapper to convergence; yield what a subscriber saw."""
    with reserved_domain() as domain:
        yield from _mapped(domain, tmp_path_factory)


def _mapped(domain, tmp_path_factory):
    out = tmp_path_factory.mktemp('saved')
    save = out / 'office'
    grid = world.TWO_ROBOT_WORLD.grid(RESOLUTION)
    x0, x1, y0, y1 = grid.extent
    params = {'backend': 'imgp', 'resolution': RESOLUTION, 'bounds': [x0, y0, x1, y1],
              'iteration_period': 0.0, 'output_dir': str(out), 'map_save_path': 'office',
              **IMGP}
    with running('mapper', params, domain_id=domain) as mapper, \
            Watcher(domain_id=domain) as watcher:
        assert watcher.pause(True).success
        with running('simulator', {'rate': 20.0}, domain_id=domain) as simulator:
            # The batch reference runs here while the mapper buffers in its own process.
            truth = np.where(world.TWO_ROBOT_WORLD.ground_truth(grid), 100, 0).astype(np.int8)
            reference = offline_auc(grid, grid, truth)
            assert wait_progressing(
                lambda: watcher.simulator_status.get('done')
                and watcher.mapper_status.get('scans_buffered') == N_SCANS,
                lambda: watcher.mapper_status.get('scans_buffered')), \
                (watcher.mapper_status, watcher.simulator_status, mapper.output()[-3000:])
            assert watcher.mapper_status['scans_integrated'] == 0
            assert watcher.pause(False).success
            # Each iteration of the mixture counts as progress: on a loaded machine one took
            # 27 s (issue 18's stress run), so no total can be generous without being long.
            done = wait_progressing(
                lambda: watcher.mapper_status.get('scans_integrated') == N_SCANS
                and watcher.mapper_status.get('converged'),
                lambda: watcher.mapper_status.get('iteration'))
            assert done, (watcher.mapper_status, mapper.output()[-3000:])
            # The converged status and the last map travel on two topics: wait until the map
            # the watcher holds is the final one (as saved), so that no test reads an older.
            final = out / 'final' / 'final'
            assert watcher.set_parameter('map_save_path', 'final/final').successful
            assert watcher.call('save_map').success
            assert watcher.set_parameter('map_save_path', 'office').successful
            _, prob, var = maps.load_arrays(final.with_suffix('.npz'))
            unknown = next(p.default for p in PARAMETERS if p.name == 'unknown_variance')
            values = maps.occupancy_values(prob, var >= unknown)
            assert watcher.wait_for(lambda: watcher.get('map') is not None and np.array_equal(
                watcher.map_arrays('map')[1], values), WAIT), 'the final map never came'
            yield {'watcher': watcher, 'mapper': mapper, 'simulator': simulator,
                   'domain': domain, 'save': save, 'grid': grid, 'offline_auc': reference}


def offline_auc(grid, truth_grid, truth):
    """AUC of the offline OM_IMGP map, published the way the node publishes it."""
    from imgp_mapping.models.imgp import IMGPConfig, run_imgp

    session = SessionConfig()
    scenario = world.two_robot_scenario()
    obs = beams_to_observations(scenario.beams(), stop_short=session.observations.stop_short)
    config = IMGPConfig(alpha=session.gating.alpha, phi=session.gating.phi,
                        sampler=IMGP['sampler'], burn_in=IMGP['burn_in'],
                        min_samples=IMGP['min_samples'], max_iterations=IMGP['max_iterations'],
                        tolerance=session.convergence.tolerance)
    result = run_imgp(obs, grid, config, rng=np.random.default_rng(IMGP['seed']))
    values = maps.occupancy_values(result.probability, result.variance >= 0.9)
    return score_map(truth_grid, truth, grid, values)['auc']


def test_map_scores_like_the_offline_mixture(mapped):
    watcher = mapped['watcher']
    truth_grid, truth = watcher.map_arrays('ground_truth_map')
    grid, values = watcher.map_arrays('map')
    assert grid.shape == mapped['grid'].shape
    status = watcher.mapper_status
    assert status['beams_integrated'] == 442 and status['observations'] == 696
    # the default admission ('none') admits every beam offered
    assert (status['beams_offered'], status['beams_admitted'], status['beams_rejected']) == \
        (442, 442, 0)
    online = score_map(truth_grid, truth, grid, values)['auc']
    offline = mapped['offline_auc']
    assert online > 0.7
    assert abs(online - offline) <= 0.02, (online, offline)


def test_map_header_and_variance(mapped):
    watcher = mapped['watcher']
    msg = watcher.get('map')
    assert msg.header.frame_id == 'map'
    assert convert.stamp_to_ns(msg.header.stamp) == watcher.mapper_status['stamp_ns'] > 0
    var_grid, var_values = watcher.map_arrays('map_variance')
    grid, values = watcher.map_arrays('map')
    assert var_grid == grid
    assert var_values.min() >= 0 and var_values.max() <= 100
    assert values.min() >= -1 and values.max() <= 100


def test_late_subscriber_gets_the_map(mapped):
    first = mapped['watcher'].map_arrays('map')
    with Watcher(domain_id=mapped['domain']) as late:
        assert late.wait_for(lambda: late.get('map') is not None, timeout=WAIT)
        assert late.wait_for(lambda: late.get('map_variance') is not None, timeout=WAIT)
        grid, values = late.map_arrays('map')
    assert grid == first[0]
    np.testing.assert_array_equal(values, first[1])


def test_save_map_writes_a_nav2_map(mapped):
    watcher = mapped['watcher']
    response = watcher.call('save_map')
    assert response.success, response.message
    nav = maps.load_map(mapped['save'].with_suffix('.yaml'))
    assert nav.meta['mode'] == 'trinary' and nav.meta['negate'] == 0
    assert nav.meta['occupied_thresh'] == 0.65 and nav.meta['free_thresh'] == 0.25
    grid, values = watcher.map_arrays('map')
    assert nav.grid.width == grid.width and nav.grid.height == grid.height
    assert math.isclose(nav.grid.origin_x, grid.origin_x, abs_tol=1e-6)
    expected = np.where(values >= 65, 100, np.where((values >= 0) & (values <= 25), 0, -1))
    np.testing.assert_array_equal(nav.data, expected)
    assert mapped['save'].with_name('office_variance.pgm').exists()
    _, prob, var = maps.load_arrays(mapped['save'].with_suffix('.npz'))
    assert prob.shape == grid.shape and np.all((prob >= 0) & (prob <= 1)) and np.all(var >= 0)


def test_nodes_end_cleanly_on_sigint_and_finish_their_bags(domain, tmp_path):
    """
    Both nodes, mid-run, end with 0 and no traceback on Ctrl-C.

    Each records what it publishes (``record_bag``, issue 15 point 4): the simulator's bag
    holds every scan and pose it sent, which map-bag maps; the mapper's every map.
    """
    from imgp_mapping.experiments.mapbag import main as map_bag
    from rosbags.highlevel import AnyReader

    sim_bag = tmp_path / 'simulated'
    with running('mapper', {'backend': 'ogm', 'iteration_period': 0.05,
                            'output_dir': str(tmp_path), 'record_bag': 'maps'},
                 domain_id=domain) as mapper, \
            running('simulator', {'rate': 20.0, 'loop': True, 'record_bag': str(sim_bag)},
                    domain_id=domain) as simulator, \
            Watcher(domain_id=domain) as watcher:
        # the simulator's status too, with both robots' first scans sent: on a fast machine
        # the mapper integrates a scan before the simulator's first status (every 0.5 s)
        # reaches the watcher, and before the second robot has sent anything
        assert watcher.wait_for(lambda: watcher.mapper_status.get('scans_integrated', 0) > 0
                                and watcher.simulator_status.get('published', 0) >= 2,
                                WAIT), (watcher.mapper_status, mapper.output()[-3000:])
        assert_clean_exit(simulator)
        assert_clean_exit(mapper)
        published = watcher.simulator_status['published']
    with AnyReader([sim_bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
    assert set(counts) == {'/robot1/scan', '/robot1/pose', '/robot2/scan', '/robot2/pose'}
    assert sum(counts[t] for t in counts if t.endswith('/scan')) >= published
    # each message is recorded once it is sent, the pose before its scan: Ctrl-C may end the
    # node between the two publishes of the last pair, whose scan is then never sent (a CI
    # run recorded robot1's 2 poses and 1 scan)
    for robot in ('/robot1', '/robot2'):
        scans, poses = counts[f'{robot}/scan'], counts[f'{robot}/pose']
        assert scans <= poses <= scans + 1, counts
    assert types['/robot1/pose'] == 'geometry_msgs/msg/PoseStamped'
    # the laser's own poses, one pose topic per scan topic: map-bag maps both robots
    assert map_bag([str(sim_bag), '--out', str(tmp_path / 'out'), '--method', 'ogm',
                    '--resolution', '0.2', '--scan-topic', '/robot1/scan', '--scan-topic',
                    '/robot2/scan', '--pose-topic', '/robot1/pose', '--pose-topic',
                    '/robot2/pose', '--laser-offset', '0,0,0', '--quiet']) == 0
    report = json.loads((tmp_path / 'out' / 'report.json').read_text())
    assert report['bag']['dropped'] == {} and report['scans']['used'] == \
        counts['/robot1/scan'] + counts['/robot2/scan']
    with AnyReader([tmp_path / 'maps']) as reader:
        maps_seen = {c.topic: c.msgcount for c in reader.connections}
        last = None
        for conn, _, data in reader.messages([c for c in reader.connections
                                              if c.topic == '/map']):
            last = reader.deserialize(data, conn.msgtype)
    assert maps_seen['/map'] == maps_seen['/map_variance'] >= 1
    assert last.info.width * last.info.height == len(last.data) > 0
    assert set(np.unique(last.data)) <= set(range(-1, 101))


def test_grid_spec_of_the_world():
    grid = world.TWO_ROBOT_WORLD.grid(RESOLUTION)
    x0, x1, y0, y1 = grid.extent
    assert GridSpec.covering(x0, y0, x1, y1, RESOLUTION) == grid


def test_config_yaml_repeats_the_declared_defaults():
    path = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'paper.yaml'
    values = yaml.safe_load(path.read_text())['mapper']['ros__parameters']
    assert values == {p.name: ros_value(p, p.default) for p in PARAMETERS}


def test_score_map_reads_the_map_at_the_truth_cells():
    truth_grid = GridSpec(0.0, 0.0, 0.5, width=8, height=6)
    truth = np.zeros(truth_grid.shape, dtype=np.int8)
    truth[2:4, 3:6] = 100
    # The same map on a finer, shifted grid: each truth cell centre falls in a 100 cell.
    fine = GridSpec(-1.0, -1.0, 0.25, width=24, height=20)
    t_rows, t_cols = truth_grid.world_to_index(fine.cell_centers())
    inside = truth_grid.contains(t_rows, t_cols)
    values = np.full(fine.size, -1, dtype=np.int8)
    values[inside] = truth[t_rows[inside], t_cols[inside]]
    values = values.reshape(fine.shape)
    assert score_map(truth_grid, truth, fine, values)['auc'] == 1.0
    assert score_map(truth_grid, truth, fine, 100 - values)['auc'] == 0.0
    unknown = np.full(fine.shape, -1, dtype=np.int8)
    scores = score_map(truth_grid, truth, fine, unknown)
    assert scores['auc'] == 0.5 and scores['known_fraction'] == 0.0


def test_parse_exclude_and_schedule():
    from imgp_mapping.ros.simulator import parse_exclude, ReplayScan, schedule

    assert parse_exclude('394-433, 864-903,7,') == ((394, 433), (864, 903), (7, 7))
    assert parse_exclude('') == ()
    for bad in ('5-3', 'a-b', '-1'):
        with pytest.raises(ValueError, match='bad scan range'):
            parse_exclude(bad)
    scans = [ReplayScan('robot1', (0.0, 0.0, 0.0), np.zeros(2), np.ones(2), 0.0, 1.0,
                        timestamp=t) for t in (100.0, 101.0, 100.5, 103.0)]
    # Paced at 10x; the backward step counts as no gap.
    np.testing.assert_allclose(schedule(scans, 10.0), [0.0, 0.1, 0.1, 0.35])


def test_scan_lags_take_the_first_map_that_includes_the_scan():
    from imgp_mapping.ros.demo import scan_lags

    sec = 1_000_000_000
    scans = [10 * sec, 11 * sec, 12 * sec, 13 * sec]
    maps = [(10.5, 10 * sec), (12.5, 12 * sec), (12.9, 12 * sec)]
    lags = scan_lags(scans, maps)
    np.testing.assert_allclose(lags[:3], [0.5, 1.5, 0.5])
    assert math.isnan(lags[3])
