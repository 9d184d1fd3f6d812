"""Per-shake time of two git revisions of tiheap on the same workload, alternately.

    python scripts/ab_revisions.py OLD_REV [NEW_REV|WORKTREE] [--L 4096] [--shakes 2]
                                   [--rounds 1] [--threads 2]

Each revision is checked out into a temporary git worktree (NEW defaults to
this working tree as it is) and timed in its own Python process through the
public API only (Params, Simulation), which every revision has: shake 1
(compilation included) is run untimed, then shakes 2..1+S are timed one by
one. Rounds alternate A, B, A, B, ... so that a drift of the machine hits
both. Prints the seconds per shake of each and their ratio per round (and
the same for the avalanche phase alone, with its sweeps per shake), and
checks that both revisions ended with the same V (the model did not change;
bits may differ between revisions that changed the order of operations).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, time
from tiheap import backend
backend.init("cpu", {threads})
from tiheap import simulation
from tiheap.params import Params
from tiheap.simulation import Simulation
relax, aval = simulation.relax, []
def timed_relax(*a, **k):  # the avalanche phase of a shake (simulation.advance calls it)
    t = time.perf_counter()
    out = relax(*a, **k)
    aval.append(time.perf_counter() - t)
    return out
simulation.relax = timed_relax
sim = Simulation(Params(L={L}, gamma=10.0, seed=0, shakes={last}))
sim.shake()
times, sweeps = [], []
del aval[:]
for _ in range({shakes}):
    t = time.perf_counter()
    rec = sim.shake()
    times.append(time.perf_counter() - t)
    sweeps.append(rec.sweeps)
import tiheap
print(json.dumps({{"file": tiheap.__file__, "times": times, "aval": aval, "V": rec.V,
                  "steps": rec.flight_steps, "sweeps": sweeps}}))
"""


def time_tree(tree: Path, L: int, shakes: int, threads: int) -> dict:
    code = CHILD.format(threads=threads, L=L, shakes=shakes, last=shakes + 1)
    env = dict(os.environ, PYTHONPATH=str(tree), TI_SKIP_VERSION_CHECK="ON")
    r = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True,
                       text=True, check=True)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if not out["file"].startswith(str(tree)):
        raise RuntimeError(f"imported {out['file']}, not the tree {tree}")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old")
    ap.add_argument("new", nargs="?", default=None,
                    help="a revision, or nothing for this working tree")
    ap.add_argument("--L", type=int, default=4096)
    ap.add_argument("--shakes", type=int, default=2, help="timed shakes per round")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    repo = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for name, rev in (("A", args.old), ("B", args.new)):
            if rev is None:
                trees[name] = repo
                continue
            path = Path(tmp) / name
            subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(path),
                            rev], check=True, capture_output=True)
            trees[name] = path
        try:
            print(f"A = {args.old}, B = {args.new or 'working tree'}; L = {args.L}, gamma = 10, "
                  f"seed 0, {args.threads} threads; seconds per shake of shakes 2..")
            for rnd in range(args.rounds):
                res = {n: time_tree(t, args.L, args.shakes, args.threads)
                       for n, t in trees.items()}
                a, b = (sum(res[n]["times"]) / len(res[n]["times"]) for n in ("A", "B"))
                av, bv = (sum(res[n]["aval"]) / len(res[n]["aval"]) for n in ("A", "B"))
                sa, sb = (sum(res[n]["sweeps"]) / len(res[n]["sweeps"]) for n in ("A", "B"))
                print(f"round {rnd + 1}: A {a:.2f} s/shake ({res['A']['steps']} steps), "
                      f"B {b:.2f} s/shake ({res['B']['steps']} steps): B is {a / b:.2f}x A; "
                      f"avalanche A {av:.3f} s/shake ({sa:.0f} sweeps, "
                      f"{av / sa / args.L**2 * 1e9:.2f} ns/site-sweep), B {bv:.3f} s/shake "
                      f"({sb:.0f} sweeps, {bv / sb / args.L**2 * 1e9:.2f} ns/site-sweep): "
                      f"B is {av / bv:.2f}x A; final V A {res['A']['V']:.6g}, "
                      f"B {res['B']['V']:.6g}", flush=True)
        finally:
            for path in trees.values():
                if path != repo:
                    subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force",
                                    str(path)], capture_output=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
