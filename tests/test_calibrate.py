"""`tiheap calibrate`: readings recovered from answers, on synthetic maps and on real runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiheap.errors import UserError
from tiheap.experiments.calibrate import (
    DCHI2,
    Target,
    calibrate,
    read_targets,
    refine_spec,
)
from tiheap.experiments.readings_map import ANSWERS, _value, grain_diameter, point_answers

NB = (0.5, 0.75, 1.0, 1.25, 1.5)
XI = (2.98, 4.21, 5.96, 8.43, 11.9)


def truth_answers(nb: float, xi: float) -> dict[str, float | None]:
    """Smooth, invertible answers of (nbar, ln xi); gamma_c exists only for thin layers."""
    lx = math.log(xi)
    return {"z_slope": 0.3 + 0.4 * (1.0 - nb) + 0.2 * (lx - math.log(5.96)),
            "z_intercept": -1.0 - 0.5 * lx + 0.8 * nb,
            "k0_10": 5.0 + 3.0 * (nb - 1.0) ** 2 + 2.0 * lx,
            "gamma_c": 8.0 + 10.0 * nb if nb < 1.0 else None,
            "depin_slope": 1.6 + 0.02 * lx}


def synthetic_map(err: float = 0.01) -> dict:
    pts = []
    for xi in XI:
        for nb in NB:
            a = truth_answers(nb, xi)
            pts.append({"xi": xi, "nbar": nb, "gammas": [{"gamma": 20.0}],
                        "answers": {n: {"value": v, "err": None if v is None else err}
                                    for n, v in a.items()}})
    return {"points": pts, "K": 60}


def _dchi2_at(c, nb: float, xi: float) -> float:
    i = int(np.argmin(np.abs(np.log(c.xi) - math.log(xi))))
    j = int(np.argmin(np.abs(c.nbar - nb)))
    return float(c.chi2[i, j] - c.best["chi2"])


def test_recovers_a_reading_on_the_grid_and_between_grid_points():
    m = synthetic_map()
    for nb, xi in ((1.0, 5.96), (0.8, 5.0)):
        a = truth_answers(nb, xi)
        tg = [Target(n, a[n], 0.02) for n in ("z_slope", "z_intercept", "k0_10")]
        c = calibrate(tg, m)
        assert c.best["nbar"] == pytest.approx(nb, abs=0.05)
        assert c.best["xi"] == pytest.approx(xi, rel=0.08)
        assert _dchi2_at(c, nb, xi) <= DCHI2["1sigma"]
        r = c.regions["2sigma"]
        assert r["nbar"][0] <= nb <= r["nbar"][1] and r["xi"][0] <= xi * 1.03
        assert r["cells"] < 0.2 * r["of"]  # informative, not the whole map
        # The answers not given are predicted at the best reading.
        assert c.predicted["depin_slope"]["value"] == pytest.approx(
            truth_answers(nb, xi)["depin_slope"], abs=0.01)


def test_larger_errors_give_larger_regions():
    m = synthetic_map()
    a = truth_answers(1.0, 5.96)
    sizes = [calibrate([Target(n, a[n], e) for n in ("z_slope", "k0_10")], m)
             .regions["1sigma"]["cells"] for e in (0.01, 0.05, 0.2)]
    assert sizes[0] < sizes[1] < sizes[2]


def test_gamma_c_is_censored_where_the_map_found_none():
    """A target gamma_c above the map's largest gamma agrees with 'none found'; one
    well below it points to the thin layers where gamma_c exists."""
    m = synthetic_map()
    c_high = calibrate([Target("gamma_c", 25.0, 1.0)], m)
    # Where the map found none (nbar >= 1, and half a cell towards 0.75) costs nothing.
    assert c_high.regions["1sigma"]["nbar"][0] > 0.8
    c_low = calibrate([Target("gamma_c", 14.0, 0.3)], m)
    assert c_low.best["nbar"] == pytest.approx(0.6, abs=0.06)


def test_refine_spec_when_the_region_reaches_the_edge():
    m = synthetic_map()
    a = truth_answers(0.5, 11.9)  # the map's corner
    c = calibrate([Target(n, a[n], 0.3) for n in ("z_slope", "k0_10")], m)
    assert "nbar_min" in c.edges and "xi_max" in c.edges
    spec = refine_spec(c)
    assert "nbar = [0.25, 0.5" in spec and "[axes]" in spec


def test_targets_file_errors_are_one_line(tmp_path):
    p = tmp_path / "t.toml"
    for text, msg in (('[zz]\nvalue = 1\nerr = 1\n', "unknown answer"),
                      ('[z_slope]\nvalue = 1\nerr = 0\n', "err must be > 0"),
                      ('[z_slope]\nvalue = "a"\nerr = 1\n', "finite number"),
                      ('[k0]\nvalue = 5\nerr = 1\n', "gamma"),
                      ('[map]\npath = "x.json"\n', "no targets"),
                      ('z_slope = [\n', "cannot read")):
        p.write_text(text)
        with pytest.raises(UserError, match=msg):
            read_targets(p)
    with pytest.raises(UserError, match="does not exist"):
        read_targets(tmp_path / "none.toml")
    p.write_text('[k0]\ngamma = 12\nvalue = 6.8\nerr = 0.3\n[map]\npath = "m.json"\n')
    t, mp = read_targets(p)
    assert t == [Target("k0", 6.8, 0.3, 12.0)] and mp == tmp_path / "m.json"


@pytest.mark.slow  # 30 s of real runs; the synthetic-map tests above stay in the default suite
def test_recovers_a_known_reading_from_real_runs_at_small_L():
    """The model itself, at L = 32: a 3 x 3 map (nbar 0.8, 1, 1.2; xi 4, 6, 9; 3 seeds)
    and targets measured at nbar = 1, xi = 6 on 8 seeds the map did not use. The known
    reading must lie inside the 2-sigma region, and the region must exclude part of
    the map. At this size the map is noisy (z(10) = 2.5 +- 0.5 from 3 seeds against
    1.65 from 8) and the region is wide: 83% of the map when this was written; the
    informative check is the L = 128 one in docs/results/map/. The targets are z_slope
    and k0_10: z_intercept belongs to the same line as z_slope (anti-correlated), and
    counting both as independent made the region too small (delta chi^2 = 7.5)."""
    from tiheap.batch import Batch
    from tiheap.params import Params

    L, K, G = 32, 30, (6.0, 8.0, 10.0, 12.0)
    k = np.arange(K + 1.0)

    def runs(xi, nb, seeds):
        ps = [Params(L=L, shakes=K, xi=xi, nbar=nb, gamma=g, seed=s) for g in G for s in seeds]
        V = np.array([[r.V for r in rec] for rec in Batch(ps).run()])
        return {g: V.reshape(len(G), len(seeds), K + 1)[i] for i, g in enumerate(G)}

    pts = []
    for xi in (4.0, 6.0, 9.0):
        for nb in (0.8, 1.0, 1.2):
            a = point_answers(k, runs(xi, nb, range(3)), n_boot=20)
            a |= {"xi": xi, "nbar": nb, "grain_diameter_mm": grain_diameter(xi)}
            a["answers"] = {n: dict(zip(("value", "err"), _value(a, n), strict=True))
                            for n in ANSWERS}
            pts.append(a)
    truth = point_answers(k, runs(6.0, 1.0, range(100, 108)), n_boot=20)
    tg = []
    for n in ("z_slope", "k0_10"):
        v, e = _value(truth, n)
        assert v is not None and e, n
        tg.append(Target(n, v, e))
    c = calibrate(tg, {"points": pts, "K": K})
    assert _dchi2_at(c, 1.0, 6.0) <= DCHI2["2sigma"]
    assert c.regions["2sigma"]["cells"] < 0.95 * c.regions["2sigma"]["of"]


def test_censored_gamma_c_is_never_interpolated_as_a_number():
    """gamma_c = 10 for nbar <= 0.75, none found up to 20 for nbar >= 1: between them
    no reading has a gamma_c of 15. Interpolating 'none' as the number 20 (as calibrate
    did before) put a gamma_c of 15 half-way and fitted a target of 15 +- 0.5 there
    with chi^2 ~ 0; censored, the best chi^2 is that of 10 or of 'above 20', 5 / 0.5
    squared = 100."""
    from tiheap.experiments.calibrate import _field, _mesh, map_points, point_state

    m = synthetic_map()
    for p in m["points"]:
        p["answers"]["gamma_c"] = ({"value": 10.0, "err": 0.01} if p["nbar"] <= 0.75
                                   else {"value": None, "err": None})
    c = calibrate([Target("gamma_c", 15.0, 0.5)], m)
    assert c.best["chi2"] == pytest.approx(100.0, rel=0.01)
    pts = map_points(m)
    f = _field(_mesh(np.array([p["nbar"] for p in pts]), np.log([p["xi"] for p in pts])),
               [point_state(p, Target("gamma_c", 0.0, 1.0), None) for p in pts])
    v = f.value[np.isfinite(f.value)]
    assert np.allclose(v, 10.0)  # numbers only among the corners that have one
    assert f.censored.any() and np.allclose(f.bound[f.censored], 20.0)
    assert not (f.censored & np.isfinite(f.value)).any()
    # the boundary sits half way: censored once the censored corners weigh >= 1/2
    j = np.argmin(np.abs(c.nbar - 0.9))
    assert f.censored[:, j].all()
    assert np.isfinite(f.value[:, np.argmin(np.abs(c.nbar - 0.85))]).all()


def test_a_point_off_the_rectangle_is_used():
    """Points outside the map's rectangle (a line of extra nbar, a verified reading)
    enter the interpolation; before, calibrate left them out."""
    m = synthetic_map()
    a = truth_answers(0.875, 5.0) | {"z_slope": 0.9}  # the model is not smooth there
    extra = {"xi": 5.0, "nbar": 0.875, "gammas": [{"gamma": 20.0}],
             "answers": {n: {"value": v, "err": None if v is None else 0.01}
                         for n, v in a.items()}}
    tg = [Target("z_slope", 0.9, 0.02)]
    c = calibrate(tg, m | {"points": m["points"] + [extra]})
    assert c.best["nbar"] == pytest.approx(0.875, abs=0.02)
    assert c.best["xi"] == pytest.approx(5.0, rel=0.03) and c.best["chi2"] < 0.5
    assert (0.875, 5.0, False) in c.points
