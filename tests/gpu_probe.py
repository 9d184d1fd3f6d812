"""Kernel by kernel on one arch, each kernel fed the same input state.

    python tests/gpu_probe.py ARCH OUT.npz [IN.npz]

Without IN.npz (the CPU run) every kernel runs on what the one before it made,
for R seeds of one shake; the inputs and outputs of each are saved. With
IN.npz (the other arch), each kernel is fed IN's input for it, so a
difference in OUT is that kernel's own, not one it inherited. Both runs use
the one-thread-per-site (GPU) schedule, which the CPU backend runs too.
"""

import sys

import numpy as np

from tiheap import backend

R, L, GAMMA, STEPS = 16, 32, 10.0, (0, 10, 40)
PHYS = ("nq", "u", "h", "flying", "inc0", "inc1", "nbounce")


def main(arch: str, out: str, given: str | None) -> None:
    backend.init(arch)
    from tiheap import simulation
    from tiheap import state as S
    from tiheap.kernels import avalanche, flight, observe
    from tiheap.kernels.args import KernelArgs
    from tiheap.params import Params

    fed = np.load(given) if given else None
    p = Params(L=L, gamma=GAMMA)
    a = KernelArgs.of(p)
    st = S.State(L, R, site_parallel=True)
    st.set_replicas(list(range(R)), [GAMMA] * R, [p.nbar] * R, [p.delta] * R)
    st.set_options(a.hop_nearest, a.launch_hops)
    d: dict[str, np.ndarray] = {}

    def save(tag: str) -> None:
        for f in PHYS:
            d[f"{tag}.{f}"] = getattr(st, f).to_numpy()

    def feed(tag: str) -> None:
        if fed is not None:
            for f in PHYS:
                getattr(st, f).from_numpy(fed[f"{tag}.{f}"])

    observe.init_layer(st)
    save("init")
    feed("init")
    observe.row_sums(st)
    d["rows.mass"], d["rows.n2"] = st.row_mass.to_numpy(), st.row_n2.to_numpy()
    flight.launch(st, 1, *a.launch)
    save("launch")
    step = 0
    while st.flying_total[None] > 0:
        if step in STEPS:
            save(f"before{step}")
            feed(f"before{step}")
        flight.steps_sites(st, 1, step, *a.step)
        if step in STEPS:
            save(f"after{step}")
        step += 2
    flight.land_hops(st)
    save("flown")
    feed("flown")
    avalanche.reset(st)
    avalanche.sweep_pair_sites(st, *a.avalanche)
    save("swept")
    # The whole relaxation from the flown state again, on both archs: a sweep's
    # step depends on the sweep before, so relaxing on from "swept" would not
    # be the same computation as relaxing from "flown".
    for f in PHYS:
        getattr(st, f).from_numpy((fed if fed is not None else d)[f"flown.{f}"])
    simulation.relax(st, p)
    save("relaxed")
    np.savez(out, **d)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3] if len(sys.argv) > 3 else None)
