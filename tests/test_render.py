"""Tests for tiheap.output: colour map, font, frame rendering and movie writing."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from tiheap.output.colormap import VIRIDIS, colorize
from tiheap.output.font import draw_text, font, text_size
from tiheap.output.frames import BACKGROUND, render_frame, write_png
from tiheap.output.movie import MovieWriter, write_movie


def _luminance(rgb: np.ndarray) -> np.ndarray:
    return rgb[..., :3].astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])


def _frames(count: int, size: int = 32) -> list[np.ndarray]:
    # Distinct frames: the GIF encoder would merge identical consecutive ones.
    return [
        render_frame(np.full((size, size), i / max(count - 1, 1)), 0.0, 1.0, f"k = {i}", 64)
        for i in range(count)
    ]


# --- colour map -------------------------------------------------------------


def test_viridis_table() -> None:
    assert VIRIDIS.shape == (256, 3)
    assert VIRIDIS.dtype == np.uint8
    assert tuple(VIRIDIS[0]) == (68, 1, 84)
    assert tuple(VIRIDIS[-1]) == (253, 231, 37)
    assert tuple(VIRIDIS[128]) == (33, 145, 140)  # matplotlib to_hex(viridis(128)) == #21918c


def test_colorize_monotone_and_clips() -> None:
    v = np.linspace(-1.0, 2.0, 301).reshape(7, 43)
    rgb = colorize(v, 0.0, 1.0)
    assert rgb.shape == (7, 43, 3) and rgb.dtype == np.uint8
    lum = _luminance(rgb).ravel()
    # uint8 rounding leaves sub-unit wiggles in Rec.709 luminance; trend must rise.
    assert np.all(np.diff(lum) > -0.5)
    assert lum[-1] > lum[0] + 150  # bright = high
    flat = rgb.reshape(-1, 3)
    assert np.all(flat[v.ravel() <= 0] == VIRIDIS[0])
    assert np.all(flat[v.ravel() >= 1] == VIRIDIS[-1])
    assert np.all(np.diff(_luminance(VIRIDIS)[::8]) > 0)


def test_colorize_nan_and_degenerate_range() -> None:
    rgb = colorize(np.array([[np.nan, 5.0]]), 1.0, 1.0)
    assert tuple(rgb[0, 0]) == tuple(VIRIDIS[0])
    assert tuple(rgb[0, 1]) == tuple(VIRIDIS[-1])
    with pytest.raises(ValueError):
        colorize(np.zeros((2, 2)), 1.0, 0.0)


# --- font -------------------------------------------------------------------


def test_font_covers_required_characters() -> None:
    import string

    # Pillow's default font: a character it lacks is drawn as the .notdef box.
    f = font(2)
    notdef = np.asarray(f.getmask("\u4e00")).tobytes()
    for c in string.digits + string.ascii_letters + "=.,-+:/()_%":
        mask = np.asarray(f.getmask(c))
        assert mask.any() and mask.tobytes() != notdef, c


def test_draw_text_changes_pixels_within_box() -> None:
    img = np.zeros((40, 200, 3), dtype=np.uint8)
    draw_text(img, "k = 10 gamma", 5, 6, scale=2, color=(255, 0, 0))
    w, h = text_size("k = 10 gamma", 2)
    ys, xs = np.nonzero(img[..., 0])
    assert ys.size > 0
    assert ys.min() >= 6 and ys.max() < 6 + h
    assert xs.min() >= 5 and xs.max() < 5 + w
    assert not img[..., 1:].any()


def test_draw_text_clips_at_borders() -> None:
    """Text that overhangs every side is the window of the same text drawn on
    a larger canvas, pixel for pixel; text wholly outside changes nothing."""
    img = np.zeros((10, 20, 3), dtype=np.uint8)
    draw_text(img, "WWWWWWWWWW", -3, -4, scale=3)  # overhangs every side
    m = 8
    big = np.zeros((10 + 2 * m, 20 + 2 * m, 3), dtype=np.uint8)
    draw_text(big, "WWWWWWWWWW", -3 + m, -4 + m, scale=3)
    assert img.any() and np.array_equal(img, big[m:m + 10, m:m + 20])
    before = img.copy()
    draw_text(img, "far away", 500, 500)
    draw_text(img, "far away", -500, -500)
    assert np.array_equal(img, before)


# --- frames -----------------------------------------------------------------


@pytest.mark.parametrize("L", [8, 50, 64, 100, 600, 2048])
def test_render_frame_sizes(L: int) -> None:
    n = np.random.default_rng(0).random((L, L))
    img = render_frame(n, 0.0, 1.0, "k = 10   gamma = 7.00")
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.shape[0] % 16 == 0 and img.shape[1] % 16 == 0
    if L <= 512:
        assert img.shape[1] >= 512
    elif L >= 2 * 512:
        assert img.shape[1] < L  # block-mean downsampled
        assert 256 <= img.shape[1] <= 1024
    else:  # round(L / 512) == 1: kept at native size, roughly target_size
        assert img.shape[1] == -(-L // 16) * 16


def test_render_frame_upscale_64_and_strip_below() -> None:
    L = 64
    n = np.zeros((L, L))
    n[:, L // 2 :] = 1.0
    img = render_frame(n, 0.0, 1.0, "k = 3")
    assert img.shape[1] == 512
    # Field occupies the top 512 rows untouched by text: exact nearest-neighbour x8.
    field = img[:512]
    assert np.all(field[:, :256] == VIRIDIS[0]) and np.all(field[:, 256:] == VIRIDIS[-1])
    strip = img[512:]
    assert strip.shape[0] > 0
    assert np.all(strip[-1] == BACKGROUND)  # padding row uses the strip colour
    assert (strip != np.array(BACKGROUND, dtype=np.uint8)).any()  # label/colour bar drawn


def test_render_frame_block_mean() -> None:
    n = np.zeros((2048, 2048))
    n[:, 1024:] = 1.0
    img = render_frame(n, 0.0, 1.0, "")
    assert img.shape[1] == 512
    assert np.all(img[:100, :250] == VIRIDIS[0]) and np.all(img[:100, 260:512] == VIRIDIS[-1])


def test_render_frame_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        render_frame(np.zeros(10), 0, 1, "x")


def test_write_png_roundtrip(tmp_path: Path) -> None:
    img = render_frame(np.eye(16), 0.0, 1.0, "eye")
    p = write_png(tmp_path / "sub" / "f.png", img)
    assert np.array_equal(iio.imread(p), img)


# --- movies -----------------------------------------------------------------


def test_write_gif(tmp_path: Path) -> None:
    frames = _frames(4)
    p = write_movie(frames, tmp_path / "m.gif", "gif", fps=8)
    assert p is not None and p.exists()
    back = iio.imread(p, index=None)
    assert back.shape[0] == 4
    assert back.shape[1:3] == frames[0].shape[:2]


def test_write_gif_from_paths_single_frame(tmp_path: Path) -> None:
    f = write_png(tmp_path / "f0.png", _frames(1)[0])
    p = write_movie([f], tmp_path / "one.gif", "gif")
    assert p == tmp_path / "one.gif"
    back = iio.imread(p, index=None)
    frame = iio.imread(f)
    assert back.shape == (1, *frame.shape)  # one frame, read from its PNG
    assert np.array_equal(back[0], frame)  # the frame's few colours survive the palette


@pytest.mark.parametrize("count", [1, 5])
def test_write_mp4(tmp_path: Path, count: int) -> None:
    frames = _frames(count)
    p = write_movie(frames, tmp_path / "m.mp4", "mp4", fps=8)
    assert p is not None and p.exists() and p.stat().st_size > 0
    first = iio.imread(p, index=0, plugin="FFMPEG")
    assert first.shape == frames[0].shape


def test_movie_writer_streams_mp4(tmp_path: Path) -> None:
    with MovieWriter(tmp_path / "s.mp4", "mp4", fps=4) as w:
        for f in _frames(3):
            w.append(f)
    assert w.n_frames == 3
    assert (tmp_path / "s.mp4").stat().st_size > 0
    with pytest.raises(RuntimeError):
        w.append(_frames(1)[0])


def test_movie_writer_rejects_mismatched_frames(tmp_path: Path) -> None:
    w = MovieWriter(tmp_path / "x.gif", "gif")
    w.append(np.zeros((16, 16, 3), np.uint8))
    with pytest.raises(ValueError):
        w.append(np.zeros((32, 16, 3), np.uint8))


def test_write_movie_none_and_bad_fmt(tmp_path: Path) -> None:
    assert write_movie(_frames(2), tmp_path / "n.mp4", "none") is None
    assert not (tmp_path / "n.mp4").exists()
    with pytest.raises(ValueError):
        write_movie(_frames(1), tmp_path / "b.avi", "avi")
    with pytest.raises(ValueError):
        MovieWriter(tmp_path / "b.webm", "webm")
    with pytest.raises(ValueError):
        write_movie([], tmp_path / "e.gif", "gif")
