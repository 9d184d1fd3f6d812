"""The Taichi fields of R replica lattices, and their conversion to NumPy.

Every lattice field has a leading replica axis, shape (R, L, L): R
independent runs that share L and the numerical parameters but each have
their own seed, gamma and initial layer advance together in one kernel
launch. A single run is R = 1.

Density is held as integer mass quanta (`QUANTA_PER_GRAIN` per grain, i32):
hops and avalanche fluxes then move whole quanta, so total mass is conserved
exactly and atomic additions give the same bits in any order (float atomics
do not). Heights and velocities are f32.
"""

from __future__ import annotations

import math

import numpy as np
import taichi as ti
from taichi.lang.util import to_numpy_type

from .params import QUANTA_PER_GRAIN


class State:
    """Fields of R periodic L x L lattices. Kernels receive it as a template."""

    def __init__(self, L: int, R: int = 1, site_parallel: bool = False,
                 blocks: int | None = None) -> None:
        self.L = L
        self.R = R
        shape = (R, L, L)
        # Physical state: buffer 0 holds it between launches; an RK4 step reads
        # one buffer and writes the other (kernels/flight.py).
        self.nq = ti.field(ti.i32, shape)  # density in quanta
        self.h = ti.field(ti.f32, shape)  # height above the plate
        self.u = ti.field(ti.f32, shape)  # vertical velocity
        self.flying = ti.field(ti.i8, shape)  # 1 in flight, 0 resting on the plate
        self.h_alt = ti.field(ti.f32, shape)
        self.u_alt = ti.field(ti.f32, shape)
        self.flying_alt = ti.field(ti.i8, shape)
        # Per-shake bookkeeping.
        self.nbounce = ti.field(ti.i32, shape)  # bounces of this site this shake (RNG key)
        self.inc0 = ti.field(ti.i32, shape)  # hops of even steps, not yet in nq
        self.inc1 = ti.field(ti.i32, shape)  # hops of odd steps and of the launch
        # Work space: the avalanche's second buffer, the last good density.
        self.nq2 = ti.field(ti.i32, shape)
        self.nq_prev = ti.field(ti.i32, shape)  # density after the last good shake
        # The CPU schedules pipeline rows through small ring buffers, per row
        # block (padded rows for the stencils); the GPU schedule needs whole
        # stage fields instead. Each State gets only the ones it uses.
        nb = self.blocks = blocks or row_blocks(L)
        self.schedule: str | None = None  # set to force a schedule (tests, benchmarks)
        self.site_parallel = site_parallel
        self.threads = _threads()  # CPU threads: whether "rows" pays (simulation.kernel_schedule)
        if site_parallel:
            self.ua = ti.field(ti.f32, shape)
            self.ub = ti.field(ti.f32, shape)
            self.stage_fly = ti.field(ti.i8, shape)
        else:
            self.ring_u = ti.field(ti.f32, (R, nb, 8, L + 2))
            self.ring_s1 = ti.field(ti.f32, (R, nb, 4, L + 2))
            self.ring_s2 = ti.field(ti.f32, (R, nb, 4, L + 2))
            self.ring_s3 = ti.field(ti.f32, (R, nb, 4, L + 2))
            self.ring_fly = ti.field(ti.i32, (R, nb, 4, L))
            self.block_flying = ti.field(ti.i32, (R, nb))
            # Skipping resting blocks (flight._block): per block, the flying sites of
            # each buffer in all, in its first and in its last row; whether its
            # output buffer is known to be at rest; steps computed and skipped.
            self.blk_fly = ti.field(ti.i32, (R, 2, nb, 3))
            self.blk_clean = ti.field(ti.i32, (R, nb))
            self.blk_work = ti.field(ti.i32, (R, nb))
            self.blk_skip = ti.field(ti.i32, (R, nb))
            self.skip_rest = ti.field(ti.i32, ())  # 1: skip resting blocks (same bits)
            self.skip_rest[None] = 1
            # The avalanche's rows: quanta and densities of three rows (padded),
            # x-face fluxes of two rows, y-face fluxes of one; per block, the
            # steepest squared face slope (float32 bits) of the last two sweeps' inputs.
            self.av_q = ti.field(ti.i32, (R, nb, 4, L + 2))
            self.av_n = ti.field(ti.f32, (R, nb, 4, L + 2))
            self.av_fx = ti.field(ti.i32, (R, nb, 2, L))
            self.av_fy = ti.field(ti.i32, (R, nb, L + 2))
            self.av_m2 = ti.field(ti.i32, (R, 2, nb))
        # Per-row counters: each stays far below 2^31 even at L = 46340, and
        # summing rows on the host in int64 never overflows.
        rows = (R, L)
        self.row_bounces = ti.field(ti.i32, rows)
        self.row_hops = ti.field(ti.i32, rows)
        self.row_flying = ti.field(ti.i32, rows)
        self.row_mass = ti.field(ti.f64, rows)  # exact: integer sums < 2^53
        self.row_n2 = ti.field(ti.f64, rows)
        self.row_nmax = ti.field(ti.i32, rows)
        self.row_bad = ti.field(ti.i32, rows)
        # Per replica: what differs between replicas, and per-shake results.
        self.seed = ti.field(ti.u32, R)
        self.gamma = ti.field(ti.f32, R)
        # The initial layer in quanta: uniform on [init_lo, init_lo + init_span)
        # (`initial_quanta`), drawn in integer arithmetic only, so every device
        # gives the same bits (a float formula did not: see kernels/observe.py).
        self.init_lo = ti.field(ti.i32, R)
        self.init_span = ti.field(ti.i32, R)
        self.flying_count = ti.field(ti.i32, R)  # sites in the air after the last launch
        self.busy = ti.field(ti.i32, R)  # 1 while anything flies: gates the flight passes
        self.t_settle = ti.field(ti.f32, R)  # time of the last settling this shake
        self.steps_needed = ti.field(ti.i32, R)  # RK4 steps until the last settling
        self.rmax_max = ti.field(ti.f32, R)  # largest hop range this shake
        self.hop_key = ti.field(ti.u32, R)  # the shake's part of every hop's RNG key
        self.active = ti.field(ti.i32, R)  # 1 if a face is steeper than the stop slope
        self.relaxed = ti.field(ti.i32, R)  # 1 once a sweep found no steep face
        self.sweeps = ti.field(ti.i32, R)  # avalanche sweeps done this shake
        self.final_in_nq2 = ti.field(ti.i32, R)  # 1: relaxed with its result in nq2
        # Steepest squared face slope (float32 bits) of the last two sweeps' inputs,
        # by parity: each sweep's step comes from the one before (kernels/avalanche.py).
        self.av_m2bits = ti.field(ti.i32, (R, 2))
        # Batch totals the host polls (one scalar read per check, not R).
        self.flying_total = ti.field(ti.i32, ())
        self.unrelaxed = ti.field(ti.i32, ())
        # Model options the replicas share (Params.hop_rounding, .launch_hops); zero is
        # MODEL.md's reading: a fresh State runs the default model, `acquire` resets a reused one.
        self.hop_nearest = ti.field(ti.i32, ())  # 1: hop offsets rounded to the nearest site
        self.launch_still = ti.field(ti.i32, ())  # 1: the launch does not redistribute
        self._options = (False, True)  # what those two fields hold (host-side copy)

    def bytes_per_site(self) -> int:
        """Bytes of Taichi memory per lattice site: the sum over the (R, L, L) fields."""
        return sum(np.dtype(to_numpy_type(f.dtype)).itemsize for f in vars(self).values()
                   if isinstance(f, ti.Field) and f.shape == (self.R, self.L, self.L))

    def set_replicas(self, seeds, gammas, nbars, deltas) -> None:
        """What differs between replicas: one value of each per replica."""
        lo_span = [initial_quanta(nb, d) for nb, d in zip(np.ravel(nbars), np.ravel(deltas),
                                                           strict=True)]
        lo, span = (np.array(x, dtype=np.int64) for x in zip(*lo_span, strict=True))
        for f, v, dt in ((self.seed, seeds, np.uint32), (self.gamma, gammas, np.float32),
                         (self.init_lo, lo, np.int32), (self.init_span, span, np.int32)):
            a = np.asarray(v, dtype=dt).reshape(-1)
            if a.size != self.R:
                raise ValueError(f"{a.size} values for {self.R} replicas")
            f.from_numpy(a)

    def set_options(self, hop_nearest: bool = False, launch_hops: bool = True) -> None:
        """The model options every replica runs with (written only when they change)."""
        options = (bool(hop_nearest), bool(launch_hops))
        if options != self._options:
            self.hop_nearest[None] = int(options[0])
            self.launch_still[None] = int(not options[1])
            self._options = options

    # ---- NumPy views ------------------------------------------------------
    def n_numpy(self) -> np.ndarray:
        """Density in grains, (R, L, L) (float64: exact for every quantum)."""
        return self.nq.to_numpy().astype(np.float64) / QUANTA_PER_GRAIN

    def arrays(self) -> dict[str, np.ndarray]:
        """The physical state as NumPy arrays (n in grains, h, u), each (R, L, L)."""
        return {"n": self.n_numpy(), "h": self.h.to_numpy(), "u": self.u.to_numpy()}

    def set_nq(self, nq: np.ndarray) -> None:
        """Set the density quanta from an (R, L, L) array, or (L, L) when R = 1."""
        nq = np.asarray(nq)
        if nq.shape == (self.L, self.L) and self.R == 1:
            nq = nq[None]
        if nq.shape != (self.R, self.L, self.L):
            raise ValueError(f"density array has shape {nq.shape}, "
                             f"expected {(self.R, self.L, self.L)}")
        self.nq.from_numpy(nq.astype(np.int32))

    @property
    def skip(self) -> bool:
        """Whether the flight skips row blocks where nothing flies or can lift off
        (the same bits either way; on by default)."""
        return self.site_parallel is False and bool(self.skip_rest[None])

    @skip.setter
    def skip(self, on: bool) -> None:
        if not self.site_parallel:
            self.skip_rest[None] = int(bool(on))

    def skip_stats(self) -> dict[str, int | float]:
        """Row-block steps the flight computed and skipped since the State was made
        (or `reset_skip_stats`), and the fraction skipped, weighted by rows."""
        if self.site_parallel:
            return {"computed": 0, "skipped": 0, "fraction": 0.0}
        rows = np.diff(np.arange(self.blocks + 1) * self.L // self.blocks)
        work = self.blk_work.to_numpy().astype(np.int64)
        skip = self.blk_skip.to_numpy().astype(np.int64)
        total = float(((work + skip) * rows).sum())
        return {"computed": int(work.sum()), "skipped": int(skip.sum()),
                "fraction": float((skip * rows).sum()) / total if total else 0.0}

    def reset_skip_stats(self) -> None:
        if not self.site_parallel:
            self.blk_work.fill(0)
            self.blk_skip.fill(0)




def initial_quanta(nbar: float, delta: float) -> tuple[int, int]:
    """(lo, span) of the initial layer in quanta: the nearest quanta to
    nbar (1 - delta) and nbar (1 + delta) (float64, halves up) are lo and
    lo + span, and a site gets lo + floor(x24 span / 2^24) for its 24-bit
    uniform integer x24 (kernels/observe.init_layer), uniform on [lo, lo + span)."""
    lo = math.floor(float(nbar) * (1.0 - float(delta)) * QUANTA_PER_GRAIN + 0.5)
    hi = math.floor(float(nbar) * (1.0 + float(delta)) * QUANTA_PER_GRAIN + 0.5)
    return lo, hi - lo


def _threads() -> int:
    """CPU threads Taichi runs on (1 before tiheap.backend.init)."""
    from . import backend

    arch = backend.current()
    return max(1, (arch.threads if arch is not None else None) or 1)


def row_blocks(L: int) -> int:
    """Row blocks of the CPU flight: about 64 rows each (the three halo rows a
    block recomputes then cost ~5%), at most 256."""
    return max(1, min(256, L // 64))


# Taichi compiles a kernel once per distinct set of fields it is given, so a
# fresh State per run would recompile everything (seconds). Runs in one
# process (tests, sweep workers) therefore reuse released States of the same
# shape. The pool is bounded: released States beyond `POOL_BYTES` are evicted,
# least recently released first (the one just released always stays, so a
# worker running one big shape again and again keeps its compiled kernels).
#
# Dropping a State frees nothing by itself: Taichi places `ti.field`s in root
# SNode trees it never destroys. So a State is built with its fields in trees
# of its own (`_build`), and eviction destroys them, which gives the memory
# back (and makes Taichi recompile the kernels of the States still in use,
# once: a destroyed tree clears every compiled kernel).

#: Bytes of released States the pool keeps (Taichi memory, host or device).
POOL_BYTES = 1 << 30

#: Released States, least recently released first.
_pool: list[State] = []


def _key(state: State) -> tuple:
    return (state.L, state.R, state.site_parallel, state.blocks)


def nbytes(state: State) -> int:
    """Bytes of Taichi memory the fields of `state` hold."""
    return sum(int(np.prod(f.shape, dtype=np.int64)) * np.dtype(to_numpy_type(f.dtype)).itemsize
               for f in vars(state).values() if isinstance(f, ti.Field))


#: Taichi indexes a field with 32-bit integers: no field may hold more elements.
MAX_FIELD_ELEMENTS = 2**31 - 1


def estimate_nbytes(L: int, R: int = 1, site_parallel: bool = False,
                    blocks: int | None = None) -> int:
    """Bytes of Taichi memory `State(L, R, site_parallel, blocks)` takes, as
    `nbytes` counts them, without allocating anything (tests/test_device_memory.py
    checks it against built States: keep it in step with `State.__init__`)."""
    L, R = int(L), int(R)
    sites = R * L * L
    total = 42 * sites  # the (R, L, L) fields of every schedule (i32/f32 x 10, i8 x 2)
    if site_parallel:
        total += 9 * sites  # the GPU schedule's stages: ua, ub (f32), stage_fly (i8)
    else:
        nb = blocks or row_blocks(L)
        padded = L + 2
        total += 4 * R * nb * (8 * padded  # ring_u
                               + 3 * 4 * padded  # ring_s1, ring_s2, ring_s3
                               + 4 * L  # ring_fly
                               + 1 + 2 * 3 + 3  # block_flying, blk_fly, blk_clean/work/skip
                               + 2 * 4 * padded  # av_q, av_n
                               + 2 * L + padded + 2)  # av_fx, av_fy, av_m2
        total += 4  # skip_rest
    total += R * L * (5 * 4 + 2 * 8)  # the row counters: 5 of i32, row_mass and row_n2 f64
    total += R * 14 * 4  # the per-replica fields, 4 bytes each
    total += R * 2 * 4  # av_m2bits
    total += 4 * 4  # the batch totals and model options: flying_total ... launch_still
    return total


def largest_field(L: int, R: int = 1, site_parallel: bool = False,
                  blocks: int | None = None) -> int:
    """Elements of the largest field of `State(L, R, site_parallel, blocks)`:
    the (R, L, L) ones, but for a small L a CPU ring buffer (R, blocks, 8, L + 2)."""
    L, R = int(L), int(R)
    if site_parallel:
        return R * L * L
    return R * max(L * L, (blocks or row_blocks(L)) * 8 * (L + 2))


def check_fits(L: int, R: int, site_parallel: bool, arch, environ=None) -> None:
    """Refuse, with a `DeviceMemoryError` saying what to change, a State of R
    replicas of an L x L lattice that cannot be allocated on `arch` (a
    `backend.Architecture`):

    * on any arch, more elements in one field (`largest_field`: R L^2 but for
      a small L) than Taichi's 32-bit indices reach (MAX_FIELD_ELEMENTS);
    * on a GPU arch, fields (`estimate_nbytes`) beyond the usable device memory
      (`backend.usable_device_memory`: `backend.GPU_MEMORY_FRACTION` of the
      device's memory, or TIHEAP_GPU_MEMORY_GB, in GiB, where set; no cap
      where neither is known). The CPU backend has no cap.

    A pure function: `environ` defaults to os.environ."""
    from . import backend
    from .errors import DeviceMemoryError

    what = f"L = {L} x {R} replica{'s' if R != 1 else ''}"
    per_replica = largest_field(L, 1, site_parallel)
    if R * per_replica > MAX_FIELD_ELEMENTS:
        most = MAX_FIELD_ELEMENTS // per_replica
        raise DeviceMemoryError(
            f"{what} puts {R * per_replica:,} elements in one Taichi field, more than its "
            f"32-bit indices reach ({MAX_FIELD_ELEMENTS:,}): use at most {most:,} replica"
            f"{'s' if most != 1 else ''} per batch at this L, or a smaller L")
    usable, source = backend.usable_device_memory(arch, environ)
    if usable is None:
        return
    need = estimate_nbytes(L, R, site_parallel)
    if need <= usable:
        return
    device = f"{arch.name}: {arch.device}" if arch.device else arch.name
    raise DeviceMemoryError(
        f"{what} needs {backend.format_bytes(need)} of device memory; {device} has "
        f"{backend.format_bytes(usable)} usable ({source}): use a smaller L, fewer "
        f"replicas per batch, or --arch cpu")


def _build(L: int, R: int, site_parallel: bool, blocks: int | None) -> State:
    """A new State whose fields are in SNode trees of its own (`state._trees`),
    so that `_evict` can free them. Where Taichi's internals are not as this
    expects (another version), a plain State, whose memory is never freed."""
    from taichi._snode.fields_builder import FieldsBuilder
    from taichi.lang import impl

    rt = impl.get_runtime()
    if not (hasattr(impl, "_root_fb") and isinstance(getattr(rt, "unfinalized_fields_builder",
                                                              None), dict)):
        state = State(L, R, site_parallel, blocks)
        state._trees = None
        return state
    trees: list = []

    class Owned(FieldsBuilder):
        # Taichi finalises the root itself when State.__init__ first writes a
        # field; keep the tree it makes (it drops the root's trees).
        def finalize(self, raise_warning: bool = True):
            tree = super().finalize(raise_warning=False)
            trees.append(tree)
            return tree

    # Fields go to impl._root_fb, so that is swapped for the State's own
    # builder while it is made. The default root (with any fields others
    # declared and Taichi has not placed yet) is put back untouched after.
    saved = impl._root_fb
    saved_tb = rt.unfinalized_fields_builder.pop(saved, None)
    before = set(rt.unfinalized_fields_builder)
    impl._root_fb = Owned()
    try:
        state = State(L, R, site_parallel, blocks)
        rest = impl._root_fb  # Owned, or the root Taichi made after finalising it
        if not rest.finalized:
            if rest.empty:
                rt.unfinalized_fields_builder.pop(rest, None)
            else:
                trees.append(rest.finalize(raise_warning=False))
    except BaseException:
        for b in set(rt.unfinalized_fields_builder) - before:  # half-made builders
            rt.unfinalized_fields_builder.pop(b, None)
        for tree in trees:
            tree.destroy()
        raise
    finally:
        impl._root_fb = saved
        if saved_tb is not None:
            rt.unfinalized_fields_builder[saved] = saved_tb
    state._trees = trees
    return state


def _evict(state: State) -> None:
    """Free the Taichi memory of a released State; it must not be used again."""
    for tree in state._trees:
        if not tree.destroyed:
            tree.destroy()
    state._trees = []


def acquire(L: int, R: int = 1, site_parallel: bool = False, blocks: int | None = None) -> State:
    """A State for R replicas of an L x L lattice: a released one if there is one."""
    key = (L, R, site_parallel, blocks or row_blocks(L))
    for i in range(len(_pool) - 1, -1, -1):  # the most recently released first
        if _key(_pool[i]) == key:
            state = _pool.pop(i)
            state.set_options()  # the default model options until a user sets others
            return state
    return _build(L, R, site_parallel, blocks)


def release(state: State) -> None:
    """Give a State back for reuse; its contents are overwritten by the next
    user. Released States over `POOL_BYTES` are evicted, oldest first."""
    state.schedule = None
    state.skip = True
    _pool.append(state)
    over = sum(nbytes(s) for s in _pool) - POOL_BYTES
    for old in _pool[:-1]:
        if over <= 0:
            break
        if getattr(old, "_trees", None) is None:
            continue  # fields in Taichi's root: dropping it would free nothing
        _pool.remove(old)
        over -= nbytes(old)
        _evict(old)
