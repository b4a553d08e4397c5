#!/bin/bash
# recorder_rss.sh LABEL ARGS... : runs `target/release/supervisor ARGS`, samples its recorder
# child's VmRSS every 0.2 s, prints the peak and the last sample (docs/BENCHMARKS.md, "The
# recorder's own memory").
label=$1; shift
sup_bin=${SUPERVISOR:-target/release/supervisor}
"$sup_bin" "$@" > /dev/null 2>&1 &
sup=$!
rec=""; peak=0; last=0
while kill -0 $sup 2>/dev/null; do
  if [ -z "$rec" ]; then
    for c in $(cat /proc/$sup/task/*/children 2>/dev/null); do
      [ "$(cat /proc/$c/comm 2>/dev/null)" = recorder ] && rec=$c
    done
  fi
  if [ -n "$rec" ]; then
    r=$(awk '/VmRSS/{print $2}' /proc/$rec/status 2>/dev/null)
    if [ -n "$r" ]; then last=$r; [ "$r" -gt "$peak" ] && peak=$r; fi
  fi
  sleep 0.2
done
wait $sup; rc=$?
printf "%-40s recorder RSS peak %7.1f MiB, last %7.1f MiB  rc=%s\n" "$label" \
  "$(echo "$peak/1024" | bc -l)" "$(echo "$last/1024" | bc -l)" $rc
