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
Soak run (issue 16 point 6): a log streamed in a loop into the mapper over DDS for a while.

The simulator streams a CARMEN log as ``robot1`` in a loop at ``--time-scale`` times real time,
the mapper maps it with a params file (the real_laser profile by default), and this script
samples the mapper's resident memory and threads (``/proc``) and its ``~/status`` every few
seconds. Per window of ``--window`` seconds it prints: peak and last RSS, threads, the steps
run and their time p50 / p95 / max (``timings`` of the maps published), scans received and
integrated, the backlog, and every drop counter that grew. A benchmark, not a test: nothing is
asserted, the figures go to docs/results.md. Usage, from the repository root:

    python3 tools/soak.py LOG [--minutes 30] [--time-scale 3] [--window 300]
        [--params-file config/real_laser.yaml] [--out FILE.json]

"""

import argparse
import json
import os
import pathlib
import random
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from imgp_mapping.ros.harness import NodeProcess, Watcher  # noqa: E402
import numpy as np  # noqa: E402


def proc_figures(pid: int) -> tuple[float, int]:
    """Return the resident memory [MB] and thread count of a process (0, 0 once it ended)."""
    try:
        text = pathlib.Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return 0.0, 0
    fields = dict(line.split(':', 1) for line in text.splitlines() if ':' in line)
    return int(fields['VmRSS'].split()[0]) / 1024.0, int(fields['Threads'])


def main() -> None:
    """Run the soak and print its figures per window."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    p.add_argument('log', type=pathlib.Path)
    p.add_argument('--minutes', type=float, default=30.0)
    p.add_argument('--time-scale', type=float, default=3.0)
    p.add_argument('--window', type=float, default=300.0, help='seconds per window')
    p.add_argument('--params-file', type=pathlib.Path,
                   default=ROOT / 'config' / 'real_laser.yaml')
    p.add_argument('--out', type=pathlib.Path, default=None, help='write the windows as JSON')
    args = p.parse_args()
    domain = random.randint(150, 200)
    out = pathlib.Path(tempfile.mkdtemp(prefix='soak_'))  # the state saved at shutdown
    mapper = NodeProcess('mapper', {'robots': ['robot1'], 'iteration_period': 0.0,
                                    'pose_wait': 10.0, 'output_dir': str(out)},
                         domain_id=domain,
                         extra_args=('--params-file', str(args.params_file.resolve())))
    simulator = NodeProcess('simulator', {'log_path': str(args.log.resolve()),
                                          'time_scale': args.time_scale, 'loop': True},
                            domain_id=domain)
    watcher = Watcher(domain_id=domain, record=('/mapper/status',))
    t0 = time.monotonic()
    windows: list[dict] = []
    seen_steps = 0
    last_counts: dict[str, int] = {}
    try:
        window_end = t0 + args.window
        samples: list[tuple[float, int]] = []
        while time.monotonic() - t0 < args.minutes * 60.0:
            time.sleep(5.0)
            if not mapper.alive():
                print('the mapper ended:', mapper.output()[-3000:], flush=True)
                break
            samples.append(proc_figures(mapper.process.pid))
            if time.monotonic() < window_end:
                continue
            window_end += args.window
            statuses = [s for _, s in watcher.history.get('/mapper/status', [])]
            status = statuses[-1] if statuses else {}
            steps = {}
            for s in statuses[seen_steps:]:  # one entry per map published
                if s.get('timings') and s.get('iteration') is not None:
                    steps[s['iteration']] = sum(s['timings'].values())
            seen_steps = len(statuses)
            times = np.array(list(steps.values()) or [np.nan])
            kept = ('scans_received', 'scans_integrated', 'iteration_errors', 'time_jumps',
                    'rebuilds')
            counts = {k: int(v) for k, v in status.items()
                      if isinstance(v, (int, float)) and not isinstance(v, bool)
                      and (k.startswith('dropped_') or k in kept)}
            grew = {k: v - last_counts.get(k, 0) for k, v in counts.items()
                    if v != last_counts.get(k, 0)}
            last_counts = counts
            rss = [r for r, _ in samples]
            row = {'minute': round((time.monotonic() - t0) / 60.0, 1),
                   'rss_peak_mb': round(max(rss), 1), 'rss_last_mb': round(rss[-1], 1),
                   'threads': samples[-1][1], 'steps': len(steps),
                   'step_p50_s': round(float(np.nanpercentile(times, 50)), 2),
                   'step_p95_s': round(float(np.nanpercentile(times, 95)), 2),
                   'step_max_s': round(float(np.nanmax(times)), 2),
                   'pending_beams': status.get('pending_beams'),
                   'beams_admitted': status.get('beams_admitted'),
                   'experts': status.get('experts'), 'grew': grew}
            samples = []
            windows.append(row)
            print(json.dumps(row), flush=True)
    finally:
        watcher.close()
        simulator.stop()
        code = mapper.stop()
        print(f'mapper exit code {code}; domain {domain}; pid {os.getpid()}', flush=True)
    if args.out is not None:
        args.out.write_text(json.dumps({'log': str(args.log), 'time_scale': args.time_scale,
                                        'params_file': str(args.params_file),
                                        'windows': windows}, indent=1))


if __name__ == '__main__':
    main()
