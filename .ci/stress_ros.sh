#!/usr/bin/env bash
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
#
# Issue 18 points 2 and 3: the DDS tests (test/ros, test/online by default) twice in a row,
# with every core kept busy, and as two test runs at once. Prints pytest's summary line of each
# run, its wall time and this machine's speed factor; exits 1 if any run failed.
#
# Usage, from anywhere (the venv active, as for `python -m pytest`):
#   .ci/stress_ros.sh twice [paths...]     # --count 2 (pytest-repeat), random order
#   .ci/stress_ros.sh busy [paths...]      # one busy loop per core (BUSY=N to choose) meanwhile
#   .ci/stress_ros.sh parallel [paths...]  # two runs at once, in different random orders
#   .ci/stress_ros.sh all [paths...]       # the three, one after the other
# Each run prints its --randomly-seed; PYTEST_EXTRA adds pytest arguments (a later
# '--randomly-seed=N' there repeats a run's order). NICE
# (default 10) is the niceness of the test runs, which leaves other users of the machine
# their share; the busy loops run at the same niceness, so they compete with the tests.
# Logs stay in $LOGS (default /tmp/imgp_stress.<pid>).
set -uo pipefail
cd "$(dirname "$0")/.."
mode=${1:-all}
shift || true
paths=("$@")
[ ${#paths[@]} -gt 0 ] || paths=(test/ros test/online)
NICE=${NICE:-10}
BUSY=${BUSY:-$(nproc)}
PYTEST_EXTRA=${PYTEST_EXTRA:-}
LOGS=${LOGS:-/tmp/imgp_stress.$$}
mkdir -p "$LOGS"
factor=$(python3 /work/shared/tools/calibrate.py 2>/dev/null || echo '?')
echo "speed factor before the runs: $factor (python3 /work/shared/tools/calibrate.py)"

busy_pids=()
stop_busy() {
  for pid in "${busy_pids[@]}"; do kill "$pid" 2>/dev/null; wait "$pid" 2>/dev/null; done
  busy_pids=()
}
trap stop_busy EXIT INT TERM

# run NAME ARGS...: one pytest run in the background; its pid goes to $last_pid.
run() {
  local name=$1
  shift
  # shellcheck disable=SC2086
  local seed=$(( (RANDOM << 15) | RANDOM ))
  ( t0=$(date +%s)
    echo "pytest --randomly-seed=$seed $PYTEST_EXTRA $*" >"$LOGS/$name.log"
    nice -n "$NICE" python -m pytest -q -p no:cacheprovider -p randomly \
      --randomly-seed="$seed" $PYTEST_EXTRA "$@" >>"$LOGS/$name.log" 2>&1
    rc=$?
    echo "$rc $(( $(date +%s) - t0 ))" >"$LOGS/$name.rc" ) &
  last_pid=$!
}

failed=0
report() {  # report NAME: print the outcome of a finished run
  local name=$1 rc wall summary seed
  read -r rc wall <"$LOGS/$name.rc"
  summary=$(grep -E '[0-9]+ (passed|failed|errors?|skipped|deselected|warnings?).* in [0-9.]+s' "$LOGS/$name.log" | tail -1 \
            | tr -d '=')
  seed=$(grep -o -m1 'randomly-seed=[0-9]*' "$LOGS/$name.log")
  printf '%-10s %s  rc %s  %s s wall  %s  log: %s\n' "$name" "$([ "$rc" = 0 ] && echo PASS \
    || echo FAIL)" "$rc" "$wall" "${summary# }" "$LOGS/$name.log" | sed "s/  log/ ($seed)  log/"
  [ "$rc" = 0 ] || failed=1
}

twice() {
  run twice --count 2 "${paths[@]}"
  wait "$last_pid"
  report twice
}

busy() {
  for _ in $(seq "$BUSY"); do
    nice -n "$NICE" python3 -c 'while True: pass' &
    busy_pids+=($!)
  done
  echo "busy: $BUSY busy loops (pids ${busy_pids[*]})"
  run busy "${paths[@]}"
  wait "$last_pid"
  stop_busy
  report busy
}

parallel() {
  run parallel1 "${paths[@]}"
  local one=$last_pid
  run parallel2 "${paths[@]}"
  wait "$one" "$last_pid"
  report parallel1
  report parallel2
}

case $mode in
  twice|busy|parallel) "$mode" ;;
  all) twice; busy; parallel ;;
  *) echo "usage: $0 twice|busy|parallel|all [paths...]" >&2; exit 2 ;;
esac
echo "speed factor after the runs: $(python3 /work/shared/tools/calibrate.py 2>/dev/null)"
exit $failed
