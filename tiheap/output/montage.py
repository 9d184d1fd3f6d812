"""`python -m tiheap movie STORE`: movies of stored density snapshots.

Sources:

* a sweep store: every complete run's ``snapshots`` array (n_snap, L, L) and
  ``snapshot_k``; either one movie per run (``<store>/movies/<run_id>.mp4``)
  or, with ``montage=True``, one movie whose frames are a grid of runs;
* a single run directory: its ``snapshots/n_KKKKK.npy`` files (as
  `tiheap.output.writers.FrameWriter` saves them), one movie of that run.

Montage layout (definitions). Columns are the seeds (one column when seed is
not an axis); rows are the combinations of the other axes, gamma first when
it is an axis, else the first non-seed axis, further axes varying fastest
within it. Frame i shows every run's snapshot number i (0-based, in the order
stored); the frame label gives its shake k (or the range of k when the runs
kept different shakes). Every tile of every frame uses one linear colour
scale, 0 to the largest density shown anywhere in the movie (after tiles are
reduced; see below). Each tile is ``tile`` x ``tile`` pixels with its label
(the run's coordinates) below it; a missing or incomplete run is a grey tile
labelled "missing", a run with fewer snapshots shows "-". The frame's width
and height are padded to multiples of 16 (H.264 macroblocks).

Tile size: with L the largest lattice side, the tile is the largest integer
multiple of L that is at most `TILE_MAX` px and lets the grid fit in
`max_width` (default 1600) px; when L itself is too big, the lattice is
block-averaged by b = ceil(L / tile_max) (so a tile shows means over b x b
sites). Runs of another L are mapped onto the same tile by block means and
nearest-neighbour sampling.

Memory stays bounded by one frame plus one snapshot per run: snapshots are
read one at a time (twice: once for the colour scale, once to draw) and
frames are streamed through `MovieWriter` (an MP4 goes straight to ffmpeg; a
GIF is buffered until the end, which GIF encoding needs).

Importing this module never imports Taichi or tiheap.simulation.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from .colormap import colorize
from .font import draw_text, text_size
from .frames import BACKGROUND, TEXT_COLOR, _block_mean, _ceil_to, render_frame
from .movie import MovieWriter

__all__ = ["MAX_WIDTH", "TILE_MAX", "MontageLayout", "fit_tile", "make_movies",
           "movie_command"]

#: Montage frames are at most this wide (before padding to 16, itself a multiple of 16).
MAX_WIDTH = 1600
#: Largest tile side in pixels.
TILE_MAX = 256
#: Default frame rates: sweeps keep few snapshots (log schedule), runs about 50.
FPS_SWEEP = 4.0
FPS_RUN = 8.0

_ALIGN = 16
_GAP = 4  # px between tiles and around the grid
_PAD = 3  # px around a tile label
_MISSING_COLOR = (60, 60, 66)
_SEED = "seed"


# ---- layout ----------------------------------------------------------------------


@dataclass(frozen=True)
class MontageLayout:
    """Pixel geometry of a montage frame: a grid of tiles, each with a label strip.

    The grid starts `gap` px from the top-left corner; cell (r, c) has its
    tile at (y, x) = `tile_origin(r, c)` and its label just below. A footer of
    `footer_h` px holds the frame label and the colour bar. `shape` is
    (height, width, 3), both padded to multiples of 16.
    """

    n_rows: int
    n_cols: int
    tile: int
    label_scale: int
    gap: int = _GAP

    @property
    def label_h(self) -> int:
        """Height of the label strip under each tile."""
        return text_size("0", self.label_scale)[1] + 2 * _PAD

    @property
    def grid_w(self) -> int:
        return self.gap + self.n_cols * (self.tile + self.gap)

    @property
    def footer_scale(self) -> int:
        return 2 if self.grid_w >= 320 else 1

    @property
    def footer_h(self) -> int:
        th = text_size("0", self.footer_scale)[1]
        return 3 * 4 * self.footer_scale + 2 * th

    @property
    def shape(self) -> tuple[int, int, int]:
        h = self.gap + self.n_rows * (self.tile + self.label_h + self.gap) + self.footer_h
        return _ceil_to(h, _ALIGN), _ceil_to(self.grid_w, _ALIGN), 3

    def tile_origin(self, r: int, c: int) -> tuple[int, int]:
        """Top-left pixel (y, x) of the tile of row r, column c."""
        return (self.gap + r * (self.tile + self.label_h + self.gap),
                self.gap + c * (self.tile + self.gap))

    @classmethod
    def for_grid(cls, n_rows: int, n_cols: int, side: int,
                 max_width: int = MAX_WIDTH) -> MontageLayout:
        """The layout for lattices of at most `side` sites (module docstring)."""
        if n_rows < 1 or n_cols < 1 or side < 1:
            raise ValueError("need at least one row, one column and side >= 1")
        avail = (max_width - _GAP) // n_cols - _GAP
        limit = max(8, min(TILE_MAX, avail))
        if side <= limit:
            tile = side * (limit // side)
        else:
            b = math.ceil(side / limit)
            tile = math.ceil(side / b)
        return cls(n_rows, n_cols, tile, 2 if tile >= 192 else 1)


def fit_tile(a: np.ndarray, tile: int) -> np.ndarray:
    """A 2-D field as a (tile, tile) float array: block means down, nearest-neighbour up.

    A field larger than `tile` is first averaged over b x b blocks,
    b = ceil(side / tile); the result is then sampled at rows
    floor(i h / tile) and columns floor(j w / tile), i, j = 0..tile-1.
    """
    f = np.asarray(a, dtype=np.float64)
    if f.ndim != 2 or f.size == 0:
        raise ValueError(f"expected a non-empty 2-D field, got shape {f.shape}")
    side = max(f.shape)
    if side > tile:
        f = _block_mean(f, math.ceil(side / tile))
    h, w = f.shape
    return f[(np.arange(tile) * h) // tile][:, (np.arange(tile) * w) // tile]


# ---- sources -----------------------------------------------------------------


@dataclass
class _Run:
    """One run's snapshots: a zarr array (sweep) or a list of .npy files (run dir)."""

    name: str
    coords: dict[str, Any]
    k: np.ndarray
    arrays: Any = None  # zarr array (n_snap, L, L)
    files: Sequence[Path] | None = None
    side: int = 0

    @property
    def n_snap(self) -> int:
        return len(self.k)

    def snapshot(self, i: int) -> np.ndarray:
        if self.files is not None:
            return np.load(self.files[i])
        return np.asarray(self.arrays[i])


def _fmt_value(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return f"{float(v):g}"
    return str(v)


def _sweep_runs(path: Path) -> tuple[list[str], list[dict], list[Any], list[_Run | None], str]:
    """(row axes, row coords, seeds, runs in row-major order or None, note) of a store."""
    from ..sweep import store as st
    from ..sweep.dataset import open_sweep

    ds = open_sweep(path)
    dims = [str(d) for d in ds.attrs["sweep_axes"]]
    group = [d for d in dims if d != _SEED]
    if "gamma" in group:
        group.remove("gamma")
        group.insert(0, "gamma")
    axes = {d: [v.item() if isinstance(v, np.generic) else v for v in ds[d].values]
            for d in dims}
    seeds: list[Any] = axes[_SEED] if _SEED in dims else [None]
    run_ids = ds["run_id"].transpose(*group, *([_SEED] if _SEED in dims else [])).values
    complete = ds["complete"].transpose(*group, *([_SEED] if _SEED in dims else [])).values
    if _SEED not in dims:
        run_ids, complete = run_ids[..., None], complete[..., None]
    rows, runs = [], []
    n_missing = 0
    for cell in np.ndindex(*(len(axes[d]) for d in group)):
        coords = {d: axes[d][i] for d, i in zip(group, cell, strict=True)}
        rows.append(coords)
        for j, s in enumerate(seeds):
            rid = str(run_ids[cell + (j,)])
            if not rid or not bool(complete[cell + (j,)]):
                n_missing += bool(rid)
                runs.append(None)
                continue
            r = st.read_run(path, rid, snapshots=True)
            arr = r["snapshots"]
            c = dict(coords, **({_SEED: s} if s is not None else {}))
            runs.append(_Run(name=rid, coords=c, k=np.asarray(r["snapshot_k"]), arrays=arr,
                             side=int(max(arr.shape[1:])) if arr.ndim == 3 else 0))
    note = f"{n_missing} run(s) missing or incomplete" if n_missing else ""
    return group, rows, seeds, runs, note


def _run_dir_run(path: Path) -> _Run:
    snap_dir = path / "snapshots"
    files = sorted(snap_dir.glob("n_*.npy"), key=lambda p: int(p.stem.split("_")[1]))
    files = [f for f in files if f.stem.split("_")[1].isdigit()]
    if not files:
        raise UserError(f"{path} has no snapshots ({snap_dir}/n_KKKKK.npy); "
                        f"run with frames to get them")
    coords: dict[str, Any] = {}
    try:
        from ..sweep.dataset import open_run_dir

        attrs = open_run_dir(path).attrs
        coords = {k: attrs[k] for k in ("gamma", "seed", "L") if k in attrs}
    except (UserError, OSError, ValueError):
        pass  # labels without parameters
    first = np.load(files[0], mmap_mode="r")
    return _Run(name=path.name, coords=coords,
                k=np.array([int(f.stem.split("_")[1]) for f in files]), files=files,
                side=int(max(first.shape)))


# ---- rendering -------------------------------------------------------------------


def _label_for(coords: dict[str, Any], width: int, scale: int) -> tuple[str, int]:
    """The longest of a few label forms that fits `width` px (else the shortest)."""
    items = [(k, _fmt_value(v)) for k, v in coords.items()]
    forms = [", ".join(f"{k} = {v}" for k, v in items),
             " ".join(f"{k} {v}" for k, v in items),
             " ".join(f"{k[0]}{v}" for k, v in items),
             ",".join(v for _, v in items)]
    for s in sorted({scale, 1}, reverse=True):
        for text in forms:
            if text_size(text, s)[0] <= width:
                return text, s
    return forms[-1], 1


def _colour_bar(img: np.ndarray, x: int, y: int, vmax: float, scale: int) -> None:
    """Draw "0 [viridis gradient] vmax" with its top-left corner at (x, y)."""
    th = text_size("0", scale)[1]
    lo, hi = "0", f"{vmax:.4g}"
    pad = 4 * scale
    draw_text(img, lo, x, y, scale=scale, color=TEXT_COLOR)
    bx = x + text_size(lo, scale)[0] + pad
    bw = min(128 * scale, img.shape[1] - bx - pad - text_size(hi, scale)[0] - pad)
    if bw >= 8:
        img[y:y + th, bx:bx + bw] = colorize(np.linspace(0.0, vmax, bw), 0.0, vmax)[None]
        bx += bw + pad
    draw_text(img, hi, bx, y, scale=scale, color=TEXT_COLOR)


def _k_label(runs: Sequence[_Run | None], i: int, n_snap: int) -> str:
    ks = sorted({int(r.k[i]) for r in runs if r is not None and i < r.n_snap})
    if len(ks) == 1:
        return f"k = {ks[0]}"
    if not ks:
        return f"snapshot {i + 1}/{n_snap}"
    return f"snapshot {i + 1}/{n_snap}: k = {ks[0]}..{ks[-1]}"


def montage_frames(runs: Sequence[_Run | None], layout: MontageLayout, title: str,
                   vmax: float) -> Iterator[np.ndarray]:
    """The montage frames, one per snapshot index, runs in row-major order."""
    n_snap = max((r.n_snap for r in runs if r is not None), default=0)
    H, W, _ = layout.shape
    T = layout.tile
    labels = [_label_for(r.coords, T, layout.label_scale) if r is not None else None
              for r in runs]
    for i in range(n_snap):
        img = np.empty((H, W, 3), dtype=np.uint8)
        img[:] = BACKGROUND
        for idx, run in enumerate(runs):
            r, c = divmod(idx, layout.n_cols)
            y, x = layout.tile_origin(r, c)
            if run is None or i >= run.n_snap:
                img[y:y + T, x:x + T] = _MISSING_COLOR
                text = "missing" if run is None else "-"
                ms = layout.label_scale if text_size(text, layout.label_scale)[0] < T else 1
                tw, th = text_size(text, ms)
                draw_text(img, text, x + (T - tw) // 2, y + (T - th) // 2, scale=ms,
                          color=TEXT_COLOR)
            else:
                img[y:y + T, x:x + T] = colorize(fit_tile(run.snapshot(i), T), 0.0, vmax)
            if labels[idx] is not None:
                text, s = labels[idx]
                draw_text(img, text, x, y + T + _PAD, scale=s, color=TEXT_COLOR)
        s = layout.footer_scale
        fy = _footer_top(layout) + 4 * s
        label = f"{title}   {_k_label(runs, i, n_snap)}"
        if text_size(label, s)[0] > W - 2 * _GAP:
            s = 1
        draw_text(img, label, _GAP, fy, scale=s, color=TEXT_COLOR)
        _colour_bar(img, _GAP, fy + text_size("0", s)[1] + 4 * layout.footer_scale, vmax,
                    layout.footer_scale)
        yield img


def _footer_top(layout: MontageLayout) -> int:
    return layout.gap + layout.n_rows * (layout.tile + layout.label_h + layout.gap)


def _vmax_tiles(runs: Sequence[_Run | None], tile: int) -> float:
    """Largest density over every tile shown (the montage colour scale)."""
    m = 0.0
    for run in runs:
        if run is None:
            continue
        for i in range(run.n_snap):
            t = fit_tile(run.snapshot(i), tile)
            if np.isfinite(t).any():
                m = max(m, float(np.nanmax(t)))
    return m if m > 0.0 else 1.0


def _vmax_run(run: _Run) -> float:
    m = 0.0
    for i in range(run.n_snap):
        a = run.snapshot(i)
        if np.isfinite(a).any():
            m = max(m, float(np.nanmax(a)))
    return m if m > 0.0 else 1.0


def _write_run_movie(run: _Run, out: Path, fmt: str, fps: float) -> Path | None:
    """One movie of a run: `render_frame` of each snapshot, one colour scale 0..max."""
    vmax = _vmax_run(run)
    extra = "   ".join(f"{k} = {_fmt_value(v)}" for k, v in run.coords.items())
    with MovieWriter(out, fmt, fps=fps) as mw:
        for i in range(run.n_snap):
            label = f"k = {int(run.k[i])}" + (f"   {extra}" if extra else "")
            mw.append(render_frame(run.snapshot(i), 0.0, vmax, label))
    return mw.close()


# ---- entry points ----------------------------------------------------------------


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
    or with `montage` one movie ``out`` (default ``<store>/movies/montage.<fmt>``).
    Run directory: one movie ``out`` (default ``<run>/movies/<run name>.<fmt>``);
    `montage` changes nothing there. `fmt` is "mp4" (default; or the suffix of
    `out`) or "gif"; `fps` defaults to `FPS_SWEEP` for stores, `FPS_RUN` for
    runs. `note` says how many runs were missing. UserError for a path that is
    neither, or one without snapshots.
    """
    from ..sweep import store as st

    path = Path(path)
    out = Path(out) if out is not None else None
    if fps is not None and not (fps > 0 and math.isfinite(fps)):
        raise UserError(f"--fps must be a positive number, got {fps}")
    if not path.exists():
        raise UserError(f"{path} does not exist")
    if (path / "series.csv").is_file() or (path / "snapshots").is_dir():
        fmt = _resolve_format(fmt, out, True)
        run = _run_dir_run(path)
        dest = out or path / "movies" / f"{path.name}.{fmt}"
        written = _write_run_movie(run, dest, fmt, fps or FPS_RUN)
        return ([written] if written else []), ""
    if not st.is_sweep_store(path):
        st.read_sweep_attrs(path)  # raises the UserError that says why
        raise UserError(f"{path} is not a sweep store")
    fmt = _resolve_format(fmt, out, montage)
    group, rows, seeds, runs, note = _sweep_runs(path)
    present = [r for r in runs if r is not None and r.n_snap > 0]
    if not present:
        raise UserError(f"{path} holds no snapshots"
                        + (f" ({note})" if note else " (no complete run)"))
    fps = fps or FPS_SWEEP
    if not montage:
        folder = out or path / "movies"
        paths = []
        for run in present:
            w = _write_run_movie(run, folder / f"{run.name}.{fmt}", fmt, fps)
            if w is not None:
                paths.append(w)
        return paths, note
    side = max(r.side for r in present)
    layout = MontageLayout.for_grid(len(rows), len(seeds), side, max_width)
    vmax = _vmax_tiles(runs, layout.tile)
    dest = out or path / "movies" / f"montage.{fmt}"
    with MovieWriter(dest, fmt, fps=fps) as mw:
        for img in montage_frames(runs, layout, path.name, vmax):
            mw.append(img)
    written = mw.close()
    return ([written] if written else []), note


def movie_command(path: str | Path, montage: bool = False, out: str | Path | None = None,
                  fmt: str | None = None, fps: float | None = None) -> int:
    """What `python -m tiheap movie` does: write the movies and list them."""
    paths, note = make_movies(path, montage=montage, out=out, fmt=fmt, fps=fps)
    for p in paths:
        print(p)
    print(f"tiheap movie: {len(paths)} movie(s) written" + (f"; {note}" if note else ""))
    return 0
