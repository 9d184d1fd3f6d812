"""Every file in scripts/ runs (issue #28): each at a tiny size, as a user
runs it, in its own process; what it measures is not checked, only that it
runs to the end and prints what its docstring says. The ones that take more
than a few seconds here (several processes, or many kernels to compile) are
marked slow (`pytest -m slow`; `TIHEAP_SLOW=1 .ci/run`).

Three scripts run elsewhere: import_graph.py in tests/test_import_graph.py,
gpu_check.py, which needs a GPU arch, in the gpu set (tests/test_gpu_runs.py),
and startup_bench.py in tests/test_startup_bench.py.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ROOT / "scripts"

#: Each script, its tiny arguments, a string its output must hold, and whether it is slow.
#: {tmp} is a fresh directory of the test.
CASES = {
    "pool_probe.py": (["2", "1000"], "task", False),
    "avalanche_cost.py": (["16", "2"], "sweeps", False),
    "flight_cost.py": (["1", "16", "1", "2"], "flight", False),
    "pipeline_cost.py": (["1", "16", "replicas"], "site-step", True),
    "thread_timing.py": (["16", "1", "2", "1"], '"threads"', True),
    "ab_flight.py": (["1", "16", "1", "2", "replicas:1:1", "rows:2:1"], '"config"', True),
    "observable_cost.py": (["--L", "16", "--shakes", "1", "--big-shakes", "1", "--threads", "1",
                            "--json", "{tmp}/cost.json"], "16", True),
    "vector_report.py": (["--L", "16", "--keep", "{tmp}/ir"], "vector loops", True),
    "reproduce_cost.py": (["--L", "16", "--gammas", "10", "--seeds", "1", "--shakes", "2",
                           "--workers", "1", "--full-seeds", "2", "--full-shakes", "4"],
                          "16", True),
    "scaling.py": (["--L", "16", "--shakes", "1", "--out", "{tmp}/scaling"], "16", True),
    "ab_kernels.py": (["flight", "tiheap/kernels/flight.py", "tiheap/kernels/flight.py",
                       "--R", "2", "--L", "16", "--repeats", "1", "--launches", "2",
                       "--threads", "1"], "flight", True),
    "step_convergence.py": (["--L", "16", "--seeds", "2", "--shakes", "2", "--ks", "1", "2",
                             "--configs", "0.02:0.1", "0.04:0.1"], "0.02", True),
    "ab_revisions.py": (["HEAD", "--L", "16", "--shakes", "1", "--threads", "1"], "HEAD",
                        True),
    "thread_check.sh": (["{tmp}/bench.json"], "thread scaling", True),
}
ELSEWHERE = {"import_graph.py": "tests/test_import_graph.py",
             "gpu_check.py": "tests/test_gpu_runs.py",
             "startup_bench.py": "tests/test_startup_bench.py"}


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), TI_SKIP_VERSION_CHECK="ON", MPLBACKEND="Agg",
                PYTHON=sys.executable, THREAD_CHECK_SMALL="1")


def test_every_script_is_run_by_a_test():
    """A new script must get a case here (or say which test runs it)."""
    present = {p.name for p in SCRIPTS.iterdir() if p.is_file()}
    assert present - set(CASES) - set(ELSEWHERE) == set(), "scripts without a test"
    assert set(CASES) <= present, set(CASES) - present
    for name, test in ELSEWHERE.items():
        if name in present:
            assert name in (ROOT / test).read_text(), f"{test} does not run scripts/{name}"


def test_no_script_holds_a_path_of_one_machine():
    for p in sorted(SCRIPTS.iterdir()):
        text = p.read_text()
        for bad in ("/work/", "/home/", "/Users/", "/tmp/off_"):
            assert bad not in text, f"{p.name} holds {bad}"


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if CASES[n][2]
                                  else n for n in CASES])
def test_script_runs_small(name, tmp_path):
    args, expect, _ = CASES[name]
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    cmd = (["bash"] if name.endswith(".sh") else [sys.executable]) + [str(SCRIPTS / name), *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT, env=_env())
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-4000:]
    assert expect in out, out[-4000:]
    if name == "thread_check.sh":
        assert json.loads((tmp_path / "bench.json").read_text())["threads"]
