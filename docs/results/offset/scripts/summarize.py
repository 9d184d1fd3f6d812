"""Mean +- SE tables from the ensemble files. usage: summarize.py name=file[,file2] ..."""
import sys

import numpy as np


def load(spec):
    parts = [np.load(f) for f in spec.split(",")]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0].files}


def ms(x):
    x = np.asarray(x, float)
    return x.mean(), x.std(ddof=1) / np.sqrt(len(x))


KS = (1, 2, 3, 5, 10, 15, 20)
if __name__ == "__main__":
    sets = {}
    for a in sys.argv[1:]:
        name, spec = a.split("=")
        sets[name] = load(spec)
    ref = next(iter(sets))
    for stat in ("lnV", "lnV_pre", "hops", "bounces", "flight_time", "sweeps"):
        print(f"\n## {stat}")
        print("  k " + "".join(f"{n:>24}" for n in sets) + "".join(f"  z({n})" for n in list(sets)[1:]))
        for k in KS:
            row, vals = f"{k:>3} ", []
            for n, d in sets.items():
                if stat not in d:
                    row += f"{'-':>24}"; vals.append(None); continue
                col = k if stat == "lnV" else k - 1
                if col >= d[stat].shape[1]:
                    row += f"{'-':>24}"; vals.append(None); continue
                m, s = ms(d[stat][:, col]); vals.append((m, s))
                row += f"{m:14.4f} +- {s:6.4f}"
            for v in vals[1:]:
                if v is None or vals[0] is None:
                    row += "      -"
                else:
                    row += f" {(v[0] - vals[0][0]) / np.hypot(v[1], vals[0][1]):6.2f}"
            print(row)
