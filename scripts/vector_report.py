"""Which kernel loops LLVM vectorised: compile the CPU kernels with Taichi's
optimized-IR dump on and count vector code per kernel.

    python scripts/vector_report.py [--L 64] [--keep DIR]

Taichi writes one `taichi_kernel_cpu_llvm_ir_optimized_NNNN.ll` per compiled
kernel into the working directory (`print_kernel_llvm_ir_optimized=True`; it
must be set in the same `ti.init` that compiles them, so this script starts
Taichi itself). For each kernel this prints the number of vectorised loop
bodies (`vector.body`), of instructions on <8 x float> / <8 x i32> vectors, and
of scalar versus vector square roots (the avalanche's face flux takes one per
face: scalar ones mean that loop was not vectorised, apart from remainders).
"""

from __future__ import annotations

import argparse
import os
import re
import tempfile
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--L", type=int, default=64)
    ap.add_argument("--keep", type=Path, default=None, help="keep the .ll files here")
    args = ap.parse_args()
    out = args.keep or Path(tempfile.mkdtemp())
    out.mkdir(parents=True, exist_ok=True)
    os.chdir(out)
    import numpy as np
    import taichi as ti

    ti.init(arch=ti.cpu, cpu_max_num_threads=1, fast_math=False, offline_cache=False,
            print_kernel_llvm_ir_optimized=True, log_level=ti.WARN)
    from tiheap.kernels import avalanche, flight, observe
    from tiheap.kernels.args import KernelArgs
    from tiheap.params import Params
    from tiheap.state import State

    p = Params(L=args.L, gamma=10.0)
    s = State(args.L, 1)
    s.set_replicas([0], [10.0], [1.0], [0.1])
    observe.init_layer(s)
    # The kernels' own argument lists (KernelArgs: the order the simulation passes).
    ka = KernelArgs.of(p)
    flight.launch(s, 1, *ka.launch)
    flight.steps_replicas(s, 1, 0, *ka.step)
    flight.steps_rows(s, 1, 2, *ka.step)
    flight.land_hops(s)
    s.set_nq(np.random.default_rng(0).integers(0, 6 << 16, (args.L, args.L)))
    aval = ka.avalanche
    avalanche.reset(s)
    avalanche.sweeps_replicas(s, 1, *aval)
    avalanche.reset(s)
    avalanche.sweeps_rows(s, 1, 0, *aval)
    ti.sync()
    print(f"optimized LLVM IR in {out} (L = {args.L})")
    print(f"{'kernel':<24} {'vector loops':>12} {'<8 x float>':>12} {'<8 x i32>':>10} "
          f"{'sqrt scalar':>12} {'sqrt vector':>12}")
    for f in sorted(out.glob("taichi_kernel_cpu_llvm_ir_optimized_*.ll")):
        text = f.read_text()
        m = re.search(r"define void @([a-z_]+?)_c\d+_", text)
        name = m.group(1) if m else f.name
        if name.startswith(("ext_arr", "snode", "tensor_to", "fill")):
            continue  # Taichi's own accessors
        loops = len(re.findall(r"^vector\.body", text, re.M))
        print(f"{name:<24} {loops:>12} "
              f"{text.count('<8 x float>'):>12} {text.count('<8 x i32>'):>10} "
              f"{text.count('@llvm.sqrt.f32('):>12} {text.count('@llvm.sqrt.v8f32('):>12}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
