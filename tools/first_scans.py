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
Freiburg 079's first N training scans into the online session, a step every K scans.

The real_laser profile, held-out blocks of seed 0 left out, no wall clock (so two code
versions see the same steps); prints the wall time, the step p95 per quarter, the summed
stage times, and saves the last map to OUT (.npy) so that two runs can be compared bit for
bit. Issue 14, docs/results.md ("Why the first quarter still lags"). From the repository
root (or a worktree of another commit):

    PYTHONPATH=. python3 tools/first_scans.py N K OUT

"""

import sys
import time

from imgp_mapping.eval.heldout import heldout_split
from imgp_mapping.experiments.maplog import heldout_scans, MapLogConfig, read_log
from imgp_mapping.experiments.stream import session_config
from imgp_mapping.files.logs.base import select_scans
from imgp_mapping.files.logs.carmen import data_dir
from imgp_mapping.online.session import MappingSession
from imgp_mapping.options import unlimited_as_none
import numpy as np


def main(n: int, every: int, out: str) -> None:
    path = str(data_dir() / 'freiburg-079-corrected.log.gz')
    log = read_log(path, MapLogConfig())
    split = heldout_split(heldout_scans(path, log, MapLogConfig()),
                          rng=np.random.default_rng(0))
    chosen = select_scans(len(log), leave_out=split.heldout)
    scans = [log.scans[int(i)] for i in chosen][:n]
    config = session_config('real_laser', {})
    seen = config.observations
    session = MappingSession(config, rng=np.random.default_rng(0))
    totals: dict[str, float] = {}
    steps = []
    t0 = time.perf_counter()
    for i, scan in enumerate(scans):
        session.add_scan(scan.pose, scan.angles, scan.ranges, range_min=scan.range_min,
                         range_max=scan.range_max, stamp_ns=i + 1,
                         beam_stride=seen.beam_stride,
                         no_return_range=unlimited_as_none(seen.no_return_range))
        if (i + 1) % every == 0:
            tic = time.perf_counter()
            snap = session.step()
            steps.append(time.perf_counter() - tic)
            for name, seconds in snap.stats.timings.items():
                totals[name] = totals.get(name, 0.0) + seconds
    wall = time.perf_counter() - t0
    bounds = [len(steps) * k // 4 for k in range(5)]
    p95 = [round(float(np.percentile(steps[a:b], 95)), 2) if b > a else None
           for a, b in zip(bounds[:-1], bounds[1:])]
    print(f'wall {wall:.1f} s, {len(steps)} steps, step p95 per quarter {p95}, max '
          f'{max(steps):.2f} s, stages { {k: round(v, 1) for k, v in totals.items()} }')
    np.save(out, session.snapshot.prob)


if __name__ == '__main__':
    main(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3])
