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
