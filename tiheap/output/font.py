"""A tiny built-in 5x7 bitmap font for frame labels.

Built in so that labelling frames needs neither font files nor PIL.  The
glyph shapes follow the classic HD44780 LCD character ROM, whose lower-case
letters (descenders included) fit inside the same 7 rows as capitals.
Characters without a glyph are drawn as ``?``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

GLYPH_W = 5
GLYPH_H = 7
_ADVANCE = GLYPH_W + 1  # one blank column between glyphs
_LINE_ADVANCE = GLYPH_H + 2  # two blank rows between lines

# Each glyph: 7 rows of 5 columns, "#" = ink.
_GLYPH_ROWS: dict[str, str] = {
    " ": "..... ..... ..... ..... ..... ..... .....",
    "0": ".###. #...# #..## #.#.# ##..# #...# .###.",
    "1": "..#.. .##.. ..#.. ..#.. ..#.. ..#.. .###.",
    "2": ".###. #...# ....# ...#. ..#.. .#... #####",
    "3": "##### ...#. ..#.. ...#. ....# #...# .###.",
    "4": "...#. ..##. .#.#. #..#. ##### ...#. ...#.",
    "5": "##### #.... ####. ....# ....# #...# .###.",
    "6": "..##. .#... #.... ####. #...# #...# .###.",
    "7": "##### ....# ...#. ..#.. .#... .#... .#...",
    "8": ".###. #...# #...# .###. #...# #...# .###.",
    "9": ".###. #...# #...# .#### ....# ...#. .##..",
    "A": ".###. #...# #...# #...# ##### #...# #...#",
    "B": "####. #...# #...# ####. #...# #...# ####.",
    "C": ".###. #...# #.... #.... #.... #...# .###.",
    "D": "###.. #..#. #...# #...# #...# #..#. ###..",
    "E": "##### #.... #.... ####. #.... #.... #####",
    "F": "##### #.... #.... ####. #.... #.... #....",
    "G": ".###. #...# #.... #.### #...# #...# .####",
    "H": "#...# #...# #...# ##### #...# #...# #...#",
    "I": ".###. ..#.. ..#.. ..#.. ..#.. ..#.. .###.",
    "J": "..### ...#. ...#. ...#. ...#. #..#. .##..",
    "K": "#...# #..#. #.#.. ##... #.#.. #..#. #...#",
    "L": "#.... #.... #.... #.... #.... #.... #####",
    "M": "#...# ##.## #.#.# #.#.# #...# #...# #...#",
    "N": "#...# #...# ##..# #.#.# #..## #...# #...#",
    "O": ".###. #...# #...# #...# #...# #...# .###.",
    "P": "####. #...# #...# ####. #.... #.... #....",
    "Q": ".###. #...# #...# #...# #.#.# #..#. .##.#",
    "R": "####. #...# #...# ####. #.#.. #..#. #...#",
    "S": ".#### #.... #.... .###. ....# ....# ####.",
    "T": "##### ..#.. ..#.. ..#.. ..#.. ..#.. ..#..",
    "U": "#...# #...# #...# #...# #...# #...# .###.",
    "V": "#...# #...# #...# #...# #...# .#.#. ..#..",
    "W": "#...# #...# #...# #.#.# #.#.# #.#.# .#.#.",
    "X": "#...# #...# .#.#. ..#.. .#.#. #...# #...#",
    "Y": "#...# #...# #...# .#.#. ..#.. ..#.. ..#..",
    "Z": "##### ....# ...#. ..#.. .#... #.... #####",
    "a": "..... ..... .###. ....# .#### #...# .####",
    "b": "#.... #.... #.##. ##..# #...# #...# ####.",
    "c": "..... ..... .###. #.... #.... #...# .###.",
    "d": "....# ....# .##.# #..## #...# #...# .####",
    "e": "..... ..... .###. #...# ##### #.... .###.",
    "f": "..##. .#..# .#... ###.. .#... .#... .#...",
    "g": "..... .#### #...# #...# .#### ....# .###.",
    "h": "#.... #.... #.##. ##..# #...# #...# #...#",
    "i": "..#.. ..... .##.. ..#.. ..#.. ..#.. .###.",
    "j": "...#. ..... ..##. ...#. ...#. #..#. .##..",
    "k": "#.... #.... #..#. #.#.. ##... #.#.. #..#.",
    "l": ".##.. ..#.. ..#.. ..#.. ..#.. ..#.. .###.",
    "m": "..... ..... ##.#. #.#.# #.#.# #...# #...#",
    "n": "..... ..... #.##. ##..# #...# #...# #...#",
    "o": "..... ..... .###. #...# #...# #...# .###.",
    "p": "..... ..... ####. #...# ####. #.... #....",
    "q": "..... ..... .##.# #..## .#### ....# ....#",
    "r": "..... ..... #.##. ##..# #.... #.... #....",
    "s": "..... ..... .###. #.... .###. ....# ####.",
    "t": ".#... .#... ###.. .#... .#... .#..# ..##.",
    "u": "..... ..... #...# #...# #...# #..## .##.#",
    "v": "..... ..... #...# #...# #...# .#.#. ..#..",
    "w": "..... ..... #...# #...# #.#.# #.#.# .#.#.",
    "x": "..... ..... #...# .#.#. ..#.. .#.#. #...#",
    "y": "..... ..... #...# #...# .#### ....# .###.",
    "z": "..... ..... ##### ...#. ..#.. .#... #####",
    "=": "..... ..... ##### ..... ##### ..... .....",
    ".": "..... ..... ..... ..... ..... .##.. .##..",
    ",": "..... ..... ..... ..... .##.. ..#.. .#...",
    "-": "..... ..... ..... ##### ..... ..... .....",
    "+": "..... ..#.. ..#.. ##### ..#.. ..#.. .....",
    ":": "..... .##.. .##.. ..... .##.. .##.. .....",
    "/": "..... ....# ...#. ..#.. .#... #.... .....",
    "(": "...#. ..#.. .#... .#... .#... ..#.. ...#.",
    ")": ".#... ..#.. ...#. ...#. ...#. ..#.. .#...",
    "_": "..... ..... ..... ..... ..... ..... #####",
    "%": "##... ##..# ...#. ..#.. .#... #..## ...##",
    "?": ".###. #...# ....# ...#. ..#.. ..... ..#..",
    "!": "..#.. ..#.. ..#.. ..#.. ..#.. ..... ..#..",
    "*": "..... ..#.. #.#.# .###. #.#.# ..#.. .....",
    "<": "...#. ..#.. .#... #.... .#... ..#.. ...#.",
    ">": ".#... ..#.. ...#. ....# ...#. ..#.. .#...",
    "[": ".###. .#... .#... .#... .#... .#... .###.",
    "]": ".###. ...#. ...#. ...#. ...#. ...#. .###.",
}


def _parse(rows: str) -> np.ndarray:
    grid = np.array([[c == "#" for c in row] for row in rows.split()], dtype=bool)
    if grid.shape != (GLYPH_H, GLYPH_W):  # catches typos in the table above
        raise ValueError(f"bad glyph definition: {rows!r}")
    return grid


GLYPHS: dict[str, np.ndarray] = {ch: _parse(rows) for ch, rows in _GLYPH_ROWS.items()}


def _glyph(ch: str) -> np.ndarray:
    return GLYPHS.get(ch, GLYPHS["?"])


def text_size(text: str, scale: int = 2) -> tuple[int, int]:
    """Pixel ``(width, height)`` that ``draw_text`` covers for ``text`` at ``scale``.

    Lines are separated by ``"\\n"``; no trailing spacing is counted, so the
    box is tight and callers can centre or right-align with it.
    """
    _check_scale(scale)
    lines = text.split("\n")
    longest = max(len(line) for line in lines)
    w = (longest * _ADVANCE - 1) * scale if longest else 0
    h = (len(lines) * _LINE_ADVANCE - (_LINE_ADVANCE - GLYPH_H)) * scale
    return w, h


def _text_mask(text: str, scale: int) -> np.ndarray:
    """Boolean ink mask (h, w) for ``text`` at ``scale``."""
    w, h = text_size(text, 1)
    mask = np.zeros((h, w), dtype=bool)
    for li, line in enumerate(text.split("\n")):
        y0 = li * _LINE_ADVANCE
        for ci, ch in enumerate(line):
            x0 = ci * _ADVANCE
            mask[y0 : y0 + GLYPH_H, x0 : x0 + GLYPH_W] = _glyph(ch)
    if scale > 1:
        mask = mask.repeat(int(scale), axis=0).repeat(int(scale), axis=1)
    return mask


def draw_text(
    img: np.ndarray,
    text: str,
    x: int,
    y: int,
    scale: int = 2,
    color: Sequence[int] = (255, 255, 255),
) -> None:
    """Draw ``text`` in place onto an RGB uint8 image with its top-left corner at ``(x, y)``.

    Each font pixel becomes a ``scale x scale`` block.  Anything falling
    outside the image is clipped (negative ``x``/``y`` allowed).
    """
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    mask = _text_mask(text, scale)
    mh, mw = mask.shape
    H, W = img.shape[:2]
    # Intersection of the text box with the image, in image and mask coordinates.
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + mw, W), min(y + mh, H)
    if x0 >= x1 or y0 >= y1:
        return
    sub = mask[y0 - y : y1 - y, x0 - x : x1 - x]
    region = img[y0:y1, x0:x1]
    region[sub, :3] = np.asarray(color, dtype=img.dtype)[:3]


def _check_scale(scale: int) -> None:
    if int(scale) != scale or scale < 1:
        raise ValueError(f"scale must be a positive integer, got {scale!r}")
