"""The per-seed depinning scan: bisection, widening, journal replay, and one real run."""

from __future__ import annotations

import math

import pytest

from tiheap.analysis import mean_field_gamma0
from tiheap.experiments.depinning_scan import evaluate_runs, scan_thresholds


def fake_submit(thresholds, calls):
    """V(K)/V(0) = 1.2 above a known per-(nbar, seed) threshold, 1.0 below."""
    def submit(lists):
        out = []
        for runs in lists:
            calls.extend(runs)
            out.append([1.2 if r["gamma"] >= thresholds[(r["nbar"], r["seed"])] else 1.0
                        for r in runs])
        return out
    return submit


def test_recovers_per_seed_thresholds_and_their_scatter(tmp_path):
    th = {(1.0, 0): 1.8, (1.0, 1): 1.9, (1.0, 2): 2.0, (3.0, 0): 12.0, (3.0, 1): 12.0,
          (3.0, 2): 40.0}  # the last needs the bracket widened (1.5 x mean field = 17.8)
    calls: list = []
    rows = scan_thresholds([1.0, 3.0], [0, 1, 2], {"L": 8, "shakes": 5}, tol=0.01,
                           journal=tmp_path / "j.jsonl", submit=fake_submit(th, calls),
                           tasks=2)
    for row in rows:
        tol = 0.01 * mean_field_gamma0(row["nbar"])
        assert row["n_found"] == 3
        for s in row["per_seed"]:
            assert s["lo"] < th[(row["nbar"], s["seed"])] <= s["hi"] and s["hi"] - s["lo"] <= tol
        mean = sum(th[(row["nbar"], s)] for s in range(3)) / 3
        assert row["gamma0"] == pytest.approx(mean, abs=tol)
        assert row["gamma0_se"] >= row["seed_std"] / math.sqrt(3)
    assert rows[0]["seed_std"] == pytest.approx(0.1, abs=0.02)
    # A second scan with the same journal evaluates nothing again.
    again: list = []
    rows2 = scan_thresholds([1.0, 3.0], [0, 1, 2], {"L": 8, "shakes": 5}, tol=0.01,
                            journal=tmp_path / "j.jsonl", submit=fake_submit(th, again))
    assert again == [] and rows2 == rows


def test_a_journal_line_cut_short_is_evaluated_again(tmp_path):
    th = {(1.0, 0): 1.8}
    j = tmp_path / "j.jsonl"
    calls: list = []
    scan_thresholds([1.0], [0], {"L": 8}, tol=0.05, journal=j, submit=fake_submit(th, calls))
    n = len(calls)
    text = j.read_text()
    j.write_text(text[: len(text) - 10])  # the last line cut by a kill
    again: list = []
    scan_thresholds([1.0], [0], {"L": 8}, tol=0.05, journal=j, submit=fake_submit(th, again))
    assert len(again) == 1 and n > 1


def test_real_runs_depin_between_the_bounds():
    """A tiny real run: far below mean field nothing grows, far above it does."""
    lo, hi = evaluate_runs([{"L": 8, "shakes": 4, "gamma": 0.5 * mean_field_gamma0(1.0)},
                            {"L": 8, "shakes": 4, "gamma": 3.0 * mean_field_gamma0(1.0)}])
    assert lo < 1.1 <= hi


def test_mobile_criterion_reads_hops_and_brackets_at_the_runs_xi(tmp_path):
    """The "mobile" threshold comes from hops per site, with brackets relative to the
    mean field at the base's xi; one journal serves both criteria without re-running."""
    xi = 2.0
    mob, heap = 0.9, 1.3  # relative to mean field at xi: mass moves before heaps form

    def measure(r):
        mf = mean_field_gamma0(r["nbar"], xi=r["xi"])
        return {"ratio": 1.2 if r["gamma"] >= heap * mf else 1.0,
                "hops_per_site": 0.01 if r["gamma"] >= mob * mf else 0.0}

    def submit(lists):
        return [[measure(r) for r in runs] for runs in lists]

    base = {"L": 8, "shakes": 5, "xi": xi}
    j = tmp_path / "j.jsonl"
    rows_m = scan_thresholds([1.0, 2.0], [0], base, tol=0.01, criterion="mobile",
                             journal=j, submit=submit)
    rows_h = scan_thresholds([1.0, 2.0], [0], base, tol=0.01, criterion="heaps",
                             journal=j, submit=submit)
    for rm, rh in zip(rows_m, rows_h, strict=True):
        mf = mean_field_gamma0(rm["nbar"], xi=xi)
        assert rm["gamma0_mean_field"] == pytest.approx(mf)
        assert rm["gamma0"] == pytest.approx(mob * mf, abs=0.01 * mf)
        assert rh["gamma0"] == pytest.approx(heap * mf, abs=0.01 * mf)
    # Everything the mobile scan ran is in the journal with both measures.
    again: list = []
    scan_thresholds([1.0, 2.0], [0], base, tol=0.01, criterion="mobile", journal=j,
                    submit=lambda lists: again.extend(lists) or [])
    assert again == []
    with pytest.raises(ValueError, match="criterion"):
        scan_thresholds([1.0], [0], base, criterion="mass", submit=submit)


def test_real_runs_are_mobile_above_and_pinned_below():
    """A real run far above mean field keeps hopping over its last shakes; far below
    no mass ever moves (hops are exactly zero)."""
    from tiheap.experiments.depinning_scan import measure_runs

    lo, hi = measure_runs([{"L": 8, "shakes": 4, "gamma": 0.5 * mean_field_gamma0(1.0)},
                           {"L": 8, "shakes": 4, "gamma": 3.0 * mean_field_gamma0(1.0)}])
    assert lo["hops_per_site"] == 0.0 and lo["ratio"] == 1.0
    assert hi["hops_per_site"] > 0.1
