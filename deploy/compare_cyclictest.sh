#!/usr/bin/env bash
# Measures this machine's wake-up latency twice, back to back in one run:
#   1. cyclictest -m -p PRIO -i PERIOD_US -a CORE -t 1 -D DURATION_S -q  (rt-tests)
#   2. the stack's bare baseline loop (supervisor/src/jitter_baseline.rs), same settings
# and prints one comparison table (microseconds) with the ratio baseline / cyclictest.
#
# Usage: deploy/compare_cyclictest.sh [DURATION_S] [CORE] [PRIO] [PERIOD_US]
#   BASELINE_BIN=path  use this baseline binary instead of building the example
#   ORDER=baseline-first  run the baseline first (default: cyclictest first)
# Needs rt-tests (apt-get install -y rt-tests) and python3; run as root or with
# CAP_SYS_NICE + CAP_IPC_LOCK and write access to /dev/cpu_dma_latency.
set -euo pipefail
DURATION_S=${1:-30}
CORE=${2:-1}
PRIO=${3:-80}
PERIOD_US=${4:-1000}
OUT=$(mktemp -d /tmp/delta-rt-compare.XXXXXX)
command -v cyclictest >/dev/null || { echo "cyclictest not found: apt-get install -y rt-tests" >&2; exit 2; }
if [[ -z "${BASELINE_BIN:-}" ]]; then
  cargo build --release -q -p supervisor --example jitter_baseline
  BASELINE_BIN="${CARGO_TARGET_DIR:-target}/release/examples/jitter_baseline"
fi
echo "machine: $(uname -srv); $(nproc) CPUs; load $(cut -d' ' -f1-3 /proc/loadavg)" | tee "$OUT/machine.txt"
# cyclictest with a 1 us histogram up to 20 ms, so percentiles can be computed.
run_cyclictest() { cyclictest -m -p "$PRIO" -i "$PERIOD_US" -a "$CORE" -t 1 -D "$DURATION_S" -q -h 20000 > "$OUT/cyclictest.txt"; }
run_baseline() { "$BASELINE_BIN" --duration-s "$DURATION_S" --core "$CORE" --priority "$PRIO" --period-us "$PERIOD_US" --json > "$OUT/baseline.json"; }
# ORDER=baseline-first swaps the order, to tell the tools apart from a drifting load.
if [[ "${ORDER:-cyclictest-first}" == baseline-first ]]; then
  echo "order: baseline, then cyclictest"; run_baseline; run_cyclictest
else
  echo "order: cyclictest, then baseline"; run_cyclictest; run_baseline
fi
python3 - "$OUT" "$PERIOD_US" <<'PY'
import json, sys
out, period_us = sys.argv[1], int(sys.argv[2])
hist, overflow, ct_max, ct_min = {}, 0, None, None
for line in open(f"{out}/cyclictest.txt"):
    if line.startswith("# Max Latencies:"): ct_max = int(line.split()[3])
    elif line.startswith("# Min Latencies:"): ct_min = int(line.split()[3])
    elif line.startswith("# Histogram Overflows:"): overflow = int(line.split()[3])
    elif line[:1].isdigit():
        us, n = line.split()[:2]
        hist[int(us)] = int(n)
total = sum(hist.values()) + overflow
def pct(p):
    need, acc = p * total, 0
    for us in sorted(hist):
        acc += hist[us]
        if acc >= need: return us
    return ct_max
over = lambda t: sum(n for us, n in hist.items() if us > t) + overflow
ct = dict(min=ct_min, p50=pct(.5), p99=pct(.99), p999=pct(.999), p9999=pct(.9999), max=ct_max,
          o100=over(100), o500=over(500), oper=over(period_us), n=total)
b = json.load(open(f"{out}/baseline.json"))
l = b["latency_cyclictest"]  # us; cyclictest's definition of a late wake-up
bl = dict(min=l["min_us"], p50=l["p50_us"], p99=l["p99_us"], p999=l["p999_us"],
          p9999=l["p9999_us"], max=l["max_us"], o100=l["over_100us"], o500=l["over_500us"],
          oper=l["over_period"], n=l["samples"])
keys = ["min", "p50", "p99", "p999", "p9999", "max"]
print("| tool | samples | min | p50 | p99 | p99.9 | p99.99 | max | >100 us | >500 us | >period |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
fmt = lambda d: " | ".join(f"{d[k]:.1f}" if isinstance(d[k], float) else str(d[k]) for k in keys)
print(f"| cyclictest | {ct['n']} | {fmt(ct)} | {ct['o100']} | {ct['o500']} | {ct['oper']} |")
print(f"| baseline   | {bl['n']} | {fmt(bl)} | {bl['o100']} | {bl['o500']} | {bl['oper']} |")
ratio = " | ".join(f"{bl[k]/ct[k]:.2f}" if ct[k] else "n/a" for k in keys)
print(f"| ratio baseline/cyclictest | | {ratio} | | | |")
print(f"obtained: {b['obtained']}; warnings: {b['warnings']}")
print(f"raw files: {out}")
PY
