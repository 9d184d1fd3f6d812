"""Benchmarks: `python -m tiheap bench`. Numbers, never timed unit tests.

Workload (fixed, documented): the default parameters with gamma = 10, seed 0,
the first K shakes from the same initial layer, on lattices of side L. Each
repeat starts again from that layer, so every repeat does the same work;
medians over repeats are reported. Kernel compilation is done once before
timing (it is reported separately).

Effective bandwidth counts the bytes of the lattice fields each step or
sweep must stream once per site (the row pipelines keep their ring rows in
cache; kernels/flight.py):

* flight, per site and RK4 step, CPU schedules: read u, h, flying of one
  buffer and write them to the other (18 B); the fold reads the scatter buffer
  and the density and writes both (16 B): 34 B. The GPU schedule ("sites")
  streams its stage fields too (RK4's nested form, no accumulators): stage 1
  reads u, flying and writes the stage flag and a stage velocity (10 B);
  stages 2 and 3 read a stage velocity, u and the flag and write the next
  velocity (13 B each); stage 4 reads the last velocity, u, h, the flag, the
  scatter buffer and the density and writes u, h, flying, the density and the
  scatter buffer (38 B): 74 B.
* avalanche, per site and sweep: read one density buffer, write the other:
  8 B; on the GPU a count pass reads it once more: 12 B.

With `--baselines`, the same model written without tiheap (tiheap.baselines:
a vectorized NumPy script and a Numba script) is timed in the same run, per
shake over a window of shakes (a run to the window's end minus a run to its
start, from the same seed 1), at each `--baseline-L`, all at tiheap's default
dt: those ratios are the comparison of implementations and come first.
tiheap at dt = 0.01 against its default dt follows as a separate table, the
gain of its step-convergence study (docs/model.md), which is a property of
the numerics, not of the code. The mean ln V(k) of a few seeds of each is
then compared with tiheap's (statistical agreement, not bitwise: the
baselines use float64 and their own random numbers).

With several `--threads` (e.g. `--threads 1 2`) the whole bench runs once per
thread count, each in its own process, and a table of seconds per shake and
speed-ups over the first count follows (tiheap, and the Numba script where
`--baselines` is given).

The JSON is strict (output.jsonio): a number that could not be measured
(numba not installed, NumPy above its size limit) is null.

With `--replicas R`, R runs (seeds 0..R-1) of that workload at one L are
timed one after the other and then together in one `Batch`, and the final
densities are compared bit for bit.

The machine's bandwidth is measured in the same run as a NumPy copy of a
256 MiB array (read + write), a fair CPU roofline.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

FLIGHT_BYTES_PER_SITE_STEP = {"replicas": 34, "rows": 34, "sites": 74}
AVALANCHE_BYTES_PER_SITE_SWEEP = {"replicas": 8, "rows": 8, "sites": 12}
#: Shake windows (first, last) of the baseline comparison: the issue that asked
#: for it timed shakes 6-15 at L = 128 and 2-4 at L = 512.
BASELINE_WINDOWS = {128: (5, 15), 512: (1, 4), 1024: (1, 3)}


def numpy_copy_bandwidth(nbytes: int = 256 << 20, repeats: int = 5) -> float:
    """GB/s of a NumPy copy (bytes read + written), median of `repeats`."""
    src = np.ones(nbytes // 8)
    dst = np.empty_like(src)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        np.copyto(dst, src)
        times.append(time.perf_counter() - t)
    return 2 * src.nbytes / statistics.median(times) / 1e9


def pass_overhead_us(passes: int = 30, launches: int = 50) -> float:
    """Microseconds per parallel pass of a kernel doing almost nothing: 30
    trivial passes over 1024 sites per launch. On a CPU this fixed cost per
    pass (thread-pool dispatch) is what the "replicas" schedule avoids and the
    "rows" schedule pays once per step or sweep (kernels/flight.py)."""
    import taichi as ti

    f = ti.field(ti.f32, (1, 32, 32))

    @ti.kernel
    def trivial():  # no annotations: this module postpones them, Taichi needs real ones
        for _ in ti.static(range(passes)):
            for r, i, j in f:
                f[r, i, j] += 1.0

    trivial()
    ti.sync()
    t = time.perf_counter()
    for _ in range(launches):
        trivial()
    ti.sync()
    return (time.perf_counter() - t) / (launches * passes) * 1e6


def workload(L: int, shakes: int):
    from .params import Params

    return Params(L=L, gamma=10.0, seed=0, shakes=shakes)


def bench_L(L: int, shakes: int, repeats: int) -> dict:
    """Time `repeats` runs of the first `shakes` shakes at side L."""
    from .simulation import STEPS_PER_LAUNCH, Simulation, kernel_schedule

    p = workload(L, shakes)
    t = time.perf_counter()
    with Simulation(p.replace(shakes=1)) as sim:  # compile every kernel for this L
        sim.run()
    compile_s = time.perf_counter() - t
    runs = []
    for _ in range(repeats):
        with Simulation(p) as sim:
            sim.profile = True
            t = time.perf_counter()
            recs = sim.run()
            wall = time.perf_counter() - t
            ph = dict(sim.phase_seconds)
            bytes_per_site = sim.state.bytes_per_site()
            schedule = kernel_schedule(sim.state)
        # Steps executed: a launch's steps are rounded up to the launch (a
        # replica task stops after the pair in which its flight ended).
        per = 2 if schedule == "replicas" else STEPS_PER_LAUNCH[schedule]
        shake_recs = recs[1:]
        steps = sum(-(-r.flight_steps // per) * per for r in shake_recs)
        sweeps = sum(r.sweeps for r in shake_recs)
        # Every sweep pair also runs when converged: 2 per check round.
        runs.append(dict(wall=wall, steps=steps, sweeps=sweeps,
                         hops=sum(r.hops for r in shake_recs), **ph))
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    sites = L * L
    total = med["launch"] + med["flight"] + med["avalanche"] + med["observe"]
    flight_s = med["launch"] + med["flight"]
    return {
        "L": L,
        "shakes": shakes,
        "repeats": repeats,
        "compile_s": compile_s,
        "seconds_per_shake": med["wall"] / shakes,
        "shakes_per_s": shakes / med["wall"],
        "flight_site_steps_per_s": sites * med["steps"] / med["flight"],
        "avalanche_sweeps_per_s": med["sweeps"] / med["avalanche"] if med["avalanche"] else 0,
        "steps_per_shake": med["steps"] / shakes,
        "sweeps_per_shake": med["sweeps"] / shakes,
        "fraction": {
            "launch (first bounce + its hops)": med["launch"] / total,
            "flight (RK4, bounces, hops in flight)": med["flight"] / total,
            "avalanche": med["avalanche"] / total,
            "observables/output": med["observe"] / total,
        },
        "schedule": schedule,
        "flight_GBps": (sites * med["steps"] * FLIGHT_BYTES_PER_SITE_STEP[schedule]
                        / med["flight"] / 1e9),
        "avalanche_GBps": (sites * med["sweeps"] * AVALANCHE_BYTES_PER_SITE_SWEEP[schedule]
                           / med["avalanche"] / 1e9) if med["avalanche"] else 0,
        "flight_and_launch_s_per_shake": flight_s / shakes,
        "bytes_per_site": bytes_per_site,
    }


def reference_ratio(L: int, shakes: int, ref: object) -> dict:
    """Seconds per shake of a NumPy reference model `ref` (the tests' oracle,
    tests/reference.py, with its `init_layer` and `shake`) against tiheap on
    the same workload, in the same run, and whether both give the same bits.

    The reference is the caller's to give: it is part of the tests, which an
    installed tiheap does not have, so the bench never loads it itself
    (tests/test_bench_reference.py runs this comparison)."""
    from .simulation import Simulation

    p = workload(L, shakes)
    with Simulation(p.replace(shakes=1)) as sim:
        sim.run()  # compile
    with Simulation(p) as sim:
        t = time.perf_counter()
        recs = sim.run()
        t_ti = time.perf_counter() - t
        nq_ti = sim.quanta()
    t = time.perf_counter()
    nq = ref.init_layer(p)
    for k in range(1, shakes + 1):
        nq, _ = ref.shake(nq, p, k)
    t_ref = time.perf_counter() - t
    return {"L": L, "shakes": shakes, "tiheap_s_per_shake": t_ti / shakes,
            "reference_s_per_shake": t_ref / shakes, "speedup": t_ref / t_ti,
            "same_result": bool(np.array_equal(nq, nq_ti)), "final_V": recs[-1].V}


def batch_ratio(L: int, R: int, shakes: int) -> dict:
    """Throughput of R replicas (seeds 0..R-1) in one Batch against the same R
    runs done one after the other, in the same run; checks they agree bit for bit."""
    from .batch import Batch
    from .simulation import Simulation

    params = [workload(L, shakes).replace(seed=seed) for seed in range(R)]
    with Simulation(params[0].replace(shakes=1)) as sim:  # compile both paths
        sim.run()
    with Batch([p.replace(shakes=1) for p in params]) as batch:
        batch.run()
    t = time.perf_counter()
    alone = []
    for p in params:
        with Simulation(p) as sim:
            sim.run()
            alone.append(sim.quanta())
    t_seq = time.perf_counter() - t
    t = time.perf_counter()
    with Batch(params) as batch:
        batch.run()
        together = batch.state.nq.to_numpy()
    t_batch = time.perf_counter() - t
    return {"L": L, "R": R, "shakes": shakes, "sequential_s": t_seq, "batched_s": t_batch,
            "sequential_run_shakes_per_s": R * shakes / t_seq,
            "batched_run_shakes_per_s": R * shakes / t_batch, "speedup": t_seq / t_batch,
            "same_result": bool(np.array_equal(np.stack(alone), together))}


#: The baselines' comparison: seed 1, gamma = 10 (the windows and seed of issue #18).
BASELINE_SEED = 1
#: The smaller step of tiheap's step study (docs/model.md: dt = 0.04 was chosen
#: against 0.02 and 0.01). The bench times tiheap at it too, to show what the
#: study buys, apart from the comparison of implementations at equal dt.
STUDY_DT = 0.01
#: tiheap and the Numba script: the fastest of this many timings of each run (the
#: NumPy script, 10-40 times slower, is timed once).
TIMING_REPEATS = 2
#: The NumPy script is timed up to this L (about 16 s per shake at L = 1024).
NUMPY_MAX_L = 512


def _tiheap_run(L: int, gamma: float, shakes: int, seed: int = 0,
                threads: int | None = None, **params) -> np.ndarray:
    """tiheap with the baselines' run() signature: V(k), k = 0..shakes (threads
    are those Taichi started with). Like the baselines it computes V and the
    record's counters only: no heap census or S(q) (observe_every = 0), which a
    default run adds on the host every shake from L = 128 on."""
    from .params import Params
    from .simulation import Simulation

    with Simulation(Params(L=L, gamma=gamma, seed=seed, shakes=shakes, **params),
                    observe_every=0) as sim:
        return np.array([r.V for r in sim.run()])


def baseline_window(L: int) -> tuple[int, int]:
    return BASELINE_WINDOWS.get(L, (1, 4) if L > 128 else (5, 15))


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b is not None and b > 0 else None


def _fmt(x: float | None, spec: str, suffix: str = "") -> str:
    """x formatted with `spec` (e.g. ">8.3f") and `suffix`; "-" in the same width for None."""
    if x is not None:
        return f"{x:{spec}}{suffix}"
    width = "".join(c for c in spec.split(".")[0] if c.isdigit())
    return f"{'-':>{int(width) + len(suffix)}}" if width else "-"


def baseline_ratios(Ls: list[int], threads: int | None, out=sys.stdout) -> dict:
    """Seconds per shake of tiheap and of both baselines at the same dt (tiheap's
    default) over the same window of shakes (gamma = 10, seed `BASELINE_SEED`), in
    this run, and their ratios; then, separately, tiheap at `STUDY_DT` against its
    default dt: what the step study gained, which is no property of the code.
    A baseline that cannot run here (numba missing, or NumPy above `NUMPY_MAX_L`)
    has None for its numbers."""
    from .baselines import common, numpy_script

    try:
        from .baselines import numba_script
    except ImportError as e:
        numba_script = None
        print(f"Numba baseline skipped: {e}", file=out)
    from .params import Params

    dt = Params().dt
    seed = BASELINE_SEED
    rows = []
    print(f"vs baselines at the same dt = {dt:g} (RK4, the same model: gamma = 10, seed "
          f"{seed}; seconds per shake over the same shakes, a run to the last minus a run "
          f"to the first; the baselines in float64, Numba on {threads or 'all'} "
          f"thread(s), NumPy on one core):", file=out)
    print(f"{'L':>6} {'shakes':>7} {'tiheap':>8} {'Numba':>8} {'NumPy':>8} "
          f"{'tiheap vs Numba':>15} {'tiheap vs NumPy':>15}", file=out)
    for L in Ls:
        first, last = baseline_window(L)
        row = {"L": L, "first": first, "last": last, "dt": dt, "seed": seed,
               "threads": threads}
        _tiheap_run(L, 10.0, 1)  # compile at this L (the kernels are specialised per shape)
        row["tiheap_s"] = common.seconds_per_shake(_tiheap_run, L, 10.0, first, last, seed,
                                                   repeats=TIMING_REPEATS)
        row["numba_s"] = (numba_script.seconds_per_shake(L, 10.0, first, last, seed,
                                                         threads=threads,
                                                         repeats=TIMING_REPEATS, dt=dt)
                          if numba_script else None)
        row["numpy_s"] = (numpy_script.seconds_per_shake(L, 10.0, first, last, seed, dt=dt)
                          if L <= NUMPY_MAX_L else None)
        row["vs_numba"] = _ratio(row["numba_s"], row["tiheap_s"])
        row["vs_numpy"] = _ratio(row["numpy_s"], row["tiheap_s"])
        rows.append(row)
        print(f"{L:>6} {first + 1:>3}-{last:<3} {row['tiheap_s']:>8.3f} "
              f"{_fmt(row['numba_s'], '>8.3f')} {_fmt(row['numpy_s'], '>8.2f')} "
              f"{_fmt(row['vs_numba'], '>14.2f', 'x')} {_fmt(row['vs_numpy'], '>14.1f', 'x')}",
              file=out, flush=True)
    print(f"what tiheap's step study gained (not a comparison of implementations: the same "
          f"code at dt = {STUDY_DT:g}, a step its convergence study showed gives the same "
          f"ensembles, against its default dt = {dt:g}):", file=out)
    print(f"{'L':>6} {'shakes':>7} {'dt=' + format(dt, 'g'):>8} {'dt=' + format(STUDY_DT, 'g'):>8} "
          f"{'gain':>8}", file=out)
    for row in rows:
        L, first, last = row["L"], row["first"], row["last"]
        row["tiheap_study_dt_s"] = common.seconds_per_shake(_tiheap_run, L, 10.0, first, last,
                                                            seed, repeats=TIMING_REPEATS,
                                                            dt=STUDY_DT)
        row["study_dt"] = STUDY_DT
        row["step_study_gain"] = _ratio(row["tiheap_study_dt_s"], row["tiheap_s"])
        print(f"{L:>6} {first + 1:>3}-{last:<3} {row['tiheap_s']:>8.3f} "
              f"{row['tiheap_study_dt_s']:>8.3f} {_fmt(row['step_study_gain'], '>7.2f', 'x')}",
              file=out, flush=True)
    return {"dt": dt, "seed": seed, "rows": rows}


def baseline_agreement(threads: int | None, out=sys.stdout, L: int = 32, shakes: int = 20,
                       seeds: int = 8) -> dict:
    """Mean ln V(k) +- standard error of tiheap and the baselines (independent seeds'
    ensembles of each, all at tiheap's dt), with z-scores against tiheap."""
    from .baselines import agreement, format_agreement

    impls = ["tiheap", "numpy"]
    try:
        from .baselines import numba_script  # noqa: F401
        impls.append("numba")
    except ImportError:
        pass
    res = agreement(L=L, gamma=10.0, shakes=shakes, seeds=range(seeds), impls=impls,
                    threads=threads)
    print(f"agreement with the baselines (L = {L}, gamma = 10, {seeds} seeds, mean ln V(k) "
          f"+- standard error, z against tiheap):", file=out)
    print(format_agreement(res), file=out)
    return {impl: {str(k): v for k, v in d.items()} for impl, d in res.items()}


def thread_scaling(threads: list[int], Ls: list[int], shakes: int, repeats: int, arch: str,
                   reference_L: int | None, json_path: Path | None, out=sys.stdout,
                   replicas: int = 0, replica_L: int = 128, baselines: list[int] | None = None,
                   agreement_seeds: int = 8) -> dict:
    """`bench --threads 1 2 ...`: the whole bench once per thread count, each in its
    own process (Taichi's thread count is fixed when it starts), then the scaling
    of tiheap (and of the Numba script) over the thread counts."""
    import subprocess
    import tempfile

    from .output import jsonio

    per: dict[int, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for t in threads:
            js = Path(tmp) / f"bench-{t}.json"
            cmd = [sys.executable, "-m", "tiheap", "bench", "--L", *map(str, Ls),
                   "--shakes", str(shakes), "--repeats", str(repeats), "--arch", arch,
                   "--threads", str(t),
                   "--replicas", str(replicas), "--replica-L", str(replica_L),
                   "--agreement-seeds", "0", "--json", str(js)]
            if baselines:
                cmd += ["--baselines", *map(str, baselines)]
            print(f"--- {t} thread{'s' if t != 1 else ''} (its own process) ---", file=out,
                  flush=True)
            lines = []
            with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True) as proc:
                for line in proc.stdout:  # as it comes: a bench takes minutes
                    lines.append(line)
                    print(line, end="", file=out, flush=True)
            if proc.returncode != 0:
                raise RuntimeError(f"bench with --threads {t} failed:\n{''.join(lines[-20:])}")
            per[t] = jsonio.loads(js.read_text())  # strict, as it was written
    base = threads[0]
    rows = []

    def add(what: str, L: int, key: str, values: dict[int, float | None]) -> None:
        rows.append({"what": what, "L": L, "key": key,
                     "seconds": {str(t): v for t, v in values.items()},
                     "speedup": {str(t): _ratio(values[base], v) for t, v in values.items()}})

    for i, L in enumerate(Ls):
        add(f"tiheap, shakes 1-{shakes}", L, "bench",
            {t: per[t]["L"][i]["seconds_per_shake"] for t in threads})
    for i, L in enumerate(baselines or []):
        r = {t: per[t]["baselines"]["rows"][i] for t in threads}
        window = f"shakes {r[base]['first'] + 1}-{r[base]['last']}"
        add(f"tiheap, {window}", L, "tiheap_s", {t: r[t]["tiheap_s"] for t in threads})
        add(f"Numba script, {window}", L, "numba_s", {t: r[t]["numba_s"] for t in threads})
    print(f"thread scaling (seconds per shake; in brackets the speed-up over {base} "
          f"thread{'s' if base != 1 else ''}):", file=out)
    print(f"{'L':>6}  {'':<26}" + "".join(f"{str(t) + ' thr':>18}" for t in threads), file=out)
    for row in rows:
        cells = []
        for t in threads:
            sec, sp = row["seconds"][str(t)], row["speedup"][str(t)]
            cells.append(f"{_fmt(sec, '.3f')} ({_fmt(sp, '.2f', 'x')})" if t != base
                         else _fmt(sec, '.3f'))
        print(f"{row['L']:>6}  {row['what']:<26}" + "".join(f"{c:>18}" for c in cells),
              file=out)
    result = {"threads": {str(t): per[t] for t in threads}, "scaling": rows}
    if baselines and agreement_seeds:
        from . import backend

        backend.init(arch, base)
        result["agreement"] = baseline_agreement(base, out, seeds=agreement_seeds)
    if json_path:
        from .output.jsonio import write_json

        write_json(result, json_path)
    return result


def run_bench(Ls: list[int], shakes: int, repeats: int, arch: str,
              threads: int | list[int] | None, reference_L: int | None, json_path: Path | None,
              out=sys.stdout, replicas: int = 0, replica_L: int = 128,
              baselines: list[int] | None = None, agreement_seeds: int = 8) -> dict:
    """The bench (module docstring). Several thread counts: `thread_scaling`.

    `reference_L` is deprecated and does nothing (a DeprecationWarning where it
    is set): the bit-for-bit check against the NumPy reference is
    tests/test_bench_reference.py's, since the reference ships only with a checkout.
    """
    from . import backend

    if reference_L:
        import warnings

        warnings.warn("run_bench's reference_L is deprecated and does nothing: the "
                      "reference check is tests/test_bench_reference.py", DeprecationWarning,
                      stacklevel=2)

    if isinstance(threads, list | tuple):
        if len(threads) > 1:
            return thread_scaling(list(threads), Ls, shakes, repeats, arch, reference_L,
                                  json_path, out, replicas, replica_L, baselines,
                                  agreement_seeds)
        threads = threads[0] if threads else None
    a = backend.init(arch, threads)
    bw = numpy_copy_bandwidth()
    overhead = pass_overhead_us()
    result = {"machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                          "python": platform.python_version(), "arch": a.describe(),
                          "numpy_copy_GBps": bw, "pass_overhead_us": overhead},
              "workload": "defaults with gamma = 10, seed 0, first K shakes", "L": []}
    print(f"tiheap bench on {a.describe()}; NumPy copy bandwidth {bw:.1f} GB/s; "
          f"{overhead:.0f} us per parallel pass (fixed cost)", file=out)
    print(f"workload: defaults, gamma = 10, seed 0, first {shakes} shakes; median of "
          f"{repeats}", file=out)
    hdr = (f"{'L':>6} {'shakes/s':>9} {'s/shake':>8} {'Msite-steps/s':>13} {'sweeps/s':>9} "
           f"{'flight GB/s':>11} {'(% of copy)':>11} {'aval GB/s':>9}  time: launch/flight/"
           f"avalanche/output")
    print(hdr, file=out)
    for L in Ls:
        r = bench_L(L, shakes, repeats)
        result["L"].append(r)
        f = list(r["fraction"].values())
        print(f"{L:>6} {r['shakes_per_s']:>9.3f} {r['seconds_per_shake']:>8.3f} "
              f"{r['flight_site_steps_per_s'] / 1e6:>13.1f} {r['avalanche_sweeps_per_s']:>9.1f} "
              f"{r['flight_GBps']:>11.2f} {100 * r['flight_GBps'] / bw:>10.0f}% "
              f"{r['avalanche_GBps']:>9.2f}  "
              + "/".join(f"{100 * x:.0f}%" for x in f), file=out, flush=True)
    if replicas:
        br = batch_ratio(replica_L, replicas, shakes)
        result["batch"] = br
        print(f"batched replicas at L = {replica_L}, R = {replicas} (seeds 0..{replicas - 1}, "
              f"{shakes} shakes each): {br['sequential_run_shakes_per_s']:.2f} run-shakes/s "
              f"one run after another, {br['batched_run_shakes_per_s']:.2f} in one batch: "
              f"{br['speedup']:.1f}x; identical result: {br['same_result']}", file=out)
    if baselines:
        result["baselines"] = baseline_ratios(baselines, a.threads, out)
        if agreement_seeds:
            result["agreement"] = baseline_agreement(a.threads, out, seeds=agreement_seeds)
    if json_path:
        from .output.jsonio import write_json

        write_json(result, json_path)  # strict: an undefined number is null, never NaN
    return result
