"""One run with all its outputs: what `python -m tiheap run` does.

Wires a `Simulation` to its writers (series.csv, frames, movie, final.npz,
progress bar) in a fresh run directory and returns a short summary. The CLI
only parses arguments and calls `run_job`.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import backend
from .errors import SimulationGuardError, UserError
from .output import checkpoint as ckpt
from .output import rundir
from .output.vplot import write_run_plot
from .params import Params, load_config
from .progress import ProgressBar
from .records import read_series, record_from_row
from .simulation import Simulation


@dataclass
class RunOptions:
    arch: str = "cpu"
    threads: int | None = None
    out: Path | None = None
    frame_every: int | None = None  # None: about 50 frames over the run
    movie: str = "gif"
    checkpoint_every: int | None = None
    quiet: bool = False
    progress: bool | None = None  # None: only on a terminal


@dataclass
class RunResult:
    out: Path
    params: Params
    arch: str
    records: list = field(repr=False)
    wall_s: float
    shake_wall_s: float
    outputs: dict[str, Path]

    def summary(self) -> str:
        p = self.params
        last = self.records[-1]
        k = last.k
        rate = k / self.shake_wall_s if self.shake_wall_s > 0 else float("nan")
        rmax = max((r.rmax_max for r in self.records), default=0.0)
        lines = [
            f"tiheap: {k} shakes of L = {p.L}, gamma = {p.gamma:g}, nbar = {p.nbar:g}, "
            f"seed = {p.seed} on {self.arch}",
            f"  speed      {rate:.2f} shakes/s ({self.wall_s:.1f} s in all, "
            f"compilation included)",
            f"  final V    {last.V:.4g} (l = {last.l:.4g}; V(0) = {self.records[0].V:.4g}), "
            f"n_max = {last.n_max:.3g}",
            f"  mass drift {last.mass_drift} quanta (exact conservation: 0 expected)",
            f"  hop range  largest Rmax = {rmax:.3g} = {rmax / p.L:.3g} L" + _wrap_note(rmax, p.L),
            f"  outputs    {self.out}/",
        ]
        for name, path in self.outputs.items():
            if path is not None and Path(path).exists():
                lines.append(f"             {name}: {Path(path).name}")
        return "\n".join(lines)


def _wrap_note(rmax: float, L: int) -> str:
    if rmax > L:
        return "  -- hops wrap around the whole torus (Rmax > L): unphysical regime"
    if rmax > L / 2:
        return "  -- hops reach past half the lattice (Rmax > L/2): expect finite-size effects"
    return ""


def auto_frame_every(shakes: int) -> int:
    return max(1, math.ceil(shakes / 50))


def run_job(params: Params, opts: RunOptions) -> RunResult:
    """Validate the environment, run, write every output; raises UserError early."""
    _check_movie(opts.movie)
    out = Path(opts.out) if opts.out is not None else rundir.default_run_dir(params)
    rundir.check_writable(out)
    arch = _start_arch(opts)
    t0 = time.perf_counter()
    sim = Simulation(params)
    rundir.create(out)
    every = opts.frame_every or auto_frame_every(params.shakes)
    rundir.write_params(out, params, {
        "arch": opts.arch, "arch_used": arch.name, "threads_used": arch.threads or 0,
        **arch.device_record(),
        "frame_every": every, "movie": opts.movie,
        "checkpoint_every": opts.checkpoint_every, "observe_every": sim.observe_every})
    return _drive(sim, out, opts, arch, every, t0, resume_at=None)


#: What a resume may change: where to stop, the machine, the checkpoint
#: interval, and the progress bar; nothing that changes the run's results.
RESUME_CAN_CHANGE = ("shakes", "arch", "threads", "checkpoint_every", "quiet")


def resume_job(out: Path, opts: RunOptions, shakes: int | None = None,
               checkpoint: Path | None = None, fixed: dict[str, Any] | None = None
               ) -> RunResult:
    """Continue the run in `out` from its current (or a given) checkpoint.

    The series, timing and snapshots written after that checkpoint are cut
    back first; the continued run is bit-identical to one never interrupted
    (same arch; any CPU thread count). `fixed`: values the caller was given
    for what a resume keeps (model parameters by name, and the run options
    out, frame_every and movie); one that differs from the run's own is a
    UserError, raised before anything is written.
    """
    out = Path(out)
    if not (out / "params.toml").is_file():
        raise UserError(f"{out} is not a tiheap run directory (no params.toml)")
    model, run = load_config(out / "params.toml")
    params = Params.from_dict(model)
    if fixed:
        _refuse_changes(out, params, run, fixed)
    ck = ckpt.load(checkpoint) if checkpoint else ckpt.load_current(out / "checkpoints")
    if ck.params.replace(shakes=params.shakes) != params:  # K only says where to stop
        new, old = params.to_dict(full=True), ck.params.to_dict(full=True)
        diff = [k for k, v in new.items() if old[k] != v and k != "shakes"]
        raise ckpt.CheckpointError(f"checkpoint {ck.path} is from another run "
                                   f"(parameters differ: {', '.join(diff)})")
    if shakes is not None:
        if shakes < ck.k:
            raise UserError(f"--shakes {shakes} is before the checkpoint at shake {ck.k}")
        params = params.replace(shakes=shakes)
    rows = [r for r in read_series(out / "series.csv")[1] if r["k"] <= ck.k]
    if [r["k"] for r in rows] != list(range(ck.k + 1)):
        raise ckpt.CheckpointError(f"series.csv in {out} lacks rows up to the checkpoint "
                                   f"at shake {ck.k}")
    if (out / "timing.csv").exists():
        read_series(out / "timing.csv")  # damaged: refused now, before anything is written
    opts.movie = str(run.get("movie", opts.movie))
    opts.checkpoint_every = opts.checkpoint_every or int(run.get("checkpoint_every", 0)) or None
    every = int(run.get("frame_every") or auto_frame_every(params.shakes))
    arch = _start_arch(opts)
    if ck.arch != arch.name:
        print(f"tiheap: warning: checkpoint written on {ck.arch}, resuming on {arch.name}: "
              f"the continuation is statistically, not bitwise, the same", file=sys.stderr)
    t0 = time.perf_counter()
    sim = Simulation(params)
    sim.restore(ck.nq, ck.k, [record_from_row(r) for r in rows])
    rundir.write_params(out, params, {
        "arch": opts.arch, "arch_used": arch.name, "threads_used": arch.threads or 0,
        **arch.device_record(),
        "frame_every": every, "movie": opts.movie,
        "checkpoint_every": opts.checkpoint_every, "observe_every": sim.observe_every,
        # The arch the checkpoint was written on: where it is not arch_used, the
        # run is statistically, not bitwise, one uninterrupted run.
        "resumed_from": ck.k, "checkpoint_arch": ck.arch})
    return _drive(sim, out, opts, arch, every, t0, resume_at=ck.k)


def _refuse_changes(out: Path, params: Params, run: dict[str, Any],
                    fixed: dict[str, Any]) -> None:
    """UserError, one line, naming every value in `fixed` that is not the run's."""
    model = {k: v for k, v in fixed.items() if k not in ("out", "frame_every", "movie")}
    asked = Params.from_dict({**params.to_dict(full=True), **model}) if model else params
    diff = [f"{k} {getattr(asked, k)!r} (the run has {getattr(params, k)!r})"
            for k in model if k != "shakes" and getattr(asked, k) != getattr(params, k)]
    if "out" in fixed and not isinstance(fixed["out"], str | Path):
        raise UserError(f"out must be a directory path, got {fixed['out']!r}"[:200])
    if "out" in fixed and Path(fixed["out"]).resolve() != out.resolve():
        diff.append(f"out {str(fixed['out'])!r} (the run is in {str(out)!r})")
    for key, default in (("frame_every", None), ("movie", "gif")):
        have = run.get(key, default)
        if key in fixed and fixed[key] != have:
            diff.append(f"{key} {fixed[key]!r} (the run has {have!r})")
    if diff:
        raise UserError(f"a resumed run keeps its parameters and outputs, but was given "
                        f"{'; '.join(diff)}; a resume can change only "
                        f"{', '.join(RESUME_CAN_CHANGE)} (start a new run for the others)")


def _check_movie(movie: str) -> None:
    if movie not in ("gif", "mp4", "none"):
        raise UserError(f"movie must be gif, mp4 or none, got {movie!r}")


def _start_arch(opts: RunOptions) -> backend.Architecture:
    arch = backend.init(opts.arch, opts.threads)
    if not opts.quiet:
        print(f"tiheap: running on {arch.describe()}", flush=True)
    return arch


def _drive(sim, out: Path, opts: RunOptions, arch, every: int, t0: float,
           resume_at: int | None) -> RunResult:
    """Attach the writers, run to the end, turn a tripped guard into a message."""
    # Lazy: the writers import imageio and Pillow (~0.5 s), which only a run needs,
    # not `tiheap --help`, analyze or a resume refused at once.
    from .output.writers import FinalStateWriter, FrameWriter, SeriesWriter

    params = sim.params
    outputs = {
        "parameters": out / "params.toml",
        "series": out / "series.csv",
        "frames": out / "frames",
        "movie": out / f"movie.{opts.movie}" if opts.movie != "none" else None,
        "final state": out / "final.npz",
    }
    sim.add_callback(SeriesWriter(outputs["series"], out / "timing.csv", resume_at=resume_at))
    sim.add_callback(FrameWriter(out / "snapshots", outputs["frames"], every, opts.movie,
                                 outputs["movie"], resume_at=resume_at))
    if opts.checkpoint_every:
        outputs["checkpoints"] = out / "checkpoints"
        sim.add_callback(ckpt.Checkpointer(out / "checkpoints", opts.checkpoint_every,
                                           arch.name))
    sim.add_callback(FinalStateWriter(outputs["final state"]))
    sim.add_callback(ProgressBar(params.shakes, enabled=False if opts.quiet else opts.progress))
    try:
        records = sim.run()
    except SimulationGuardError as e:
        saved = ckpt.write_last_good(out / "checkpoints", sim, arch.name)
        raise GuardTripped(f"{e}; the last good state (after shake "
                           f"{sim.last_good_state()[0]}) is saved in {saved}") from None
    finally:
        sim.close()
    # V.png; without matplotlib, one line
    outputs["V plot"] = write_run_plot(out, records, params, quiet=opts.quiet)
    wall = time.perf_counter() - t0
    return RunResult(out=out, params=params, arch=arch.describe(), records=records,
                     wall_s=wall, shake_wall_s=sum(r.wall_s for r in records[1:]),
                     outputs=outputs)


class GuardTripped(Exception):
    """The run stopped because the state became unphysical (exit code 3)."""
