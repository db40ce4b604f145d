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
Where a streamed step's time goes early and late in a log (issue 14, point 3).

Streams LOG on the wall clock at 1x (``stream``, one robot, no held-out split) with the
params file P for SECONDS, and profiles (cProfile) its steps in two windows, 60-200 s after
the first step and after LATE s, the mixing steps (after a step that only integrated, with
``split_step``) apart from the others. It prints each window's and kind's number of steps
and seconds, then the functions that took most of it, per step. Usage, from the repository root:

    PYTHONPATH=. python3 tools/step_profile.py LOG P SECONDS LATE [ROWS]

"""

import cProfile
import io
import pstats
import sys
import time

from imgp_mapping.experiments import stream as st
from imgp_mapping.online.session import MappingSession

EARLY = (60.0, 200.0)  # [s] after the first step


def main(argv: list[str]) -> None:
    log, params, seconds, late_at = argv[0], argv[1], float(argv[2]), float(argv[3])
    rows = int(argv[4]) if len(argv) > 4 else 30
    keys = [(w, k) for w in ('early', 'late') for k in ('integrating', 'mixing')]
    profiles = {key: cProfile.Profile() for key in keys}
    steps = dict.fromkeys(keys, 0)
    took = dict.fromkeys(keys, 0.0)
    first: list[float] = []
    real = MappingSession.step

    def step(self: MappingSession, **kw):  # noqa: ANN202
        now = time.monotonic()
        first[:] = first or [now]
        t = now - first[0]
        window = ('early' if EARLY[0] <= t < EARLY[1] else 'late' if t >= late_at
                  else None)
        if window is None:
            return real(self, **kw)
        key = (window, 'mixing' if self._mixing_owed else 'integrating')
        steps[key] += 1
        tic = time.perf_counter()
        profiles[key].enable()
        try:
            return real(self, **kw)
        finally:
            profiles[key].disable()
            took[key] += time.perf_counter() - tic

    MappingSession.step = step  # type: ignore[method-assign]
    st.stream(log, st.session_config(params, {}), speed=1.0, heldout_seed=None, robots=1,
              max_seconds=seconds, show=False)
    for (window, kind), profile in profiles.items():
        n = max(steps[window, kind], 1)
        print(f'== {window}, {kind}: {steps[window, kind]} steps, {took[window, kind]:.1f} s, '
              f'{took[window, kind] / n:.3f} s a step (under cProfile)')
        if not steps[window, kind]:
            continue
        stats = pstats.Stats(profile, stream=io.StringIO()).sort_stats('cumulative')
        for func in stats.fcn_list[:rows]:  # type: ignore[attr-defined]
            calls, _, own, cumulative, _ = stats.stats[func]  # type: ignore[attr-defined]
            name = f'{func[0].rsplit("/", 1)[-1]}:{func[1]}({func[2]})'
            print(f'{cumulative / n:8.4f} s {calls / n:8.1f} calls a step  {name}')


if __name__ == '__main__':
    main(sys.argv[1:])
