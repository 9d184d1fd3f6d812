"""A GIF is streamed to disk frame by frame (#19 item 7): memory does not grow
with the number of frames, and a reader sees what Pillow's own writer gave."""

import gc
import tracemalloc
from pathlib import Path

import imageio.v3 as iio
import numpy as np
from PIL import Image, ImageSequence

from tiheap.output.movie import MovieWriter


def _frames(H: int, W: int, n: int, seed: int = 0) -> list[np.ndarray]:
    """Frames of 20 colours that change in a small box, with repeats (which
    the GIF merges), ending with one of more than 256 colours (quantised)."""
    rng = np.random.default_rng(seed)
    cols = rng.integers(0, 256, (20, 3), dtype=np.uint8)
    base = cols[rng.integers(0, 20, (H, W))]
    out = []
    for i in range(n):
        if i % 3 != 2:
            base = base.copy()
            y, x = rng.integers(0, H), rng.integers(0, W)
            base[y:y + 5, x:x + 7] = cols[rng.integers(0, 20)]
        out.append(base)
    out.append(rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    return out


def _decode(path: Path) -> tuple[list[tuple[np.ndarray, int]], int | None]:
    im = Image.open(path)
    frames = [(np.asarray(f.convert("RGB")).copy(), f.info.get("duration"))
              for f in ImageSequence.Iterator(im)]
    return frames, im.info.get("loop")


def test_streamed_gif_reads_back_as_pillows_own(tmp_path: Path) -> None:
    for H, W, n in ((40, 56, 12), (300, 200, 6), (17, 33, 5)):
        frames = _frames(H, W, n)
        iio.imwrite(tmp_path / "pillow.gif", np.stack(frames), extension=".gif",
                    duration=125.0, loop=0)  # the writer used before: all frames at once
        with MovieWriter(tmp_path / "stream.gif", "gif", fps=8) as w:
            for f in frames:
                w.append(f)
        want, loop_want = _decode(tmp_path / "pillow.gif")
        got, loop_got = _decode(tmp_path / "stream.gif")
        assert loop_got == loop_want == 0
        assert len(got) == len(want) < len(frames)  # repeats merged as Pillow merges them
        for (a, da), (b, db) in zip(got, want, strict=True):
            assert da == db and np.array_equal(a, b)


def test_gif_frames_go_to_disk_as_they_come(tmp_path: Path) -> None:
    """150 frames of 48 KiB: what the writer holds stays under two frames'
    worth while the file on disk grows (before, every frame was kept until
    close and nothing was on disk). Held is what is left after a garbage
    collection: Pillow's getdata leaves a little cyclic garbage per frame."""
    rng = np.random.default_rng(1)
    H = W = 128
    frame_bytes = H * W * 3
    w = MovieWriter(tmp_path / "m.gif", "gif", fps=8)
    held, sizes = [], []
    tracemalloc.start()
    try:
        for i in range(150):
            a = np.zeros((H, W, 3), np.uint8)
            a[:, :, 0] = rng.integers(0, 8, (H, W)) * 32
            a[i % H, :, 1] = 255
            w.append(a)
            del a
            if i % 50 == 49:
                gc.collect()
                held.append(tracemalloc.get_traced_memory()[0])
                sizes.append(sum(p.stat().st_size for p in tmp_path.glob(".m.gif.*")))
    finally:
        tracemalloc.stop()
    assert max(held) < 2 * frame_bytes + 100_000, held
    assert 0 < sizes[0] < sizes[1] < sizes[2], sizes
    assert not (tmp_path / "m.gif").exists()
    assert w.close() == tmp_path / "m.gif"
    frames, _ = _decode(tmp_path / "m.gif")
    assert len(frames) == 150
