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
Map the first N training scans of Intel with the online session, a step every K scans.

Issue 14, docs/results.md ("The online session's local step against the global one"); then
steps until the session converges. Usage, from the repository root:

    PYTHONPATH=. python3 tools/stream_steps.py local|global N K [SETTLE_UNITS [JOIN]] [-v]

"""

import resource
import sys
import time

from imgp_mapping.eval.heldout import heldout_split, score_map
from imgp_mapping.files.logs.carmen import data_dir, read_carmen
from imgp_mapping.online.session import MappingSession, SessionConfig
import numpy as np


def main() -> None:
    """Run the measurement and print its figures."""
    step_mode, n_scans = sys.argv[1], int(sys.argv[2])
    every = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    limit = int(sys.argv[4]) if len(sys.argv) > 4 else 0
    join = sys.argv[5] if len(sys.argv) > 5 and sys.argv[5] != '-v' else 'conditional'
    log = read_carmen(data_dir() / 'intel-corrected.log.gz')
    split = heldout_split(log.scans, rng=np.random.default_rng(0))
    held = split.is_heldout(len(log.scans))
    keep = [s for i, s in enumerate(log.scans) if not held[i]][:n_scans]
    cfg = SessionConfig.of(resolution=0.1, max_length_scale=0.3, sampler='parallel',
                           proposal='lattice', stop_short=0.05, predict_margin=1.0,
                           admission='both', admission_cell=0.1, admission_hits=2,
                           admission_crossings=1, admission_fresh_cells=3, step=step_mode,
                           settle_units=limit, join=join)
    s = MappingSession(cfg, rng=np.random.default_rng(0))
    times = []
    total: dict[str, float] = {}  # seconds per stage over the steps with data
    t_all = time.perf_counter()
    for i, scan in enumerate(keep):
        ranges = np.where(np.isposinf(scan.ranges), np.nan, scan.ranges)
        s.add_scan(scan.pose, scan.angles, ranges, range_min=0.0, range_max=scan.range_max,
                   stamp_ns=int(scan.stamp * 1e9), beam_stride=3)
        if (i + 1) % every == 0:
            t0 = time.perf_counter()
            s.step()
            times.append(time.perf_counter() - t0)
            st = s.snapshot.stats if s.snapshot is not None else None
            for k, v in ({} if st is None else st.timings).items():
                total[k] = total.get(k, 0.0) + v
            if st is not None and '-v' in sys.argv:
                print('  step %d %.2f s swept %d predicted %d' % (
                    st.iteration, times[-1], st.n_swept, st.n_predicted),
                    {k: round(v, 2) for k, v in st.timings.items()}, flush=True)
    extra = 0
    while not s.idle and extra < 200:
        s.step()
        extra += 1
    snap = s.snapshot
    assert snap is not None
    q = len(times) // 4
    print(step_mode, 'scans', len(keep), 'steps', len(times), 'extra', extra,
          'wall %.1f' % (time.perf_counter() - t_all))
    for k in range(4 if q else 0):
        part = np.array(times[k * q:(k + 1) * q])
        print('  quarter', k, 'p50 %.3f p95 %.3f' % (np.median(part), np.percentile(part, 95)))
    print('  stages over the steps with data', {k: round(v, 1) for k, v in total.items()})
    st = snap.stats
    print('  beams', st.n_beams, 'experts', st.n_experts,
          'timings', {k: round(v, 3) for k, v in st.timings.items()})
    print('  AUC %.4f' % score_map(split, snap.grid, snap.prob),
          'maxrss MB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024)


if __name__ == '__main__':
    main()
