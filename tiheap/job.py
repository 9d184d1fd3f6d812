"""One run with all its outputs: what `python -m tiheap run` does.

Wires a `Simulation` to its writers (series.csv, frames, movie, final.npz,
progress bar) in a fresh run directory and returns a short summary. The CLI
only parses arguments and calls `run_job`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

from . import backend
from .output import rundir
from .params import Params


@dataclass
class RunOptions:
    arch: str = "cpu"
    threads: int | None = None
    out: Path | None = None
    frame_every: int | None = None  # None: about 50 frames over the run
    movie: str = "gif"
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
    from .output.writers import FinalStateWriter, FrameWriter, SeriesWriter
    from .progress import ProgressBar

    if opts.movie not in ("gif", "mp4", "none"):
        from .errors import UserError

        raise UserError(f"movie must be gif, mp4 or none, got {opts.movie!r}")
    out = Path(opts.out) if opts.out is not None else rundir.default_run_dir(params)
    rundir.check_writable(out)
    arch = backend.init(opts.arch, opts.threads)
    if not opts.quiet:
        print(f"tiheap: running on {arch.describe()}", flush=True)
    from .simulation import Simulation

    t0 = time.perf_counter()
    sim = Simulation(params)
    rundir.create(out)
    every = opts.frame_every or auto_frame_every(params.shakes)
    outputs = {
        "parameters": rundir.write_params(out, params, {
            "arch": opts.arch, "arch_used": arch.name, "threads_used": arch.threads or 0,
            "frame_every": every, "movie": opts.movie}),
        "series": out / "series.csv",
        "frames": out / "frames",
        "movie": out / f"movie.{opts.movie}" if opts.movie != "none" else None,
        "final state": out / "final.npz",
    }
    sim.add_callback(SeriesWriter(outputs["series"]))
    sim.add_callback(FrameWriter(outputs["frames"], every, opts.movie, outputs["movie"]))
    sim.add_callback(FinalStateWriter(outputs["final state"]))
    show = (not opts.quiet) and (opts.progress if opts.progress is not None else None)
    sim.add_callback(ProgressBar(params.shakes, enabled=False if opts.quiet else show))
    records = sim.run()
    wall = time.perf_counter() - t0
    return RunResult(out=out, params=params, arch=arch.describe(), records=records,
                     wall_s=wall, shake_wall_s=sum(r.wall_s for r in records[1:]),
                     outputs=outputs)
