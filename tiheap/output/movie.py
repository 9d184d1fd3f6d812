"""Assemble rendered frames into a GIF or an H.264 MP4.

Frames go to disk as they come, so a long run never holds them in memory:
MP4 frames are streamed straight into ffmpeg (the binary bundled with
imageio-ffmpeg, so it works headless and needs no system ffmpeg), GIF
frames are encoded one by one by `_GifStream` (Pillow's own GIF writer
keeps every frame until the end). A GIF frame is held back only until the
next one is known to differ, since identical consecutive frames become one
longer frame, as Pillow writes them.

A movie is written under a temporary name beside its path and renamed to
it only when whole, so a file at the movie's path is always a finished
movie. After an error (the ``with`` block raised) the frames so far are
kept as ``NAME.partial.EXT``, and one line on stderr says so.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType

import imageio.v3 as iio
import imageio_ffmpeg
import numpy as np
from PIL import GifImagePlugin, Image

from .files import publish, temp_beside

FORMATS = ("gif", "mp4", "none")
_ALIGN = 16  # H.264 macroblock: pad instead of letting ffmpeg rescale

FrameLike = np.ndarray | str | os.PathLike[str]


def _check_fmt(fmt: str) -> str:
    f = str(fmt).lower()
    if f not in FORMATS:
        raise ValueError(f"unknown movie format {fmt!r}; expected one of {FORMATS}")
    return f


def _as_rgb(frame: FrameLike) -> np.ndarray:
    """Load/normalise one frame to a contiguous (H, W, 3) uint8 array."""
    if isinstance(frame, (str, os.PathLike)):
        frame = iio.imread(frame)
    a = np.asarray(frame)
    if a.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 RGB, got dtype {a.dtype}")
    if a.ndim == 2:  # greyscale
        a = np.stack([a] * 3, axis=-1)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"frames must have shape (H, W, 3), got {a.shape}")
    return np.ascontiguousarray(a[:, :, :3])


def _pad_to_block(a: np.ndarray) -> np.ndarray:
    """Pad bottom/right with black to multiples of 16 (yuv420p needs even sizes)."""
    h, w = a.shape[:2]
    ph, pw = (-h) % _ALIGN, (-w) % _ALIGN
    if ph or pw:
        a = np.pad(a, ((0, ph), (0, pw), (0, 0)))
    return a


class _GifStream:
    """An animated GIF written frame by frame, with what Pillow's ``save_all``
    gives for the same frames: each frame quantised to an adaptive palette of
    its own, a later frame cropped to the box where it differs from the one
    before, identical consecutive frames merged into one longer frame; the
    first frame's palette is the global one, and the GIF loops forever.
    Holds at most one frame back (and the colours of the last one written)."""

    def __init__(self, path: Path, duration_ms: float) -> None:
        self._fp = open(path, "wb")  # noqa: SIM115 - closed by close()/discard()
        self._duration = duration_ms
        self._pending: list | None = None  # [P image, seen RGB, duration, box]

    def append(self, rgb: np.ndarray) -> None:
        im = Image.fromarray(rgb).convert("P", palette=Image.Palette.ADAPTIVE)
        seen = np.asarray(im.convert("RGB"))  # what a reader of the GIF gets
        if self._pending is None:
            self._pending = [im, seen, self._duration, None]
            return
        last = self._pending[1]
        differ = np.any(seen != last, axis=2)
        if not differ.any():
            self._pending[2] += self._duration
            return
        rows, cols = np.flatnonzero(differ.any(axis=1)), np.flatnonzero(differ.any(axis=0))
        box = (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)
        self._write(*self._pending)
        self._pending = [im, seen, self._duration, box]

    def _write(self, im: Image.Image, seen: np.ndarray, duration: float, box) -> None:
        # getheader optimises the palette in place (Pillow's save does the same)
        # and gives the global header; getdata one frame's header and pixels.
        info = {"optimize": True, "loop": 0, "duration": duration}
        header, _ = GifImagePlugin.getheader(im, None, info)
        if box is None:
            self._fp.writelines(header)
            params = {"duration": duration}
        else:
            params = {"duration": duration, "include_color_table": True}
            if box != (0, 0, *im.size):
                im = im.crop(box)
        self._fp.writelines(GifImagePlugin.getdata(im, box[:2] if box else (0, 0), **params))

    def close(self) -> None:
        """Write the held-back frame and the trailer, and close the file."""
        if self._pending is not None:
            self._write(*self._pending)
            self._pending = None
        self._fp.write(b";")
        self._fp.close()

    def discard(self) -> None:
        self._pending = None
        self._fp.close()


class MovieWriter:
    """Write a movie frame by frame: ``append(frame)`` repeatedly, then ``close()``.

    Usable as a context manager.  All frames must have the same size.  With
    ``fmt="none"`` everything is a no-op.  ``close()`` returns the written
    path, or ``None`` if nothing was written (``fmt="none"`` or no frames).
    Note for GIF: the encoder merges consecutive identical frames into one
    longer frame, so a read-back may show fewer frames (same total duration).
    """

    def __init__(self, path: str | os.PathLike[str], fmt: str, fps: float = 8) -> None:
        self.fmt = _check_fmt(fmt)
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps!r}")
        self.path = Path(path)
        self.fps = float(fps)
        self.n_frames = 0
        self._shape: tuple[int, ...] | None = None
        self._gif: _GifStream | None = None  # started lazily
        self._ffmpeg = None  # imageio_ffmpeg.write_frames generator, started lazily
        self._tmp: Path | None = None  # the movie being written, until it is whole
        self._closed = False
        self._result: Path | None = None

    @property
    def partial_path(self) -> Path:
        """Where the frames written before an error are kept: NAME.partial.EXT."""
        return self.path.with_name(f"{self.path.stem}.partial{self.path.suffix}")

    def append(self, frame: FrameLike) -> None:
        """Add one frame (array or image path)."""
        if self._closed:
            raise RuntimeError("MovieWriter is closed")
        if self.fmt == "none":
            return
        a = _as_rgb(frame)
        if self._shape is None:
            self._shape = a.shape
            self.path.parent.mkdir(parents=True, exist_ok=True)
        elif a.shape != self._shape:
            raise ValueError(f"frame shape {a.shape} differs from first frame {self._shape}")
        if self.fmt == "gif":
            if self._gif is None:
                self._tmp = temp_beside(self.path, suffix=".gif")
                self._gif = _GifStream(self._tmp, 1000.0 / self.fps)  # ms per frame
            self._gif.append(a)
        else:
            a = _pad_to_block(a)
            if self._ffmpeg is None:
                self._tmp = temp_beside(self.path, suffix=".mp4")  # ffmpeg: by its suffix
                self._ffmpeg = imageio_ffmpeg.write_frames(
                    str(self._tmp),
                    size=(a.shape[1], a.shape[0]),
                    fps=self.fps,
                    codec="libx264",
                    pix_fmt_in="rgb24",
                    pix_fmt_out="yuv420p",  # what browsers/players accept
                    macro_block_size=1,  # we already padded; never rescale
                    quality=7,  # -> libx264 crf 15: crisp pixel edges, still small
                    output_params=["-movflags", "+faststart"],
                )
                self._ffmpeg.send(None)  # start the ffmpeg process
            self._ffmpeg.send(a.tobytes())
        self.n_frames += 1

    def close(self) -> Path | None:
        """Finish the file and put it at its path; safe to call twice."""
        if self._closed:
            return self._result
        self._closed = True
        if self.fmt == "none" or self.n_frames == 0:
            return None
        try:
            self._finish(self.path)
        except BaseException:
            self._discard()
            raise
        self._result = self.path
        return self.path

    def abort(self) -> Path | None:
        """After an error: keep the frames so far as `partial_path` (never at
        the movie's own path), say so on stderr, and return it (None if there
        was nothing to keep or it could not be kept)."""
        if self._closed:
            return self._result
        self._closed = True
        if self.fmt == "none" or self.n_frames == 0:
            self._discard()
            return None
        try:
            self._finish(self.partial_path)
        except Exception:  # noqa: BLE001 - the error being handled is the one to report
            self._discard()
            print(f"tiheap: warning: the movie {self.path} stopped by an error after "
                  f"{self.n_frames} frames; none of it was kept", file=sys.stderr)
            return None
        print(f"tiheap: warning: the movie stopped by an error after {self.n_frames} frames; "
              f"they are in {self.partial_path}, not {self.path.name}", file=sys.stderr)
        return self.partial_path

    def _finish(self, target: Path) -> None:
        if self._gif is not None:
            gif, self._gif = self._gif, None
            gif.close()
        elif self._ffmpeg is not None:
            ffmpeg, self._ffmpeg = self._ffmpeg, None
            ffmpeg.close()  # flushes and waits for ffmpeg to exit
        if self._tmp is not None:
            publish(self._tmp, target)
            self._tmp = None

    def _discard(self) -> None:
        if self._gif is not None:
            with contextlib.suppress(Exception):
                self._gif.discard()
            self._gif = None
        if self._ffmpeg is not None:
            with contextlib.suppress(Exception):
                self._ffmpeg.close()
            self._ffmpeg = None
        if self._tmp is not None:
            self._tmp.unlink(missing_ok=True)
            self._tmp = None

    def __enter__(self) -> MovieWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_movie(
    frames: Iterable[FrameLike],
    path: str | os.PathLike[str],
    fmt: str,
    fps: float = 8,
) -> Path | None:
    """Write ``frames`` (arrays or image paths) to ``path`` as ``fmt`` ("gif", "mp4", "none").

    Returns the path written, or ``None`` for ``fmt="none"`` (nothing is
    read or written then).  Raises ``ValueError`` for an unknown format or
    an empty frame sequence.  Paths are read one at a time, so an MP4 from
    image files never holds all frames in memory.
    """
    f = _check_fmt(fmt)
    if f == "none":
        return None
    with MovieWriter(path, f, fps) as w:
        for frame in frames:
            w.append(frame)
        if w.n_frames == 0:
            raise ValueError("write_movie needs at least one frame")
    return w.close()
