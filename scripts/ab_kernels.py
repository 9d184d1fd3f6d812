"""Same-process A/B of two versions of a kernel module (flight or avalanche).

    git show REV:tiheap/kernels/flight.py > /tmp/flight_old.py
    python scripts/ab_kernels.py flight /tmp/flight_old.py tiheap/kernels/flight.py [--R 50 --L 128]

Both versions are loaded side by side, run alternately on the same state
(R replicas at side L, defaults with gamma = 10), timed, and their results
compared bit for bit. On a noisy machine only such interleaved ratios are
trustworthy; the ratio of every repeat is printed. Both must fit the
current State (tiheap/state.py); across revisions that changed the fields use
scripts/ab_revisions.py.

* flight: launch, then `--launches` launches of 8 RK4 steps (default 30).
* avalanche: relaxation to the cutoff of the density after one flight.

`--schedule` picks the CPU schedule (kernels/flight.py; default: what the
simulation would choose for R and L).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time

import numpy as np


def load(path: str, name: str):
    """Import a kernel module file as tiheap.kernels.<name> (relative imports work)."""
    spec = importlib.util.spec_from_file_location(f"tiheap.kernels.{name}", path)
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = "tiheap.kernels"
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("kind", choices=["flight", "avalanche"])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--R", type=int, default=50)
    ap.add_argument("--L", type=int, default=128)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--launches", type=int, default=30, help="flight: launches of 8 steps")
    ap.add_argument("--schedule", choices=["replicas", "rows"], default=None)
    args = ap.parse_args()

    from tiheap import backend

    backend.init("cpu", args.threads)
    from tiheap.batch import Batch
    from tiheap.kernels import flight, observe
    from tiheap.kernels.args import KernelArgs
    from tiheap.params import Params
    from tiheap.simulation import kernel_schedule

    A, B = load(args.a, "ab_a"), load(args.b, "ab_b")
    p = Params(L=args.L, gamma=10.0, seed=0, shakes=1)
    batch = Batch([p.replace(seed=s) for s in range(args.R)])
    s = batch.state
    s.schedule = args.schedule or kernel_schedule(s)
    if args.kind == "avalanche":
        flight.launch(s, 1, p.xi, p.n0sq, p.n1sq)
        step = 0
        while s.flying_total[None] > 0:
            flight.steps_replicas(s, 4, step, *KernelArgs.of(p).step)
            step += 8
        flight.land_hops(s)
    nq0 = s.nq.to_numpy()
    aval = KernelArgs.of(p).avalanche

    def run(mod):
        s.nq.from_numpy(nq0)
        observe.init_rest(s)
        t = time.perf_counter()
        if args.kind == "flight":
            mod.launch(s, 1, p.xi, p.n0sq, p.n1sq)
            steps = mod.steps_rows if s.schedule == "rows" else mod.steps_replicas
            for n in range(args.launches):
                steps(s, 4, 8 * n, *KernelArgs.of(p).step)
            s.flying_total[None]  # wait for the device
        else:
            mod.reset(s)
            done = 0
            while s.unrelaxed[None] > 0:
                if s.schedule == "rows":
                    mod.sweeps_rows(s, 4, done, *aval)
                else:
                    mod.sweeps_replicas(s, 4, *aval)
                done += 8
            mod.finish(s)
        return time.perf_counter() - t, s.nq.to_numpy(), s.h.to_numpy().view(np.uint32)

    run(A)
    run(B)  # compile both
    ta, tb, same = [], [], True
    for _ in range(args.repeats):
        t, nqa, ha = run(A)
        ta.append(t)
        t, nqb, hb = run(B)
        tb.append(t)
        same &= bool(np.array_equal(nqa, nqb) and np.array_equal(ha, hb))
    print(f"{args.kind}, R = {args.R}, L = {args.L}: A {min(ta):.3f} s, B {min(tb):.3f} s, "
          f"B is {min(ta) / min(tb):.2f}x A (per repeat: "
          f"{', '.join(f'{a / b:.2f}' for a, b in zip(ta, tb, strict=True))}); "
          f"identical results: {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
