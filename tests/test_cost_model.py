"""The sweep's cost model (tiheap.progress.model, #27 item 1): what a run
costs from gamma, nbar, L, K and the avalanche's sweeps, fitted from what
finished tasks measured, checked against a recorded sweep.

tests/data/sweep_costs.jsonl is the cost log (``sweep --cost-log``) of the
issue's sweep (L = 128, K = 80, gamma = 6, 8, ..., 20, 8 seeds, 2 workers on
the 2-core machine, 2026-12-24, load average 4.5-8 from other work): one
line per finished task with its runs' flight steps and sweeps per shake, its
wall time per shake and in all. tests/data/sweep_costs_by_gamma.jsonl is the
same sweep as the plan before #27 cut it (4 tasks of 16 runs at two gammas
each; load 1-5), in the same form, taken from its store (per-shake series
flight_steps, sweeps and wall_s; a batched run's wall_s is its share of the
batch's shake). No Taichi, no Dask."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tiheap.params import Params
from tiheap.progress.model import PRIOR, CostModel, RunMeasurement, TaskMeasurement

DATA = Path(__file__).parent / "data" / "sweep_costs.jsonl"
DATA_BY_GAMMA = Path(__file__).parent / "data" / "sweep_costs_by_gamma.jsonl"


def recorded(path: Path = DATA) -> list[tuple[float, TaskMeasurement]]:
    """(seconds into the sweep it finished, measurement) of every recorded task."""
    out = []
    for line in path.read_text().splitlines():
        x = json.loads(line)
        if x["event"] != "task":
            continue
        runs = tuple(RunMeasurement(r["L"], r["gamma"], r["nbar"], r["dt"], r["alpha"],
                                    tuple(r["steps"]), tuple(r["sweeps"])) for r in x["runs"])
        out.append((x["t"], TaskMeasurement(runs, tuple(x["shake_wall"]), x["wall_s"],
                                            x["compiled"])))
    return out


def _params(r: RunMeasurement) -> Params:
    return Params(L=r.L, gamma=r.gamma, nbar=r.nbar, dt=r.dt, shakes=len(r.steps))


def test_the_recorded_sweep_is_the_issues() -> None:
    tasks = [m for _, m in recorded()]
    runs = [r for m in tasks for r in m.runs]
    assert len(runs) == 64 and {r.L for r in runs} == {128}
    assert sorted({r.gamma for r in runs}) == [6.0 + 2 * i for i in range(8)]
    assert {len(r.steps) for r in runs} == {80}


def test_fitted_model_predicts_recorded_tasks_it_was_not_fitted_on() -> None:
    """Fitted on every other recorded task (in the order they finished, so
    on both workers and over the whole sweep: the machine's load changed as
    it ran), the model predicts each of the others' wall time within 20% and
    their sum within 10%. (Their pieces hold one run of each gamma, so this
    does not test the gamma dependence: the next test does.)"""
    rec = [m for _, m in recorded()]
    fit_on, check = rec[0::2], rec[1::2]
    assert len(check) >= 3 and any(m.compiled for m in fit_on)
    model = CostModel.fit(fit_on)
    pred = np.array([model.task_cost([_params(r) for r in m.runs], compiles=m.compiled)
                     for m in check])
    real = np.array([m.wall_s for m in check])
    rel = np.abs(pred / real - 1)
    assert rel.max() < 0.20, (pred, real)
    assert abs(pred.sum() / real.sum() - 1) < 0.10


def test_the_model_knows_what_gamma_costs_in_tasks_cut_by_gamma() -> None:
    """tests/data/sweep_costs_by_gamma.jsonl: the same sweep as the old plan
    cut it (tasks of 16 runs at gamma 6-8, 10-12, 14-16, 18-20; two at a time,
    the first two, then the last two, each pair at one time and load). The
    model fitted on the other recording (another hour, another load, so
    seconds are not comparable across the two) predicts the ratio between the
    two tasks of each pair within 10%; a gamma-blind model (the old one) says
    1 for both, measured 1.40 and 1.11."""
    model = CostModel.fit([m for _, m in recorded()])
    tasks = [m for _, m in recorded(DATA_BY_GAMMA)]
    assert [sorted({r.gamma for r in m.runs}) for m in tasks] == \
        [[6.0, 8.0], [10.0, 12.0], [14.0, 16.0], [18.0, 20.0]]
    # Shakes 2..K: shake 1 of the first pair holds the compilation.
    real = [sum(m.shake_wall[1:]) for m in tasks]
    pred = [(len(m.shake_wall) - 1) * (model.seconds[0] + sum(model.run_shake_s(_params(r))
                                                              for r in m.runs))
            for m in tasks]
    for a, b in ((0, 1), (2, 3)):
        assert pred[b] / pred[a] == pytest.approx(real[b] / real[a], rel=0.10)
        assert abs(real[b] / real[a] - 1) > 0.10  # what a gamma-blind model misses


def test_the_prior_is_the_recorded_fit() -> None:
    """PRIOR says it is the fit of the recorded sweep: a run's predicted cost
    at every recorded gamma agrees with that fit within 10%."""
    fitted = CostModel.fit([m for _, m in recorded()], weight=1e-9)
    prior = CostModel.prior(1)
    for g in (6.0, 10.0, 14.0, 20.0):
        p = Params(L=128, gamma=g, shakes=80)
        assert prior.steps(p) == pytest.approx(fitted.steps(p), rel=0.1)
        assert prior.sweeps(p) == pytest.approx(fitted.sweeps(p), rel=0.1)
        assert prior.run_s(p) == pytest.approx(fitted.run_s(p), rel=0.1)


def test_steps_and_sweeps_grow_with_gamma_as_recorded() -> None:
    """Flight steps and sweeps per shake fitted on all recorded runs match
    each gamma's mean within 10%, and a run at gamma = 20 is predicted to
    cost well above one at gamma = 6 (the old model: the same)."""
    tasks = [m for _, m in recorded()]
    model = CostModel.fit(tasks)
    by_gamma: dict[float, list[RunMeasurement]] = {}
    for r in (r for m in tasks for r in m.runs):
        by_gamma.setdefault(r.gamma, []).append(r)
    for gamma, runs in by_gamma.items():
        p = _params(runs[0])
        steps = np.mean([np.mean(r.steps) for r in runs])
        sweeps = np.mean([np.mean(r.sweeps) for r in runs])
        assert model.steps(p) == pytest.approx(steps, rel=0.1), gamma
        assert model.sweeps(p) == pytest.approx(sweeps, rel=0.1), gamma
    p6, p20 = _params(by_gamma[6.0][0]), _params(by_gamma[20.0][0])
    assert model.run_s(p20) > 1.8 * model.run_s(p6)


def test_fit_recovers_known_coefficients_and_keeps_the_prior_where_blind() -> None:
    """Synthetic tasks made from known coefficients: the fit finds them (the
    prior weighs little against 40 tasks); nbar's exponent, which a sweep at
    one nbar cannot see, stays at the prior."""
    truth = CostModel(flight=(2.1, 0.8, 0.0), sweeps_coef=(3.0, 0.9, 0.0, 0.0),
                      seconds=(2e-3, 3e-8, 1e-8, 4e-9), task_s=PRIOR["task_s"], write_s=0.3,
                      compile_s=6.0)
    rng = np.random.default_rng(1)
    tasks = []
    for i in range(40):
        R = int(rng.integers(1, 9))
        ps = [Params(L=64, shakes=30, gamma=float(rng.uniform(5, 20))) for _ in range(R)]
        runs = []
        for p in ps:
            steps = np.maximum(1, np.round(truth.steps(p) * rng.uniform(0.7, 1.3, 30)))
            sweeps = np.maximum(1, np.round(truth.sweeps(p) * rng.uniform(0.7, 1.3, 30)))
            runs.append(RunMeasurement(p.L, p.gamma, p.nbar, p.dt, p.alpha(p.nbar),
                                       tuple(int(s) for s in steps),
                                       tuple(int(s) for s in sweeps)))
        c = truth.seconds
        wall = [c[0] + sum(r.L ** 2 * (c[1] + c[2] * r.steps[k] + c[3] * r.sweeps[k])
                           for r in runs) for k in range(30)]
        compiled = i < 2
        total = (truth.task_s + R * truth.write_s + (truth.compile_s if compiled else 0)
                 + sum(wall))
        tasks.append(TaskMeasurement(tuple(runs), tuple(wall), total, compiled))
    model = CostModel.fit(tasks)
    assert model.flight[:2] == pytest.approx(truth.flight[:2], abs=0.05)
    assert model.flight[2] == PRIOR["flight"][2]  # nbar = 1 everywhere: not seen
    assert model.sweeps_coef[1] == pytest.approx(truth.sweeps_coef[1], abs=0.05)
    assert model.seconds[2] == pytest.approx(truth.seconds[2], rel=0.1)
    assert model.seconds[3] == pytest.approx(truth.seconds[3], rel=0.2)
    assert model.write_s == pytest.approx(truth.write_s, rel=0.2)
    # The prior counts as one compiled task: with two measured, a third of it.
    assert model.compile_s == pytest.approx((PRIOR["compile_s"] + 2 * truth.compile_s) / 3,
                                            rel=0.1)
    p = Params(L=64, shakes=30, gamma=12.0)
    assert model.task_cost([p] * 4) == pytest.approx(truth.task_cost([p] * 4), rel=0.05)


def test_refit_moves_from_the_prior_towards_what_was_measured() -> None:
    prior = CostModel.prior(1)
    m = CostModel.prior(1)
    p = Params(L=128, shakes=80, gamma=10.0)
    K = 80
    slow = 3 * prior.run_shake_s(p) + prior.seconds[0]
    run = RunMeasurement(128, 10.0, 1.0, p.dt, p.alpha(1.0), (round(prior.steps(p)),) * K,
                         (round(prior.sweeps(p)),) * K)
    for _ in range(3):
        m.refit(TaskMeasurement((run,), (slow,) * K, K * slow + prior.task_s + prior.write_s,
                                False))
    assert len(m.measured) == 3
    assert 2.0 * prior.run_s(p) < m.run_s(p) < 3.2 * prior.run_s(p)
    # Two threads: the prior's seconds halve; the rest is the same.
    two = CostModel.prior(2)
    assert two.run_s(p) == pytest.approx(prior.run_s(p) / 2)
    assert math.isclose(two.steps(p), prior.steps(p))
