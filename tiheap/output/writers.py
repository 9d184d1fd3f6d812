"""Callbacks that write a run's outputs as it goes.

Each writer is attached to a `Simulation` and called on its own schedule.
Results are flushed as they are produced (series.csv row by row, frames at
the end even when the run fails), so an interrupted run loses nothing it had
computed.
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..callbacks import Callback
from ..errors import SimulationGuardError
from ..records import (
    SERIES_COLUMNS,
    ShakeRecord,
    damaged_cell,
    parse_value,
    read_series,
    read_text,
    whole_row,
)
from ..schedules import AtEnd, Every, Schedule
from .files import atomic_rewrite, atomic_write, npy_bytes
from .frames import block_mean, render_frame, write_png
from .movie import MovieWriter

if TYPE_CHECKING:  # annotations only: the simulation pulls in the kernels
    from ..simulation import Simulation

#: Snapshots for frames are reduced to at most this many pixels a side on the
#: device side of the copy, so frames of a big lattice cost little memory.
SNAPSHOT_SIDE = 512


class SeriesWriter(Callback):
    """series.csv (one row per shake k = 0..K, flushed at once) and timing.csv.

    The columns are the simulation's (`ShakeLoop.columns`: the core ones, then
    each observer's); a MISSING value (a shake an observer skipped) is an
    empty cell, which pandas reads as NaN. With `resume_at=k`, rows after
    shake k (written after the checkpoint the run resumes from) are cut off
    first, so nothing is duplicated or missing.
    """

    def __init__(self, path: Path, timing_path: Path | None = None,
                 resume_at: int | None = None) -> None:
        self.path = Path(path)
        self.timing_path = Path(timing_path) if timing_path else None
        self.resume_at = resume_at
        self._files: list = []
        self._series = None
        self._timing = None

    def start(self, sim: Simulation) -> None:
        if self._series is not None:
            return
        # A resumed run keeps the columns its series.csv was started with (a
        # run from before the coarsening columns goes on without them).
        self._columns = tuple(getattr(sim, "columns", SERIES_COLUMNS))
        if self.resume_at is not None and self.path.exists():
            self._columns = tuple(read_series(self.path)[0]) or self._columns
        self._series = self._open(self.path, self._columns)
        if self.timing_path is not None:
            self._timing = self._open(self.timing_path, ("k", "wall_s"))

    def _open(self, path: Path, header) -> csv.writer:
        if self.resume_at is not None and path.exists():
            # Cut the text, not a parse of it: the rows kept stay byte for byte
            # (series.csv and timing.csv both start with k). The cut file
            # replaces the old one atomically: a kill here loses nothing.
            atomic_rewrite(path, cut_rows(path, self.resume_at).encode())
            f = path.open("a", newline="")
            w = csv.writer(f, lineterminator="\n")
        else:
            f = path.open("w", newline="")
            w = csv.writer(f, lineterminator="\n")
            w.writerow(header)
        self._files.append(f)
        return w

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:
        if self.resume_at is not None and record.k <= self.resume_at:
            return  # already on disk
        d = record.as_dict()
        self._series.writerow([_fmt(d.get(c)) for c in self._columns])
        if self._timing is not None:
            self._timing.writerow([record.k, f"{record.wall_s:.6f}"])
        for f in self._files:
            f.flush()

    def finish(self, sim: Simulation) -> None:
        for f in self._files:
            f.close()
        self._files = []
        self._series = self._timing = None


def cut_rows(path: Path, last_k: int) -> str:
    """The text of a run's CSV file (series.csv, timing.csv) with only its
    header and its whole rows of shakes k <= `last_k`, each as written.

    Rows are judged as `read_series` judges them (`records.whole_row`): blank
    lines and rows cut short (too few cells, an empty cell of a core column,
    a last line cut inside its k) are left out, while an observer's empty
    cells are kept; a k that does not parse elsewhere is a `DataError` naming
    the file and the line.
    """
    text = read_text(path)
    lines = text.splitlines(keepends=True)
    if not lines:
        return ""
    header = lines[0].rstrip("\r\n").split(",")
    keep = [lines[0] if lines[0].endswith("\n") else lines[0] + "\n"]
    for i, ln in enumerate(lines[1:], start=2):
        cells = ln.rstrip("\r\n").split(",")
        last_cut = i == len(lines) and not ln.endswith(("\n", "\r"))
        if not ln.strip() or not whole_row(header, cells, last_cut):
            continue
        try:
            k = parse_value("k", cells[0])
        except ValueError:
            if i == len(lines) and not ln.endswith("\n"):
                continue  # the last line, cut short
            raise damaged_cell(path, i, "k", cells[0]) from None
        if k <= last_k:
            keep.append(ln if ln.endswith("\n") else ln + "\n")
    return "".join(keep)


def _fmt(v) -> str:
    """A cell: floats as repr (round-trips), MISSING (None) as an empty cell."""
    if v is None:
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def downsample(n: np.ndarray, side: int = SNAPSHOT_SIDE) -> np.ndarray:
    """Block-mean n to at most `side` pixels a side (mean keeps the mass picture);
    the ragged edge, when the block does not divide L, is left out."""
    L = n.shape[0]
    b = -(-L // side)
    if b <= 1:
        return n.astype(np.float32)
    return block_mean(n, b, edge="crop").astype(np.float32)


class FrameWriter(Callback):
    """Density snapshots on a schedule (`every`: a `tiheap.schedules.Schedule`, or
    n for `Every(n)`: every n shakes and the last); PNG frames and a movie of them.

    Each snapshot (reduced to <= 512^2) is saved at once as
    snapshots/n_KKKKK.npy, so an interrupted run keeps them; frames are
    rendered when the run ends, all with one colour scale: 0 (dark, the
    granular gas) to the largest density met (bright, the heaplets).
    """

    def __init__(self, snapshot_dir: Path, frame_dir: Path, every: int | Schedule,
                 movie: str = "gif", movie_path: Path | None = None, fps: float = 8.0,
                 resume_at: int | None = None) -> None:
        self.snapshot_dir = Path(snapshot_dir)
        self.frame_dir = Path(frame_dir)
        self.schedule = every if isinstance(every, Schedule) else Every(max(1, int(every)))
        self.movie = movie
        self.movie_path = movie_path
        self.fps = fps
        self.resume_at = resume_at
        self.written: list[Path] = []

    def start(self, sim: Simulation) -> None:
        self.snapshot_dir.mkdir(parents=True, exist_ok=True)
        if self.resume_at is not None:  # drop what came after the checkpoint
            for d, ext in ((self.snapshot_dir, "npy"), (self.frame_dir, "png")):
                for f in d.glob(f"n_*.{ext}"):
                    if _k_of(f) > self.resume_at:
                        f.unlink()

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:
        if self.resume_at is not None and record.k <= self.resume_at:
            return
        atomic_write(self.snapshot_dir / f"n_{record.k:05d}.npy",
                     npy_bytes(downsample(sim.density())))

    def finish(self, sim: Simulation) -> None:
        if isinstance(sim.error, OSError):
            return  # the disk failed: rendering would fail the same way
        self.written = render_run(self.snapshot_dir, self.frame_dir, sim.params,
                                  self.movie, self.movie_path, self.fps)


_SNAPSHOT_NAME = re.compile(r"n_\d{5,}\.npy")


def _k_of(path: Path) -> int:
    return int(path.stem.split("_")[1])


def render_run(snapshot_dir: Path, frame_dir: Path, params, movie: str = "gif",
               movie_path: Path | None = None, fps: float = 8.0) -> list[Path]:
    """Render every snapshot of a run to PNG (one colour scale) and a movie."""
    snaps = sorted((p for p in Path(snapshot_dir).glob("n_*.npy")
                    if _SNAPSHOT_NAME.fullmatch(p.name)), key=_k_of)
    if not snaps:
        return []
    arrays = [np.load(p) for p in snaps]
    vmax = _nice_ceiling(max(max(float(a.max()) for a in arrays), 1e-9))
    frame_dir = Path(frame_dir)
    frame_dir.mkdir(parents=True, exist_ok=True)
    written = []
    fmt = movie if movie_path is not None else "none"
    with MovieWriter(movie_path or frame_dir / "unused", fmt, fps=fps) as mw:
        for p, a in zip(snaps, arrays, strict=True):
            k = _k_of(p)
            label = f"k = {k}   gamma = {params.gamma:.2f}   L = {params.L}"
            img = render_frame(a, 0.0, vmax, label)
            out = frame_dir / f"n_{k:05d}.png"
            write_png(out, img)
            written.append(out)
            mw.append(img)
    return written


def _nice_ceiling(x: float) -> float:
    """Round up to 1, 1.5, 2, 2.5, 3, 4, 5, 6, 8 times a power of ten."""
    e = 10.0 ** np.floor(np.log10(x))
    for m in (1, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10):
        if m * e >= x:
            return float(m * e)
    return float(10 * e)


class FinalStateWriter(Callback):
    """final.npz with the arrays n (grains), h, u and the shake k, at the end."""

    schedule = AtEnd()  # written in finish, once the run is over

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def finish(self, sim: Simulation) -> None:
        if isinstance(sim.error, SimulationGuardError):
            return  # the state is unphysical; the job saves the last good one instead
        a = sim.arrays()
        buf = io.BytesIO()
        np.savez_compressed(buf, n=a["n"], h=a["h"], u=a["u"], k=np.int64(sim.k),
                            nq=sim.quanta())
        atomic_write(self.path, buf.getvalue())
