"""Choosing and starting the Taichi architecture, once per process.

`init(arch, threads)` is the only place that calls `ti.init`. A user's `gpu`
tries CUDA then Vulkan and falls back to the CPU with a warning (Taichi's own
`ti.gpu` and its OpenGL backend crash a headless machine, so they are never
used). An arch named explicitly that cannot start is a `BackendError`.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import warnings
from dataclasses import dataclass

from .errors import BackendError

# Set before taichi is imported anywhere: no network version check, no banner.
os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")

#: The arch names a user may ask for (the CLI's choices; configs and sweep files):
#: gpu means cuda, else vulkan, else the CPU with a warning.
ARCHES = ("cpu", "cuda", "vulkan", "metal", "gpu")


@dataclass(frozen=True)
class Architecture:
    """What actually runs: the arch's name and the CPU thread count (or None)."""

    name: str
    threads: int | None

    @property
    def is_cpu(self) -> bool:
        return self.name == "cpu"

    def describe(self) -> str:
        if self.is_cpu:
            return f"cpu ({self.threads} thread{'s' if self.threads != 1 else ''})"
        return self.name


_current: Architecture | None = None


def current() -> Architecture | None:
    """The architecture initialised in this process, or None."""
    return _current


def init(arch: str = "cpu", threads: int | None = None) -> Architecture:
    """Start Taichi on `arch` (once per process) and return what runs.

    Calling it again with the same request returns the running architecture;
    asking for a different one in the same process is an error, because
    Taichi fields of the old runtime would silently become invalid.
    """
    global _current
    arch = (arch or "cpu").lower()
    if arch not in ARCHES:
        raise BackendError(f"unknown arch {arch!r}; choose one of {', '.join(ARCHES)}")
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int)
                                or threads < 1):
        raise BackendError(f"threads must be a positive integer, got {threads!r}")
    if arch == "cpu" and threads is None:
        threads = os.cpu_count() or 1
    if _current is not None:
        if arch in (_current.name, "gpu") and (threads is None or threads == _current.threads
                                              or not _current.is_cpu):
            return _current
        raise BackendError(
            f"Taichi already runs on {_current.describe()} in this process; "
            f"cannot switch to {arch}"
        )
    if os.environ.get("TI_ARCH"):
        # Taichi lets TI_ARCH override the argument; be explicit instead.
        warnings.warn(f"TI_ARCH={os.environ['TI_ARCH']} is set and ignored; "
                      f"tiheap uses --arch", stacklevel=2)
        os.environ.pop("TI_ARCH")
    candidates = {"gpu": ["cuda", "vulkan"]}.get(arch, [arch])
    failures = []
    for name in candidates:
        try:
            _current = _start(name, threads)
            return _current
        except BackendError as e:
            failures.append(str(e))
    if arch == "gpu":
        print(f"tiheap: no GPU backend available ({'; '.join(failures)}); "
              f"falling back to cpu", file=sys.stderr)
        _current = _start("cpu", threads or os.cpu_count() or 1)
        return _current
    raise BackendError(failures[0])


def _start(name: str, threads: int | None) -> Architecture:
    import taichi as ti  # only when an arch starts: `import tiheap` stays free of Taichi

    if name == "metal" and sys.platform != "darwin":
        raise BackendError("arch metal is only available on macOS")
    ti_arch = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan, "metal": ti.metal}[name]
    kwargs = dict(
        arch=ti_arch,
        # fast_math changes results between backends and runs; exactness first.
        fast_math=False,
        default_fp=ti.f32,
        default_ip=ti.i32,
        enable_fallback=False,
        log_level=ti.ERROR,  # Taichi C++ warnings (e.g. "libcuda not found") are ours to report
        random_seed=0,  # tiheap never uses ti.random(); see kernels/rng.py
    )
    if name == "cpu":
        kwargs["cpu_max_num_threads"] = int(threads)
    try:
        # ti.init prints "[Taichi] Starting on arch=..." unconditionally;
        # tiheap reports the arch itself.
        with contextlib.redirect_stdout(io.StringIO()):
            ti.init(**kwargs)
    except Exception as e:  # Taichi raises RuntimeError or its own types
        raise BackendError(f"arch {name} is not available on this machine "
                           f"(Taichi says: {str(e).strip() or type(e).__name__})") from None
    actual = ti.lang.impl.current_cfg().arch
    if actual != ti_arch:
        ti.reset()
        raise BackendError(f"arch {name} is not available here (Taichi started {actual})")
    return Architecture(name, int(threads) if name == "cpu" else None)
