"""`tiheap analyze` and `tiheap movie` on a synthetic sweep store and a tiny run.

The store is written with tiheap.sweep.store directly (no simulation): 2
gammas x 3 seeds of V(k) = V1 max(k / k0, 1)^z with known k0 and z, small
fake snapshots, one run left missing.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from conftest import synthetic_store

from tiheap.cli import main
from tiheap.experiments.analyze import analyze
from tiheap.movies import make_movies
from tiheap.output.montage import MontageLayout, fit_tile
from tiheap.sweep import store as st

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
K = 30
L = 8
GAMMAS = (6.0, 10.0)
Z = {6.0: 0.3, 10.0: 0.8}  # the growth exponent of each gamma
K0 = {0: 3.0, 1: 4.0, 2: 6.0}  # the onset of each seed
MISSING = (10.0, 2)  # (gamma, seed) of the run left out
SNAP_K = (0, 10, 30)


def synthetic_V(gamma: float, seed: int) -> np.ndarray:
    """V(k) = 2 max(k/k0, 1)^z for k = 0..K with 1% log-normal noise (V(0) = 2)."""
    k = np.maximum(np.arange(K + 1, dtype=float), 1.0)
    rng = np.random.default_rng(100 * seed + int(gamma))
    noise = np.exp(0.01 * rng.standard_normal(k.size))
    return 2.0 * np.maximum(k / K0[seed], 1.0) ** Z[gamma] * noise


def fake_run(params, gamma: float, seed: int) -> st.RunData:
    V = synthetic_V(gamma, seed)
    series = {"k": np.arange(K + 1), "V": V, "l": np.cbrt(V), "mass": np.full(K + 1, 64.0)}
    snaps = np.stack([np.full((L, L), gamma + seed + j, np.float32) for j in range(len(SNAP_K))])
    snaps[:, 0, 0] = 0.0
    return st.RunData(series=series, snapshots=snaps, snapshot_k=np.array(SNAP_K),
                      attrs={"params": params.to_dict(), "coords": {"gamma": gamma, "seed": seed},
                             "wall_s": 0.1})


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    return synthetic_store(tmp_path_factory.mktemp("an") / "sweep.zarr",
                           {"base": {"L": L, "shakes": K},
                            "axes": {"gamma": list(GAMMAS), "seeds": len(K0)},
                            "snapshots": {"at": list(SNAP_K)}},
                           lambda r: fake_run(r.params, r.coords["gamma"], r.coords["seed"]),
                           skip=[MISSING])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rd") / "run"
    r = subprocess.run([sys.executable, "-m", "tiheap", "--L", "8", "--shakes", "2", "--movie",
                        "none", "--quiet", "--threads", "1", "--out", str(out)],
                       capture_output=True, text=True, timeout=300, env=ENV)
    assert r.returncode == 0, r.stderr
    return out


def strict_json(path: Path):
    """Parse as other tools do: NaN and Infinity are errors, not numbers."""
    def refuse(name):
        raise ValueError(f"{path} holds {name}")
    return json.loads(path.read_text(), parse_constant=refuse)


# ---- analyze ---------------------------------------------------------------------


def test_analyze_recovers_z_and_k0(store: Path) -> None:
    res = analyze(store, n_boot=10)
    assert res["kind"] == "sweep" and res["group_axes"] == ["gamma"]
    assert res["n_runs"] == 6 and res["n_complete"] == 5 and res["n_missing"] == 1
    rows = {r["coords"]["gamma"]: r for r in res["rows"]}
    assert set(rows) == set(GAMMAS)
    lo, hi = rows[6.0], rows[10.0]
    assert lo["n_complete"] == 3 and hi["n_complete"] == 2 and hi["n_missing"] == 1
    assert len(hi["missing_runs"]) == 1 and hi["missing_runs"][0].startswith("gamma=10_seed=2")
    for g, row in rows.items():
        assert row["error"] is None
        assert row["frac_grew"] == 1.0
        assert abs(row["z"] - Z[g]) < 0.15, row
        assert 2.0 < row["k0"] < 7.0
        for name in ("k0_err", "z_err", "std_log10_k0", "k0_mean_fit", "z_mean_fit_se"):
            assert math.isfinite(row[name]), name
        assert row["three_piece"]["z"] == pytest.approx(Z[g], abs=0.15)
        # per-run fits recover each seed's own onset
        for run in row["runs"]:
            if run["complete"]:
                assert abs(run["k0"] - K0[run["seed"]]) < 1.0, run
                assert abs(run["z"] - Z[g]) < 0.1
    assert lo["z"] < hi["z"]
    (gf,) = res["gamma_fits"]
    assert gf["gammas"] == list(GAMMAS)
    assert gf["z_fit"]["slope"] > 0 and gf["z_fit"]["n"] == 2
    assert gf["z_fit"]["slope_err"] is None  # two points: exact line, no error
    assert gf["gamma_c"] is None and "4 gammas" in gf["gamma_c_model"]
    written = strict_json(store / "analysis.json")
    assert Path(res["json"]) == store / "analysis.json"
    assert written["n_missing"] == 1 and len(written["rows"]) == 2
    assert written["rows"][1]["z"] == pytest.approx(hi["z"])


def test_analyze_cli_table_and_json(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "a.json"
    r = subprocess.run([sys.executable, "-m", "tiheap", "analyze", str(store), "--boot", "4",
                        "--json", str(out)], capture_output=True, text=True, timeout=300,
                       env=ENV)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    head = next(i for i, ln in enumerate(lines) if ln.split()[:2] == ["gamma", "runs"])
    assert lines[head + 2].split()[:2] == ["6", "3/3"]
    assert lines[head + 3].split()[:2] == ["10", "2/3"]
    assert len(lines[head + 2]) == len(lines[head])  # fixed width
    assert "across gamma" in r.stdout and "gamma_c" in r.stdout
    assert "1 of 6 runs missing" in r.stdout
    assert json.loads(out.read_text())["n_boot"] == 4


def test_bad_path_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    for cmd in ("analyze", "movie"):
        assert main([cmd, str(tmp_path / "nope")]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "does not exist" in err
    (tmp_path / "empty").mkdir()
    assert main(["analyze", str(tmp_path / "empty")]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_analyze_imports_without_taichi(store: Path) -> None:
    code = textwrap.dedent(f"""
        import json, sys
        from tiheap.experiments.analyze import analyze
        import tiheap.output.montage
        res = analyze({str(store)!r}, n_boot=2, write=False)
        bad = [m for m in ("taichi", "tiheap.simulation", "tiheap.state", "tiheap.kernels")
               if m in sys.modules]
        print(json.dumps({{"bad": bad, "rows": len(res["rows"])}}))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300, env=ENV)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == {"bad": [], "rows": 2}


# ---- movie -----------------------------------------------------------------------


def test_fit_tile() -> None:
    a = np.arange(16.0).reshape(4, 4)
    up = fit_tile(a, 8)
    assert up.shape == (8, 8) and up[0, 0] == 0 and up[7, 7] == 15 and up[1, 1] == 0
    down = fit_tile(np.ones((10, 10)), 4)
    assert down.shape == (4, 4) and np.allclose(down, 1.0)
    lay = MontageLayout.for_grid(3, 40, 512)
    assert lay.shape[1] <= 1600 and lay.shape[0] % 16 == 0 and lay.shape[1] % 16 == 0


def test_montage_mp4_grid(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.mp4"
    paths, note = make_movies(store, montage=True, out=out)
    assert paths == [out] and "1 run" in note
    frame = iio.imread(out, plugin="FFMPEG", index=0)
    lay = MontageLayout.for_grid(len(GAMMAS), len(K0), L)
    assert frame.shape == lay.shape
    assert frame.shape[0] % 16 == 0 and frame.shape[1] % 16 == 0 and frame.shape[1] <= 1600
    # Rows are gamma, columns seed: the missing run (gamma 10, seed 2) is a grey tile.
    y, x = lay.tile_origin(1, 2)
    c = frame[y + 2:y + 6, x + 2:x + 6].reshape(-1, 3).mean(axis=0)
    assert np.all(np.abs(c - (60, 60, 66)) < 15), c
    # One colour scale: the densest run shown (gamma 10, seed 1, last snapshot) is brightest.
    y, x = lay.tile_origin(0, 0)
    dim = frame[y + lay.tile // 2, x + lay.tile // 2].astype(int).sum()
    last = iio.imread(out, plugin="FFMPEG", index=len(SNAP_K) - 1)
    y, x = lay.tile_origin(1, 1)
    bright = last[y + lay.tile // 2, x + lay.tile // 2].astype(int).sum()
    assert bright > dim + 150


def test_montage_gif_via_cli(store: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "m.gif"
    assert main(["movie", str(store), "--montage", "--out", str(out), "--fps", "2"]) == 0
    assert str(out) in capsys.readouterr().out
    frames = iio.imread(out, index=None)
    lay = MontageLayout.for_grid(len(GAMMAS), len(K0), L)
    assert frames.shape[0] == len(SNAP_K) and frames.shape[1:3] == lay.shape[:2]


def test_per_run_movies(store: Path) -> None:
    paths, _ = make_movies(store, fmt="gif")
    names = {p.name for p in paths}
    assert len(paths) == 5 and all(p.parent == store / "movies" for p in paths)
    assert all(n.startswith("gamma=") and n.endswith(".gif") for n in names)
    frames = iio.imread(paths[0], index=None)
    assert frames.shape[0] == len(SNAP_K)
    # the store still opens as before, movies/ and analysis.json notwithstanding
    from tiheap.sweep.dataset import open_sweep

    assert int(open_sweep(store)["complete"].sum()) == 5


def test_run_directory(run_dir: Path) -> None:
    res = analyze(run_dir, n_boot=2)
    assert res["kind"] == "run" and res["k_last"] == 2 and res["complete"]
    assert res["fit"]["z"] is None and "need at least" in res["error"]  # 2 shakes: no fit
    strict_json(run_dir / "analysis.json")
    assert (run_dir / "analysis.json").is_file()
    paths, _ = make_movies(run_dir)
    assert paths == [run_dir / "movies" / "run.mp4"]
    frame = iio.imread(paths[0], plugin="FFMPEG", index=0)
    assert frame.shape[0] % 16 == 0 and frame.shape[1] % 16 == 0 and frame.shape[1] >= 256
