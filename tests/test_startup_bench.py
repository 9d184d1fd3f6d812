"""scripts/startup_bench.py runs (#27 item 4): a smoke test at a tiny size, on
Taichi's own offline cache, breakdown only. It checks the script's output, not
its timings (those are docs/startup.md's, measured on a quiet machine)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "startup_bench.py"


def test_startup_bench_prints_a_breakdown() -> None:
    r = subprocess.run([sys.executable, str(SCRIPT), "--L", "16", "--shakes", "2",
                        "--user-cache", "--warm", "0"], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    out = r.stdout

    def seconds(label: str) -> float:
        m = re.search(rf"^\s+{re.escape(label)}\s+([\d.]+) s", out, re.M)
        assert m, (label, out)
        return float(m.group(1))

    total = float(re.search(r"breakdown of one warm run: ([\d.]+) s from the shell", out)[1])
    parts = [seconds(x) for x in ("import taichi", "ti.init (backend.init)",
                                  "make the Simulation (fields, initial layer)",
                                  "shakes: launch, flight, avalanche",
                                  "frames (PNG) and movie", "V.png (matplotlib)")]
    assert 0 < sum(parts) <= total
    # Every kernel the run launched is listed with its calls; the flight's is one.
    kernels = dict(re.findall(r"^\s{4}(\w+)\s+(\d+) ", out, re.M))
    assert "steps_replicas" in kernels and int(kernels["steps_replicas"]) >= 2
