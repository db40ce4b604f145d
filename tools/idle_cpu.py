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
The CPU an idle mapper burns, this tree's and another's side by side in one run.

Starts the mapper (OGM, no input) from this tree and from ``OLD`` (a checkout of another
commit) at once, each on its own ``ROS_DOMAIN_ID``, for each iteration period given; after a
few seconds of start-up it reads both processes' CPU seconds (``/proc/<pid>/stat``) over
``SECONDS`` and prints them and their ratio, then ends both with SIGINT. Linux only. Usage,
from the repository root:

    PYTHONPATH=. python3 tools/idle_cpu.py OLD SECONDS PERIOD [PERIOD ...]

"""

import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import time

START_UP = 8.0  # [s] before the count starts: imports, discovery, the first steps
MAIN = 'import sys; from imgp_mapping.ros.mapper import main; sys.exit(main())'


def cpu_seconds(pid: int) -> float:
    """Return the user + system CPU seconds process ``pid`` has used."""
    fields = pathlib.Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def start(tree: pathlib.Path, domain: int, period: float, out: str) -> subprocess.Popen:
    """Start the mapper of ``tree`` idle on ``domain`` at ``period``."""
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain), 'PYTHONPATH': str(tree)}
    args = [sys.executable, '-c', MAIN, '--ros-args', '-p', 'backend:=ogm',
            '-p', f'iteration_period:={period}', '-p', 'robots:=[robot1]',
            '-p', f'output_dir:={out}']
    return subprocess.Popen(args, cwd=tree, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def main(argv: list[str]) -> None:
    old, seconds, periods = pathlib.Path(argv[0]).resolve(), float(argv[1]), argv[2:]
    here = pathlib.Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as out:
        for period in map(float, periods):
            procs = {'old': start(old, 231, period, out), 'new': start(here, 232, period, out)}
            time.sleep(START_UP)
            before = {k: cpu_seconds(p.pid) for k, p in procs.items()}
            time.sleep(seconds)
            used = {k: cpu_seconds(p.pid) - before[k] for k, p in procs.items()}
            for p in procs.values():
                p.send_signal(signal.SIGINT)
            for p in procs.values():
                p.wait(30)
            print(f'iteration_period {period} s, {seconds:.0f} s idle: CPU old {used["old"]:.2f} '
                  f's ({100 * used["old"] / seconds:.1f}%), new {used["new"]:.2f} s '
                  f'({100 * used["new"] / seconds:.1f}%), old/new '
                  f'{used["old"] / max(used["new"], 1e-9):.1f}x')


if __name__ == '__main__':
    main(sys.argv[1:])
