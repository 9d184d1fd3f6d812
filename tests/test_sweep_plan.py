"""The sweep driver's parts apart (#20 item 1): `plan.BatchPlan`, which tasks
are submitted first and which wait for a measured speed, without Dask; and
the names that lived in `runner` before the split, still importable there."""

from __future__ import annotations

from tiheap import progress as pg
from tiheap.params import Params
from tiheap.sweep import cluster, plan, runner
from tiheap.sweep.spec import RunSpec


def _runs(n: int, L: int, shakes: int) -> list[RunSpec]:
    return [RunSpec(f"r{i}", Params(L=L, shakes=shakes, seed=i), {"seed": i})
            for i in range(n)]


def _ran(group: list[RunSpec], site_shake_s: float) -> list[dict]:
    """The outcomes of a task that simulated `group` at `site_shake_s`."""
    work = sum(r.params.shakes * r.params.L ** 2 for r in group)
    return [{"status": "written", "wall_s": work * site_shake_s}] * len(group)


def test_runner_still_exports_what_moved() -> None:
    assert runner.DASK_CONFIG is cluster.DASK_CONFIG
    assert runner.WORKER_ENV is cluster.WORKER_ENV
    assert runner.local_cluster is cluster.local_cluster
    assert runner.client_kwargs is cluster.client_kwargs
    assert runner.bound_batches is plan.bound_batches
    assert runner.BATCH_BUDGET_S == plan.BATCH_BUDGET_S
    import tiheap.sweep as sweep

    assert sweep.run_sweep is runner.run_sweep and sweep.SweepResult is runner.SweepResult


def test_without_auto_batching_every_task_goes_first() -> None:
    runs = _runs(64, 128, 200)
    p = plan.BatchPlan(runs, 4, "cpu", 1, slots=2)
    assert [len(t) for t in p.first] == [4] * 16 and not p.held and p.n_tasks == 16
    assert p.after(p.first[0], _ran(p.first[0], 1e-9), idle=False) == []
    # GPU tasks are not cut by time: "auto" fills the two slots, nothing is held.
    p = plan.BatchPlan(runs, "auto", "cuda", None, slots=2)
    assert [len(t) for t in p.first] == [32, 32] and not p.held


def test_auto_batches_wait_for_a_measured_speed() -> None:
    # 64 runs of ~16 s each at the prior: 2 groups of 32 (2 slots), cut into 8s.
    runs = _runs(64, 128, 200)
    p = plan.BatchPlan(runs, "auto", "cpu", 1, slots=2, budget_s=180)
    assert [len(t) for t in p.first] == [8, 8] and p.n_tasks == 8
    assert [len(g) for _, g in p.held] == [8] * 6
    assert [r.run_id for t in p.first for r in t] + \
        [r.run_id for _, g in p.held for r in g] == [r.run_id for r in runs]
    # Measured 4x faster than the prior: what is held is put back together by
    # group and cut at that speed (16 and 32 runs, each under 180 s).
    first = p.first[0]
    cut = p.after(first, _ran(first, pg.SITE_SHAKE_S / 4), idle=False)
    assert [len(t) for t in cut] == [16, 32] and not p.held
    assert p.after(first, _ran(first, pg.SITE_SHAKE_S / 4), idle=True) == []


def test_without_a_measurement_a_slot_gets_one_prior_cut_piece() -> None:
    runs = _runs(64, 128, 200)
    p = plan.BatchPlan(runs, "auto", "cpu", 1, slots=2, budget_s=180)
    failed = [{"error": "boom"}] * 8
    assert [len(t) for t in p.after(p.first[0], failed, idle=False)] == [8]
    assert len(p.held) == 5
    # A task that failed as a whole measured nothing; with the cluster idle the
    # rest goes out at once, cut at the prior.
    assert [len(t) for t in p.after(p.first[1], None, idle=True)] == [8, 8, 8, 8, 8]
    assert not p.held


def test_the_budget_is_read_when_a_plan_is_made(monkeypatch) -> None:
    runs = _runs(64, 128, 200)
    monkeypatch.setattr(plan, "BATCH_BUDGET_S", 1e4)
    assert [len(t) for t in plan.BatchPlan(runs, "auto", "cpu", 1, slots=2).first] == [32, 32]
