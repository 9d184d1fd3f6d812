"""`tiheap analyze` on a sweep store with runs that never grow: the censored gamma_c
verdict with the flat fraction, z of the mean V, chi^2/dof of the z line, labels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import synthetic_store

from tiheap.experiments.analyze import analyze, format_table
from tiheap.sweep import store as st

K = 60
GAMMAS = (10.0, 11.0, 12.0, 13.0, 14.0, 15.0)
SEEDS = 6
FLAT = {10.0: 0, 11.0: 0, 12.0: 0, 13.0: 2, 14.0: 4, 15.0: 6}  # runs that never grow


def synthetic_V(gamma: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(100 * seed + int(gamma))
    k = np.maximum(np.arange(K + 1, dtype=float), 1.0)
    noise = np.exp(0.02 * rng.standard_normal(k.size))
    if seed < FLAT[gamma]:
        return 2.0 * noise
    k0 = 5.0 * 10 ** rng.normal(0, 0.02)
    x = np.log(k)
    z = 0.3 * gamma - 1.0
    f = z * (np.clip(x, np.log(k0), np.log(4 * k0)) - np.log(k0))
    f += 0.4 * np.maximum(x - np.log(4 * k0), 0)
    if gamma == 10.0 and seed == 0:  # growth lasting to K: no end of fast growth seen
        f = z * np.maximum(x - np.log(k0), 0)
    return 2.0 * np.exp(f) * noise


def _run_data(r) -> st.RunData:
    V = synthetic_V(r.coords["gamma"], r.coords["seed"])
    series = {"k": np.arange(K + 1), "V": V, "l": np.cbrt(V), "mass": np.full(K + 1, 64.0)}
    return st.RunData(series=series, snapshots=np.zeros((0, 8, 8), np.float32),
                      snapshot_k=np.zeros(0, np.int64),
                      attrs={"params": r.params.to_dict(), "coords": r.coords, "wall_s": 0.1})


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    return synthetic_store(tmp_path_factory.mktemp("gc") / "sweep.zarr",
                           {"base": {"L": 8, "shakes": K},
                            "axes": {"gamma": list(GAMMAS), "seeds": SEEDS}}, _run_data)


def test_analyze_prints_censored_gamma_c_and_the_new_columns(store: Path) -> None:
    res = analyze(store, n_boot=8, write=False)
    (gf,) = res["gamma_fits"]
    assert gf["gamma_c_model"] == "hinge" and 11.5 <= gf["gamma_c"] <= 13.0
    assert gf["censored"]["frac_flat"][-1] == 1.0
    assert gf["z_line"] is not None and gf["z_line"]["dof"] >= 1
    rows = {r["coords"]["gamma"]: r for r in res["rows"]}
    assert rows[10.0]["labels"]["unresolved"] and rows[15.0]["labels"]["no_growth"]
    assert rows[10.0]["n_resolved"] == SEEDS - 1
    assert rows[11.0]["z_mean_V"] == pytest.approx(0.3 * 11 - 1.0, abs=0.25)
    text = format_table(res)
    assert "gamma_c = " in text and "still flat at K" in text and "15: 6/6" in text
    assert "chi^2/dof" in text and "z_meanV" in text and "never grew" in text
    assert "earlier definition" in text
    json.dumps(res, allow_nan=False)
