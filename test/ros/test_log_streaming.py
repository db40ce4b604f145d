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
The real Intel log streamed through simulator + mapper (marker ``data``: CI has the logs).

Where the logs are absent, ``test/conftest.py`` skips these up front and counts them in the
summary. How fast the mapper keeps up is a benchmark, not an assertion here: the tests print
the backlog and the lag, and assert only what holds at any speed.

"""

import pathlib

from geometry_msgs.msg import PoseStamped
from imgp_mapping.ros.demo import scan_lags
from imgp_mapping.ros.mapper import PARAMETERS
from nodes_common import (assert_clean_exit, cpu_progress, get_parameters, running, stamp_of,
                          WAIT, wait_progressing, Watcher)
import numpy as np
import pytest
from sensor_msgs.msg import LaserScan
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.data]


def intel_log():
    from imgp_mapping.files.logs.carmen import data_dir

    return data_dir() / 'intel-corrected.log.gz'


def caught_up(w):
    """Return whether the replay is over and the mapper integrated every scan it received."""
    integrated = w.mapper_status.get('scans_integrated', 0)
    return bool(w.simulator_status.get('done') and integrated > 0
                and integrated == w.mapper_status.get('scans_received'))


def progress(w, mapper):
    """
    Return what changes while the replay and the mapping go on (see wait_progressing).

    The mapper's CPU time is part of it: one OM_IMGP iteration, between two status messages,
    took over WAIT on a machine loaded about ten times over (stress_ros.sh busy beside other
    runs), and the wait is there to catch a stuck node, not a slow one.
    """
    return (w.simulator_status.get('published'), w.mapper_status.get('scans_received'),
            w.mapper_status.get('scans_integrated'), w.mapper_status.get('iteration'),
            cpu_progress(mapper))


def test_simulator_streams_a_carmen_log(domain):
    n = 200
    with running('simulator', {'log_path': str(intel_log()), 'rate': 50.0, 'max_scans': n},
                 domain_id=domain) as simulator, \
            running('mapper', {'backend': 'ogm', 'robots': ['robot1'], 'iteration_period': 0.5,
                               'beam_stride': 2}, domain_id=domain) as mapper, \
            Watcher(domain_id=domain) as watcher:
        assert wait_progressing(lambda: caught_up(watcher)
                                and watcher.mapper_status.get('converged'),
                                lambda: progress(watcher, mapper)), \
            (watcher.mapper_status, mapper.output()[-2000:])
        status = watcher.mapper_status
        assert watcher.simulator_status['total_scans'] == n
        # Every scan the mapper received is in the map. How many of the 200 sent at 50 Hz
        # reach it is the scheduler's: best effort drops what overflows the queue while the
        # mapper's process waits for a core (167 on a machine loaded ten times over).
        assert status['scans_integrated'] == status['scans_received'] > 0
        print(f"received {status['scans_received']} of {n} scans")
        assert status.get('dropped_no_pose', 0) == 0
        grid, values = watcher.map_arrays('map')
        assert (values >= 65).sum() > 100 and ((values >= 0) & (values <= 25)).sum() > 1000
        assert_clean_exit(simulator)
        assert_clean_exit(mapper)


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


# The parallel sampler with the lattice proposal streams in the next test, through the
# real_laser profile that sets them.
@pytest.mark.parametrize('sampler, proposal', [('metropolis', 'shares'), ('parallel', 'shares')])
def test_streaming_a_log_maps_every_scan_into_ever_newer_maps(sampler, proposal,
                                                              domain):
    """Stream the first scans of Intel at 10x real time through simulator + OM_IMGP mapper."""
    n = 60  # about 17 s at 10x real time
    sim_params = {'log_path': str(intel_log()), 'time_scale': 10.0, 'max_scans': n,
                  'min_subscribers': 2}
    params = {'backend': 'imgp', 'robots': ['robot1'], 'resolution': 0.2,
              'iteration_period': 0.0, 'beam_stride': 10, 'no_return_range': 0.0,
              'predict_margin': 1.0, 'max_iterations': 3, 'pose_wait': 60.0,
              'sampler': sampler, 'proposal': proposal}
    streams = (('robot1/scan', LaserScan), ('robot1/pose', PoseStamped))
    with running('simulator', sim_params, domain_id=domain) as simulator, \
            running('mapper', params, domain_id=domain) as mapper, \
            Watcher(domain_id=domain, record=('map', 'robot1/scan'), streams=streams) as w:
        backlog = []

        def done():
            if w.simulator_status.get('started'):
                backlog.append(w.simulator_status.get('published', 0)
                               - w.mapper_status.get('scans_integrated', 0))
            return caught_up(w)

        assert wait_progressing(done, lambda: progress(w, mapper), period=0.25), \
            (w.mapper_status, mapper.output()[-2000:])
        status = w.mapper_status
        assert w.simulator_status['total_scans'] == n
        assert status['scans_integrated'] == status['scans_received'] >= 0.9 * n
        # The last map holds the newest scan the mapper received, however late it came.
        assert w.wait_for(lambda: stamp_of(w) == w.mapper_status['stamp_ns'], WAIT)
        if status['scans_received'] == n:
            assert stamp_of(w) >= max(s for _, s in w.recorded('robot1/scan'))
        stamps = [s for _, s in w.recorded('map')]
        assert stamps == sorted(stamps)  # maps never go back to older data
        grid, values = w.map_arrays('map')
        assert (values >= 65).sum() > 50 and ((values >= 0) & (values <= 25)).sum() > 500
        lags = scan_lags([s for _, s in w.recorded('robot1/scan')], w.recorded('map'))
        # A measurement for the log, not an assertion: it depends on the machine's load.
        print(f'{sampler}/{proposal}: backlog max {max(backlog, default=0)} of {n}, lag median '
              f'{np.nanmedian(lags):.2f} s, max {np.nanmax(lags):.2f} s, '
              f'{len(set(stamps))} distinct maps')
        assert_clean_exit(simulator)
        assert_clean_exit(mapper)


def test_real_laser_config_file_maps_a_streamed_log(domain):
    """Start the mapper from config/real_laser.yaml and map the first scans of Intel."""
    path = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'real_laser.yaml'
    values = yaml.safe_load(path.read_text())['mapper']['ros__parameters']
    declared = {p.name for p in PARAMETERS}
    assert set(values) <= declared, set(values) - declared
    n = 40
    sim_params = {'log_path': str(intel_log()), 'time_scale': 10.0, 'max_scans': n,
                  'min_subscribers': 1}
    # Only what the file does not set: one robot, and a short run.
    params = {'robots': ['robot1'], 'iteration_period': 0.0, 'max_iterations': 3,
              'pose_wait': 60.0}
    with running('simulator', sim_params, domain_id=domain) as simulator, \
            running('mapper', params, domain_id=domain,
                    extra_args=('--params-file', str(path))) as mapper, \
            Watcher(domain_id=domain, record=('map',)) as w:
        got = get_parameters(w, '/mapper', sorted(values))
        assert got == values
        assert wait_progressing(lambda: caught_up(w), lambda: progress(w, mapper), period=0.25), \
            (w.mapper_status, w.simulator_status)
        assert w.wait_for(lambda: w.mapper_status.get('iteration', 0) >= 1, WAIT)
        grid, occupancy = w.map_arrays('map')
        assert grid.resolution == pytest.approx(values['resolution'])
        free = (occupancy >= 0) & (occupancy <= 25)
        assert (occupancy >= 65).sum() > 50 and free.sum() > 500
        assert_clean_exit(simulator)
        assert_clean_exit(mapper)
