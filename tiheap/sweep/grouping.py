"""Which runs of a sweep share a task: batches of replicas where they pay.

Runs that differ only in seed, gamma, nbar and delta can be simulated as
replicas of one `tiheap.batch.Batch`: one kernel launch then serves all of
them, which removes the per-launch overhead that dominates small lattices
(see the README's performance section for the measurements behind the
numbers below). On large lattices a single run already fills the cores and
batching only costs memory and load balance, so "auto" leaves them alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..batch import batch_key
from .spec import RunSpec

#: "auto" batches runs with L at most this (larger ones run one per task).
AUTO_BATCH_MAX_L = 256
#: "auto" puts at most this many runs in one batch.
AUTO_BATCH_MAX_R = 64
#: No batch's lattice fields may take more than this.
BATCH_MAX_BYTES = 2 << 30
#: Bytes of the (R, L, L) fields of `tiheap.state.State` per site and replica
#: with the CPU schedules (tests/test_batch.py checks it against the fields).
BYTES_PER_SITE = 42
#: The same with the GPU schedule, whose whole-lattice stage fields (ua, ub:
#: f32; stage_fly: i8) add 9 B per site.
GPU_BYTES_PER_SITE = BYTES_PER_SITE + 9


def bytes_per_site(arch: str | None) -> int:
    """Lattice bytes per site and replica of a batch on `arch`.

    Only "cpu" runs the CPU schedules for sure; every other arch ("cuda",
    "vulkan", "metal", "gpu", which may fall back to the CPU, or unknown) is
    counted with the GPU schedule's fields, the larger.
    """
    return BYTES_PER_SITE if arch == "cpu" else GPU_BYTES_PER_SITE


def max_batch(L: int, arch: str | None) -> int:
    """The most replicas of an L x L lattice whose fields fit in BATCH_MAX_BYTES."""
    return max(1, BATCH_MAX_BYTES // (bytes_per_site(arch) * L * L))


def group_runs(runs: Sequence[RunSpec], batch: int | str, slots: int,
               arch: str | None = None) -> list[list[RunSpec]]:
    """Split `runs` into tasks: lists of runs that may share a batch.

    `batch` is the most runs per task ("auto": see AUTO_BATCH_*), `slots` the
    number of tasks the cluster runs at once; "auto" makes at least that many
    tasks per group of compatible runs so that every worker has work. Order
    within the sweep is kept as far as the grouping allows. No batch takes more
    than BATCH_MAX_BYTES of lattice fields on `arch` (see `bytes_per_site`;
    None counts the GPU schedule's).
    """
    groups: dict[tuple, list[RunSpec]] = {}
    for run in runs:
        groups.setdefault(batch_key(run.params), []).append(run)
    tasks: list[list[RunSpec]] = []
    for members in groups.values():
        L = members[0].params.L
        if batch == "auto":
            size = 1 if L > AUTO_BATCH_MAX_L else min(AUTO_BATCH_MAX_R,
                                                     math.ceil(len(members) / max(1, slots)))
        else:
            size = int(batch)
        size = max(1, min(size, max_batch(L, arch)))
        n_tasks = math.ceil(len(members) / size)
        # Nearly equal chunks: 10 runs in batches of at most 4 -> 4, 3, 3.
        bounds = [round(i * len(members) / n_tasks) for i in range(n_tasks + 1)]
        tasks.extend(members[a:b] for a, b in zip(bounds, bounds[1:], strict=False))
    return tasks
