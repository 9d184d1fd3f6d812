"""`python -m tiheap movie STORE`: movies of stored density snapshots.

Sources:

* a sweep store: every complete run's ``snapshots`` array (n_snap, L, L) and
  ``snapshot_k``; either one movie per run (``<store>/movies/<run_id>.mp4``)
  or, with ``montage=True``, one movie whose frames are a grid of runs;
* a single run directory: its ``snapshots/n_KKKKK.npy`` files (as
  `tiheap.output.writers.FrameWriter` saves them), one movie of that run.

This command sits a floor above its two sides: the sweep reader
(`tiheap.sweep.dataset` turns a store or a run directory into `SnapshotRun`s)
and the renderer (`tiheap.output.montage` draws them), which know nothing of
each other. Importing it never imports Taichi or tiheap.simulation.
"""

from __future__ import annotations

import math
from pathlib import Path

from .errors import UserError
from .output.montage import FPS_RUN, FPS_SWEEP, MAX_WIDTH, write_montage, write_run_movie
from .sweep import store as st
from .sweep.dataset import run_dir_snapshots, sweep_snapshot_grid

__all__ = ["make_movies", "movie_command"]


def _resolve_format(fmt: str | None, out: Path | None, single_file: bool) -> str:
    suffix = out.suffix.lower().lstrip(".") if (out is not None and single_file) else ""
    if fmt is None:
        return suffix if suffix in ("gif", "mp4") else "mp4"
    fmt = fmt.lower()
    if fmt not in ("gif", "mp4"):
        raise UserError(f"movie format must be gif or mp4, got {fmt!r}")
    if suffix in ("gif", "mp4") and suffix != fmt:
        raise UserError(f"--out {out} does not match --format {fmt}")
    return fmt


def make_movies(path: str | Path, *, montage: bool = False, out: str | Path | None = None,
                fmt: str | None = None, fps: float | None = None,
                max_width: int = MAX_WIDTH) -> tuple[list[Path], str]:
    """Write the movies of a sweep store or run directory; returns (paths, note).

    Sweep store: one movie per complete run, ``<out or store/movies>/<run_id>.<fmt>``,
    or with `montage` one movie ``out`` (default ``<store>/movies/montage.<fmt>``;
    the layout is `tiheap.output.montage`'s).
    Run directory: one movie ``out`` (default ``<run>/movies/<run name>.<fmt>``);
    `montage` changes nothing there. `fmt` is "mp4" (default; or the suffix of
    `out`) or "gif"; `fps` defaults to `FPS_SWEEP` for stores, `FPS_RUN` for
    runs. `note` says how many runs were missing. UserError for a path that is
    neither, or one without snapshots.
    """
    path = Path(path)
    out = Path(out) if out is not None else None
    if fps is not None and not (fps > 0 and math.isfinite(fps)):
        raise UserError(f"--fps must be a positive number, got {fps}")
    if not path.exists():
        raise UserError(f"{path} does not exist")
    if (path / "series.csv").is_file() or (path / "snapshots").is_dir():
        fmt = _resolve_format(fmt, out, True)
        run = run_dir_snapshots(path)
        dest = out or path / "movies" / f"{path.name}.{fmt}"
        written = write_run_movie(run, dest, fmt, fps or FPS_RUN)
        return ([written] if written else []), ""
    if not st.is_sweep_store(path):
        st.read_sweep_attrs(path)  # raises the UserError that says why
        raise UserError(f"{path} is not a sweep store")
    fmt = _resolve_format(fmt, out, montage)
    _group, rows, seeds, runs, note = sweep_snapshot_grid(path)
    present = [r for r in runs if r is not None and r.n_snap > 0]
    if not present:
        raise UserError(f"{path} holds no snapshots"
                        + (f" ({note})" if note else " (no complete run)"))
    fps = fps or FPS_SWEEP
    if not montage:
        folder = out or path / "movies"
        paths = []
        for run in present:
            w = write_run_movie(run, folder / f"{run.name}.{fmt}", fmt, fps)
            if w is not None:
                paths.append(w)
        return paths, note
    dest = out or path / "movies" / f"montage.{fmt}"
    written = write_montage(runs, len(rows), len(seeds), dest, fmt, fps, path.name, max_width)
    return ([written] if written else []), note


def movie_command(path: str | Path, montage: bool = False, out: str | Path | None = None,
                  fmt: str | None = None, fps: float | None = None) -> int:
    """What `python -m tiheap movie` does: write the movies and list them."""
    paths, note = make_movies(path, montage=montage, out=out, fmt=fmt, fps=fps)
    for p in paths:
        print(p)
    print(f"tiheap movie: {len(paths)} movie(s) written" + (f"; {note}" if note else ""))
    return 0
