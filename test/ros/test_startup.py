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

"""A node started with a wrong configuration exits with code 2 and says what was wrong."""

from nodes_common import running, WAIT
import pytest

pytestmark = pytest.mark.ros

CASES = {
    # mapper: each start-up check of MapperConfig.from_values and the parameter ranges
    'mapper-backend': ('mapper', {'backend': 'nope'}, 'backend'),
    'mapper-absolute-robot': ('mapper', {'robots': ['/robot1']}, 'robots'),
    'mapper-repeated-robot': ('mapper', {'robots': ['robot1', 'robot1']}, 'robots'),
    'mapper-scan-topic': ('mapper', {'scan_topic': "''"}, 'scan_topic'),
    'mapper-pose-topic': ('mapper', {'pose_topic': "''"}, 'pose_topic'),
    'mapper-map-frame': ('mapper', {'map_frame': "''"}, 'map_frame'),
    'mapper-three-bounds': ('mapper', {'bounds': [0.0, 0.0, 5.0]}, 'bounds'),
    'mapper-out-of-range': ('mapper', {'resolution': 0.0}, 'resolution'),
    'mapper-pose-types': ('mapper', {'pose_types': ['Pose', 'Odometry']}, 'pose_types'),
    'mapper-laser-offset': ('mapper', {'laser_offset': [0.1, 0.0]}, 'laser_offset'),
    'mapper-record-bag-outside': ('mapper', {'record_bag': '../maps'}, 'record_bag'),
    'mapper-record-bag-exists': ('mapper', {'record_bag': '.'}, 'exists'),
    # tf2_ros is not on PyPI: use_tf is refused here with what to do instead
    'mapper-use-tf-without-tf2': ('mapper', {'use_tf': True}, 'needs tf2_ros'),
    # simulator
    'simulator-angles': ('simulator', {'angles': 'sideways'}, 'angles'),
    'simulator-time-scale-without-log': ('simulator', {'time_scale': 10.0}, 'time_scale'),
    'simulator-min-subscribers': ('simulator', {'min_subscribers': 0}, 'min_subscribers'),
    'simulator-max-scans': ('simulator', {'max_scans': -1}, 'max_scans'),
    'simulator-exclude': ('simulator', {'exclude': '5-3'}, 'bad scan range'),
    'simulator-missing-log': ('simulator', {'log_path': '/nonexistent/intel.log'}, 'intel.log'),
    'simulator-record-bag-exists': ('simulator', {'record_bag': '/'}, 'exists'),
}


@pytest.mark.parametrize('node, params, named', list(CASES.values()), ids=list(CASES))
def test_a_bad_configuration_exits_with_its_reason(node, params, named, domain):
    with running(node, params, domain_id=domain) as process:
        code = process.wait(WAIT)
        out = process.output()
    assert code == 2, out[-2000:]
    assert named in out and 'Traceback' not in out, out[-2000:]
