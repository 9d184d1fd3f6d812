"""The shake loop: one `ShakeLoop` owns the state and drives the kernels, for
a single run (`Simulation`, its one-replica view) and for a batch of
replicas in one State (`tiheap.batch.Batch`, its R-replica view) alike.

Output, progress and checks are callbacks attached to the loop, each called
on its own schedule, and per-shake observables beyond the core columns are
observers (`tiheap.observers`), so the loop itself never grows special cases
(the shape of Oceananigans' Simulation/OutputWriter and py-pde's trackers).

Importing this module does not import Taichi: the kernels and the State
(which do) are imported in the functions that launch them, marked "Taichi"
below. So the sweep driver (which groups runs with `tiheap.batch`), the job
and `tiheap.Simulation` can be named, and the CLI can answer --help, without
starting Taichi.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Iterable, Sequence

import numpy as np

from . import backend
from .callbacks import Callback
from .errors import DataError, SimulationGuardError
from .kernels.args import KernelArgs
from .observers import CoarseningObserver, Observer, check_observers, observe_columns
from .params import N_SITE_MAX, QUANTA_PER_GRAIN, Params
from .records import CORE_COLUMNS, ShakeRecord, default_observe_every

# The record schema (ShakeRecord, SERIES_COLUMNS) is tiheap.records' and the
# callback protocol tiheap.callbacks': both need no Taichi, and nothing imports
# them from here any more.
__all__ = ["ShakeLoop", "Simulation", "advance", "kernel_schedule",
           "mass_quanta", "observe_replicas", "relax"]

#: RK4 steps per kernel launch of each flight schedule (kernels/flight.py);
#: the host checks `flying_total` after each launch. Steps after the last
#: landing are exact no-ops, so this changes only speed.
STEPS_PER_LAUNCH = {"rows": 4, "replicas": 64, "sites": 8}
#: Avalanche sweep pairs per host convergence check, per schedule (a
#: "replicas" task sweeps until its replica relaxes or the pairs run out).
SWEEP_PAIRS_PER_CHECK = {"rows": 4, "replicas": 256, "sites": 4}
#: Smallest L that a run with fewer replicas than threads spreads over the
#: threads ("rows"); below it a step is too short for the hand-off.
ROWS_MIN_L = 256


def relax(state, params: Params, pairs_per_check: int | None = None,
          on_pair=None, shake: int | None = None) -> np.ndarray:
    """Avalanche relaxation of every replica of `state` until each face slope
    is within the cutoff; returns the sweeps that changed something, per replica.

    Convergence is read back every `pairs_per_check` sweep pairs (default: the
    schedule's); sweeps after convergence are exact no-ops, so the result does
    not depend on it. `on_pair(quanta)`, if given, is called after every sweep
    pair with the current (R, L, L) density quanta.
    """
    from .kernels import avalanche  # Taichi (module docstring)

    p = params
    schedule = kernel_schedule(state)
    # Never more pairs between checks than max_sweeps allows, so the guard bites
    # where it says.
    per_check = pairs_per_check or min(SWEEP_PAIRS_PER_CHECK[schedule],
                                       -(-p.max_sweeps // 2))
    per_launch = 1 if on_pair is not None or schedule == "sites" else per_check
    args = KernelArgs.of(p).avalanche
    avalanche.reset(state)
    sweeps = 0
    while True:
        for _ in range(per_check // per_launch):
            if schedule == "replicas":
                avalanche.sweeps_replicas(state, per_launch, *args)
            elif schedule == "rows":
                avalanche.sweeps_rows(state, per_launch, sweeps, *args)
            else:
                avalanche.sweep_pair_sites(state, *args)
            sweeps += 2 * per_launch
            if on_pair is not None:
                on_pair(current_quanta(state))
        if state.unrelaxed[None] == 0:
            avalanche.finish(state)
            return state.sweeps.to_numpy().astype(np.int64)
        if sweeps >= p.max_sweeps:
            # A replica still unrelaxed has changed in every sweep so far.
            where = f"shake {shake}: " if shake is not None else ""
            unrelaxed = state.relaxed.to_numpy() == 0
            raise SimulationGuardError(
                f"{where}{_which(state, unrelaxed)}avalanche not converged after {sweeps} "
                f"sweeps (max_sweeps); steepest slopes remain above the cutoff",
                replica=_first(unrelaxed))


def current_quanta(state) -> np.ndarray:
    """The density quanta (R, L, L) during an avalanche: a replica that relaxed with
    its result in the second buffer has it there until `avalanche.finish`."""
    nq = state.nq.to_numpy()
    in2 = state.final_in_nq2.to_numpy() != 0
    if in2.any():
        nq[in2] = state.nq2.to_numpy()[in2]
    return nq


def _which(state, mask: np.ndarray) -> str:
    """'replicas 3, 7: ' for a batch (nothing for a single run)."""
    if state.R == 1:
        return ""
    idx = np.flatnonzero(mask)
    return f"replica{'s' if idx.size > 1 else ''} {', '.join(map(str, idx[:10]))}: "


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def advance(state, p: Params, k: int, lap=None) -> np.ndarray:
    """Shake number k of every replica of `state`: launch, flight and bounces
    until all settle, avalanche. Returns the RK4 steps each replica needed.

    `p` gives what the replicas share (the seed, gamma, nbar and delta of each
    are in the State). `lap(phase, since)`, if given, times the phases."""
    from .kernels import flight, observe  # Taichi (module docstring)

    lap = lap or (lambda phase, since: time.perf_counter())
    t0 = time.perf_counter()
    a = KernelArgs.of(p)
    state.set_options(a.hop_nearest, a.launch_hops)  # read by hop.rebound and hop.scatter
    observe.save_previous(state)
    flight.launch(state, k, *a.launch)
    t_launch = lap("launch", t0)
    step = 0
    max_steps = a.max_steps
    schedule = kernel_schedule(state)
    if schedule in ("rows", "sites"):
        per_launch = STEPS_PER_LAUNCH[schedule]  # unrolled: one compiled size
    else:  # no more steps between checks than max_flight_time allows (even: pairs)
        per_launch = min(STEPS_PER_LAUNCH[schedule], max(2, max_steps + max_steps % 2))
    kernel = {"rows": flight.steps_rows, "replicas": flight.steps_replicas,
              "sites": flight.steps_sites}[schedule]
    while state.flying_total[None] > 0:
        if step >= max_steps:
            flying = state.flying_count.to_numpy() > 0
            raise SimulationGuardError(
                f"shake {k}: {_which(state, flying)}flight still going after "
                f"t = {step * p.dt:g} U0/g (max_flight_time); nu or gamma may be too large",
                replica=_first(flying))
        kernel(state, per_launch // 2, step, *a.step)
        step += per_launch
    flight.land_hops(state)
    steps_taken = state.steps_needed.to_numpy().astype(np.int64)
    t_flight = lap("flight", t_launch)
    relax(state, p, shake=k)
    lap("avalanche", t_flight)
    return steps_taken


def kernel_schedule(state) -> str:
    """How the flight's steps and the avalanche's sweeps are cut into tasks
    (kernels/flight.py); all give the same bits, and `state.schedule`
    overrides the choice (tests, benchmarks):

    * "sites" on a GPU;
    * "rows" on a CPU when there are fewer replicas than threads and the
      lattice is large enough (L >= ROWS_MIN_L): every step and sweep is one
      parallel pass over the row blocks, so a single run uses every thread,
      at ~15 us of thread hand-off per pass;
    * "replicas" otherwise: a replica per task, all its steps or sweeps in
      it, no hand-off at all; batches spread their replicas over the threads.
"""
    if state.schedule:
        return state.schedule
    if state.site_parallel:
        return "sites"
    if state.R < state.threads and state.L >= ROWS_MIN_L:
        return "rows"
    return "replicas"


def mass_quanta(state) -> np.ndarray:
    """Total mass of each replica in quanta (int64, exact)."""
    from .kernels import observe  # Taichi (module docstring)

    observe.row_sums(state)
    return state.row_mass.to_numpy().sum(axis=1).astype(np.int64)


def observe_replicas(state, k: int, mass0: np.ndarray | None, steps: np.ndarray | None,
                     wall: float, observers: Sequence[Observer] = (),
                     params: Sequence[Params | None] | None = None) -> list[ShakeRecord]:
    """The record of shake k of every replica, after checking its guards.

    `mass0` is each replica's initial mass in quanta (None at k = 0). A guard
    that trips raises SimulationGuardError naming the (first) replica. Each of
    `observers` (tiheap.observers) that is due at k adds its columns, computed
    on the host from the replica's density quanta (`params[r]`, replica r's
    Params, is handed to it); the others add theirs as MISSING."""

    s = state
    mass_q = mass_quanta(s)
    n2 = s.row_n2.to_numpy().sum(axis=1)
    bad = s.row_bad.to_numpy().astype(np.int64).sum(axis=1)
    nmax_q = s.row_nmax.to_numpy().max(axis=1)
    drift = mass_q - (mass0 if mass0 is not None else mass_q)
    if bad.any():
        r = _first(bad > 0)
        a = {"n": s.n_numpy()[r], "h": s.h.to_numpy()[r], "u": s.u.to_numpy()[r]}
        mask = ~np.isfinite(a["h"]) | ~np.isfinite(a["u"]) | (a["n"] < 0)
        i, j = (int(x) for x in np.argwhere(mask)[0])
        raise SimulationGuardError(
            f"shake {k}: {_which(s, bad > 0)}{bad[r]} site(s) with NaN/inf height or velocity "
            f"or negative density, first at site ({i}, {j}): n = {a['n'][i, j]:g}, "
            f"h = {a['h'][i, j]:g}, u = {a['u'][i, j]:g}", replica=r)
    big = nmax_q > 0.9 * N_SITE_MAX * QUANTA_PER_GRAIN
    if big.any():
        r = _first(big)
        raise SimulationGuardError(
            f"shake {k}: {_which(s, big)}a site holds {nmax_q[r] / QUANTA_PER_GRAIN:.0f} grains, "
            f"close to the fixed-point limit of {N_SITE_MAX:.0f}", replica=r)
    if drift.any():
        r = _first(drift != 0)
        raise SimulationGuardError(
            f"shake {k}: {_which(s, drift != 0)}total mass changed by {drift[r]} quanta "
            f"(must be exactly 0)", replica=r)
    first = k == 0
    if not first:
        t_settle = s.t_settle.to_numpy()
        bounces = s.row_bounces.to_numpy().astype(np.int64).sum(axis=1)
        hops = s.row_hops.to_numpy().astype(np.int64).sum(axis=1)
        sweeps = s.sweeps.to_numpy()
        rmax_max = s.rmax_max.to_numpy()
    obs = observe_columns(observers, k, s.nq.to_numpy, params or [None] * s.R)
    records = []
    for r in range(s.R):
        mass = int(mass_q[r]) / QUANTA_PER_GRAIN
        ell = float(n2[r]) / mass if mass > 0 else 0.0
        records.append(ShakeRecord(
            obs[r],
            k=k, V=ell**3, l=ell, mass=mass, mass_drift=int(drift[r]),
            n_max=int(nmax_q[r]) / QUANTA_PER_GRAIN,
            flight_time=0.0 if first else float(t_settle[r]),
            flight_steps=0 if first else int(steps[r] if steps is not None else 0),
            bounces=0 if first else int(bounces[r]),
            hops=0 if first else int(hops[r]),
            sweeps=0 if first else int(sweeps[r]),
            rmax_max=0.0 if first else float(rmax_max[r]),
            wall_s=wall,
        ))
    return records


def _observe_every(every: int | None, L: int) -> int:
    if every is None:
        return default_observe_every(L)
    if isinstance(every, bool) or not isinstance(every, int) or every < 0:
        raise ValueError(f"observe_every must be an integer >= 0, got {every!r}")
    return every


class ShakeLoop:
    """The one shake loop, of R replicas in one State: `Simulation` (R = 1)
    and `tiheap.batch.Batch` are views of it.

    It owns the State (drawn from the pool, so kernels compile once per
    shape, and handed back on close), the shake counter, the guards (in
    `observe_replicas`), each replica's records, the observers (the default
    `CoarseningObserver` on Every(observe_every), then `observers`) and the
    callbacks, and times the phases of the loop. A view says what a callback
    gets as the record (`record`) and how records and densities look.
    """

    def __init__(self, params: Sequence[Params], callbacks: Iterable[Callback] = (),
                 observe_every: int | None = None,
                 observers: Iterable[Observer] = ()) -> None:
        params = tuple(params)
        self.observe_every = _observe_every(observe_every, params[0].L)
        self.observers: list[Observer] = [CoarseningObserver(self.observe_every),
                                          *observers]
        check_observers(self.observers)
        self._take_state(params)
        self._replica_params = params
        self.callbacks: list[Callback] = list(callbacks)
        self.k = 0
        self.error: BaseException | None = None
        from .kernels import observe  # Taichi (module docstring)

        observe.init_layer(self.state)
        observe.save_previous(self.state)
        self._mass0 = mass_quanta(self.state)
        self._good_k = 0
        self._records: list[list[ShakeRecord]] = [[r] for r in self._observe(0, None, None, 0.0)]

    def _take_state(self, params: Sequence[Params]) -> None:
        self.arch = backend.current() or backend.init("cpu")
        from . import state as _state  # Taichi (module docstring), after backend.init

        L, R, site_parallel = params[0].L, len(params), not self.arch.is_cpu
        _state.check_fits(L, R, site_parallel, self.arch)  # before Taichi fails to allocate
        self.state = _state.acquire(L, R, site_parallel=site_parallel)
        # Hand the fields back for reuse when this object is closed or dropped.
        self._finalizer = weakref.finalize(self, _state.release, self.state)
        self.state.set_replicas([p.seed for p in params], [p.gamma for p in params],
                                [p.nbar for p in params], [p.delta for p in params])
        #: Seconds spent per phase (launch, flight, avalanche, observe) so far;
        #: with `profile = True` the device is synchronised at phase boundaries.
        self.phase_seconds: dict[str, float] = {}
        self.profile = False

    # ---- shared API ---------------------------------------------------
    def add_callback(self, cb: Callback) -> None:
        self.callbacks.append(cb)

    def add_observer(self, obs: Observer) -> None:
        """Attach an observer; it observes from the next shake on (records made
        before lack its columns, which series.csv writes empty)."""
        check_observers([*self.observers, obs])
        self.observers.append(obs)

    @property
    def columns(self) -> tuple[str, ...]:
        """The record's columns in series.csv order: the core ones, then every
        observer's."""
        return CORE_COLUMNS + tuple(c for o in self.observers for c in o.columns)

    def observes(self, k: int) -> bool:
        """Whether shake k's record carries the coarsening observables."""
        return self.observers[0].due(k)

    def close(self) -> None:
        """Release the lattice fields for reuse by a later run of the same shape."""
        self._finalizer()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the loop -----------------------------------------------------
    def _observe(self, k: int, mass0, steps, wall: float) -> list[ShakeRecord]:
        return observe_replicas(self.state, k, mass0, steps, wall, self.observers,
                                self._replica_params)

    def _shake(self) -> list[ShakeRecord]:
        """One whole shake of every replica: launch, flight and bounces until all
        settle, avalanche; guards, records. Returns the replicas' records."""
        t0 = time.perf_counter()
        k = self.k + 1
        self._good_k = self.k
        steps = advance(self.state, self._replica_params[0], k, self._lap)
        t_aval = time.perf_counter()
        self.k = k
        recs = self._observe(k, self._mass0, steps,
                             (time.perf_counter() - t0) / len(self._records))
        self._lap("observe", t_aval)
        for r, rec in enumerate(recs):
            self._records[r].append(rec)
        return recs

    def _lap(self, phase: str, since: float) -> float:
        """Add the time since `since` to `phase_seconds[phase]`; returns now."""
        if self.profile:
            import taichi as ti  # Taichi (module docstring)

            ti.sync()  # GPU kernels are asynchronous: attribute time honestly
        now = time.perf_counter()
        self.phase_seconds[phase] = self.phase_seconds.get(phase, 0.0) + now - since
        return now

    def _drive(self, last: int, callbacks: Sequence[Callback]) -> None:
        """Shake up to shake `last`, calling each callback with (self, self.record)
        at the shakes its schedule says (k = 0 too, when starting there).

        Every callback's start comes first and its finish last, finish even when
        a shake or a callback fails; `self.error` is then what failed, so that
        writers can tell (e.g. no final.npz of a bad state)."""
        self.error = None
        for cb in callbacks:
            cb.start(self)
        try:
            if self.k == 0:
                for cb in callbacks:
                    if cb.due(0, last):
                        cb(self, self.record)
            while self.k < last:
                self._shake()
                for cb in callbacks:
                    if cb.due(self.k, last):
                        cb(self, self.record)
        except BaseException as e:
            self.error = e
            raise
        finally:
            first: BaseException | None = None
            for cb in callbacks:
                try:
                    cb.finish(self)
                except BaseException as e:  # noqa: BLE001 - re-raised below
                    first = first or e
            if first is not None and self.error is None:
                raise first  # a failing finish is the error when nothing else failed


def __getattr__(name: str):
    """`PooledLattices`, the older name of the loop's base (it was the state
    pool's part only), warns and answers `ShakeLoop`."""
    if name == "PooledLattices":
        import warnings

        warnings.warn("tiheap.simulation.PooledLattices is deprecated: use "
                      "tiheap.simulation.ShakeLoop", DeprecationWarning, stacklevel=2)
        return ShakeLoop
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class Simulation(ShakeLoop):
    """A run: parameters, lattice state, shake counter, attached callbacks and
    observers; the single-replica view of the shake loop.

    `Simulation(params)` starts Taichi on the CPU if nothing started it yet;
    call `tiheap.backend.init` first to choose another arch. The coarsening
    columns of the records are computed after the shakes k with
    k % observe_every == 0 (default `records.default_observe_every(L)`; 0: never)
    and are MISSING (None) in the others; `observers` (tiheap.observers) add
    their own columns. Callbacks are called with (sim, the latest record).
    """

    def __init__(self, params: Params, callbacks: Iterable[Callback] = (),
                 observe_every: int | None = None,
                 observers: Iterable[Observer] = ()) -> None:
        self.params = params
        super().__init__([params], callbacks, observe_every, observers)

    # ---- public API ---------------------------------------------------
    @property
    def records(self) -> list[ShakeRecord]:
        """The records of shakes 0..k."""
        return self._records[0]

    @property
    def record(self) -> ShakeRecord:
        """The latest record."""
        return self._records[0][-1]

    @property
    def mass0(self) -> int:
        """The initial mass in quanta."""
        return int(self._mass0[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """n (grains), h and u as (L, L) NumPy arrays."""
        return {name: a[0] for name, a in self.state.arrays().items()}

    def density(self) -> np.ndarray:
        """Density in grains, (L, L)."""
        return self.state.n_numpy()[0]

    def quanta(self) -> np.ndarray:
        """Density in mass quanta (int32, exact), (L, L)."""
        return self.state.nq.to_numpy()[0]

    def restore(self, nq: np.ndarray, k: int, records: list[ShakeRecord]) -> None:
        """Continue from a saved state: density quanta after shake k, and the
        records of shakes 0..k. The random stream needs nothing else: every
        draw is a hash of (seed, shake, site, bounce, packet)."""
        if len(records) != k + 1 or [r.k for r in records] != list(range(k + 1)):
            raise DataError(f"restore needs the records of shakes 0..{k}, got "
                            f"{len(records)} records; the run's series does not reach its "
                            f"checkpoint")
        from .kernels import observe  # Taichi (module docstring)

        self.state.set_nq(nq)
        observe.init_rest(self.state)
        self.k = k
        self._records[0] = list(records)
        self._mass0 = mass_quanta(self.state)
        observe.save_previous(self.state)
        self._good_k = k
        if self.mass0 != round(records[0].mass * QUANTA_PER_GRAIN):
            raise DataError(f"the checkpoint's density has a mass of "
                            f"{self.mass0 / QUANTA_PER_GRAIN:.6g} grains, the series' initial "
                            f"layer {records[0].mass:.6g}: they are not of one run (series.csv "
                            f"or the checkpoint was changed)")

    def last_good_state(self) -> tuple[int, np.ndarray]:
        """(k, density quanta) after the last shake that passed every guard."""
        return self._good_k, self.state.nq_prev.to_numpy()[0]

    def run(self, shakes: int | None = None) -> list[ShakeRecord]:
        """Advance to shake `shakes` (default: params.shakes), calling callbacks."""
        self._drive(self.params.shakes if shakes is None else shakes, self.callbacks)
        return self.records

    def shake(self) -> ShakeRecord:
        """One whole shake: launch, flight and bounces until all settle, avalanche."""
        return self._shake()[0]
