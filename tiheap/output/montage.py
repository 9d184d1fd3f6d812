"""Montage and per-run movies of density snapshots: layout and rendering.

Draws runs handed to it (`tiheap.sweep.dataset.SnapshotRun` or anything with
``name``, ``coords``, ``k``, ``n_snap``, ``side`` and ``snapshot(i)``); finding
them in a sweep store or a run directory is `tiheap.movies`'s job
(`python -m tiheap movie`), so this module needs nothing of `tiheap.sweep`.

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

Importing this module never imports Taichi, tiheap.simulation or tiheap.sweep.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .colormap import colorize
from .font import draw_text, text_size
from .frames import BACKGROUND, TEXT_COLOR, _ceil_to, block_mean, render_frame
from .movie import MovieWriter

__all__ = ["FPS_RUN", "FPS_SWEEP", "MAX_WIDTH", "TILE_MAX", "MontageLayout", "fit_tile",
           "montage_frames", "write_montage", "write_run_movie"]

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
        f = block_mean(f, math.ceil(side / tile), edge="average")
    h, w = f.shape
    return f[(np.arange(tile) * h) // tile][:, (np.arange(tile) * w) // tile]


# ---- rendering -------------------------------------------------------------------


def _fmt_value(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return f"{float(v):g}"
    return str(v)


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


def _k_label(runs: Sequence[Any], i: int, n_snap: int) -> str:
    ks = sorted({int(r.k[i]) for r in runs if r is not None and i < r.n_snap})
    if len(ks) == 1:
        return f"k = {ks[0]}"
    if not ks:
        return f"snapshot {i + 1}/{n_snap}"
    return f"snapshot {i + 1}/{n_snap}: k = {ks[0]}..{ks[-1]}"


def montage_frames(runs: Sequence[Any], layout: MontageLayout, title: str,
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


def _vmax_tiles(runs: Sequence[Any], tile: int) -> float:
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


def _vmax_run(run: Any) -> float:
    m = 0.0
    for i in range(run.n_snap):
        a = run.snapshot(i)
        if np.isfinite(a).any():
            m = max(m, float(np.nanmax(a)))
    return m if m > 0.0 else 1.0


def write_run_movie(run: Any, out: Path, fmt: str, fps: float) -> Path | None:
    """One movie of a run: `render_frame` of each snapshot, one colour scale 0..max."""
    vmax = _vmax_run(run)
    extra = "   ".join(f"{k} = {_fmt_value(v)}" for k, v in run.coords.items())
    with MovieWriter(out, fmt, fps=fps) as mw:
        for i in range(run.n_snap):
            label = f"k = {int(run.k[i])}" + (f"   {extra}" if extra else "")
            mw.append(render_frame(run.snapshot(i), 0.0, vmax, label))
    return mw.close()


def write_montage(runs: Sequence[Any], n_rows: int, n_cols: int, out: Path, fmt: str,
                  fps: float, title: str, max_width: int = MAX_WIDTH) -> Path | None:
    """One movie of a grid of runs (row-major, None where a run is missing); its
    frames are streamed, so memory holds one frame and one snapshot per run."""
    side = max(r.side for r in runs if r is not None and r.n_snap > 0)
    layout = MontageLayout.for_grid(n_rows, n_cols, side, max_width)
    vmax = _vmax_tiles(runs, layout.tile)
    with MovieWriter(out, fmt, fps=fps) as mw:
        for img in montage_frames(runs, layout, title, vmax):
            mw.append(img)
    return mw.close()
