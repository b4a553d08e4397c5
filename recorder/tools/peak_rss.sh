#!/bin/bash
# peak_rss.sh LABEL CMD... : runs CMD (stdout discarded), prints LABEL, its peak RSS (MiB),
# wall time (s) and exit code. The readers' figures of docs/BENCHMARKS.md ("Runs of a working
# day").
label=$1; shift
t=$(mktemp)
/usr/bin/time -f "%M %e %x" -o "$t" "$@" > /dev/null 2>"$t.err"
read -r kb wall rc < "$t"
printf "%-40s %8.1f MiB %8.1f s  rc=%s\n" "$label" "$(echo "$kb/1024" | bc -l)" "$wall" "$rc"
rm -f "$t" "$t.err"
