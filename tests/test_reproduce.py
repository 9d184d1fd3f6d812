"""`reproduce --quick`: six figures and a report whose numbers are finite."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import pytest

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ["fig1_morphology", "fig2_depinning", "fig3_coarsening", "fig4_growth_exponent",
           "fig5_onset", "fig6_predictability"]


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> Path:
    pytest.importorskip("matplotlib")
    out = tmp_path_factory.mktemp("repro") / "out"
    r = subprocess.run([sys.executable, "-m", "tiheap", "reproduce", "--quick", "--out", str(out),
                        "--workers", "2"], capture_output=True, text=True, timeout=900,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def test_six_figures(quick):
    for name in FIGURES:
        img = iio.imread(quick / f"{name}.png")
        assert img.shape[0] > 200 and img.shape[1] > 200
        assert img.std() > 5, f"{name} looks blank"


def test_report_numbers_are_finite(quick):
    rep = json.loads((quick / "report.json").read_text())
    res = rep["results"]
    assert rep["version"] and all(v >= 0 for v in rep["wall_s"].values())
    for row in res["depinning"]["rows"]:
        assert math.isfinite(row["gamma0"]) and row["gamma0"] > 0
        assert math.isfinite(row["gamma0_err"])
    assert math.isfinite(res["depinning"]["slope_fit"]["slope"])
    c = res["coarsening"]
    grown = [g for g in c["gammas"] if math.isfinite(c["fits"][f"{g:g}"]["z"])]
    assert grown, "no gamma grew at all"
    for g in grown:
        f = c["fits"][f"{g:g}"]
        assert f["z"] > 0 and math.isfinite(f["z_se"]) and f["k0"] >= 1
    assert math.isfinite(c["z_fit"]["slope"]) and math.isfinite(c["z_fit"]["intercept"])
    md = (quick / "report.md").read_text()
    assert "gamma_0" in md and "z(gamma)" in md


def test_rerun_resumes_without_recomputing(quick):
    """A second reproduce finds every run complete in its stores and only refits."""
    store = quick / "stores" / "coarsening.zarr"
    before = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()}
    r = subprocess.run([sys.executable, "-m", "tiheap", "reproduce", "--quick", "--out",
                        str(quick), "--workers", "1"], capture_output=True, text=True,
                       timeout=600, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0, r.stderr[-3000:]
    after = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()}
    assert before == after, "completed runs were written again"
