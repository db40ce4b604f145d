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
The core's constant, old and new side by side in one run (issue 14, point 7).

Streams the first N Intel training scans into the online session (the real_laser profile's
settings, a step every K scans, then E steps without data), once per variant of the exact
reuse switches, in alternating order, R times; prints each run's wall time and summed phase
times, the ratios, and whether the final maps are identical bit for bit. Usage, from the
repository root:

    PYTHONPATH=. python3 tools/core_constant.py N K E R

"""

import sys
import time

from imgp_mapping.eval.heldout import heldout_split
from imgp_mapping.files.logs.carmen import data_dir, read_carmen
from imgp_mapping.gp import learning
from imgp_mapping.online.session import MappingSession, SessionConfig
import numpy as np

VARIANTS = {'recompute': {'reuse_covariances': False},
            'reuse': {'reuse_covariances': True}}


def run(scans, every: int, extra: int, switches: dict) -> tuple[float, dict, np.ndarray]:
    """Stream the scans under the switches; return wall time, phase sums, final map."""
    learning.REUSE_COVARIANCES = switches['reuse_covariances']
    cfg = SessionConfig.of(resolution=0.1, max_length_scale=0.3, sampler='parallel',
                           proposal='lattice', stop_short=0.05, predict_margin=1.0,
                           admission='both', admission_cell=0.1, admission_hits=2,
                           admission_crossings=1, admission_fresh_cells=3, step='local')
    s = MappingSession(cfg, rng=np.random.default_rng(0))
    phases: dict[str, float] = {}
    t0 = time.perf_counter()

    def step() -> None:
        snap = s.step()
        if snap is not None:
            for k, v in snap.stats.timings.items():
                phases[k] = phases.get(k, 0.0) + v

    for i, scan in enumerate(scans):
        ranges = np.where(np.isposinf(scan.ranges), np.nan, scan.ranges)
        s.add_scan(scan.pose, scan.angles, ranges, range_min=0.0, range_max=scan.range_max,
                   stamp_ns=int(scan.stamp * 1e9), beam_stride=3)
        if (i + 1) % every == 0:
            step()
    for _ in range(extra):
        step()
    wall = time.perf_counter() - t0
    snap = s.snapshot
    assert snap is not None
    return wall, phases, np.array(snap.prob)


def main() -> None:
    """Run the variants and print their figures."""
    n_scans, every, extra, reps = (int(a) for a in sys.argv[1:5])
    log = read_carmen(data_dir() / 'intel-corrected.log.gz')
    held = heldout_split(log.scans, rng=np.random.default_rng(0)).is_heldout(len(log.scans))
    scans = [s for i, s in enumerate(log.scans) if not held[i]][:n_scans]
    walls: dict[str, list[float]] = {k: [] for k in VARIANTS}
    maps: dict[str, np.ndarray] = {}
    for r in range(reps):
        order = list(VARIANTS) if r % 2 == 0 else list(VARIANTS)[::-1]
        for name in order:
            wall, phases, prob = run(scans, every, extra, VARIANTS[name])
            walls[name].append(wall)
            maps[name] = prob
            print(f'{name:10s} run {r}: wall {wall:7.1f} s  ' +
                  '  '.join(f'{k} {v:6.1f}' for k, v in sorted(phases.items())), flush=True)
    base = float(np.median(walls['recompute']))
    for name, w in walls.items():
        print(f'{name:10s} median wall {np.median(w):7.1f} s  ratio recompute/this '
              f'{base / float(np.median(w)):.2f}')
    same = all(np.array_equal(maps['recompute'], m, equal_nan=True) for m in maps.values())
    print('final maps identical bit for bit:', same)


if __name__ == '__main__':
    main()
