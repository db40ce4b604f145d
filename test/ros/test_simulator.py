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

"""The simulator node over DDS: what it publishes for each of its parameters."""

import contextlib
import threading

from geometry_msgs.msg import PoseStamped
from imgp_mapping.sim import world
from nodes_common import INJECT_QOS, reserved_domain, running, WAIT, Watcher
import numpy as np
import pytest
from sensor_msgs.msg import LaserScan

pytestmark = pytest.mark.ros

#: The topics other than robot1/scan, which the replay waits for too.
OTHER_STREAMS = (('robot2/scan', LaserScan), ('robot1/pose', PoseStamped),
                 ('robot2/pose', PoseStamped))
N_ROBOT1 = sum(1 for s in world.two_robot_scenario().scans if s.robot == 0)


class Scans:
    """
    Every ``robot1/scan`` message a watcher receives, in arrival order.

    Reliable, as the simulator publishes: a scan sent while this side of discovery is still
    finishing is resent, not lost, so a whole run can be counted.
    """

    def __init__(self, watcher):
        self._lock = threading.Lock()
        self._msgs = []
        watcher.node.create_subscription(LaserScan, 'robot1/scan', self._store, INJECT_QOS)

    def _store(self, msg):
        with self._lock:
            self._msgs.append(msg)

    def ranges(self):
        with self._lock:
            return [np.asarray(m.ranges, dtype=float) for m in self._msgs]

    def __len__(self):
        with self._lock:
            return len(self._msgs)


@contextlib.contextmanager
def simulated(params):
    """Run a simulator with a watcher that records robot1's scans."""
    with reserved_domain() as domain, \
            Watcher(domain_id=domain, streams=OTHER_STREAMS) as watcher:
        scans = Scans(watcher)
        with running('simulator', params, domain_id=domain) as sim:
            yield sim, watcher, scans


def robot1_ranges(sim, watcher, scans):
    """Wait for a whole run (all scans of robot1); return their ranges."""
    assert watcher.wait_for(lambda: watcher.simulator_status.get('done')
                            and len(scans) == N_ROBOT1, WAIT), \
        (watcher.simulator_status, len(scans), sim.output()[-2000:])
    return np.stack(scans.ranges())


def test_noise_std_and_seed_decide_the_ranges():
    clean = np.stack([np.asarray(s.ranges, dtype=np.float32).astype(float)
                      for s in world.two_robot_scenario().scans if s.robot == 0])
    base = {'rate': 50.0}
    with simulated(base) as a, simulated({**base, 'noise_std': 0.05, 'seed': 1}) as b, \
            simulated({**base, 'noise_std': 0.05, 'seed': 1}) as c, \
            simulated({**base, 'noise_std': 0.05, 'seed': 2}) as d:
        runs = [robot1_ranges(*x) for x in (a, b, c, d)]
    noiseless, seed1, seed1_again, seed2 = runs
    np.testing.assert_array_equal(noiseless, clean)
    np.testing.assert_array_equal(seed1, seed1_again)
    returns = np.isfinite(clean) & np.isfinite(seed1) & np.isfinite(seed2)
    assert not np.array_equal(seed1[returns], seed2[returns])
    noise = seed1[returns] - clean[returns]
    assert 0.03 < noise.std() < 0.07, noise.std()


def test_loop_starts_again_after_the_last_scan():
    with simulated({'rate': 50.0, 'loop': True}) as (sim, watcher, scans):
        total = len(world.two_robot_scenario().scans)
        assert watcher.wait_for(lambda: watcher.simulator_status.get('published', 0)
                                > total + 3, WAIT), watcher.simulator_status
        assert not watcher.simulator_status['done'] and watcher.simulator_status['loop']
        assert watcher.wait_for(lambda: len(scans) > N_ROBOT1, WAIT)
        ranges = scans.ranges()
        np.testing.assert_array_equal(ranges[N_ROBOT1], ranges[0])


def test_wait_for_subscribers_holds_the_replay_until_a_subscriber_comes(domain):
    with running('simulator', {'rate': 50.0, 'start_delay': 0.0}, domain_id=domain) as sim, \
            Watcher(domain_id=domain) as watcher:
        # The status is latched and sent with every scan: a replay that had started without
        # subscribers would show here.
        assert watcher.wait_for(lambda: watcher.simulator_status != {}, WAIT)
        assert watcher.simulator_status['started'] is False
        assert watcher.simulator_status['published'] == 0
        scans = Scans(watcher)  # robot1's scans have a subscriber now, the other topics not
        with Watcher(domain_id=domain, streams=OTHER_STREAMS):
            assert watcher.wait_for(lambda: watcher.simulator_status.get('done'), WAIT), \
                (watcher.simulator_status, sim.output()[-2000:])
        assert len(scans) == N_ROBOT1


def test_without_wait_for_subscribers_the_replay_starts_at_once(domain):
    with running('simulator', {'rate': 50.0, 'wait_for_subscribers': False},
                 domain_id=domain), Watcher(domain_id=domain) as watcher:
        # No node subscribes to the scans and poses; the replay runs to its end anyway.
        assert watcher.wait_for(lambda: watcher.simulator_status.get('done'), WAIT), \
            watcher.simulator_status
        assert watcher.simulator_status['started'] is True
        assert watcher.simulator_status['published'] == len(world.two_robot_scenario().scans)


@pytest.mark.data
def test_a_log_replay_follows_angles_exclude_scan_stride_and_max_scans():
    from imgp_mapping.files.logs.carmen import data_dir, read_carmen

    log = data_dir() / 'intel-corrected.log.gz'
    params = {'log_path': str(log), 'rate': 50.0, 'angles': 'closed', 'exclude': '0-9,14-15',
              'scan_stride': 3, 'max_scans': 4, 'range_min': 0.2}
    with simulated(params) as (sim, watcher, scans):
        assert watcher.wait_for(lambda: watcher.simulator_status.get('done')
                                and len(scans) == 4, WAIT), \
            (watcher.simulator_status, sim.output()[-2000:])
        with scans._lock:
            msgs = list(scans._msgs)
        last = watcher.simulator_status['last_index']
    reference = read_carmen(log, convention='closed')
    # 10..13 and 16.. remain; every third of those: 10, 13, 18, 21.
    chosen = [10, 13, 18, 21]
    assert last == chosen[-1]
    for msg, index in zip(msgs, chosen):
        scan = reference.scans[index]
        assert msg.angle_min == pytest.approx(scan.angles[0], abs=1e-6)
        assert msg.angle_increment == pytest.approx(scan.angles[1] - scan.angles[0], rel=1e-5)
        assert msg.range_min == pytest.approx(0.2)
        want = np.asarray(scan.ranges, dtype=np.float32)
        got = np.asarray(msg.ranges, dtype=np.float32)
        finite = np.isfinite(got)
        np.testing.assert_array_equal(got[finite], want[finite])
