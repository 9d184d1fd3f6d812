"""`tiheap map` on a synthetic sweep store over (xi, nbar, gamma, seed), then `tiheap
calibrate` on the map it wrote: known growth exponents come back, and so does the reading."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiheap.sweep import store as st
from tiheap.sweep.spec import parse_spec

K = 60
XI = (4.0, 6.0, 9.0)
NBAR = (0.8, 1.2)
GAMMAS = (6.0, 8.0, 10.0, 12.0)
SEEDS = 3


def z_of(xi: float, nbar: float, gamma: float) -> float:
    """The known growth exponent: its slope in gamma grows with xi and falls with nbar."""
    return 0.2 + (0.05 * xi - 0.1 * nbar) * (gamma - 6.0) + 0.5


def synthetic_V(xi: float, nbar: float, gamma: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng([seed, int(10 * xi), int(10 * nbar), int(gamma)])
    k = np.maximum(np.arange(K + 1, dtype=float), 1.0)
    x = np.log(k)
    k0, k1 = 4.0, 16.0
    f = z_of(xi, nbar, gamma) * (np.clip(x, np.log(k0), np.log(k1)) - np.log(k0))
    f += 0.3 * np.maximum(x - np.log(k1), 0.0)
    return 2.0 * np.exp(f + 0.01 * rng.standard_normal(k.size))


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    spec = parse_spec({"base": {"L": 8, "shakes": K},
                       "axes": {"xi": list(XI), "nbar": list(NBAR), "gamma": list(GAMMAS),
                                "seeds": SEEDS}})
    path = tmp_path_factory.mktemp("map") / "map.zarr"
    runs = spec.runs()
    st.init_store(path, spec.to_dict(), spec.axes, spec.base_params,
                  {r.run_id: r.coords for r in runs})
    for r in runs:
        c = r.coords
        V = synthetic_V(c["xi"], c["nbar"], c["gamma"], c["seed"])
        series = {"k": np.arange(K + 1), "V": V, "l": np.cbrt(V), "mass": np.full(K + 1, 64.0)}
        data = st.RunData(series=series, snapshots=np.zeros((0, 8, 8), np.float32),
                          snapshot_k=np.zeros(0, np.int64),
                          attrs={"params": r.params.to_dict(), "coords": c, "wall_s": 0.1})
        assert st.write_run(path, r.run_id, data) == "written"
    return path


def test_a_store_without_reading_axes_is_read_at_its_base_reading(tmp_path: Path) -> None:
    """xi and nbar in [base], not axes: the map reads the store's own values (it read
    the defaults before: open_sweep keeps the base parameters in attrs)."""
    from tiheap.experiments.readings_map import load_points, store_settings

    spec = parse_spec({"base": {"L": 8, "shakes": K, "xi": 4.0, "nbar": 0.8},
                       "axes": {"gamma": [6.0, 8.0], "seeds": 2}})
    path = tmp_path / "one.zarr"
    runs = spec.runs()
    st.init_store(path, spec.to_dict(), spec.axes, spec.base_params,
                  {r.run_id: r.coords for r in runs})
    for r in runs:
        V = synthetic_V(4.0, 0.8, r.coords["gamma"], r.coords["seed"])
        data = st.RunData(series={"k": np.arange(K + 1), "V": V, "l": np.cbrt(V),
                                  "mass": np.full(K + 1, 64.0)},
                          snapshots=np.zeros((0, 8, 8), np.float32),
                          snapshot_k=np.zeros(0, np.int64),
                          attrs={"params": r.params.to_dict(), "coords": r.coords,
                                 "wall_s": 0.1})
        assert st.write_run(path, r.run_id, data) == "written"
    _, pts = load_points([path], K)
    assert list(pts) == [(4.0, 0.8)] and sorted(pts[(4.0, 0.8)]) == [6.0, 8.0]
    assert store_settings([path]) == {"L": [8], "seeds": [0, 1], "shakes": [K]}


def tiheap(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tiheap", *args], capture_output=True,
                          text=True, timeout=300)


def test_map_then_calibrate(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "m"
    r = tiheap("map", str(store), "--out", str(out), "--boot", "10")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "map.json").read_text())
    assert len(m["points"]) == len(XI) * len(NBAR)
    assert m["L"] == 8 and m["seeds"] == list(range(SEEDS))  # what --verify runs
    assert (out / "map.md").read_text().count("\n") == 2 + len(m["points"])
    for p in m["points"]:
        slope = p["answers"]["z_slope"]["value"]
        assert slope == pytest.approx(0.05 * p["xi"] - 0.1 * p["nbar"], abs=0.02)
    # Targets measured at the map point (xi = 6, nbar = 0.8) come back to it.
    t = tmp_path / "targets.toml"
    t.write_text(f'[z_slope]\nvalue = {0.05 * 6 - 0.1 * 0.8}\nerr = 0.01\n'
                 f'[map]\npath = "{out / "map.json"}"\n')
    r = tiheap("calibrate", str(t), "--out", str(tmp_path / "cal"))
    assert r.returncode == 0, r.stderr
    cal = json.loads((tmp_path / "cal" / "calibration.json").read_text())
    lo, hi = cal["regions"]["2sigma"]["xi"]
    assert lo <= 6.0 <= hi
    assert (tmp_path / "cal" / "misfit.png").stat().st_size > 0


def test_calibrate_bad_input_is_one_line(tmp_path: Path) -> None:
    t = tmp_path / "t.toml"
    t.write_text("[z_slope]\nvalue = 0.3\nerr = -1\n")
    r = tiheap("calibrate", str(t), "--map", str(tmp_path / "none.json"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "err must be > 0" in r.stderr
    t.write_text("[z_slope]\nvalue = 0.3\nerr = 0.1\n")
    r = tiheap("calibrate", str(t), "--map", str(tmp_path / "none.json"))
    assert r.returncode == 2 and "does not exist" in r.stderr
