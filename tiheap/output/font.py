"""Text for frame labels: Pillow's built-in font, drawn into RGB arrays.

`ImageFont.load_default(size)` (Pillow >= 10.1, with FreeType, as every
Pillow wheel has) is Aileron Regular embedded in Pillow itself: anti-aliased,
at any size, with no font file to find. Pillow comes with imageio anyway.
`draw_text` draws with `ImageDraw` onto the part of the frame the text
covers (the rest of the frame is not copied).

Sizes are integer steps, `scale`, of `PX_PER_SCALE` pixels of font size, so
that layouts (frames, montages) grow their text in whole steps; every box is
one line of the font's full height (ascent + descent) per line of text,
whatever the letters, so lines of different text line up.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

#: Font size (pixels per em) of one scale step: capitals 7 px high at scale 1, 14 at 2,
#: as the bitmap font this replaced (a line is 1.25 em: 13 px at scale 1, 25 at 2).
PX_PER_SCALE = 10


def _check_scale(scale: int) -> None:
    if int(scale) != scale or scale < 1:
        raise ValueError(f"scale must be a positive integer, got {scale!r}")


@functools.cache
def font(scale: int = 2) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's default font at `scale` (cached: loading takes ~1 ms)."""
    _check_scale(scale)
    return ImageFont.load_default(PX_PER_SCALE * int(scale))


def _line_h(scale: int) -> int:
    f = font(scale)
    if isinstance(f, ImageFont.FreeTypeFont):
        ascent, descent = f.getmetrics()
        return ascent + descent
    return f.getbbox("Ag")[3]  # Pillow without FreeType: its small bitmap font


@functools.lru_cache(maxsize=4096)  # labels repeat from frame to frame; 0.2 ms each
def text_size(text: str, scale: int = 2) -> tuple[int, int]:
    """Pixel ``(width, height)`` of the box `draw_text` fills for `text`.

    Lines are separated by ``"\\n"``; the height is one font line per line
    of text, the width that of the longest line (ink included).
    """
    f = font(scale)
    lines = text.split("\n")
    w = max((math.ceil(max(f.getlength(line), f.getbbox(line)[2])) if line else 0)
            for line in lines)
    return w, _line_h(scale) * len(lines)


def draw_text(
    img: np.ndarray,
    text: str,
    x: int,
    y: int,
    scale: int = 2,
    color: Sequence[int] = (255, 255, 255),
) -> None:
    """Draw `text` in place onto an (H, W, 3) uint8 image, the top-left corner
    of its box (`text_size`) at ``(x, y)``. Anti-aliased onto what is there;
    anything outside the image is clipped (negative `x`, `y` allowed)."""
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    w, h = text_size(text, scale)
    H, W = img.shape[:2]
    x0, y0 = max(int(x), 0), max(int(y), 0)
    x1, y1 = min(int(x) + w, W), min(int(y) + h, H)
    if x0 >= x1 or y0 >= y1 or not text.strip():
        return
    region = Image.fromarray(np.ascontiguousarray(img[y0:y1, x0:x1, :3]), "RGB")
    draw, f, fill = ImageDraw.Draw(region), font(scale), tuple(int(c) for c in color[:3])
    step = _line_h(scale)
    for i, line in enumerate(text.split("\n")):  # anchor "la": the box top is the ascender
        draw.text((x - x0, y - y0 + i * step), line, font=f, fill=fill, anchor="la")
    img[y0:y1, x0:x1, :3] = np.asarray(region)
