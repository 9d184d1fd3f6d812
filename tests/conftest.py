"""Shared test setup: Taichi once per session on the CPU, small Params, the
CLI in a subprocess (`tiheap_cli`, `cli_run`), a synthetic sweep store
(`synthetic_store`) and the comparison of a State's fields with the
reference's (`state_fields`, `reference_fields`, `assert_same_fields`).

Taichi can be initialised only once per process; whatever needs another
thread count runs tests/sim_worker.py in a subprocess (see `run_worker`).
"""

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import taichi as ti
from gpu_support import vulkan  # noqa: F401  (the gpu set's fixture)

import tiheap.backend
from tiheap.kernels import hop, lattice
from tiheap.params import Params

#: Thread count of the test process itself.
THREADS = 2

tiheap.backend.init("cpu", THREADS)

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


def tiheap_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """`python -m tiheap ARGS` in a fresh process on this checkout; output captured."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "tiheap", *args], capture_output=True,
                          text=True, env=env, timeout=timeout)


def cli_run(tmp_path_factory, name: str, *args: str) -> Path:
    """A run of `python -m tiheap ARGS --out <fresh dir>/run` that must succeed;
    its directory (for module-scoped fixtures of a finished run)."""
    out = tmp_path_factory.mktemp(name) / "run"
    r = tiheap_cli(*args, "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def synthetic_store(path: Path, spec: dict, run_data: Callable, skip=()) -> Path:
    """A sweep store written with tiheap.sweep.store directly (no simulation):
    every run of `spec` (a sweep spec as a dict) gets `run_data(run)`, a
    `store.RunData`, except the (gamma, seed) pairs in `skip` (left missing)."""
    from tiheap.sweep import store as st
    from tiheap.sweep.spec import parse_spec

    parsed = parse_spec(spec)
    runs = parsed.runs()
    st.init_store(path, parsed.to_dict(), parsed.axes, parsed.base_params,
                  {r.run_id: r.coords for r in runs})
    for r in runs:
        if (r.coords.get("gamma"), r.coords.get("seed")) not in skip:
            assert st.write_run(path, r.run_id, run_data(r)) == "written"
    return path


def state_fields(s) -> dict:
    """Replica 0 of a State as the reference's layer holds it: density quanta
    (hops of the last step still in the scatter buffers added in), the bits of
    h and u, the flying mask and the bounce counts."""
    nq = s.nq.to_numpy()[0] + s.inc0.to_numpy()[0] + s.inc1.to_numpy()[0]
    return {"nq": nq, "h": s.h.to_numpy()[0].view(np.uint32),
            "u": s.u.to_numpy()[0].view(np.uint32), "flying": s.flying.to_numpy()[0] != 0,
            "nbounce": s.nbounce.to_numpy()[0]}


def reference_fields(layer) -> dict:
    """The same fields of a tests/reference.py layer."""
    return {"nq": layer.nq, "h": layer.h.view(np.uint32), "u": layer.u.view(np.uint32),
            "flying": layer.flying, "nbounce": layer.nbounce}


def assert_same_fields(got: dict, want: dict, where: str) -> None:
    """Every field of `want` equal to `got`'s, bit for bit; else where and the first site."""
    for name in want:
        bad = np.argwhere(np.asarray(got[name]) != np.asarray(want[name]))
        assert bad.size == 0, f"{where}: {name} differs at {len(bad)} sites, first {bad[0]}"


def small_params(L: int = 16, **changes) -> Params:
    """Default parameters on a small lattice (validated as usual)."""
    return Params(L=L, **changes)


@pytest.fixture
def params():
    """Factory fixture: ``params(L=8, gamma=3.0)`` -> validated Params."""
    return small_params


def run_worker(params: Params, shakes: int, threads: int, tmp_path: Path,
               tag: str = "run") -> dict:
    """Run a Simulation in a fresh process on `threads` CPU threads.

    Returns {"nq": final quanta, "records": list of ShakeRecord dicts without
    wall_s, "threads": threads the worker actually ran on}.
    """
    out = tmp_path / f"{tag}.npz"
    cfg = tmp_path / f"{tag}.json"
    cfg.write_text(json.dumps({"params": params.to_dict(), "shakes": shakes,
                               "threads": threads, "out": str(out)}))
    proc = subprocess.run([sys.executable, str(TESTS / "sim_worker.py"), str(cfg)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"worker failed:\n{proc.stdout}\n{proc.stderr}"
    data = np.load(out, allow_pickle=False)
    return {"nq": data["nq"], "records": json.loads(str(data["records"])),
            "threads": int(data["threads"])}


def record_dicts(records) -> list[dict]:
    """ShakeRecords as dicts without the wall-clock time (never reproducible)."""
    out = []
    for r in records:
        d = r.as_dict()
        d.pop("wall_s")
        out.append(d)
    return out


@pytest.fixture
def pooled_state():
    """Factory fixture: ``pooled_state(L)`` -> a tiheap State from the same pool
    Simulation draws from (kernels compile once per State), handed back at
    teardown. Tests set every field they rely on before use."""
    from tiheap import state as _state

    taken = []

    def get(L: int, schedule: str | None = None):
        """`schedule`: force one (kernels/flight.py); "rows" then cuts the lattice
        into 3 row blocks, "sites" gets the GPU schedule's fields."""
        s = _state.acquire(L, site_parallel=schedule == "sites",
                           blocks=3 if schedule == "rows" else None)
        s.schedule = schedule
        taken.append(s)
        return s

    yield get
    for s in taken:
        _state.release(s)


#: The kernel schedules; each must give the same bits.
SCHEDULES = ["replicas", "rows", "sites"]


@ti.kernel
def laplacian_kernel(f: ti.template(), out: ti.template()):
    """out = the kernels' lattice Laplacian of f, fields of shape (R, L, L)
    (for tests of the coupling term)."""
    for r, i, j in f:
        out[r, i, j] = lattice.laplacian(f, r, i, j)


def laplacian_of(u: np.ndarray) -> np.ndarray:
    """The kernels' Laplacian of one (L, L) float32 array."""
    f = ti.field(ti.f32, (1,) + u.shape)
    out = ti.field(ti.f32, (1,) + u.shape)
    f.from_numpy(np.asarray(u, np.float32)[None])
    laplacian_kernel(f, out)
    return out.to_numpy()[0]


def put(field, a) -> None:
    """Set replica 0 of a one-replica State's field from an array without the replica axis."""
    field.from_numpy(np.asarray(a)[None])


def set_replica(s, p: Params) -> None:
    """Give a one-replica State the seed, gamma, nbar and delta of `p`."""
    s.set_replicas([p.seed], [p.gamma], [p.nbar], [p.delta])


@ti.kernel
def _scatter_kernel(s: ti.template(), pending: ti.types.ndarray(dtype=ti.i32, ndim=2),
                    rmax: ti.types.ndarray(dtype=ti.f32, ndim=2),
                    nbounce: ti.types.ndarray(dtype=ti.i32, ndim=2), shake: ti.i32):
    for r in s.seed:
        s.hop_key[r] = hop.shake_key(s, r, shake)
    for i, j in ti.ndrange(pending.shape[0], pending.shape[1]):
        if pending[i, j] > 0:
            hops = hop.scatter(s, 0, i, j, pending[i, j], rmax[i, j], nbounce[i, j], s.nq)
            ti.atomic_add(s.row_hops[0, i], hops)


def scatter_all(s, seed: int, shake: int, pending: np.ndarray, rmax: np.ndarray,
                nbounce: np.ndarray) -> None:
    """Scatter `pending` quanta of every site of replica 0 into its density with hop
    ranges `rmax`, as a bounce does; `nbounce` is the bounce index of each site
    (part of the RNG key). Hop counts are added to `row_hops`."""
    s.seed.from_numpy(np.full(s.R, seed, np.uint32))
    _scatter_kernel(s, np.ascontiguousarray(pending, np.int32),
                    np.ascontiguousarray(rmax, np.float32),
                    np.ascontiguousarray(nbounce, np.int32), shake)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """In the gpu set (tests/test_gpu_*.py) a skip is a failure where a Vulkan
    device exists: the set must really have run where it could."""
    outcome = yield
    report = outcome.get_result()
    if report.skipped and "gpu" in item.keywords:
        from gpu_support import vulkan_device

        if vulkan_device() is not None:
            report.outcome = "failed"
            report.longrepr = (f"{item.nodeid} skipped on a machine with a Vulkan device "
                               f"({vulkan_device()}): in the gpu set a skip is a failure")
