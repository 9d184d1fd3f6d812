"""Assemble rendered frames into a GIF or an H.264 MP4.

MP4 frames are streamed straight into ffmpeg (the binary bundled with
imageio-ffmpeg, so it works headless and needs no system ffmpeg), so a long
run never holds all frames in memory.  GIF frames are buffered until
``close()`` because the GIF writer needs them all at once.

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
        self._gif_frames: list[np.ndarray] = []
        self._ffmpeg = None  # imageio_ffmpeg.write_frames generator, started lazily
        self._tmp: Path | None = None  # the MP4 ffmpeg writes, until it is whole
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
            self._gif_frames.append(a)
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
        if self.fmt == "gif":
            tmp = temp_beside(target, suffix=".gif")
            try:
                iio.imwrite(
                    tmp,
                    np.stack(self._gif_frames),
                    extension=".gif",
                    duration=1000.0 / self.fps,  # ms per frame
                    loop=0,  # loop forever
                )
                publish(tmp, target)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            self._gif_frames = []
        elif self._ffmpeg is not None:
            ffmpeg, self._ffmpeg = self._ffmpeg, None
            ffmpeg.close()  # flushes and waits for ffmpeg to exit
            publish(self._tmp, target)
            self._tmp = None

    def _discard(self) -> None:
        self._gif_frames = []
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
