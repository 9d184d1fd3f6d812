"""The cost model of a sweep: what a run costs, from what makes a run expensive.

A shake of a run on an L x L lattice costs, in seconds of one task's wall time,

    L^2 (c_site + c_step * steps + c_sweep * sweeps)

plus a per-task-shake host cost `c_shake` (kernel launches, read-backs) that
the replicas of a batch share. `steps` is the shake's RK4 flight steps and
`sweeps` its avalanche sweeps. Before a run has run, both are predicted:

* the flight lasts about alpha(n) gamma per bounce over a number of bounces
  that grows with the rebound speed, so the flight time per shake (U0/g) is a
  power law ``exp(a0) (alpha(nbar) gamma)^a1 nbar^a2`` and steps = time / dt;
* the sweeps per shake are ``exp(b0) gamma^b1 nbar^b2 L^b3``.

A task (one run or a batch) costs more: `task_s` to start, `write_s` per run
to write its group (with its snapshots) into the store, and where its
lattice shape is new to the worker process, compiling the kernels for it
(`compile_s`; Taichi compiles per field shape).

Every coefficient starts at a prior (`PRIOR`, measured on the 2-core
development machine: tests/data/sweep_costs.json) and is refitted from what
finished tasks measured (`TaskMeasurement`: each run's steps and sweeps per
shake, the task's wall time per shake and in all), by least squares that
treats the prior as `PRIOR_WEIGHT` measurements of its own, so a coefficient
the sweep cannot tell apart (nbar's exponent when nbar is fixed) stays at its
prior. Pure NumPy: no Taichi, no Dask.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..params import Params

__all__ = ["PRIOR", "PRIOR_WEIGHT", "CostModel", "RunMeasurement", "TaskMeasurement",
           "measurement_of"]

#: Prior coefficients (threads = 1); see the module docstring for what each
#: means. The fit (`CostModel.fit`, no prior) of tests/data/sweep_costs.jsonl:
#: the issue's sweep (L = 128, K = 80, gamma = 6-20, nbar = 1) on 2 workers
#: of the 2-core machine while other work kept its load average at 4-8, so
#: they are slow for a quiet machine (the sweep refits them as it goes).
#: nbar's and L's exponents are not seen there: 0, refitted where they vary.
#: `task_s` is not fitted (with equal pieces it cannot be told from the
#: writes); 0.5 s is a task's round trip through Dask on this machine.
PRIOR: dict[str, Any] = {
    "flight": (1.92, 0.92, 0.0),  # ln T = a0 + a1 ln(alpha(nbar) gamma) + a2 ln nbar
    "sweeps": (3.81, 0.74, 0.0, 0.0),  # ln S = b0 + b1 ln gamma + b2 ln nbar + b3 ln L
    "seconds": (0.033, 2.7e-7, 5.3e-9, 1.75e-8),  # c_shake, c_site, c_step, c_sweep
    "task_s": 0.5,
    "write_s": 0.9,
    "compile_s": 26.0,
}
#: How many measurements (runs for the steps and sweeps, task-shakes for the
#: seconds, tasks for the overheads) the prior counts as.
PRIOR_WEIGHT = 4.0


@dataclass(frozen=True)
class RunMeasurement:
    """What one finished run says about the cost: its parameters and, per shake
    1..K, its flight steps and avalanche sweeps."""

    L: int
    gamma: float
    nbar: float
    dt: float
    alpha: float  # alpha(nbar) of the run's restitution
    steps: tuple[int, ...]
    sweeps: tuple[int, ...]


@dataclass(frozen=True)
class TaskMeasurement:
    """One finished task: its runs, the task's wall time of each shake 1..K
    (all its replicas together) and its whole wall time, and whether its
    lattice shape was new to its worker (so it compiled)."""

    runs: tuple[RunMeasurement, ...]
    shake_wall: tuple[float, ...]
    wall_s: float
    compiled: bool = True


def measurement_of(params: Params, steps: Sequence[int], sweeps: Sequence[int]) -> RunMeasurement:
    """The `RunMeasurement` of a run of `params` whose shakes 1..K took these."""
    return RunMeasurement(params.L, params.gamma, params.nbar, params.dt,
                          params.alpha(params.nbar), tuple(int(s) for s in steps),
                          tuple(int(s) for s in sweeps))


def _ridge(X: np.ndarray, y: np.ndarray, prior: np.ndarray, weight: float,
           scale: np.ndarray, nonnegative: bool = False) -> np.ndarray:
    """Least squares of y on X with the prior counted as `weight` measurements:
    its predictions at the measured rows, with a total weight of `weight`
    rows; and a vanishing pull (1e-6 of that, row j: scale_j (beta_j -
    prior_j) = 0) that keeps at the prior what the rows cannot tell apart
    (a column that does not vary). `nonnegative`: every coefficient >= 0,
    solved as such (clipping an unconstrained solution would unbalance the
    others)."""
    k = X.shape[1]
    a = math.sqrt(weight / max(1, X.shape[0]))
    b = math.sqrt(1e-6 * weight)
    Xa = np.vstack([X, a * X, b * np.diag(scale)])
    ya = np.concatenate([y, a * (X @ prior), b * scale * prior])
    if nonnegative:
        from scipy.optimize import nnls  # lazy: only the sweep driver fits

        s = np.where(scale > 0, scale, 1.0)  # columns of one size, for the solver
        beta, _ = nnls(Xa / s, ya)
        return beta[:k] / s
    beta, *_ = np.linalg.lstsq(Xa, ya, rcond=None)
    return beta[:k]


@dataclass
class CostModel:
    """Seconds a run, a task and a shake cost; see the module docstring.

    `threads`: Taichi threads per task (the prior's seconds are for one).
    `refit` adds a finished task's measurement and fits again; `fit` builds a
    model from measurements alone (with the prior where they say nothing).
    """

    flight: tuple[float, ...] = PRIOR["flight"]
    sweeps_coef: tuple[float, ...] = PRIOR["sweeps"]
    seconds: tuple[float, ...] = PRIOR["seconds"]
    task_s: float = PRIOR["task_s"]
    write_s: float = PRIOR["write_s"]
    compile_s: float = PRIOR["compile_s"]
    threads: int = 1
    measured: list[TaskMeasurement] = field(default_factory=list, repr=False)

    @classmethod
    def prior(cls, threads: int | None = 1) -> CostModel:
        t = max(1, int(threads or 1))
        c = PRIOR["seconds"]
        return cls(seconds=(c[0], *(x / t for x in c[1:])), threads=t)

    # ---- predictions ------------------------------------------------------
    def flight_time(self, p: Params) -> float:
        """Predicted flight time per shake (U0/g)."""
        a0, a1, a2 = self.flight
        return math.exp(a0 + a1 * math.log(p.alpha(p.nbar) * p.gamma) + a2 * math.log(p.nbar))

    def steps(self, p: Params) -> float:
        """Predicted RK4 flight steps per shake."""
        return self.flight_time(p) / p.dt

    def sweeps(self, p: Params) -> float:
        """Predicted avalanche sweeps per shake."""
        b0, b1, b2, b3 = self.sweeps_coef
        return math.exp(b0 + b1 * math.log(p.gamma) + b2 * math.log(p.nbar)
                        + b3 * math.log(p.L))

    def run_shake_s(self, p: Params) -> float:
        """Seconds of one shake of a run, without the host's per-shake cost."""
        _, c_site, c_step, c_sweep = self.seconds
        return p.L * p.L * (c_site + c_step * self.steps(p) + c_sweep * self.sweeps(p))

    def run_s(self, p: Params) -> float:
        """Seconds of a run's shakes inside a task (its share of neither the
        host's per-shake cost nor the task's overhead)."""
        return p.shakes * self.run_shake_s(p)

    def task_cost(self, runs: Sequence[Params], compiles: bool = False) -> float:
        """Seconds of a task of these runs (a batch when more than one)."""
        if not runs:
            return 0.0
        shakes = max(p.shakes for p in runs)
        return (self.task_s + (self.compile_s if compiles else 0.0) + len(runs) * self.write_s
                + shakes * self.seconds[0] + sum(self.run_s(p) for p in runs))

    # ---- fitting ----------------------------------------------------------
    def refit(self, m: TaskMeasurement) -> CostModel:
        """Add a finished task's measurement and fit every coefficient again."""
        self.measured.append(m)
        new = CostModel.fit(self.measured, threads=self.threads, prior=self._prior())
        self.flight, self.sweeps_coef, self.seconds = new.flight, new.sweeps_coef, new.seconds
        self.task_s, self.write_s, self.compile_s = new.task_s, new.write_s, new.compile_s
        return self

    def _prior(self) -> CostModel:
        return CostModel.prior(self.threads)

    @classmethod
    def fit(cls, tasks: Iterable[TaskMeasurement], threads: int | None = 1,
            prior: CostModel | None = None, weight: float = PRIOR_WEIGHT) -> CostModel:
        """The model that fits `tasks` best, each coefficient drawn towards
        `prior` (default: `PRIOR`) as `weight` measurements would."""
        tasks = list(tasks)
        base = prior if prior is not None else cls.prior(threads)
        runs = [r for t in tasks for r in t.runs if r.steps]
        model = replace(base, measured=list(tasks))
        if runs:
            # Flight time per shake: ln T on ln(alpha gamma), ln nbar.
            X = np.array([[1.0, math.log(r.alpha * r.gamma), math.log(r.nbar)] for r in runs])
            y = np.array([math.log(max(1e-9, float(np.mean(r.steps)) * r.dt)) for r in runs])
            model.flight = tuple(_ridge(X, y, np.array(base.flight), weight,
                                        np.maximum(np.abs(X).mean(axis=0), 1e-3)))
            X = np.array([[1.0, math.log(r.gamma), math.log(r.nbar), math.log(r.L)]
                          for r in runs])
            y = np.array([math.log(max(1.0, float(np.mean(r.sweeps)))) for r in runs])
            model.sweeps_coef = tuple(_ridge(X, y, np.array(base.sweeps_coef), weight,
                                             np.maximum(np.abs(X).mean(axis=0), 1e-3)))
        rows, ys, overheads = [], [], []
        for t in tasks:
            if not t.runs or not t.shake_wall:
                continue
            K = len(t.shake_wall)
            if any(len(r.steps) != K for r in t.runs):
                continue
            feats = [[1.0, sum(r.L ** 2 for r in t.runs),
                      sum(r.L ** 2 * r.steps[k] for r in t.runs),
                      sum(r.L ** 2 * r.sweeps[k] for r in t.runs)] for k in range(K)]
            # Shake 1 carries the compilation of a new shape: it is the overhead's.
            rows.extend(feats[1:])
            ys.extend(t.shake_wall[1:])
            overheads.append((t, feats[0]))
        if rows:
            X, y = np.array(rows), np.array(ys)
            c = _ridge(X, y, np.array(base.seconds), weight, np.abs(X).mean(axis=0),
                       nonnegative=True)
            model.seconds = tuple(float(v) for v in c)
        if overheads:
            c = np.array(model.seconds)
            extra = [(t, t.wall_s - sum(t.shake_wall[1:]) - float(np.dot(c, f0)))
                     for t, f0 in overheads]
            # Tasks that did not compile give the writes per run (beyond the
            # task's start); those that did, the compilation on top. The prior
            # counts as one task in each.
            plain = [(e - base.task_s) / len(t.runs) for t, e in extra if not t.compiled]
            model.write_s = max(0.0, (base.write_s + sum(plain)) / (1 + len(plain)))
            comp = [e - base.task_s - len(t.runs) * model.write_s
                    for t, e in extra if t.compiled]
            if comp:
                model.compile_s = max(0.0, (base.compile_s + sum(comp)) / (1 + len(comp)))
        return model
