"""Choosing and starting the Taichi architecture, once per process.

`init(arch, threads)` is the only place that calls `ti.init`. A user's `gpu`
tries CUDA then Vulkan and falls back to the CPU with a one-line warning
(Taichi's own `ti.gpu` and its OpenGL backend crash a headless machine, so they
are never used). Before it starts Vulkan for `gpu`, it asks the Vulkan loader
which device Taichi would pick (`tiheap.devices`): a CPU emulation (llvmpipe /
lavapipe, SwiftShader) is passed over for the native CPU backend, so `gpu`
never runs silently on a software device; `--arch vulkan` still runs on one.
An arch named explicitly that cannot start is a `BackendError`.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import warnings
from dataclasses import dataclass

from . import devices
from .errors import BackendError, UserError

# Set before taichi is imported anywhere: no network version check, no banner.
os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")

#: The arch names a user may ask for (the CLI's choices; configs and sweep files):
#: gpu means cuda, else vulkan on a real GPU, else the CPU with a warning.
ARCHES = ("cpu", "cuda", "vulkan", "metal", "gpu")

#: A device type (`devices.DEVICE_TYPES`, or a CUDA GPU's) in words.
_TYPE_WORDS = {"discrete": "a discrete GPU", "integrated": "an integrated GPU",
               "virtual": "a virtual GPU", "cpu": "a CPU emulation",
               "other": "a device of another type"}


@dataclass(frozen=True)
class Architecture:
    """What actually runs: the arch's name, the CPU thread count (or None) and,
    on a GPU arch, the device's name and type and its memory in bytes (None: not
    known, and on the CPU).

    `device_type` is a `devices.DEVICE_TYPES` word ("discrete", "integrated",
    "virtual", "cpu" for a CPU emulation, "other"); a CUDA GPU is "discrete"
    or "integrated". `device_memory` is the largest DEVICE_LOCAL heap of a
    Vulkan device, the total memory of a CUDA one (`tiheap.devices`); it caps
    the lattices a run may allocate there (`usable_device_memory`).
    """

    name: str
    threads: int | None
    device: str | None = None
    device_type: str | None = None
    device_memory: int | None = None

    @property
    def is_cpu(self) -> bool:
        return self.name == "cpu"

    def describe(self) -> str:
        if self.is_cpu:
            return f"cpu ({self.threads} thread{'s' if self.threads != 1 else ''})"
        if self.device is None:
            return self.name
        kind = _TYPE_WORDS.get(self.device_type or "", "")
        return f"{self.name}: {self.device}" + (f", {kind}" if kind else "")

    def device_record(self) -> dict[str, str]:
        """params.toml's device keys: {} on the CPU backend, else the device's
        name and type ("unknown" where it could not be found)."""
        if self.is_cpu:
            return {}
        return {"device": self.device or "unknown", "device_type": self.device_type or "unknown"}


#: The share of a GPU's memory (`Architecture.device_memory`) a run's lattice
#: fields may take: Taichi's runtime, the driver and other States need the rest.
GPU_MEMORY_FRACTION = 0.9
#: Set (a number of GiB, 2^30 bytes; a float) to say how much device memory
#: tiheap's fields may take instead: for a GPU shared with others, and tests.
GPU_MEMORY_ENV = "TIHEAP_GPU_MEMORY_GB"


def usable_device_memory(arch: Architecture, environ=None) -> tuple[int | None, str]:
    """(bytes of device memory the lattice fields of a run on `arch` may take,
    where that figure comes from, in words); (None, "") where there is no cap:
    on the CPU backend, and on a GPU whose memory is not known when
    TIHEAP_GPU_MEMORY_GB is not set.

    On a GPU arch TIHEAP_GPU_MEMORY_GB (in `environ`, default os.environ), when
    set, is the cap; otherwise GPU_MEMORY_FRACTION of `arch.device_memory`. A
    value that is not a number >= 0 is a UserError. A pure function.
    """
    if arch.is_cpu:
        return None, ""
    environ = os.environ if environ is None else environ
    text = (environ.get(GPU_MEMORY_ENV) or "").strip()
    if text:
        try:
            gib = float(text)
        except ValueError:
            gib = float("nan")
        if not (gib >= 0 and gib < float("inf")):
            raise UserError(f"{GPU_MEMORY_ENV} (the device memory tiheap may use, in GiB) "
                            f"must be a number >= 0, got {text!r}"[:200])
        return int(gib * 2**30), f"{GPU_MEMORY_ENV}={text}"
    if not arch.device_memory:
        return None, ""
    return (int(GPU_MEMORY_FRACTION * arch.device_memory),
            f"{GPU_MEMORY_FRACTION:.0%} of its {format_bytes(arch.device_memory)}; "
            f"{GPU_MEMORY_ENV} overrides")


def format_bytes(n: int) -> str:
    """A size in words: '41.9 GiB', '3.3 MiB', '512.0 KiB'."""
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{n} B"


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
    if arch == "gpu":
        _current = _init_gpu(threads)
    else:
        _current = _with_device(_start(arch, threads))
    return _current


def _init_gpu(threads: int | None) -> Architecture:
    """cuda; else vulkan if Taichi would start it on a real GPU; else the CPU,
    with one line on stderr saying why."""
    try:
        return _with_device(_start("cuda", threads))
    except BackendError as e:
        cuda_failure = str(e)
    arch, device, message = choose_gpu(_query_vulkan(), devices.visible_device(), cuda_failure)
    if arch == "vulkan":
        try:
            started = _start("vulkan", threads)
            if device is None:
                return _with_device(started)
            return Architecture(started.name, started.threads, device.name, device.type,
                                device.memory)
        except BackendError as e:
            message = no_gpu_message([cuda_failure, str(e)])
    print(message, file=sys.stderr)
    return _start("cpu", threads or os.cpu_count() or 1)


def _query_vulkan() -> list[devices.VulkanDevice] | None:
    """The loader's Vulkan devices; None where tiheap cannot ask (macOS, whose
    Vulkan is Taichi's own MoltenVK: Apple GPUs only)."""
    if sys.platform == "darwin":
        return None
    return devices.vulkan_devices()


def choose_gpu(vulkan: list[devices.VulkanDevice] | None, visible: str | None = None,
               cuda_failure: str | None = None
               ) -> tuple[str, devices.VulkanDevice | None, str | None]:
    """What `gpu` runs once CUDA failed: ("vulkan", the device Taichi would use
    or None where `vulkan` is None (not known), None) or ("cpu", None, the one
    line for stderr). `vulkan`: the loader's devices in order (`devices.
    vulkan_devices`); `visible`: TI_VISIBLE_DEVICE. A pure function."""
    if vulkan is None:
        return "vulkan", None, None
    device = devices.taichi_vulkan_device(vulkan, visible)
    if device is None:
        why = ("no Vulkan device found" if not vulkan else
               "no Vulkan device with a compute queue")
        return "cpu", None, no_gpu_message([cuda_failure, f"arch vulkan: {why}"])
    if not device.is_cpu:
        return "vulkan", device, None
    if len(vulkan) == 1:
        which = f"the only Vulkan device is {device.name}"
    elif all(d.is_cpu for d in vulkan):
        which = (f"every Vulkan device is a CPU emulation "
                 f"({', '.join(d.name for d in vulkan)}); Taichi would use {device.name}")
    else:
        named = (f" (TI_VISIBLE_DEVICE={visible.strip()})"
                 if visible and visible.strip() else "")
        which = f"the Vulkan device Taichi would use{named} is {device.name}"
    no_cuda = "no CUDA GPU, and " if cuda_failure is not None else ""
    return "cpu", None, (f"tiheap: {no_cuda}{which}, a CPU emulation; falling back to cpu, "
                         f"the native backend (ask for --arch vulkan to use it)")


def no_gpu_message(failures: list[str | None]) -> str:
    """The one line of a `gpu` that found no GPU backend at all."""
    why = "; ".join(f for f in failures if f)
    return f"tiheap: no GPU backend available ({why}); falling back to cpu"


def _with_device(arch: Architecture) -> Architecture:
    """`arch` with its device's name, type and memory, where they can be found."""
    found = None
    if arch.name == "cuda":
        named = devices.cuda_device()
        found = (*named, devices.cuda_memory()) if named is not None else None
    elif arch.name == "vulkan":
        d = devices.taichi_vulkan_device(_query_vulkan() or [], devices.visible_device())
        found = (d.name, d.type, d.memory) if d is not None else None
    if found is None:
        return arch
    return Architecture(arch.name, arch.threads, *found)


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
