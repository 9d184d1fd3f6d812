#!/usr/bin/env bash
# Issue #18's measurements in one go (run it with nothing else on the machine):
# the bench at equal dt on 1 and 2 threads, rows against one task at L = 128 and
# 512 (skipping on and off), and two single-threaded runs at once against one
# alone (the machine's ceiling for two threads). docs/performance.md, B1-B3.
#
#     bash scripts/thread_check.sh [bench.json]
#
# THREAD_CHECK_SMALL=1 runs the same steps at tiny sizes (the smoke test,
# tests/test_scripts.py): it checks that they run, not what they measure.
set -u
cd "$(dirname "$0")/.."
export TI_SKIP_VERSION_CHECK=ON
P=${PYTHON:-.venv/bin/python}
if [ "${THREAD_CHECK_SMALL:-0}" = "1" ]; then
    bench_L="16"; base_L="16"; small=(16 1 2); big=(64 1 2); cost=(16 1 2)
else
    bench_L="128 512"; base_L="128 512 1024"; small=(128 6 15); big=(512 2 4); cost=(512 2 4)
fi
uptime
$P -m tiheap bench --L $bench_L --threads 1 2 --baselines $base_L --agreement-seeds 0 \
    --json "${1:-bench.json}" 2>&1 | grep -v "^\[Taichi\]"
$P scripts/ab_flight.py 2 "${small[@]}" replicas:2:1 rows:2:1 rows:4:1 2>&1 | grep -v "^\[Taichi\]"
$P scripts/ab_flight.py 2 "${big[@]}" rows:8:1 rows:8:0 replicas:8:1 2>&1 | grep -v "^\[Taichi\]"
$P scripts/flight_cost.py 1 "${cost[@]}" 2>&1 | grep -v "^\[Taichi\]" | sed 's/^/alone: /'
($P scripts/flight_cost.py 1 "${cost[@]}" 2>&1 | grep -v "^\[Taichi\]" | sed 's/^/pair A: /') &
($P scripts/flight_cost.py 1 "${cost[@]}" 2>&1 | grep -v "^\[Taichi\]" | sed 's/^/pair B: /') &
wait
uptime
