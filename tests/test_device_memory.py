"""The GPU memory cap (issue #25): a lattice whose Taichi fields do not fit in
the device's memory, or in one field's 32-bit index, is refused in one line
before anything is allocated.

CPU only and fast: the estimate is checked against States built on the CPU,
the rule is a pure function of an `Architecture` and an environment, and the
CLI's refusal runs in-process with a Vulkan `Architecture` monkeypatched in.
(The same refusal on a real Vulkan device is the gpu set's.)
"""

from __future__ import annotations

import math

import pytest
import taichi as ti

from tiheap import backend, devices, state
from tiheap.backend import GPU_MEMORY_ENV, GPU_MEMORY_FRACTION, Architecture
from tiheap.batch import Batch
from tiheap.cli import main
from tiheap.errors import DeviceMemoryError, ParameterError, UserError
from tiheap.simulation import Simulation
from tiheap.sweep.grouping import BYTES_PER_SITE, GPU_BYTES_PER_SITE

MiB, GiB = 2**20, 2**30
VULKAN = Architecture("vulkan", None, "NVIDIA GeForce RTX 4090", "discrete", 24 * GiB)
NO_ENV: dict[str, str] = {}


def _on(arch: Architecture, monkeypatch) -> None:
    """Make the loop (and the CLI) see `arch`; the fields stay on this process's CPU."""
    monkeypatch.setattr(backend, "current", lambda: arch)
    monkeypatch.setattr(backend, "init", lambda name="cpu", threads=None: arch)


# ---- the estimate ----------------------------------------------------------

@pytest.mark.parametrize("L, R", [(4, 1), (8, 3), (64, 1), (130, 2), (200, 5)])
@pytest.mark.parametrize("site_parallel", [False, True])
def test_the_estimate_is_the_bytes_of_a_built_state(L, R, site_parallel):
    s = state.acquire(L, R, site_parallel=site_parallel)
    try:
        assert state.estimate_nbytes(L, R, site_parallel) == state.nbytes(s)
        sizes = [math.prod(f.shape) for f in vars(s).values() if isinstance(f, ti.Field)]
        assert state.largest_field(L, R, site_parallel) == max(sizes)
    finally:
        state.release(s)


def test_the_estimate_grows_with_the_per_site_bytes_of_each_schedule():
    # At large L the (R, L, L) fields are nearly everything.
    for sp, per_site in ((True, GPU_BYTES_PER_SITE), (False, BYTES_PER_SITE)):
        L, R = 4096, 3
        est = state.estimate_nbytes(L, R, sp)
        assert per_site * R * L * L < est < 1.06 * per_site * R * L * L


# ---- the rule --------------------------------------------------------------

def test_a_lattice_that_fits_passes():
    state.check_fits(4096, 8, True, VULKAN, NO_ENV)  # 6.4 GiB of 21.6 GiB usable


def test_a_lattice_that_does_not_fit_is_refused_in_words():
    with pytest.raises(DeviceMemoryError) as e:
        state.check_fits(30000, 1, True, VULKAN, NO_ENV)
    msg = str(e.value)
    assert isinstance(e.value, ParameterError) and isinstance(e.value, UserError)
    assert msg.startswith("L = 30000 x 1 replica needs 42.7 GiB of device memory; ")
    assert "vulkan: NVIDIA GeForce RTX 4090 has 21.6 GiB usable" in msg
    assert f"90% of its 24.0 GiB; {GPU_MEMORY_ENV} overrides" in msg
    assert "smaller L" in msg and "fewer replicas per batch" in msg and "--arch cpu" in msg
    assert "\n" not in msg
    # The same lattice in a batch: the replicas are counted.
    with pytest.raises(DeviceMemoryError, match=r"^L = 8192 x 8 replicas needs 25\.\d GiB"):
        state.check_fits(8192, 8, True, VULKAN, NO_ENV)


def test_the_cap_is_the_fraction_of_the_device_memory():
    assert GPU_MEMORY_FRACTION == 0.9
    usable, _ = backend.usable_device_memory(VULKAN, NO_ENV)
    assert usable == int(0.9 * 24 * GiB)
    fits = max(L for L in range(20000, 23000)
               if state.estimate_nbytes(L, 1, True) <= usable)
    assert 20000 < fits < 22999
    state.check_fits(fits, 1, True, VULKAN, NO_ENV)
    with pytest.raises(DeviceMemoryError):
        state.check_fits(fits + 1, 1, True, VULKAN, NO_ENV)


def test_the_environment_variable_overrides_the_device_memory():
    env = {GPU_MEMORY_ENV: "0.001"}
    with pytest.raises(DeviceMemoryError) as e:
        state.check_fits(256, 1, True, VULKAN, env)
    assert "needs 3.2 MiB of device memory" in str(e.value)
    assert f"has 1.0 MiB usable ({GPU_MEMORY_ENV}=0.001)" in str(e.value)
    # Larger than the device says: the user knows best (a shared GPU, a test).
    state.check_fits(30000, 1, True, VULKAN, {GPU_MEMORY_ENV: "64"})
    # It applies where the device's memory is not known, too.
    unknown = Architecture("vulkan", None)
    with pytest.raises(DeviceMemoryError, match=r"; vulkan has 1\.0 MiB usable"):
        state.check_fits(256, 1, True, unknown, env)
    # Blank is not set; anything else that is not a number >= 0 is the user's to fix.
    state.check_fits(30000, 1, True, unknown, {GPU_MEMORY_ENV: " "})
    for bad in ("lots", "-1", "nan", "inf"):
        with pytest.raises(UserError, match=GPU_MEMORY_ENV):
            state.check_fits(256, 1, True, VULKAN, {GPU_MEMORY_ENV: bad})


def test_unknown_memory_and_the_cpu_are_not_capped():
    for arch in (Architecture("vulkan", None, "some GPU", "discrete"),
                 Architecture("cuda", None)):
        assert backend.usable_device_memory(arch, NO_ENV) == (None, "")
        state.check_fits(40000, 1, True, arch, NO_ENV)
    cpu = Architecture("cpu", 2)
    assert backend.usable_device_memory(cpu, {GPU_MEMORY_ENV: "0.001"}) == (None, "")
    state.check_fits(40000, 1, False, cpu, {GPU_MEMORY_ENV: "0.001"})


def test_more_elements_than_a_32_bit_index_are_refused_on_every_arch():
    cpu = Architecture("cpu", 2)
    state.check_fits(46340, 1, False, cpu, NO_ENV)  # params.L_MAX: L^2 < 2^31
    for arch, sp in ((cpu, False), (Architecture("vulkan", None), True)):
        with pytest.raises(DeviceMemoryError) as e:
            state.check_fits(46340, 2, sp, arch, NO_ENV)
        assert "L = 46340 x 2 replicas puts 4,294,791,200 elements in one Taichi field" \
            in str(e.value)
        assert "at most 1 replica per batch" in str(e.value)
    with pytest.raises(DeviceMemoryError, match="at most 131,071 replicas"):
        state.check_fits(128, 131072, False, cpu, NO_ENV)
    # A small L's largest field is a ring buffer of the CPU schedule.
    assert state.largest_field(4, 1, False) == 48 and state.largest_field(4, 1, True) == 16


def test_the_device_memory_of_the_architecture():
    assert Architecture("cpu", 2).device_memory is None
    assert devices.cuda_memory("libcuda-missing-for-tests.so.9") is None
    assert devices.cuda_memory("libc.so.6") is None
    # A device found by the loader carries its largest DEVICE_LOCAL heap (or None).
    for d in devices.vulkan_devices():
        assert d.memory is None or d.memory > 0


def test_the_architecture_carries_the_memory_of_the_device_taichi_uses(monkeypatch):
    rtx = devices.VulkanDevice("RTX", "discrete", 1, (1, 3, 0), memory=24 * GiB)
    llvmpipe = devices.VulkanDevice("llvmpipe", "cpu", 0, (1, 3, 0), memory=2 * GiB)
    monkeypatch.setattr(backend, "_query_vulkan", lambda: [llvmpipe, rtx])
    monkeypatch.delenv("TI_VISIBLE_DEVICE", raising=False)
    vk = backend._with_device(Architecture("vulkan", None))
    assert (vk.device, vk.device_memory) == ("RTX", 24 * GiB)
    monkeypatch.setattr(devices, "cuda_device", lambda: ("NVIDIA H100 80GB HBM3", "discrete"))
    monkeypatch.setattr(devices, "cuda_memory", lambda: 80 * GiB)
    cuda = backend._with_device(Architecture("cuda", None))
    assert cuda == Architecture("cuda", None, "NVIDIA H100 80GB HBM3", "discrete", 80 * GiB)
    monkeypatch.setattr(devices, "cuda_memory", lambda: None)  # named, memory unknown
    assert backend._with_device(Architecture("cuda", None)).device_memory is None


# ---- where it bites --------------------------------------------------------

def test_a_simulation_and_a_batch_are_refused_before_allocating(monkeypatch, params):
    _on(Architecture("vulkan", None, "llvmpipe", "cpu", 1 * MiB), monkeypatch)
    monkeypatch.delenv(GPU_MEMORY_ENV, raising=False)
    built = []
    monkeypatch.setattr(state, "_build", lambda *a: built.append(a))
    with pytest.raises(DeviceMemoryError, match="L = 256 x 1 replica needs"):
        Simulation(params(L=256))
    with pytest.raises(DeviceMemoryError, match="L = 128 x 4 replicas needs"):
        Batch([params(L=128, seed=s) for s in range(4)])
    assert built == []


def test_the_cli_refuses_in_one_line(monkeypatch, tmp_path, capsys):
    _on(Architecture("vulkan", None, "llvmpipe (LLVM 15.0.6, 256 bits)", "cpu", 1 * MiB),
        monkeypatch)
    monkeypatch.delenv(GPU_MEMORY_ENV, raising=False)
    out = tmp_path / "run"
    rc = main(["--arch", "vulkan", "--L", "256", "--shakes", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and not out.exists()
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("tiheap: error: L = 256 x 1 replica needs 3.2 MiB of device memory; "
                          "vulkan: llvmpipe (LLVM 15.0.6, 256 bits) has 921.6 KiB usable "
                          f"(90% of its 1.0 MiB; {GPU_MEMORY_ENV} overrides)")
