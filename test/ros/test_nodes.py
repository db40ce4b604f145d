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
The nodes over real DDS, each in its own process (``python -m imgp_mapping mapper|simulator``).

Every test module run picks random ``ROS_DOMAIN_ID`` values, so parallel runs do not meet.

"""

import math
import pathlib
import random
import time

from geometry_msgs.msg import PoseStamped
from imgp_mapping.files import maps
from imgp_mapping.geometry.grid import GridSpec
from imgp_mapping.geometry.observations import beams_to_observations
from imgp_mapping.online.session import SessionConfig
from imgp_mapping.ros import convert
from imgp_mapping.ros.demo import score_map
from imgp_mapping.ros.harness import NodeProcess, Watcher
from imgp_mapping.ros.mapper import PARAMETERS
from imgp_mapping.ros.parameters import ros_value
from imgp_mapping.sim import world
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import LaserScan
import yaml

pytestmark = pytest.mark.ros

RESOLUTION = 0.2
# Fewer iterations than the paper's 30 keep the test short; the offline reference uses the same.
IMGP = {'burn_in': 3, 'min_samples': 3, 'max_iterations': 12, 'seed': 3}
INJECT_QOS = QoSProfile(depth=50, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.RELIABLE)


def domains(n):
    return random.Random().sample(range(1, 201), n)


def assert_clean_exit(process):
    code = process.stop()
    out = process.output()
    assert code == 0, out[-3000:]
    assert 'Traceback' not in out, out[-3000:]


# -- simulator + mapper (OM_IMGP) -----------------------------------------------------------

@pytest.fixture(scope='module')
def mapped(tmp_path_factory):
    """Run simulator + mapper to convergence; yield what a subscriber saw."""
    domain, = domains(1)
    save = tmp_path_factory.mktemp('saved') / 'office'
    grid = world.TWO_ROBOT_WORLD.grid(RESOLUTION)
    x0, x1, y0, y1 = grid.extent
    # The 26 scans arrive within ~1.3 s; with integration_delay they join the mixture as one
    # batch, as in the offline algorithm, so the two maps are comparable.
    params = {'backend': 'imgp', 'resolution': RESOLUTION, 'bounds': [x0, y0, x1, y1],
              'iteration_period': 0.0, 'integration_delay': 4.0, 'map_save_path': str(save),
              **IMGP}
    mapper = NodeProcess('mapper', params, domain_id=domain)
    simulator = NodeProcess('simulator', {'rate': 20.0}, domain_id=domain)
    watcher = Watcher(domain_id=domain)
    try:
        # The batch reference runs here while the mapper works in its own process.
        truth_grid = grid
        truth = np.where(world.TWO_ROBOT_WORLD.ground_truth(grid), 100, 0).astype(np.int8)
        reference = offline_auc(grid, truth_grid, truth)
        done = watcher.wait_for(
            lambda: watcher.simulator_status.get('done')
            and watcher.mapper_status.get('scans_integrated') == 26
            and watcher.mapper_status.get('converged'), timeout=240.0, period=0.2)
        assert done, (watcher.mapper_status, mapper.output()[-3000:])
        yield {'watcher': watcher, 'mapper': mapper, 'simulator': simulator, 'domain': domain,
               'save': save, 'grid': grid, 'offline_auc': reference}
    finally:
        watcher.close()
        simulator.stop()
        mapper.stop()


def offline_auc(grid, truth_grid, truth):
    """AUC of the offline OM_IMGP map, published the way the node publishes it."""
    from imgp_mapping.models.imgp import IMGPConfig, run_imgp

    session = SessionConfig()
    scenario = world.two_robot_scenario()
    obs = beams_to_observations(scenario.beams(), stop_short=session.stop_short)
    config = IMGPConfig(alpha=session.alpha, phi=session.phi, burn_in=IMGP['burn_in'],
                        min_samples=IMGP['min_samples'], max_iterations=IMGP['max_iterations'],
                        tolerance=session.tolerance)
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
        assert late.wait_for(lambda: late.get('map') is not None, timeout=15.0)
        assert late.wait_for(lambda: late.get('map_variance') is not None, timeout=15.0)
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


def test_nodes_end_cleanly_on_sigint(mapped):
    assert_clean_exit(mapped['simulator'])
    assert_clean_exit(mapped['mapper'])


# -- one mapper fed by the test: bad input, pause, reset, parameters ------------------------

class Feeder:
    """Publish the scenario's robot-1 scans (and broken ones) at a mapper."""

    def __init__(self, watcher):
        self.scans = [s for s in world.two_robot_scenario().scans if s.robot == 0]
        self.scan_pub = watcher.publisher(LaserScan, 'robot1/scan', INJECT_QOS)
        self.pose_pub = watcher.publisher(PoseStamped, 'robot1/pose', INJECT_QOS)
        self.k = 0

    def good(self, n=1):
        for _ in range(n):
            s = self.scans[self.k % len(self.scans)]
            self.k += 1
            stamp = time.time_ns()
            self.pose_pub.publish(convert.xyyaw_to_pose(s.pose, stamp_ns=stamp, frame_id='map'))
            self.scan_pub.publish(self.scan_msg(s, stamp))
            time.sleep(0.02)

    @staticmethod
    def scan_msg(s, stamp):
        return convert.arrays_to_laserscan(s.angles, s.ranges, range_min=s.range_min,
                                           range_max=s.range_max, stamp_ns=stamp,
                                           frame_id='robot1/laser')


@pytest.fixture(scope='module')
def fed():
    domain, = domains(1)
    params = {'backend': 'ogm', 'robots': ['robot1'], 'iteration_period': 0.05,
              'pose_wait': 0.5, 'max_beams': 1000, 'bounds': [-0.2, -0.2, 22.2, 18.2]}
    mapper = NodeProcess('mapper', params, domain_id=domain)
    watcher = Watcher(domain_id=domain)
    feeder = Feeder(watcher)
    try:
        assert watcher.wait_for(lambda: feeder.scan_pub.get_subscription_count() > 0
                                and feeder.pose_pub.get_subscription_count() > 0, 30.0)
        time.sleep(1.0)
        yield {'watcher': watcher, 'mapper': mapper, 'feeder': feeder}
    finally:
        watcher.close()
        mapper.stop()


def integrated(watcher):
    return watcher.mapper_status.get('scans_integrated', 0)


def test_malformed_messages_do_not_stop_mapping(fed):
    watcher, feeder = fed['watcher'], fed['feeder']
    feeder.good(3)
    assert watcher.wait_for(lambda: integrated(watcher) == 3, 15.0), watcher.mapper_status
    s = feeder.scans[0]
    bad_scans = []
    for field, value in (('angle_increment', 0.0), ('angle_increment', -0.1),
                         ('angle_min', math.nan), ('range_max', math.inf)):
        msg = feeder.scan_msg(s, time.time_ns())
        setattr(msg, field, value)
        bad_scans.append(msg)
    msg = feeder.scan_msg(s, time.time_ns())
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
    pose = convert.xyyaw_to_pose((math.inf, 1.0, 0.0), stamp_ns=time.time_ns(), frame_id='map')
    bad_poses.append(pose)
    for msg in bad_scans:
        feeder.scan_pub.publish(msg)
    for msg in bad_poses:
        feeder.pose_pub.publish(msg)
    # A scan whose pose never comes waits pose_wait, then is dropped.
    feeder.scan_pub.publish(feeder.scan_msg(s, time.time_ns() - 10**9))
    feeder.good(3)
    assert watcher.wait_for(lambda: integrated(watcher) == 6
                            and watcher.mapper_status.get('dropped_no_pose') == 1, 15.0), \
        watcher.mapper_status
    status = watcher.mapper_status
    assert status['dropped_malformed_scan'] == len(bad_scans)
    assert status['dropped_malformed_pose'] == len(bad_poses)
    assert fed['mapper'].alive()
    grid, values = watcher.map_arrays('map')
    assert (values >= 0).sum() > 1000  # the map built so far survived


def test_pause_holds_integration_and_resume_catches_up(fed):
    watcher, feeder = fed['watcher'], fed['feeder']
    before = integrated(watcher)
    assert watcher.pause(True).success
    assert watcher.wait_for(lambda: watcher.mapper_status.get('paused'), 5.0)
    feeder.good(2)
    assert watcher.wait_for(lambda: watcher.mapper_status.get('pending_beams', 0) > 0, 10.0)
    time.sleep(0.5)
    assert integrated(watcher) == before
    assert watcher.pause(False).success
    assert watcher.wait_for(lambda: integrated(watcher) == before + 2, 10.0), \
        watcher.mapper_status
    assert not watcher.mapper_status['paused']


def test_reset_forgets_the_map(fed):
    watcher, feeder = fed['watcher'], fed['feeder']
    assert integrated(watcher) > 0
    assert watcher.call('reset').success
    assert watcher.wait_for(lambda: integrated(watcher) == 0
                            and watcher.mapper_status.get('resets') == 1, 10.0)
    assert watcher.wait_for(lambda: (watcher.map_arrays('map')[1] == -1).all(), 10.0)
    assert not watcher.call('save_map').success  # nothing to save
    feeder.good(1)
    assert watcher.wait_for(lambda: integrated(watcher) == 1, 10.0), watcher.mapper_status
    assert watcher.wait_for(lambda: (watcher.map_arrays('map')[1] >= 0).any(), 10.0)


def set_parameter(watcher, name, value):
    client = watcher.node.create_client(SetParameters, '/mapper/set_parameters')
    assert client.wait_for_service(timeout_sec=10.0)
    if isinstance(value, str):
        pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    future = client.call_async(SetParameters.Request(parameters=[Parameter(name=name,
                                                                           value=pv)]))
    assert watcher.wait_for(future.done, 10.0)
    return future.result().results[0]


def test_parameters_are_validated(fed):
    watcher = fed['watcher']
    assert set_parameter(watcher, 'iteration_period', 0.1).successful
    refused = set_parameter(watcher, 'iteration_period', -1.0)
    assert not refused.successful and refused.reason
    assert not set_parameter(watcher, 'backend', 'imgp').successful  # read-only
    refused = set_parameter(watcher, 'map_save_path', '')
    assert not refused.successful and 'map_save_path' in refused.reason


def test_invalid_startup_configuration_exits_with_a_reason():
    domain, = domains(1)
    bad = NodeProcess('mapper', {'backend': 'nope'}, domain_id=domain)
    assert bad.process.wait(30.0) == 2
    assert 'backend' in bad.output() and 'Traceback' not in bad.output()


def test_fed_mapper_ends_cleanly(fed):
    assert_clean_exit(fed['mapper'])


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


@pytest.mark.data
def test_simulator_streams_a_carmen_log():
    from imgp_mapping.files.logs.carmen import data_dir

    log = data_dir() / 'intel-corrected.log.gz'
    if not log.exists():
        pytest.skip(f'no CARMEN log at {log}')
    domain, = domains(1)
    n = 200
    simulator = NodeProcess('simulator', {'log_path': str(log), 'rate': 50.0, 'max_scans': n},
                            domain_id=domain)
    mapper = NodeProcess('mapper', {'backend': 'ogm', 'robots': ['robot1'],
                                    'iteration_period': 0.5, 'beam_stride': 2},
                         domain_id=domain)
    try:
        with Watcher(domain_id=domain) as watcher:
            assert watcher.wait_for(lambda: watcher.simulator_status.get('done')
                                    and watcher.mapper_status.get('scans_integrated', 0)
                                    == watcher.mapper_status.get('scans_received', -1)
                                    and watcher.mapper_status.get('converged'), 60.0), \
                watcher.mapper_status
            status = watcher.mapper_status
            assert watcher.simulator_status['total_scans'] == n
            # Best-effort delivery may lose a scan under load, never many.
            assert status['scans_integrated'] >= 0.9 * n
            assert status.get('dropped_no_pose', 0) == 0
            grid, values = watcher.map_arrays('map')
            assert (values >= 65).sum() > 100 and ((values >= 0) & (values <= 25)).sum() > 1000
    finally:
        assert_clean_exit(simulator)
        assert_clean_exit(mapper)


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


def intel_log():
    from imgp_mapping.files.logs.carmen import data_dir

    log = data_dir() / 'intel-corrected.log.gz'
    if not log.exists():
        pytest.skip(f'no CARMEN log at {log}')
    return log


@pytest.mark.data
def test_simulator_streams_the_map_log_training_set():
    from imgp_mapping.files.logs.carmen import read_carmen
    from imgp_mapping.ros.simulator import load_log

    log = intel_log()
    scans = load_log(str(log), exclude=((10, 19), (100, 139)), scan_stride=3)
    reference = read_carmen(log, convention='half_open')
    keep = np.ones(len(reference), dtype=bool)
    keep[10:20] = keep[100:140] = False
    expected = np.flatnonzero(keep)[::3]
    assert [s.index for s in scans] == expected.tolist()
    first = reference.scans[int(expected[1])]
    np.testing.assert_array_equal(scans[1].angles, first.angles)
    np.testing.assert_array_equal(scans[1].ranges, first.ranges)
    assert scans[1].timestamp == first.timestamp and scans[1].range_min == 0.05


@pytest.mark.data
@pytest.mark.parametrize('sampler, proposal', [('metropolis', 'shares'), ('parallel', 'shares'),
                                               ('parallel', 'lattice')])
def test_streaming_a_log_keeps_the_backlog_bounded(sampler, proposal):
    """Stream the first scans of Intel at 10x real time through simulator + OM_IMGP mapper."""
    log = intel_log()
    domain, = domains(1)
    n = 60  # about 17 s at 10x real time
    simulator = NodeProcess('simulator', {'log_path': str(log), 'time_scale': 10.0,
                                          'max_scans': n, 'min_subscribers': 2},
                            domain_id=domain)
    mapper = NodeProcess('mapper', {'backend': 'imgp', 'robots': ['robot1'], 'resolution': 0.2,
                                    'iteration_period': 0.0, 'beam_stride': 10,
                                    'no_return_range': 0.0, 'predict_margin': 1.0,
                                    'max_iterations': 3, 'pose_wait': 10.0,
                                    'sampler': sampler, 'proposal': proposal},
                         domain_id=domain)
    try:
        with Watcher(domain_id=domain, record=('map', 'robot1/scan'),
                     streams=(('robot1/scan', LaserScan), ('robot1/pose', PoseStamped))) as w:
            backlog = []

            def caught_up():
                published = w.simulator_status.get('published', 0)
                integrated = w.mapper_status.get('scans_integrated', 0)
                if w.simulator_status.get('started'):
                    backlog.append(published - integrated)
                return (w.simulator_status.get('done') and integrated > 0
                        and integrated == w.mapper_status.get('scans_received'))

            assert w.wait_for(caught_up, 50.0, period=0.25), (w.mapper_status, backlog)
            status = w.mapper_status
            assert w.simulator_status['total_scans'] == n
            assert status['scans_integrated'] == status['scans_received'] >= 0.9 * n
            # The mapper kept up: it never held back more than a fraction of the stream, and
            # maps with newer and newer data arrived while the stream went on.
            assert max(backlog) <= n // 2, backlog
            stamps = [s for _, s in w.recorded('map')]
            assert len(set(stamps)) >= 5
            grid, values = w.map_arrays('map')
            assert (values >= 65).sum() > 50 and ((values >= 0) & (values <= 25)).sum() > 500
            from imgp_mapping.ros.demo import scan_lags

            lags = scan_lags([s for _, s in w.recorded('robot1/scan')], w.recorded('map'))
            print(f'backlog max {max(backlog)}, lag median {np.nanmedian(lags):.2f} s, '
                  f'max {np.nanmax(lags):.2f} s over {len(lags)} scans')
    finally:
        assert_clean_exit(simulator)
        assert_clean_exit(mapper)


@pytest.mark.data
def test_real_laser_config_file_maps_a_streamed_log():
    """Start the mapper from config/real_laser.yaml and map the first scans of Intel."""
    from rcl_interfaces.srv import GetParameters

    log = intel_log()
    path = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'real_laser.yaml'
    values = yaml.safe_load(path.read_text())['mapper']['ros__parameters']
    declared = {p.name for p in PARAMETERS}
    assert set(values) <= declared, set(values) - declared
    domain, = domains(1)
    n = 40
    simulator = NodeProcess('simulator', {'log_path': str(log), 'time_scale': 10.0,
                                          'max_scans': n, 'min_subscribers': 1},
                            domain_id=domain)
    # Only what the file does not set: one robot, and a short run.
    mapper = NodeProcess('mapper', {'robots': ['robot1'], 'iteration_period': 0.0,
                                    'max_iterations': 3, 'pose_wait': 10.0},
                         domain_id=domain, extra_args=['--params-file', str(path)])
    try:
        with Watcher(domain_id=domain, record=('map',)) as w:
            client = w.node.create_client(GetParameters, '/mapper/get_parameters')
            assert client.wait_for_service(timeout_sec=30.0), mapper.output()[-2000:]
            future = client.call_async(GetParameters.Request(names=sorted(values)))
            assert w.wait_for(future.done, 10.0)
            got = {}
            for name, v in zip(sorted(values), future.result().values):
                got[name] = {ParameterType.PARAMETER_DOUBLE: v.double_value,
                             ParameterType.PARAMETER_INTEGER: v.integer_value,
                             ParameterType.PARAMETER_STRING: v.string_value}[v.type]
            assert got == values

            def caught_up():
                integrated = w.mapper_status.get('scans_integrated', 0)
                return (w.simulator_status.get('done') and integrated > 0
                        and integrated == w.mapper_status.get('scans_received'))

            assert w.wait_for(caught_up, 60.0, period=0.25), (w.mapper_status, w.simulator_status)
            assert w.wait_for(lambda: w.mapper_status.get('iteration', 0) >= 1, 60.0)
            grid, occupancy = w.map_arrays('map')
            assert grid.resolution == pytest.approx(values['resolution'])
            free = (occupancy >= 0) & (occupancy <= 25)
            assert (occupancy >= 65).sum() > 50 and free.sum() > 500
    finally:
        assert_clean_exit(simulator)
        assert_clean_exit(mapper)
