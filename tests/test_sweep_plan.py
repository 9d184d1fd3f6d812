"""The sweep driver's plan (#27 item 2), without Dask: `plan.BatchPlan` cuts
"auto" work into pieces of about equal estimated cost, the costliest first,
at least as many as the free slots, never more than a fair share each; holds
the rest and cuts it again at the refitted model; and its ETA. Also the
names that lived in `runner` before the split, and the removed
BATCH_BUDGET_S (#28), which is now an error to read or set."""

from __future__ import annotations

import pytest

from tiheap.params import Params
from tiheap.progress.model import CostModel
from tiheap.sweep import cluster, plan, runner
from tiheap.sweep.spec import RunSpec

GAMMAS = [6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0]


def _runs(n: int, L: int, shakes: int) -> list[RunSpec]:
    return [RunSpec(f"r{i}", Params(L=L, shakes=shakes, seed=i), {"seed": i})
            for i in range(n)]


def _sweep64() -> list[RunSpec]:
    """The issue's sweep: L = 128, K = 80, gamma = 6..20, 8 seeds (gamma-major)."""
    return [RunSpec(f"g{g:g}s{s}", Params(L=128, shakes=80, gamma=g, seed=s),
                    {"gamma": g, "seed": s}) for g in GAMMAS for s in range(8)]


def _ran(model: CostModel, group: list[RunSpec], speed: float = 1.0,
         compiled: bool = False) -> list[dict]:
    """Outcomes of a task of `group` that ran `speed` times the model's seconds,
    with each run's steps and sweeps as the model predicts them."""
    K = group[0].params.shakes
    shake = sum(model.run_shake_s(r.params) for r in group) + model.seconds[0]
    wall = model.task_s + len(group) * model.write_s + K * shake * speed
    return [{"status": "written", "wall_s": wall,
             "cost": {"steps": [round(model.steps(r.params))] * K,
                      "sweeps": [round(model.sweeps(r.params))] * K,
                      "shake_wall": [shake * speed] * K, "compiled": compiled}}
            for r in group]


def test_runner_still_exports_what_moved_and_the_budget_is_gone() -> None:
    assert runner.DASK_CONFIG is cluster.DASK_CONFIG
    assert runner.WORKER_ENV is cluster.WORKER_ENV
    assert runner.local_cluster is cluster.local_cluster
    assert runner.client_kwargs is cluster.client_kwargs
    import tiheap.sweep as sweep

    assert sweep.run_sweep is runner.run_sweep and sweep.SweepResult is runner.SweepResult
    # #28: setting runner.BATCH_BUDGET_S silently changed nothing; now reading or
    # setting it (or plan's) is an error that names the replacement.
    for mod in (runner, plan):
        with pytest.raises(AttributeError, match="TASK_BUDGET_S"):
            mod.BATCH_BUDGET_S  # noqa: B018
        with pytest.raises(AttributeError, match="setting it would change nothing"):
            mod.BATCH_BUDGET_S = 1e4
        assert "BATCH_BUDGET_S" not in vars(mod)
    with pytest.raises(AttributeError, match="BatchPlan"):
        runner.bound_batches  # noqa: B018
    with pytest.raises(AttributeError, match="has no attribute 'nothing'"):
        plan.nothing  # noqa: B018


def test_without_auto_batching_every_task_goes_first_costliest_first() -> None:
    runs = _sweep64()
    p = plan.BatchPlan(runs, 4, "cpu", 1, slots=2)
    assert [len(t) for t in p.first] == [4] * 16 and not p.held and p.n_tasks == 16
    costs = [p.model.task_cost([r.params for r in t]) for t in p.first]
    assert costs == sorted(costs, reverse=True) and costs[0] > 1.5 * costs[-1]
    assert p.after(p.first[0], None, free=2) == []
    # GPU tasks: "auto" fills the two slots, nothing is held.
    p = plan.BatchPlan(runs, "auto", "cuda", None, slots=2)
    assert [len(t) for t in p.first] == [32, 32] and not p.held


def test_auto_pieces_are_cut_by_cost_and_none_holds_more_than_a_fair_share() -> None:
    runs = _sweep64()
    model = CostModel.prior(1)
    p = plan.BatchPlan(runs, "auto", "cpu", 1, slots=2, model=model)
    pieces = p.first + p.held
    assert len(p.first) == 2 and p.n_tasks == 2 * plan.PIECES_PER_SLOT
    # Every run once; one lattice shape (the same count in every piece).
    assert sorted(r.run_id for t in pieces for r in t) == sorted(r.run_id for r in runs)
    assert {len(t) for t in pieces} == {8}
    # By cost, not by count of gammas: each piece's estimate within 5% of the mean,
    # though a run at gamma = 20 costs about twice one at 6.
    cost = {r.run_id: model.run_s(r.params) for r in runs}
    assert cost["g20s0"] > 1.5 * cost["g6s0"]
    est = [sum(cost[r.run_id] for r in t) for t in pieces]
    mean = sum(est) / len(est)
    assert max(est) < 1.05 * mean and min(est) > 0.95 * mean
    total = sum(cost.values())
    assert max(est) <= total / 2  # a fair share of the estimated work on 2 slots
    # The old plan's failure: the 32 runs at gamma 14-20 in one task.
    assert all(len({r.params.gamma for r in t} & {14.0, 16.0, 18.0, 20.0}) < 8 for t in pieces)
    # The held pieces are the costliest first.
    held = [p.piece_cost(t) for t in p.held]
    assert held == sorted(held, reverse=True)


def test_held_work_is_cut_again_at_the_refitted_model_for_the_free_slots() -> None:
    runs = _sweep64()
    p = plan.BatchPlan(runs, "auto", "cpu", 1, slots=2)
    before = p.total_cost()
    first = p.first[0]
    # The task took 3x the prior's estimate: the refitted model says so...
    got = p.after(first, _ran(p.model, first, speed=3.0), free=1)
    assert p.last_measurement is not None and len(got) == 1
    assert p.total_cost() + p.piece_cost(got[0]) > 2.0 * before * 5 / 6
    # ... and nothing is appended to a running task: one piece per free slot.
    assert [len(t) for t in got] == [8]
    assert p.after(p.first[1], None, free=0) == []  # no free slot: nothing out
    # At the end of the work, at least as many pieces as free slots: the last
    # runs held are split rather than leaving a slot idle.
    while len(p.held) > 1:
        p.take(1)
    (last,) = p.held
    out = p.take(2)
    assert len(out) == 2 and sum(map(len, out)) == len(last) and not p.held


def test_a_failed_task_measures_nothing() -> None:
    runs = _runs(6, 16, 10)
    group = runs[:3]
    good = _ran(CostModel.prior(1), group)
    assert plan.measurement(group, good) is not None
    assert plan.measurement(group, None) is None
    assert plan.measurement(group, good[:2] + [{"run_id": "r2", "error": "x"}]) is None
    assert plan.measurement(group, [o | {"batch_error": "x"} for o in good]) is None
    assert plan.measurement(group, [{"status": "exists", "wall_s": 0.0}] * 3) is None
    m = plan.measurement(group, [{"status": "exists", "wall_s": 0.0}] + good[1:])
    assert len(m.runs) == 2  # a run that was complete already did no work


def test_eta_places_held_pieces_on_the_slot_that_frees_first() -> None:
    runs = _sweep64()
    p = plan.BatchPlan(runs, "auto", "cpu", 1, slots=2)
    est = [p.piece_cost(t, started=True) for t in p.first]
    held = sorted((p.piece_cost(t) for t in p.held), reverse=True)
    # At the start: each slot's task, then 3 of the 6 held pieces per slot.
    eta = p.eta([plan.Running(t, 0.0, 0.0) for t in p.first])
    assert eta == pytest.approx(max(est) + sum(held[0::2]), rel=0.01)
    # Queued (not started) tasks count whole.
    assert p.eta([plan.Running(t, None) for t in p.first]) == pytest.approx(eta, rel=0.01)
    # A task that reports half of its shakes done has about half of its
    # shakes' part left (no rate between reports yet: the model's).
    t = p.first[0]
    writes = len(t) * p.model.write_s
    shakes_part = p.model.task_cost([r.params for r in t]) - p.model.task_s - writes
    assert p.remaining(plan.Running(t, 30.0, 0.5)) == \
        pytest.approx(shakes_part / 2 + writes, rel=0.01)
    # Its reports over 30 s say it goes at half the model's speed: the rest is
    # believed twice as long; over 5 s, a quarter of that.
    slow = 1 / (2 * shakes_part)
    assert p.remaining(plan.Running(t, 30.0, 0.5, slow, 30.0)) == \
        pytest.approx(shakes_part + writes, rel=0.01)
    assert p.remaining(plan.Running(t, 30.0, 0.5, slow, 5.0)) == \
        pytest.approx(shakes_part / 2 * 1.25 + writes, rel=0.01)
    # Still compiling (nothing reported): its shakes and writes are all ahead.
    assert p.remaining(plan.Running(t, 1e3, 0.0)) == \
        pytest.approx(shakes_part + writes, rel=0.01)
    # Both tasks that slow: what has not started is believed twice as long too
    # (the machine is busier than when the model was fitted).
    both = p.eta([plan.Running(t, 30.0, 0.5, slow, 30.0) for t in p.first])
    assert both == pytest.approx(shakes_part + writes + 2 * sum(held[0::2]), rel=0.02)
    # The next wave has just started and nothing has reported a rate yet: the
    # speed last seen stays the guess, for the new tasks and what is held.
    fresh = p.eta([plan.Running(t, 1.0, 0.0) for t in p.first])
    starting = p.remaining(plan.Running(t, 1.0, 0.0))  # compilation included
    assert fresh == pytest.approx(2 * starting + 2 * sum(held[0::2]), rel=0.02)


def test_small_runs_stay_in_batches_one_piece_per_slot() -> None:
    """Batching still pays (#27): where pieces would cost little more than a
    task's start, "auto" cuts only as many as there are slots."""
    runs = _runs(30, 16, 10)
    p = plan.BatchPlan(runs, "auto", "cpu", 1, slots=2)
    assert [len(t) for t in p.first] == [15, 15] and not p.held
    # 300 times the shakes: 6 pieces of 5 runs, each worth MIN_PIECE_TASKS starts.
    p = plan.BatchPlan(_runs(30, 16, 3000), "auto", "cpu", 1, slots=2)
    sizes = [len(t) for t in p.first + p.held]
    assert 2 < len(sizes) <= 2 * plan.PIECES_PER_SLOT and sum(sizes) == 30
    assert min(p.model.run_s(r.params) * len(t) for t in p.first for r in t[:1]) >= \
        plan.MIN_PIECE_TASKS * p.model.task_s * 0.7
