"""Support of the gpu set (tests/test_gpu_*.py): GPU code paths on a real Vulkan device.

    python -m pytest -m gpu

A Vulkan device is enough: Debian's mesa-vulkan-drivers gives lavapipe, a
conformant Vulkan 1.3 device on the CPU, so the set runs on an ordinary
machine (slowly). Taichi runs one arch per process, and the suite's other
files start it on the CPU, so every test here runs its Vulkan work in a
fresh Python process (`run_py`).

Without a Vulkan device every test skips with the reason. With one, a skip
is a failure: the set must really have run where it could.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).parent
ROOT = HERE.parent
_PROBE = "from tiheap import backend; print(backend.init('vulkan').describe())"


def _env() -> dict[str, str]:
    env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
    env.pop("TI_ARCH", None)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(HERE)])
    return env


@functools.cache
def vulkan_device() -> str | None:
    """The Vulkan device Taichi starts on here, or None (asked in a child process)."""
    try:
        r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                           timeout=120, env=_env(), cwd=ROOT)
    except subprocess.TimeoutExpired:
        return None
    return r.stdout.strip().splitlines()[-1] if r.returncode == 0 and r.stdout.strip() else None


def run_py(args: list[str], timeout: float = 600, check: bool = True,
           cwd: Path | None = None, env: dict[str, str] | None = None
           ) -> subprocess.CompletedProcess:
    """`python ARGS` in a fresh process (tests/ on its path); fails the test with
    the child's stderr when it exits non-zero and `check`."""
    r = subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, env={**_env(), **(env or {})}, cwd=cwd or ROOT)
    if check and r.returncode != 0:
        pytest.fail(f"python {' '.join(map(str, args))} exited {r.returncode}:\n"
                    f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return r


def last_json(r: subprocess.CompletedProcess):
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="session")
def vulkan() -> str:
    """The Vulkan device's name; skips the test (a failure, see above) without one."""
    name = vulkan_device()
    if name is None:
        pytest.skip("no Vulkan device: install mesa-vulkan-drivers and libvulkan1 "
                    "(Debian) or a GPU driver to run the gpu set")
    return name
