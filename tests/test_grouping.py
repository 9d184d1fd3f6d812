"""Which runs of a sweep share a batch (Taichi only to count the State's fields)."""

import pytest

from tiheap.params import Params
from tiheap.sweep.grouping import AUTO_BATCH_MAX_L, AUTO_BATCH_MAX_R, BATCH_MAX_BYTES, group_runs
from tiheap.sweep.spec import RunSpec


def runs(n: int, **base) -> list[RunSpec]:
    return [RunSpec(run_id=f"r{i}", params=Params(seed=i, gamma=5.0 + i % 3, **base),
                    coords={"seed": i}) for i in range(n)]


def sizes(tasks) -> list[int]:
    return [len(t) for t in tasks]


def test_auto_fills_every_slot_and_keeps_every_run():
    rs = runs(10, L=64)
    tasks = group_runs(rs, "auto", slots=2)
    assert sizes(tasks) == [5, 5]
    assert [r.run_id for t in tasks for r in t] == [r.run_id for r in rs]
    assert sizes(group_runs(rs, "auto", slots=4)) == [2, 3, 3, 2]
    assert sizes(group_runs(rs, "auto", slots=64)) == [1] * 10


def test_auto_leaves_large_lattices_alone_and_caps_the_batch():
    assert sizes(group_runs(runs(4, L=2 * AUTO_BATCH_MAX_L), "auto", slots=1)) == [1] * 4
    many = group_runs(runs(3 * AUTO_BATCH_MAX_R, L=16), "auto", slots=1)
    assert sizes(many) == [AUTO_BATCH_MAX_R] * 3


def test_explicit_batch_size_and_incompatible_runs():
    assert sizes(group_runs(runs(10, L=64), 4, slots=1)) == [3, 4, 3]
    assert sizes(group_runs(runs(10, L=64), 1, slots=1)) == [1] * 10
    mixed = runs(4, L=32) + runs(4, L=32, nu=2.0)
    tasks = group_runs(mixed, 8, slots=1)
    assert sizes(tasks) == [4, 4]
    assert all(len({r.params.nu for r in t}) == 1 for t in tasks)


@pytest.mark.parametrize("arch, schedule", [("cpu", None), ("cuda", "sites"),
                                            ("gpu", "sites"), (None, "sites")])
def test_memory_cap_counts_the_fields_of_the_schedule(pooled_state, arch, schedule) -> None:
    """A batch's lattice fields stay under BATCH_MAX_BYTES, counted from the
    State's real fields (the GPU schedule's stage fields included; an arch that
    may run either counts the larger): the cap's own number of runs fits in one
    task, one run more does not. A cap computed from the wrong bytes per site
    (e.g. the CPU's 42 on a GPU: 48 replicas at L = 1024, not 34) fails here."""
    per_site = pooled_state(8, schedule).bytes_per_site()
    L = 1024
    cap = BATCH_MAX_BYTES // (per_site * L * L)
    assert 1 < cap < 64
    assert sizes(group_runs(runs(cap, L=L), 64, slots=1, arch=arch)) == [cap]
    assert sorted(sizes(group_runs(runs(cap + 1, L=L), 64, slots=1, arch=arch))) == \
        [(cap + 1) // 2, (cap + 2) // 2]
    # 25 runs asked as one batch at L = 2048: nearly equal tasks under the cap.
    L = 2048
    cap = BATCH_MAX_BYTES // (per_site * L * L)
    tasks = sizes(group_runs(runs(25, L=L), 25, slots=1, arch=arch))
    assert max(tasks) <= cap and len(tasks) == -(-25 // cap) and max(tasks) - min(tasks) <= 1
