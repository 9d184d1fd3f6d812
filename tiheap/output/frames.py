"""Render a 2-D density field into a labelled RGB frame (PNG / movie frame).

Layout: the viridis-coloured field on top (integer nearest-neighbour
upscaling for small lattices, block-mean downsampling for huge ones), then
a dark strip *below* it with the label and a small colour bar annotated with
``vmin``/``vmax``, in Pillow's built-in font (see `font`: anti-aliased, about
1 ms a frame).  The field itself is never covered by text.  Both output
dimensions are padded to multiples of 16 so H.264 encoders (macroblock size
16, yuv420p) take the frames without rescaling.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from .colormap import colorize
from .font import draw_text, text_size

BACKGROUND = (20, 20, 24)  # dark strip / padding colour
TEXT_COLOR = (235, 235, 235)
_ALIGN = 16  # video macroblock size


def _ceil_to(v: int, m: int) -> int:
    return -(-v // m) * m


def block_mean(a: np.ndarray, block: int, edge: str) -> np.ndarray:
    """Means of the ``block x block`` tiles of the 2-D array `a`.

    `edge` says what becomes of the rows and columns past the last whole
    tile when `block` does not divide a side: "average" makes them tiles of
    their own, each the mean of what it holds (a frame shows the whole
    lattice); "crop" leaves them out (every value a mean of block^2 sites,
    as the snapshots are kept).
    """
    if block < 1:
        raise ValueError(f"block must be >= 1, got {block}")
    h, w = a.shape
    if edge == "crop":
        h, w = h // block * block, w // block * block
        return a[:h, :w].reshape(h // block, block, w // block, block).mean(axis=(1, 3))
    if edge != "average":
        raise ValueError(f"edge must be 'average' or 'crop', got {edge!r}")
    rows = np.arange(0, h, block)
    cols = np.arange(0, w, block)
    sums = np.add.reduceat(np.add.reduceat(a, rows, axis=0), cols, axis=1)
    counts = np.outer(np.diff(np.append(rows, h)), np.diff(np.append(cols, w)))
    return sums / counts


def _fit(n: np.ndarray, target_size: int) -> tuple[np.ndarray, int]:
    """Return (array to colourise, integer upscale factor) for about ``target_size`` px."""
    big = max(n.shape)
    if big > target_size:
        block = max(1, round(big / target_size))
        return (block_mean(n, block, edge="average") if block > 1 else n), 1
    return n, max(1, math.ceil(target_size / big))


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def render_frame(
    n: np.ndarray,
    vmin: float,
    vmax: float,
    label: str,
    target_size: int = 512,
) -> np.ndarray:
    """Colourise the density ``n`` (2-D) and add a label + colour-bar strip below it.

    Small lattices are upscaled by the smallest integer factor reaching
    ``target_size`` pixels (L=64 -> x8 -> 512 px); lattices larger than
    ``target_size`` are block-averaged by ``round(L / target_size)`` so the
    picture stays about ``target_size`` wide.  Returns uint8 RGB (H, W, 3)
    with H and W multiples of 16.
    """
    a = np.asarray(n, dtype=np.float64)
    if a.ndim != 2 or a.size == 0:
        raise ValueError(f"n must be a non-empty 2-D array, got shape {a.shape}")
    if target_size < 1:
        raise ValueError(f"target_size must be >= 1, got {target_size}")

    small, up = _fit(a, int(target_size))
    field = colorize(small, vmin, vmax)
    if up > 1:
        field = field.repeat(up, axis=0).repeat(up, axis=1)
    img_h, img_w = field.shape[:2]

    # Text scale follows picture size so tiny previews still fit their label.
    s = 2 if img_w >= 256 else 1
    pad = 4 * s
    th = text_size("0", s)[1]
    full_w = _ceil_to(img_w, _ALIGN)

    label_scale = s
    if label and s > 1 and text_size(label, s)[0] > full_w - 2 * pad:
        label_scale = 1  # long label: shrink rather than clip
    label_h = text_size(label, label_scale)[1] + pad if label else 0

    strip_h = pad + label_h + th + pad
    full_h = _ceil_to(img_h + strip_h, _ALIGN)

    out = np.empty((full_h, full_w, 3), dtype=np.uint8)
    out[:] = BACKGROUND
    x_off = (full_w - img_w) // 2
    out[:img_h, x_off : x_off + img_w] = field

    y = img_h + pad
    if label:
        draw_text(out, label, pad, y, scale=label_scale, color=TEXT_COLOR)
        y += label_h

    # Colour bar row: "vmin [gradient] vmax".
    lo, hi = _fmt(vmin), _fmt(vmax)
    lo_w, hi_w = text_size(lo, s)[0], text_size(hi, s)[0]
    draw_text(out, lo, pad, y, scale=s, color=TEXT_COLOR)
    bar_x = pad + lo_w + pad
    bar_w = min(128 * s, full_w - bar_x - pad - hi_w - pad)
    if bar_w >= 8:
        grad = colorize(np.linspace(vmin, vmax, bar_w), vmin, vmax)
        out[y : y + th, bar_x : bar_x + bar_w] = grad[None, :, :]
        draw_text(out, hi, bar_x + bar_w + pad, y, scale=s, color=TEXT_COLOR)
    else:  # too narrow for a bar: just print the range
        draw_text(out, hi, bar_x, y, scale=s, color=TEXT_COLOR)
    return out


def write_png(path: str | os.PathLike[str], img: np.ndarray) -> Path:
    """Write ``img`` as PNG (regardless of the suffix); creates parent directories."""
    a = np.asarray(img)
    if a.dtype != np.uint8:
        raise ValueError(f"img must be uint8, got dtype {a.dtype}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    # Encode in memory, then write all or nothing: a failing disk leaves no
    # truncated PNG (and no second traceback from the encoder's destructor).
    data = iio.imwrite("<bytes>", np.ascontiguousarray(a), extension=".png")
    from .files import atomic_write

    return atomic_write(p, data)
