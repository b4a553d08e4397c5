#!/bin/bash
# One run of the README's test command from a fresh clone (issue 27, docs/BENCHMARKS.md,
# "The test suite"). As root. Usage: bash docs/fresh_run.sh N [load]
#   N     the run's number: the clone is ../fresh-N beside this repository (so that
#         ../shared is beside it too), its log logs/fresh-N.log under this repository's
#         target/, its line appended to target/fresh-runs.txt
#   load  keep one core busy with a shell busy loop for the whole run
# Nothing of an earlier run is used: a new clone (no target), and iceoryx2's files and shared
# memory removed first (run it when no stack is running).
set -u
n=${1:?run number}
load=${2:-}
repo=$(cd "$(dirname "$0")/.." && pwd)
dest="$(dirname "$repo")/fresh-$n"
mkdir -p "$repo/target/logs"
log="$repo/target/logs/fresh-$n.log"
rm -rf "$dest"
git clone -q "$repo" "$dest"
rm -rf /tmp/iceoryx2
find /dev/shm -maxdepth 1 -name 'iox2*' -delete 2>/dev/null
cd "$dest" || exit 1
busy=""
if [ "$load" = load ]; then
  sh -c 'while :; do :; done' &
  busy=$!
fi
start=$(date +%s)
cargo test --workspace --no-fail-fast >"$log" 2>&1
rc=$?
end=$(date +%s)
[ -n "$busy" ] && kill "$busy"
ok=$(grep -c '^test result: ok' "$log")
failed=$(grep -c '^test result: FAILED' "$log")
echo "run $n commit $(git rev-parse --short HEAD) load=${load:-none} exit=$rc wall_s=$((end - start)) binaries_ok=$ok binaries_failed=$failed" |
  tee -a "$repo/target/fresh-runs.txt"
