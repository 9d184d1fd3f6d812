"""Callbacks that write a run's outputs as it goes.

Each writer is attached to a `Simulation` and called on its own schedule.
Results are flushed as they are produced (series.csv row by row, frames at
the end even when the run fails), so an interrupted run loses nothing it had
computed.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from ..simulation import SERIES_COLUMNS, Callback, ShakeRecord, Simulation
from .frames import render_frame, write_png
from .movie import write_movie

#: Snapshots for frames are reduced to at most this many pixels a side on the
#: device side of the copy, so frames of a big lattice cost little memory.
SNAPSHOT_SIDE = 512


class SeriesWriter(Callback):
    """series.csv: one row per shake k = 0..K, written and flushed at once."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._file = None
        self._writer = None

    def start(self, sim: Simulation) -> None:
        if self._file is None:
            self._file = self.path.open("w", newline="")
            self._writer = csv.writer(self._file)
            self._writer.writerow(SERIES_COLUMNS)

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:
        self._writer.writerow([_fmt(record.as_dict()[c]) for c in SERIES_COLUMNS])
        self._file.flush()

    def finish(self, sim: Simulation) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _fmt(v) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def downsample(n: np.ndarray, side: int = SNAPSHOT_SIDE) -> np.ndarray:
    """Block-mean n to at most `side` pixels a side (mean keeps the mass picture)."""
    L = n.shape[0]
    b = -(-L // side)
    if b <= 1:
        return n.astype(np.float32)
    m = L // b * b
    return n[:m, :m].reshape(m // b, b, m // b, b).mean(axis=(1, 3)).astype(np.float32)


class FrameWriter(Callback):
    """PNG frames of n every `every` shakes, and a movie of them.

    Snapshots are kept (reduced to <= 512^2) and rendered when the run ends,
    with one colour scale for the whole run: 0 (dark, the granular gas) to the
    largest density met (bright, the heaplets).
    """

    def __init__(self, directory: Path, every: int, movie: str = "gif",
                 movie_path: Path | None = None, fps: float = 8.0) -> None:
        self.directory = Path(directory)
        self.every = max(1, int(every))
        self.movie = movie
        self.movie_path = movie_path
        self.fps = fps
        self.snapshots: list[tuple[int, np.ndarray]] = []
        self.written: list[Path] = []

    def __call__(self, sim: Simulation, record: ShakeRecord) -> None:
        self.snapshots.append((record.k, downsample(sim.density())))

    def finish(self, sim: Simulation) -> None:
        if not self.snapshots:
            return
        self.directory.mkdir(parents=True, exist_ok=True)
        vmax = max(float(a.max()) for _, a in self.snapshots)
        vmax = _nice_ceiling(max(vmax, 1e-9))
        gamma = sim.params.gamma
        frames = []
        for k, a in self.snapshots:
            img = render_frame(a, 0.0, vmax, f"k = {k}   gamma = {gamma:.2f}   L = {sim.params.L}")
            path = self.directory / f"n_{k:05d}.png"
            write_png(path, img)
            self.written.append(path)
            frames.append(img)
        if self.movie != "none" and self.movie_path is not None:
            write_movie(frames, self.movie_path, self.movie, fps=self.fps)
        self.snapshots = []


def _nice_ceiling(x: float) -> float:
    """Round up to 1, 1.5, 2, 2.5, 3, 4, 5, 6, 8 times a power of ten."""
    e = 10.0 ** np.floor(np.log10(x))
    for m in (1, 1.5, 2, 2.5, 3, 4, 5, 6, 8, 10):
        if m * e >= x:
            return float(m * e)
    return float(10 * e)


class FinalStateWriter(Callback):
    """final.npz with the arrays n (grains), h, u and the shake k, at the end."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.every = 10**18  # only at the last shake (see Callback.due)

    def finish(self, sim: Simulation) -> None:
        a = sim.arrays()
        tmp = self.path.with_suffix(".tmp.npz")
        np.savez_compressed(tmp, n=a["n"], h=a["h"], u=a["u"], k=np.int64(sim.k),
                            nq=sim.state.nq.to_numpy())
        tmp.replace(self.path)
