"""The shake loop: one `Simulation` owns the state and drives the kernels.

Output, progress and checks are callbacks attached to the simulation, each
called on its own schedule, so the loop itself never grows special cases
(the shape of Oceananigans' Simulation/OutputWriter and py-pde's trackers).
"""

from __future__ import annotations

import math
import time
import weakref
from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np

from . import backend
from .errors import SimulationGuardError
from .params import QUANTA_PER_GRAIN, Params

#: RK4 steps per kernel launch (unrolled); the host checks `flying_count`
#: after each launch. Steps after the last landing are exact no-ops.
STEPS_PER_LAUNCH = 8
#: Avalanche sweep pairs per host convergence check.
SWEEP_PAIRS_PER_CHECK = 4


@dataclass(frozen=True)
class ShakeRecord:
    """Observables and diagnostics after shake k (k = 0: the initial layer)."""

    k: int
    V: float  # heaplet volume l^3
    l: float  # heaplet length sum n^2 / sum n  # noqa: E741
    mass: float  # total mass in grains
    mass_drift: int  # mass minus initial mass, in quanta (must be 0)
    n_max: float  # largest density
    flight_time: float  # time from launch to the last settling (U0/g)
    flight_steps: int  # RK4 steps taken until every site settled
    bounces: int  # rebounds that redistributed mass, launch included
    hops: int  # packets displaced by >= 1 lattice spacing (a full wrap home counts)
    sweeps: int  # avalanche sweeps until the cutoff was met
    rmax_max: float  # largest hop range met (lattice units)
    wall_s: float  # wall-clock seconds for this shake

    def as_dict(self) -> dict:
        return asdict(self)


#: Column order of series.csv. Wall time is not among them (it goes to
#: timing.csv) so that series.csv is bit-identical between runs that must agree.
SERIES_COLUMNS = tuple(c for c in ShakeRecord.__dataclass_fields__ if c != "wall_s")
_INT_COLUMNS = {"k", "mass_drift", "flight_steps", "bounces", "hops", "sweeps"}


def record_from_strings(row: dict[str, str], wall_s: float = 0.0) -> ShakeRecord:
    """A ShakeRecord from a series.csv row (for resuming a run)."""
    vals = {c: (int(row[c]) if c in _INT_COLUMNS else float(row[c])) for c in SERIES_COLUMNS}
    return ShakeRecord(**vals, wall_s=wall_s)


class Callback:
    """Something called after every `every`-th shake (and once at k = 0).

    Subclasses override any of `start`, `__call__` and `finish`.
    """

    every: int = 1

    def start(self, sim: Simulation) -> None:  # noqa: B027 - optional hook
        pass

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:  # noqa: B027
        pass

    def finish(self, sim: Simulation) -> None:  # noqa: B027
        pass

    def due(self, k: int, last: int) -> bool:
        return k % self.every == 0 or k == last


def relax(state, params: Params, pairs_per_check: int = SWEEP_PAIRS_PER_CHECK,
          on_pair=None, shake: int | None = None) -> int:
    """Avalanche relaxation of `state` until every face slope is within the
    cutoff; returns the number of sweeps that changed something.

    Convergence is read back every `pairs_per_check` sweep pairs; sweeps after
    convergence are exact no-ops, so the result does not depend on it.
    `on_pair(state)`, if given, is called after every sweep pair.
    """
    from .kernels import avalanche

    p = params
    avalanche.reset(state)
    stop2 = p.slope_stop**2
    edt = p.eta * p.avalanche_dt
    while True:
        for _ in range(pairs_per_check):
            avalanche.sweep_pair(state, p.slope_c, stop2, p.beta, edt)
            if on_pair is not None:
                on_pair(state)
        if state.active[None] == 0:
            return int(state.sweeps[None])
        if state.sweeps[None] >= p.max_sweeps:
            where = f"shake {shake}: " if shake is not None else ""
            raise SimulationGuardError(
                f"{where}avalanche not converged after {state.sweeps[None]} sweeps "
                f"(max_sweeps); steepest slopes remain above the cutoff")


class Simulation:
    """A run: parameters, lattice state, shake counter and attached callbacks.

    `Simulation(params)` starts Taichi on the CPU if nothing started it yet;
    call `tiheap.backend.init` first to choose another arch.
    """

    def __init__(self, params: Params, callbacks: Iterable[Callback] = ()) -> None:
        self.params = params
        self.arch = backend.current() or backend.init("cpu")
        from . import state as _state  # imported here: needs Taichi initialised

        self.state = _state.acquire(params.L)
        # Hand the fields back for reuse when this simulation is closed or dropped.
        self._finalizer = weakref.finalize(self, _state.release, self.state)
        self.callbacks: list[Callback] = list(callbacks)
        self.k = 0
        self.records: list[ShakeRecord] = []
        self.error: BaseException | None = None
        #: Seconds spent per phase (launch, flight, avalanche, observe) so far;
        #: with `profile = True` the device is synchronised at phase boundaries.
        self.phase_seconds: dict[str, float] = {}
        self.profile = False
        self._init_layer()
        self.mass0 = self._mass_quanta()
        self._good_k = 0
        self.records.append(self._observe(0, None, wall=0.0))

    # ---- public API ---------------------------------------------------
    def close(self) -> None:
        """Release the lattice fields for reuse by a later Simulation."""
        self._finalizer()

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add_callback(self, cb: Callback) -> None:
        self.callbacks.append(cb)

    @property
    def record(self) -> ShakeRecord:
        """The latest record."""
        return self.records[-1]

    def arrays(self) -> dict[str, np.ndarray]:
        """n (grains), h and u as NumPy arrays."""
        return self.state.arrays()

    def density(self) -> np.ndarray:
        return self.state.n_numpy()

    def restore(self, nq: np.ndarray, k: int, records: list[ShakeRecord]) -> None:
        """Continue from a saved state: density quanta after shake k, and the
        records of shakes 0..k. The random stream needs nothing else: every
        draw is a hash of (seed, shake, site, bounce, packet)."""
        if len(records) != k + 1 or [r.k for r in records] != list(range(k + 1)):
            raise ValueError(f"restore needs the records of shakes 0..{k}")
        from .kernels import observe

        self.state.set_nq(nq)
        observe.init_rest(self.state)
        self.k = k
        self.records = list(records)
        self.mass0 = self._mass_quanta()
        observe.save_previous(self.state)
        self._good_k = k
        if self.mass0 != round(records[0].mass * QUANTA_PER_GRAIN):
            raise ValueError("restored density does not have the mass of the run's initial layer")

    def last_good_state(self) -> tuple[int, np.ndarray]:
        """(k, density quanta) after the last shake that passed every guard."""
        return self._good_k, self.state.nq_prev.to_numpy()

    def run(self, shakes: int | None = None) -> list[ShakeRecord]:
        """Advance to shake `shakes` (default: params.shakes), calling callbacks."""
        last = self.params.shakes if shakes is None else shakes
        self.error: BaseException | None = None
        for cb in self.callbacks:
            cb.start(self)
        try:
            if self.k == 0:
                for cb in self.callbacks:
                    cb(self, self.record)
            while self.k < last:
                rec = self.shake()
                for cb in self.callbacks:
                    if cb.due(rec.k, last):
                        cb(self, rec)
        except BaseException as e:
            self.error = e  # writers see it in finish() (e.g. no final.npz of a bad state)
            raise
        finally:
            self._finish_all()
        return self.records

    def _finish_all(self) -> None:
        """Call every callback's finish, even when one of them fails."""
        first: BaseException | None = None
        for cb in self.callbacks:
            try:
                cb.finish(self)
            except BaseException as e:  # noqa: BLE001 - re-raised below
                first = first or e
        if first is not None and self.error is None:
            raise first

    def shake(self) -> ShakeRecord:
        """One whole shake: launch, flight and bounces until all settle, avalanche."""
        from .kernels import flight, observe

        p, s = self.params, self.state
        t0 = time.perf_counter()
        k = self.k + 1
        observe.save_previous(s)
        self._good_k = self.k
        seed = np.uint32(p.seed)
        flight.launch(s, seed, k, p.gamma, p.xi, p.n0sq, p.n1sq)
        t_launch = self._lap("launch", t0)
        step = 0
        max_steps = math.ceil(p.max_flight_time / p.dt)
        while s.flying_count[None] > 0:
            if step >= max_steps:
                raise SimulationGuardError(
                    f"shake {k}: flight still going after t = {step * p.dt:g} U0/g "
                    f"(max_flight_time); nu or gamma may be too large")
            flight.steps(s, STEPS_PER_LAUNCH, step, p.dt, p.nu, seed, k, p.xi, p.n0sq, p.n1sq)
            step += STEPS_PER_LAUNCH
        steps_taken = int(s.steps_needed[None])
        t_flight = self._lap("flight", t_launch)
        relax(s, p, shake=k)
        t_aval = self._lap("avalanche", t_flight)
        self.k = k
        rec = self._observe(k, steps_taken, wall=time.perf_counter() - t0)
        self._lap("observe", t_aval)
        self.records.append(rec)
        return rec

    def _lap(self, phase: str, since: float) -> float:
        """Add the time since `since` to `phase_seconds[phase]`; returns now."""
        if self.profile:
            import taichi as ti

            ti.sync()  # GPU kernels are asynchronous: attribute time honestly
        now = time.perf_counter()
        self.phase_seconds[phase] = self.phase_seconds.get(phase, 0.0) + now - since
        return now

    # ---- internals ----------------------------------------------------
    def _init_layer(self) -> None:
        from .kernels import observe

        p = self.params
        observe.init_layer(self.state, np.uint32(p.seed), p.nbar, p.delta)
        observe.save_previous(self.state)

    def _mass_quanta(self) -> int:
        from .kernels import observe

        observe.row_sums(self.state)
        return int(self.state.row_mass.to_numpy().sum())

    def _observe(self, k: int, steps: int | None, wall: float) -> ShakeRecord:
        from .kernels import observe

        s = self.state
        observe.row_sums(s)
        mass_q = int(s.row_mass.to_numpy().sum())
        n2 = float(s.row_n2.to_numpy().sum())
        bad = int(s.row_bad.to_numpy().sum())
        nmax_q = int(s.row_nmax.to_numpy().max())
        if bad:
            a = s.arrays()
            mask = ~np.isfinite(a["h"]) | ~np.isfinite(a["u"]) | (a["n"] < 0)
            i, j = (int(x) for x in np.argwhere(mask)[0])
            raise SimulationGuardError(
                f"shake {k}: {bad} site(s) with NaN/inf height or velocity or negative "
                f"density, first at site ({i}, {j}): n = {a['n'][i, j]:g}, "
                f"h = {a['h'][i, j]:g}, u = {a['u'][i, j]:g}")
        if nmax_q > 0.9 * (2**31 - 1):
            raise SimulationGuardError(
                f"shake {k}: a site holds {nmax_q / QUANTA_PER_GRAIN:.0f} grains, close to "
                f"the fixed-point limit of {(2**31 - 1) / QUANTA_PER_GRAIN:.0f}")
        drift = mass_q - (self.mass0 if k else mass_q)
        if drift != 0:
            raise SimulationGuardError(
                f"shake {k}: total mass changed by {drift} quanta (must be exactly 0)")
        mass = mass_q / QUANTA_PER_GRAIN
        ell = n2 / mass if mass > 0 else 0.0
        first = k == 0
        return ShakeRecord(
            k=k, V=ell**3, l=ell, mass=mass, mass_drift=drift,
            n_max=nmax_q / QUANTA_PER_GRAIN,
            flight_time=0.0 if first else float(s.t_settle[None]),
            flight_steps=0 if first else int(steps or 0),
            bounces=0 if first else int(s.row_bounces.to_numpy().astype(np.int64).sum()),
            hops=0 if first else int(s.row_hops.to_numpy().astype(np.int64).sum()),
            sweeps=0 if first else int(s.sweeps[None]),
            rmax_max=0.0 if first else float(s.rmax_max[None]),
            wall_s=wall,
        )
