"""`tiheap calibrate --verify` and `--rounds`: the model run at the best reading, on
synthetic maps with a model stub whose answers are known (no Taichi run), and one
small real run (slow)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tiheap.errors import UserError
from tiheap.experiments import calibrate_verify as cv
from tiheap.experiments.calibrate import Target, calibrate
from tiheap.experiments.calibrate_verify import calibrate_command
from tiheap.experiments.readings_map import make_point

NB = (0.5, 0.75, 1.0, 1.25, 1.5)
XI = (2.98, 4.21, 5.96, 8.43, 11.9)
GAMMAS = (6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 20.0)
K = 60
TRUE = (0.9, 5.0)  # the reading the targets were "observed" at


def smooth(nb: float, xi: float) -> dict[str, float]:
    """The model's answers away from the bump: z(gamma) a line, k0(10) smooth."""
    u = math.log(xi / 5.96)
    slope = 0.25 + 0.3 * (1.5 - nb) + 0.1 * u
    z6 = 0.5 + 0.4 * (1.5 - nb) + 0.1 * u
    return {"z_slope": slope, "z_intercept": z6 - 6.0 * slope,
            "k0_10": 4.0 + 3.0 * (1.5 - nb) ** 2 + 2.0 * math.log(xi / 2.98)}


def bump_at() -> tuple[float, float]:
    """Where calibrate puts the targets of TRUE on the map (between its points)."""
    b = calibrate(targets(), synthetic_map()).best
    return b["nbar"], b["xi"]


def bumped(nb: float, xi: float) -> dict[str, float]:
    """The same model with a narrow bump in the z slope (+0.3) right where the map's
    best reading for the targets is: the map, made at its points, cannot see it."""
    a = smooth(nb, xi)
    n0, x0 = BUMP
    b = 0.3 * math.exp(-((nb - n0) / 0.04) ** 2 - (math.log(xi / x0) / 0.06) ** 2)
    a["z_slope"] += b
    a["z_intercept"] -= 6.0 * b  # z(6) unchanged
    return a


def synthetic_map(err: float = 0.01) -> dict:
    """The map a smooth model gives at its points: no gamma_c up to 20 anywhere."""
    pts = []
    for xi in XI:
        for nb in NB:
            a = smooth(nb, xi)
            pts.append({"xi": xi, "nbar": nb, "K": K,
                        "gammas": [{"gamma": g, "frac_grew": 1.0} for g in GAMMAS],
                        "gamma_c": {"gamma_c": None, "gammas": list(GAMMAS),
                                    "frac_flat": [0.0] * len(GAMMAS), "model": "line"},
                        "answers": {n: {"value": v, "err": err} for n, v in a.items()} | {
                            "gamma_c": {"value": None, "err": None},
                            "depin_slope": {"value": None, "err": None}}})
    return {"points": pts, "K": K, "L": 16, "seeds": [0, 1, 2, 3]}


def series(answers, flat_from: float = math.inf):
    """A stub of `run_ensemble`: V(k) of each run flat to k0(gamma), then k^z(gamma)
    (z = intercept + slope gamma, k0 = k0(10) (gamma / 10)^0.3), 1% noise; runs at
    gamma >= flat_from never grow. The map's fits give these answers back."""
    calls = []

    def run(nbar, xi, s, store, workers=None, progress=False):
        calls.append((nbar, xi))
        a = answers(nbar, xi)
        k = np.arange(s.shakes + 1.0)
        by = {}
        for g in s.gammas:
            z = a["z_intercept"] + a["z_slope"] * g
            V = []
            for seed in s.seeds:
                rng = np.random.default_rng([seed, int(1e6 * nbar), int(1e6 * xi), int(g)])
                k0 = a["k0_10"] * (g / 10.0) ** 0.3 * math.exp(0.02 * rng.standard_normal())
                lv = np.where(k < k0, 0.0, z * np.log(np.maximum(k, 1.0) / k0))
                if g >= flat_from:
                    lv = 0.0 * lv
                V.append(2.0 * np.exp(lv + 0.01 * rng.standard_normal(k.size)))
            by[float(g)] = np.array(V)
        return k, by

    run.calls = calls
    return run


def targets(err_z: float = 0.02, err_k: float = 0.2) -> list[Target]:
    a = smooth(*TRUE)
    return [Target("z_slope", a["z_slope"], err_z), Target("k0_10", a["k0_10"], err_k)]


def settings(m=None, **kw) -> cv.VerifySettings:
    return cv.settings_from_map(m or synthetic_map(), n_boot=30, **kw)


BUMP = bump_at()


def test_settings_come_from_the_map_and_flags_override():
    s = settings()
    assert (s.L, s.seeds, s.shakes, s.gammas) == (16, (0, 1, 2, 3), K, GAMMAS)
    s = settings(L=8, seeds=2, shakes=20, gammas=[8, 10])
    assert (s.L, s.seeds, s.shakes, s.gammas) == (8, (0, 1), 20, (8.0, 10.0))
    assert (s.depin.L, s.depin.seeds) == (8, 2)  # small test runs shrink the scan too
    m = synthetic_map()
    del m["L"]
    with pytest.raises(UserError, match="--verify-L"):
        settings(m)
    m["L"] = [64, 128]
    with pytest.raises(UserError, match="mixes runs"):
        settings(m)


def test_consistent_where_the_model_agrees(monkeypatch, tmp_path):
    stub = series(smooth)
    monkeypatch.setattr(cv, "run_ensemble", stub)
    rd = cv.verify_rounds(targets(), synthetic_map(), {}, settings(), tmp_path, rounds=1,
                          log=lambda s: None)
    v = rd.verification
    assert v["verdict"] == "consistent" and v["misses"] == []
    assert len(stub.calls) == 1 and stub.calls[0] == (rd.calibration.best["nbar"],
                                                      rd.calibration.best["xi"])
    assert v["dof"] == 2 and v["p_value"] >= 0.01
    for r in v["answers"]:
        assert r["counted"] and abs(r["pull"]) <= 3
        assert r["pull"] == pytest.approx((r["simulated"] - r["target"])
                                          / math.hypot(r["target_err"], r["err"]))
        # the simulated answer is the model's at the verified reading
        assert r["simulated"] == pytest.approx(smooth(v["reading"]["nbar"],
                                                      v["reading"]["xi"])[r["name"]],
                                               abs=0.01 if r["name"] == "z_slope" else 0.1)


def test_inconsistent_where_the_map_lies_and_calibration_json_says_so(monkeypatch,
                                                                       tmp_path):
    """The map cannot see the bump; the model run at the best reading shows it. With
    one round the verdict stays inconsistent and the closest reading names the miss."""
    monkeypatch.setattr(cv, "run_ensemble", series(bumped))
    mp = tmp_path / "map" / "map.json"
    mp.parent.mkdir()
    mp.write_text(json.dumps(synthetic_map()))
    t = tmp_path / "targets.toml"
    a = smooth(*TRUE)
    t.write_text(f"[z_slope]\nvalue = {a['z_slope']}\nerr = 0.02\n"
                 f"[k0_10]\nvalue = {a['k0_10']}\nerr = 0.2\n")
    out = tmp_path / "cal"
    assert calibrate_command(t, out=out, map_path=mp, verify=True, n_boot=30) == 0
    cal = json.loads((out / "calibration.json").read_text())
    v = cal["verification"]
    assert v["verdict"] == "inconsistent" and v["misses"] == ["z_slope"]
    assert {"nbar", "xi", "grain_diameter_mm"} <= set(v["reading"])
    assert v["reading"]["nbar"] == pytest.approx(cal["best"]["nbar"])
    z = next(r for r in v["answers"] if r["name"] == "z_slope")
    assert z["pull"] > 3 and z["miss"]  # the bump: +0.3 in the z slope
    assert {"target", "target_err", "simulated", "err", "pull"} <= set(z)
    for key in ("chi2", "dof", "p_value"):
        assert key in v
    assert cal["closest"]["misses"][0]["answer"] == "z_slope"
    # the verified point is in the map written beside it
    mv = json.loads((out / "map_verified.json").read_text())
    assert len(mv["points"]) == len(NB) * len(XI) + 1 and mv["points"][-1]["verified"]


def test_rounds_add_points_until_consistent(monkeypatch, tmp_path, capsys):
    stub = series(bumped)
    monkeypatch.setattr(cv, "run_ensemble", stub)
    m = synthetic_map()
    rd = cv.verify_rounds(targets(), m, {}, settings(), tmp_path, rounds=4)
    verdicts = [v["verdict"] for v in rd.verifications]
    assert verdicts[0] == "inconsistent" and verdicts[-1] == "consistent"
    assert len(stub.calls) == len(verdicts) >= 2
    assert len(rd.map["points"]) == len(m["points"]) + len(verdicts)
    assert len(m["points"]) == len(NB) * len(XI)  # the given map is left as it was
    # each round calibrated again on the map with the earlier verified points
    assert [v["round"] for v in rd.verifications] == list(range(1, len(verdicts) + 1))
    assert rd.verification is rd.verifications[-1]
    assert rd.calibration.best["nbar"] == pytest.approx(rd.verification["reading"]["nbar"])
    assert rd.closest["round"] == min(rd.verifications, key=lambda v: v["chi2"])["round"]
    assert rd.closest["verdict"] == "consistent" and rd.closest["misses"] == []
    assert "consistent in round" in rd.stop
    printed = capsys.readouterr().out
    assert printed.count("verification at nbar") == len(verdicts)


def test_the_verified_point_corrects_the_map():
    """A point added to the map is interpolated exactly (a triangle corner), so the
    region around it follows what the model did there, not the interpolation."""
    m = synthetic_map()
    tg = targets()
    c0 = calibrate(tg, m)
    a = bumped(c0.best["nbar"], c0.best["xi"])
    p = {"xi": c0.best["xi"], "nbar": c0.best["nbar"], "verified": True, "K": K,
         "gammas": [], "answers": {n: {"value": v, "err": 0.001} for n, v in a.items()}}
    c1 = calibrate(tg, m | {"points": m["points"] + [p]})
    i = int(np.argmin(np.abs(c1.xi - c0.best["xi"])))
    j = int(np.argmin(np.abs(c1.nbar - c0.best["nbar"])))
    assert c1.chi2[i, j] > 100  # the bump (0.3 against 0.02) is seen at the point
    assert (c1.best["nbar"], c1.best["xi"]) != (c0.best["nbar"], c0.best["xi"])


def test_censored_gamma_c_is_a_lower_bound(monkeypatch, tmp_path):
    """The model finds no gamma_c up to 20 (every run grows): a target of 12 +- 1 lies
    below the bound by more than 3 sigma (inconsistent); 19 +- 1 does not, and is not
    counted in chi2."""
    s = settings()
    k, by = series(smooth)(1.0, 5.96, s, None)
    p = make_point(k, by, 5.96, 1.0, n_boot=30) | {"verified": True}
    assert p["answers"]["gamma_c"]["value"] is None  # none found: censored
    base = targets()
    v = cv.judge(base + [Target("gamma_c", 12.0, 1.0)], p, {}, s)
    g = v["answers"][-1]
    assert g["miss"] and not g["counted"] and g["above"] == 20.0 and g["pull"] is None
    assert v["verdict"] == "inconsistent" and "gamma_c" in v["misses"]
    v2 = cv.judge(base + [Target("gamma_c", 19.0, 1.0)], p, {}, s)
    g2 = v2["answers"][-1]
    assert not g2["miss"] and not g2["counted"] and "not counted in chi2" in g2["note"]
    assert v2["dof"] == v["dof"] == 2 and v2["chi2"] == pytest.approx(v["chi2"])
    assert "none up to 20" in cv.table(v2)


def test_k0_where_no_run_grew_is_censored_and_a_missing_answer_misses():
    """Runs flat from gamma = 10 on: k0(10) is above K (a target of 5 misses, one of
    70 does not), and the z line, with 2 gammas that grew, is an answer the model does
    not give: it misses."""
    s = settings()
    k, by = series(smooth, flat_from=10.0)(1.0, 5.96, s, None)
    p = make_point(k, by, 5.96, 1.0, n_boot=30)
    v = cv.judge([Target("k0_10", 5.0, 0.5), Target("k0", 70.0, 5.0, 12.0),
                  Target("z_slope", 0.4, 0.02)], p, {}, s)
    k10, k12, zs = v["answers"]
    assert k10["miss"] and k10["above"] == K
    assert not k12["miss"] and k12["above"] == K
    assert zs["miss"] and "the model gives none" in zs["note"]
    assert v["verdict"] == "inconsistent" and v["dof"] == 0 and v["p_value"] is None


def test_answers_the_settings_cannot_measure_are_not_judged():
    s = settings(gammas=[10.0, 12.0])
    k, by = series(smooth)(1.0, 5.96, s, None)
    p = make_point(k, by, 5.96, 1.0, n_boot=30)
    v = cv.judge(targets() + [Target("gamma_c", 12.0, 1.0), Target("k0", 6.0, 1.0, 8.0)],
                 p, {}, s)
    notes = {r["answer"]: r for r in v["answers"]}
    for label in ("z_slope", "gamma_c", "k0(gamma = 8)"):
        assert "not measured" in notes[label]["note"] and not notes[label]["miss"]
    assert notes["k0_10"]["counted"] and v["dof"] == 1


def test_depinning_targets_use_the_scan_at_the_reading(monkeypatch, tmp_path):
    """gamma0 and depin_slope come from the depinning scan at the verified xi (stubbed
    here: thresholds 2 nbar^1.25), with the map's depinning settings."""
    monkeypatch.setattr(cv, "run_ensemble", series(smooth))
    seen = {}

    def scan(xi, d, nbars, out):
        seen.update(xi=xi, d=d, nbars=list(nbars))
        return [{"nbar": n, "gamma0": 2.0 * n**1.25, "gamma0_se": 0.02,
                 "gamma0_mean_field": 2.1 * n**1.3} for n in nbars]

    monkeypatch.setattr(cv, "run_depinning", scan)
    tg = targets() + [Target("gamma0", 2.0 * 1.2**1.25, 0.05, 1.2),
                      Target("depin_slope", 1.6, 0.05)]
    s = settings()
    m = synthetic_map()
    for p in m["points"]:
        p["answers"]["depin_slope"] = {"value": 1.6, "err": 0.05}
    dep = {xi: [{"nbar": 1.2, "gamma0": 2.0 * 1.2**1.25, "gamma0_se": 0.02}] for xi in XI}
    rd = cv.verify_rounds(tg, m, dep, s, tmp_path, rounds=1, log=lambda s: None)
    assert 1.2 in seen["nbars"] and seen["d"] == s.depin
    rows = {r["name"]: r for r in rd.verification["answers"]}
    assert rows["gamma0"]["pull"] == pytest.approx(0.0, abs=1e-9)
    assert rows["depin_slope"]["simulated"] == pytest.approx(1.25, abs=1e-9)
    assert rows["depin_slope"]["miss"]  # 1.25 against 1.6 +- 0.05


@pytest.mark.slow  # the model itself through the sweep machinery: ~30-60 s with the cluster
def test_verify_runs_the_model_at_small_L(tmp_path):
    mp = tmp_path / "map.json"
    mp.write_text(json.dumps(synthetic_map()))
    t = tmp_path / "t.toml"
    t.write_text("[k0_10]\nvalue = 5.0\nerr = 0.5\n[z_slope]\nvalue = 0.3\nerr = 0.05\n")
    out = tmp_path / "cal"
    assert calibrate_command(t, out=out, map_path=mp, verify=True, verify_L=16,
                             verify_seeds=2, verify_shakes=20, verify_gammas=[8.0, 10.0],
                             workers=1, n_boot=20) == 0
    v = json.loads((out / "calibration.json").read_text())["verification"]
    assert v["settings"]["L"] == 16 and v["settings"]["gammas"] == [8.0, 10.0]
    rows = {r["name"]: r for r in v["answers"]}
    assert "not measured" in rows["z_slope"]["note"]
    assert rows["k0_10"]["simulated"] is not None or rows["k0_10"].get("above") == 20
    assert list((out / "verify").glob("*.zarr"))


@pytest.mark.slow  # two real (tiny) sweeps with their clusters: 10-30 s
def test_two_sweeps_in_one_process(tmp_path):
    """--rounds runs a sweep per round in one process. dask.config.set deleted the
    defaults that importing distributed added inside it, and the second sweep failed
    (KeyError: 'comm'); in a fresh process, as the command runs."""
    import subprocess
    import sys

    code = ("import sys\nfrom tiheap.sweep.runner import run_sweep\n"
            "from tiheap.sweep.spec import parse_spec\n"
            "for i in range(2):\n"
            "    spec = parse_spec({'base': {'L': 8, 'shakes': 2}, 'axes': {'gamma': [6.0],"
            " 'seeds': [i]}}, source=sys.argv[1] + f'/s{i}.toml')\n"
            "    r = run_sweep(spec, store=sys.argv[1] + f'/s{i}.zarr', workers=1,"
            " progress=False)\n"
            "    assert not r.failed\n"
            "print('two sweeps')\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and "two sweeps" in r.stdout, r.stderr[-2000:]
