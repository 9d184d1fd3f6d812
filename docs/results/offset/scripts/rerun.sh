#!/usr/bin/env bash
# Reruns the offset investigation (../README.md) into WORK and rewrites this
# result's ensembles.npz, tables.txt, phases.txt and rng_quality.txt:
#
#     bash docs/results/offset/scripts/rerun.sh WORK
#
# L = 32, gamma = 10, 20 shakes, one process at a time: about a day of CPU on
# 2 cores (1024 seeds of tiheap and of each Numba scheme, 768 of the float64 model).
set -euo pipefail
work=$(mkdir -p "${1:?usage: rerun.sh WORK}" && cd "$1" && pwd)
cd "$(dirname "$0")"
export TI_SKIP_VERSION_CHECK=ON NUMBA_NUM_THREADS=1
python run_tiheap.py "$work/off_tiheap_0_256.npz" 0 256 20
python run_tiheap.py "$work/off_tiheap_256_768.npz" 256 768 20
for s0 in 0 128; do python run_m64.py "$work/off_m64hash_lim_$s0.npz" hash limited $s0 128 20; done
for s0 in 0 128 256 384; do
    python run_m64.py "$work/off_m64def_lim_$s0.npz" default limited $s0 128 20
done
python run_numba.py "$work/off_numba_lim.npz" limited 0 256 20
python run_numba.py "$work/off_numba_lim_256.npz" limited 256 768 20
python run_numba.py "$work/off_numba_ada.npz" adaptive 0 256 20
python run_numba.py "$work/off_numba_ada_256.npz" adaptive 256 768 20
python check_m64.py "$work"
python collect.py "$work" ../ensembles.npz > ../tables.txt
python summarize.py tiheap256="$work/off_tiheap_0_256.npz" \
    m64hash256="$work/off_m64hash_lim_0.npz,$work/off_m64hash_lim_128.npz" \
    numpy_lim512="$(ls "$work"/off_m64def_lim_*.npz | sort -V | paste -sd,)" > ../phases.txt
python rng_quality.py > ../rng_quality.txt
