#!/usr/bin/env bash
# Issue #18's measurements in one go (run it with nothing else on the machine):
# the bench at equal dt on 1 and 2 threads, rows against one task at L = 128 and
# 512 (skipping on and off), and two single-threaded runs at once against one
# alone (the machine's ceiling for two threads).
set -u
cd "$(dirname "$0")/.."
export TI_SKIP_VERSION_CHECK=ON
P=${PYTHON:-.venv/bin/python}
uptime
$P -m tiheap bench --L 128 512 --threads 1 2 --baselines 128 512 1024 --agreement-seeds 0 \
    --json "${1:-bench.json}" 2>&1 | grep -v "^\[Taichi\]"
$P scripts/ab_flight.py 2 128 6 15 replicas:2:1 rows:2:1 rows:4:1 2>&1 | grep -v "^\[Taichi\]"
$P scripts/ab_flight.py 2 512 2 4 rows:8:1 rows:8:0 replicas:8:1 2>&1 | grep -v "^\[Taichi\]"
$P scripts/flight_cost.py 1 512 2 4 2>&1 | grep -v "^\[Taichi\]" | sed 's/^/alone: /'
($P scripts/flight_cost.py 1 512 2 4 2>&1 | grep -v "^\[Taichi\]" | sed 's/^/pair A: /') &
($P scripts/flight_cost.py 1 512 2 4 2>&1 | grep -v "^\[Taichi\]" | sed 's/^/pair B: /') &
wait
uptime
