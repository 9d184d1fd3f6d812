"""Gather the ensemble files (WORK/off_*.npz, written by rerun.sh) into OUT
(default: ensembles.npz beside this folder: per-seed ln V and per-shake statistics,
no lattices) and print the tables of the README (summary, paired differences).

usage: python collect.py WORK [OUT]
"""
import glob
import os
import sys

import numpy as np
from summarize import load, ms

W = sys.argv[1]
OUT = sys.argv[2] if len(sys.argv) > 2 else os.path.join(os.path.dirname(__file__), "..",
                                                          "ensembles.npz")


def files(*names):
    return ",".join(os.path.join(W, n) for n in names)


sets = {
    "tiheap": files("off_tiheap_0_256.npz", "off_tiheap_256_768.npz"),
    "m64hash_limited": files("off_m64hash_lim_0.npz", "off_m64hash_lim_128.npz"),
    "numpy_limited": ",".join(sorted(glob.glob(os.path.join(W, "off_m64def_lim_*.npz")),
                                     key=lambda f: int(f.split("_")[-1][:-4]))),
    "numba_limited": files("off_numba_lim.npz", "off_numba_lim_256.npz"),
    "numba_adaptive": files("off_numba_ada.npz", "off_numba_ada_256.npz"),
}
data = {n: load(s) for n, s in sets.items()}
flat = {}
for n, d in data.items():
    for k, v in d.items():
        if v.ndim <= 2:
            flat[f"{n}__{k}"] = v
np.savez_compressed(OUT, **flat)
print("wrote", OUT, {n: len(d["seeds"]) for n, d in data.items()})
KS = (1, 2, 3, 5, 10, 15, 20)
t = data["tiheap"]
print("\nmean ln V(k) +- SE, z against tiheap")
print("| k | " + " | ".join(f"{n} ({len(d['seeds'])})" for n, d in data.items()) + " |")
for k in KS:
    row = [f"{k}"]
    m0, s0 = ms(t["lnV"][:, k])
    for n, d in data.items():
        m, s = ms(d["lnV"][:, k])
        row.append(f"{m:.4f} +- {s:.4f}" + ("" if n == "tiheap" else f" ({(m - m0) / np.hypot(s, s0):+.1f})"))
    print("| " + " | ".join(row) + " |")


def paired(a, b, key="lnV", off=0):
    n = min(len(a["seeds"]), len(b["seeds"]))
    assert np.array_equal(a["seeds"][:n], b["seeds"][:n])
    return [ms(a[key][:n, k - off] - b[key][:n, k - off]) + (n,) for k in KS]


print("\npaired (same seed) differences of ln V(k)")
for name, (a, b) in {"m64hash - tiheap (float64 vs float32+quanta, same random numbers)":
                     ("m64hash_limited", "tiheap"),
                     "numba adaptive - numba limited (same random numbers)":
                     ("numba_adaptive", "numba_limited")}.items():
    print(name)
    for k, (m, s, n) in zip(KS, paired(data[a], data[b])):
        print(f"  k={k:2d}: {m:+.5f} +- {s:.5f}  (n = {n})")
