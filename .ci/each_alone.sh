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
# Issue 18 point 2: every test passes alone. Runs each unit in its own pytest process and
# prints one line per unit, then a summary; exits 1 if any unit failed.
#
# A unit is one test (node id) for everything under test/ros/ and for every file whose tests
# can share state (a fixture with scope= other than function, or a module `global`); any
# other file is one unit, its tests alone in the process.
#
# Usage, from anywhere (the venv active, as for `python -m pytest`):
#   .ci/each_alone.sh                    # the whole suite
#   .ci/each_alone.sh test/ros test/online
#   NICE=0 PYTEST_EXTRA='-p no:randomly' .ci/each_alone.sh test/gp
#   WHOLE='test_cli_flags' .ci/each_alone.sh test/experiments   # that file as one unit
#   JOBS=2 .ci/each_alone.sh test/experiments   # two units at once (each in its own pytest)
#   UNITS='test_cli_flags.py::test_flag_does_what_it_says\[(bench|demo)' .ci/each_alone.sh \
#       test/experiments/test_cli_flags.py     # only the units matching that extended regex
# WHOLE (an extended regex of paths) runs matching files as one unit even with shared state:
# test_cli_flags.py runs a whole command per test (1.5-3 min each alone on a loaded machine).
# JOBS (default 1) units run at once: many tests wait on processes they start, and the units
# hold different ROS_DOMAIN_IDs and temporary folders, so they cannot see each other.
# Logs of failed units stay in $LOGS (default /tmp/imgp_each_alone.<pid>).
set -uo pipefail
cd "$(dirname "$0")/.."
NICE=${NICE:-10}
PYTEST_EXTRA=${PYTEST_EXTRA:-}
LOGS=${LOGS:-/tmp/imgp_each_alone.$$}
mkdir -p "$LOGS"
paths=("$@")
[ ${#paths[@]} -gt 0 ] || paths=(test)

# -p no:randomly: collect in file order, so that the listing is stable from run to run.
ids=$(python -m pytest --collect-only -q -p no:cacheprovider -p no:randomly "${paths[@]}" \
      | grep '::') || { echo 'collection failed' >&2; exit 2; }

WHOLE=${WHOLE:-}
shared_state() {  # a file whose tests can see each other's state
  if [ -n "$WHOLE" ] && [[ $1 =~ $WHOLE ]]; then return 1; fi
  grep -q -E "scope=['\"](module|session|package|class)|^[[:space:]]*global " "$1"
}

units=()
declare -A seen=()
while IFS= read -r id; do
  file=${id%%::*}
  if [[ $file == test/ros/* ]] || shared_state "$file"; then
    units+=("$id")
  elif [ -z "${seen[$file]:-}" ]; then
    seen[$file]=1
    units+=("$file")
  fi
done <<< "$ids"

JOBS=${JOBS:-1}
UNITS=${UNITS:-}
if [ -n "$UNITS" ]; then
  kept=()
  for unit in "${units[@]}"; do [[ $unit =~ $UNITS ]] && kept+=("$unit"); done
  units=("${kept[@]}")
fi
results="$LOGS/results"
: >"$results"

run_unit() {  # run_unit UNIT: one pytest process; appends "PASS|FAIL unit" to $results
  local unit=$1 log t0 rc dt summary
  log="$LOGS/$(printf '%s' "$unit" | tr -c 'A-Za-z0-9_.-' '_' | cut -c1-200).log"
  t0=$(date +%s.%N)
  # shellcheck disable=SC2086
  nice -n "$NICE" python -m pytest -q -p no:cacheprovider $PYTEST_EXTRA "$unit" >"$log" 2>&1
  rc=$?
  dt=$(printf '%.1f' "$(echo "$(date +%s.%N) - $t0" | bc)")
  summary=$(grep -E '[0-9]+ (passed|failed|errors?|skipped|deselected|warnings?).* in [0-9.]+s' "$log" | tail -1 | tr -d '=')
  if [ $rc -eq 0 ]; then
    printf 'PASS %7ss  %s  (%s)\n' "$dt" "$unit" "${summary# }"
    rm -f "$log"
  else
    printf 'FAIL %7ss  %s  (rc %s, %s) log: %s\n' "$dt" "$unit" "$rc" "${summary# }" "$log"
  fi
  # One short line per unit: appends of it from parallel units do not interleave.
  printf '%s %s\n' "$([ $rc -eq 0 ] && echo PASS || echo FAIL)" "$unit" >>"$results"
}

start=$(date +%s)
for unit in "${units[@]}"; do
  while [ "$(jobs -rp | wc -l)" -ge "$JOBS" ]; do wait -n; done
  run_unit "$unit" &
done
wait
total=$(( $(date +%s) - start ))
passed=$(grep -c '^PASS ' "$results")
mapfile -t failed < <(sed -n 's/^FAIL //p' "$results")
echo "each alone: ${#units[@]} units ($(wc -l <<< "$ids") tests collected), $passed passed," \
     "${#failed[@]} failed, ${total} s wall, JOBS=$JOBS"
for unit in "${failed[@]}"; do echo "  failed: $unit"; done
[ ${#failed[@]} -eq 0 ] && [ "$passed" -eq ${#units[@]} ]
