"""Where the default run's time goes: `python -m tiheap --arch cpu` from the
shell, cold (an empty Taichi offline cache) and warm (the cache filled by the
run before), and a breakdown of one warm run by phase.

    python scripts/startup_bench.py                 # the default run: L = 128, 50 shakes
    python scripts/startup_bench.py --warm 3 --cold 1
    python scripts/startup_bench.py --L 16 --shakes 2 --user-cache --warm 0   # smoke test

Cold and warm runs are `python -m tiheap --arch cpu --quiet` in a fresh
process each, timed from the shell's side (interpreter start to exit), with
the offline cache in a directory of this script's own (TI_OFFLINE_CACHE_FILE_PATH),
so the user's cache is neither used nor touched. The breakdown runs the same
command once more, in a process of its own, through `tiheap.cli.main` with
timers wrapped around: the imports, `ti.init`, making the Simulation (fields
and the initial layer), every kernel's first call (the AST-to-IR step that
Taichi redoes in every process, and the first launch: compilation or
loading from the offline cache, plus the kernel's first run) and its later
calls, the observers, shake 1 and the other shakes, and each writer
(series, snapshots, frames and movie, final state, V.png). Numbers are wall
seconds; the machine's load (os.getloadavg) is printed beside them, since
other work on the machine slows every one of them.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _env(cache: Path | None) -> dict[str, str]:
    env = dict(os.environ)
    if cache is not None:  # None: Taichi's own (the user's) cache
        env["TI_OFFLINE_CACHE_FILE_PATH"] = str(cache)
    env.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    return env


def time_run(args: list[str], cache: Path | None, out: Path) -> float:
    """Seconds of one `python -m tiheap --arch cpu --quiet ARGS` in a fresh process."""
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "tiheap", "--arch", "cpu", "--quiet", "--out", str(out), *args]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, env=_env(cache), capture_output=True, text=True, cwd=REPO)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"startup_bench: {' '.join(cmd)} failed ({r.returncode}):\n"
                         f"{r.stderr[-2000:]}")
    return wall


# ---- the breakdown (runs in a child process: `--child`) -----------------------

def _child(args: list[str], out: Path) -> dict:
    t_start = time.perf_counter()
    phases: dict[str, float] = {}
    kernels: dict[str, dict[str, float]] = {}

    def add(name: str, dt: float) -> None:
        phases[name] = phases.get(name, 0.0) + dt

    def timed(owner, attr: str, name: str) -> None:
        fn = getattr(owner, attr)

        def wrapper(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                add(name, time.perf_counter() - t)
        setattr(owner, attr, wrapper)

    t = time.perf_counter()
    import taichi  # noqa: F401 - timed on its own
    add("import taichi", time.perf_counter() - t)
    t = time.perf_counter()
    import tiheap.cli as cli
    add("import tiheap.cli (numpy, tiheap)", time.perf_counter() - t)
    t = time.perf_counter()
    import taichi.lang.kernel_impl as ki

    import tiheap.job as job
    import tiheap.output.writers as writers
    import tiheap.simulation as simulation
    from tiheap import backend
    add("import writers (imageio, PIL)", time.perf_counter() - t)

    call, materialize = ki.Kernel.__call__, ki.Kernel.materialize

    def k_materialize(self, *a, **k):
        t = time.perf_counter()
        try:
            return materialize(self, *a, **k)
        finally:
            kernels.setdefault(self.func.__qualname__, {}).setdefault("ast_to_ir", 0.0)
            kernels[self.func.__qualname__]["ast_to_ir"] += time.perf_counter() - t

    def k_call(self, *a, **k):
        t = time.perf_counter()
        try:
            return call(self, *a, **k)
        finally:
            s = kernels.setdefault(self.func.__qualname__, {})
            dt = time.perf_counter() - t
            if "first" not in s:
                s["first"] = dt
                s["calls"] = 0
                s["later"] = 0.0
            else:
                s["later"] += dt
            s["calls"] += 1

    ki.Kernel.__call__, ki.Kernel.materialize = k_call, k_materialize
    timed(backend, "init", "ti.init (backend.init)")
    timed(simulation.ShakeLoop, "__init__", "make the Simulation (fields, initial layer)")
    timed(simulation, "observe_replicas", "observe (guards, records, observers)")
    timed(simulation.CoarseningObserver, "__call__", "  of which the coarsening observer")
    timed(simulation, "advance", "shakes: launch, flight, avalanche")
    for cls, name in ((writers.SeriesWriter, "series.csv"),
                      (writers.FrameWriter, "snapshots"),
                      (writers.FinalStateWriter, "final.npz")):
        timed(cls, "__call__", f"write {name}")
    timed(writers, "render_run", "frames (PNG) and movie")
    timed(job, "write_run_plot", "V.png (matplotlib)")
    shake1: list[float] = []
    advance = simulation.advance

    def first_advance(*a, **k):
        t = time.perf_counter()
        try:
            return advance(*a, **k)
        finally:
            if not shake1:
                shake1.append(time.perf_counter() - t)
    simulation.advance = first_advance
    t = time.perf_counter()
    rc = cli.main(["--arch", "cpu", "--quiet", "--out", str(out), *args])
    add("cli.main in all", time.perf_counter() - t)
    return {"rc": rc, "total_in_process": time.perf_counter() - t_start, "phases": phases,
            "kernels": kernels, "shake1": shake1[0] if shake1 else 0.0}


def breakdown(args: list[str], cache: Path | None, out: Path) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, __file__, "--child", str(out), *args], env=_env(cache),
                       capture_output=True, text=True, cwd=REPO)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"startup_bench: the breakdown run failed:\n{r.stderr[-2000:]}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res["wall"] = wall
    return res


def report(res: dict) -> list[str]:
    ph, ks = res["phases"], res["kernels"]
    main = ph.get("cli.main in all", 0.0)
    imports = sum(v for k, v in ph.items() if k.startswith("import"))
    lines = [f"breakdown of one warm run: {res['wall']:.2f} s from the shell, "
             f"{res['total_in_process']:.2f} s in the process"]
    lines.append(f"  {'interpreter start and exit (the rest)':48s} "
                 f"{res['wall'] - res['total_in_process']:7.2f} s")
    for k, v in ph.items():
        if k != "cli.main in all":
            lines.append(f"  {k:48s} {v:7.2f} s")
    first = sum(s.get("first", 0.0) for s in ks.values())
    ast = sum(s.get("ast_to_ir", 0.0) for s in ks.values())
    lines.append(f"  {'kernels: first calls (compile or cache load)':48s} {first:7.2f} s "
                 f"(of which AST to IR {ast:.2f} s), in shake 1: {res['shake1']:.2f} s")
    accounted = sum(v for k, v in ph.items()
                    if k.startswith(("ti.init", "make", "observe", "shakes", "write", "frames",
                                     "V.png")))
    lines.append(f"  {'cli.main, other (argument parsing, run dir, ...)':48s} "
                 f"{max(0.0, main - accounted):7.2f} s")
    lines.append(f"  imports {imports:.2f} s; cli.main {main:.2f} s")
    lines.append("  kernels (calls, first call, AST to IR, later calls in all):")
    for name, s in sorted(ks.items(), key=lambda kv: -kv[1].get("first", 0.0)):
        lines.append(f"    {name:32s} {int(s.get('calls', 0)):5d} {s.get('first', 0.0):7.3f} s "
                     f"{s.get('ast_to_ir', 0.0):7.3f} s {s.get('later', 0.0):7.3f} s")
    return lines


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        print(json.dumps(_child(argv[2:], Path(argv[1]))))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--L", type=int, default=None, help="lattice size (default: the run's)")
    ap.add_argument("--shakes", type=int, default=None, help="shakes (default: the run's)")
    ap.add_argument("--cold", type=int, default=1, help="cold runs (each with an empty cache)")
    ap.add_argument("--warm", type=int, default=2, help="warm runs after them")
    ap.add_argument("--no-breakdown", dest="breakdown", action="store_false")
    ap.add_argument("--user-cache", action="store_true",
                    help="warm runs and the breakdown use Taichi's own offline cache "
                    "(~/.cache/taichi), not one of their own; no cold runs")
    a = ap.parse_args(argv)
    args = [*(["--L", str(a.L)] if a.L else []), *(["--shakes", str(a.shakes)] if a.shakes else [])]
    with tempfile.TemporaryDirectory(prefix="tiheap-startup-") as tmp:
        tmp = Path(tmp)
        cache, out = tmp / "ticache", tmp / "run"
        if a.user_cache:
            a.cold = 0
        print(f"startup_bench: python -m tiheap --arch cpu {' '.join(args)}".rstrip()
              + f" (load {os.getloadavg()[0]:.2f})")
        cold = []
        for _ in range(a.cold):
            shutil.rmtree(cache, ignore_errors=True)
            cold.append(time_run(args, cache, out))
        if a.user_cache:
            cache = None
        elif not cold and (a.warm or a.breakdown):
            time_run(args, cache, out)  # fill the cache first
        warm = [time_run(args, cache, out) for _ in range(a.warm)]
        if cold:
            print(f"cold: {' '.join(f'{c:.2f}' for c in cold)} s")
        if warm:
            print(f"warm: {' '.join(f'{w:.2f}' for w in warm)} s "
                  f"(median {statistics.median(warm):.2f} s)")
        if a.breakdown:
            print("\n".join(report(breakdown(args, cache, out))))
        print(f"load after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
