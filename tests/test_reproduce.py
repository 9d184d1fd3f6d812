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

# `reproduce --quick` end to end is a study (Dask, 11 figures, about 2.5 min of the
# default suite's 11 on 2 cores after issue #26 doubled the avalanche sweeps):
# it runs with `pytest -m slow`, so that the default suite stays within budget.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ["fig1_morphology", "fig2_depinning", "fig3_coarsening", "fig4_growth_exponent",
           "fig5_onset", "fig6_predictability", "fig7_onset_distribution",
           "fig8_structure_factor_gamma7", "fig8_structure_factor_gamma10", "fig9_census",
           "fig10_lengths"]


def strict_json(path: Path):
    """Parse as other tools do: NaN and Infinity are errors, not numbers."""
    def refuse(name):
        raise ValueError(f"{path} holds {name}")
    return json.loads(path.read_text(), parse_constant=refuse)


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


def test_report_numbers_are_defined_and_strict_json(quick):
    rep = strict_json(quick / "report.json")
    res = rep["results"]
    assert rep["version"] and all(v >= 0 for v in rep["wall_s"].values())
    assert "growth" in rep["definitions"]["analysis"]
    for row in res["depinning"]["rows"]:
        assert row["gamma0"] > 0 and row["gamma0_se"] >= 0
        assert row["gamma0_first_site"] < row["gamma0_mean_field"]
    assert math.isfinite(res["depinning"]["slope_fit"]["slope"])
    c = res["coarsening"]
    assert [int(L) for L in c["by_L"]] == [16, 24] and c["study_L"] == 24
    st = c["by_L"]["24"]["all"]
    grown = [r for r in st["rows"] if r["z"]["median"] is not None]
    assert grown, "no gamma grew at all"
    for r in grown:
        assert r["z"]["median"] > 0 and r["k0"]["median"] >= 1
        assert r["z"]["iqr"][0] <= r["z"]["median"] <= r["z"]["iqr"][1]
    fs = c["finite_size"]
    assert fs["Ls"] == [16, 24] and fs["gas_hops_below_half_L"]["6"]["smallest_L"] is None
    o = res["onset"]
    assert len(o["rows"]) == 4 and all(len(r["k0_runs"]) == 4 for r in o["rows"])
    assert (o["change"] is None) == (o["change_error"] is not None)
    st = res["structure"]
    assert [r["gamma"] for r in st["by_gamma"]] == [6.0, 10.0, 14.0]
    assert all(r["heaps_last"] >= 0 and 0 <= r["gas_fraction_last"] <= 1
               for r in st["by_gamma"])
    md = (quick / "report.md").read_text()
    assert "gamma_0" in md and "z(gamma)" in md and "Finite size" in md


def test_rerun_resumes_without_recomputing(quick):
    """A second reproduce finds every run complete in its stores and only refits."""
    store = quick / "stores" / "coarsening_L24.zarr"
    before = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()}
    r = subprocess.run([sys.executable, "-m", "tiheap", "reproduce", "--quick", "--out",
                        str(quick), "--workers", "1"], capture_output=True, text=True,
                       timeout=600, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0, r.stderr[-3000:]
    after = {p: p.stat().st_mtime_ns for p in store.rglob("*") if p.is_file()}
    assert before == after, "completed runs were written again"
