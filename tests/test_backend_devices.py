"""`--arch gpu` never runs silently on a software device (issue #25, item 5).

The choice is a pure function of the Vulkan devices the loader lists
(`backend.choose_gpu`, `devices.taichi_vulkan_device`: Taichi 1.7.4's rule),
the ctypes query never raises, and params.toml records the device. No GPU and
no Vulkan needed (the one test that looks at the real device skips without a
CPU-type Vulkan device).
"""

from __future__ import annotations

import tomllib

import pytest

from tiheap import backend, devices
from tiheap.backend import Architecture, choose_gpu
from tiheap.devices import VulkanDevice, taichi_vulkan_device
from tiheap.job import RunOptions, resume_job, run_job
from tiheap.params import load_config

LLVMPIPE = VulkanDevice("llvmpipe (LLVM 15.0.6, 256 bits)", "cpu", 0, (1, 3, 230), True, True)
SWIFTSHADER = VulkanDevice("SwiftShader Device (LLVM 10.0.0)", "cpu", 1, (1, 3, 0))
RTX = VulkanDevice("NVIDIA GeForce RTX 4090", "discrete", 1, (1, 3, 277))
IGPU = VulkanDevice("Intel(R) UHD Graphics 770", "integrated", 0, (1, 3, 255))
NO_CUDA = "arch cuda is not available on this machine (Taichi says: no libcuda)"


def _devs(*pairs):
    """Devices in the loader's order from (name, type) pairs."""
    return [VulkanDevice(n, t, index=i) for i, (n, t) in enumerate(pairs)]


# ---- the rule --------------------------------------------------------------

def test_a_cpu_emulation_alone_is_passed_over_for_the_cpu_backend():
    arch, device, message = choose_gpu([LLVMPIPE], None, NO_CUDA)
    assert arch == "cpu" and device is None
    assert message.startswith("tiheap: ") and "\n" not in message
    assert "llvmpipe (LLVM 15.0.6, 256 bits)" in message and "CPU emulation" in message
    assert "--arch vulkan" in message and "falling back to cpu" in message


def test_several_cpu_emulations_are_all_passed_over():
    arch, device, message = choose_gpu(_devs(("llvmpipe", "cpu"), ("SwiftShader", "cpu")))
    assert (arch, device) == ("cpu", None)
    assert "every Vulkan device is a CPU emulation" in message and "SwiftShader" in message


def test_a_discrete_gpu_beside_llvmpipe_is_chosen_whatever_the_order():
    for devs in (_devs(("llvmpipe", "cpu"), ("RTX", "discrete")),
                 _devs(("RTX", "discrete"), ("llvmpipe", "cpu"))):
        arch, device, message = choose_gpu(devs, None, NO_CUDA)
        assert arch == "vulkan" and device.name == "RTX" and message is None


def test_no_vulkan_device_falls_back_with_the_reasons():
    arch, device, message = choose_gpu([], None, NO_CUDA)
    assert (arch, device) == ("cpu", None)
    assert "no Vulkan device found" in message and "no libcuda" in message
    assert "falling back to cpu" in message and "\n" not in message


def test_unknown_devices_leave_the_choice_to_taichi():
    # None: tiheap could not ask (macOS's MoltenVK is Taichi's own, Apple GPUs only).
    assert choose_gpu(None) == ("vulkan", None, None)


def test_taichi_scores_discrete_over_integrated_over_the_rest():
    assert taichi_vulkan_device([LLVMPIPE, IGPU, RTX]) is RTX
    assert taichi_vulkan_device([LLVMPIPE, IGPU]) is IGPU
    # Equal scores: the first device in the loader's order.
    a, b = _devs(("A", "virtual"), ("B", "virtual"))
    assert taichi_vulkan_device([a, b]) is a
    # A higher minor API version and wideLines add 100 each (Taichi's score).
    old = VulkanDevice("old", "other", 0, (1, 1, 0))
    new = VulkanDevice("new", "other", 1, (1, 2, 0))
    assert taichi_vulkan_device([old, new]) is new
    assert LLVMPIPE.taichi_score() == 1000 + 100 + 0 + 300
    # No compute queue and nothing else: score 0, never used.
    assert taichi_vulkan_device([VulkanDevice("x", "other", 0, (1, 0, 0), False)]) is None
    assert taichi_vulkan_device([]) is None


def test_ti_visible_device_names_the_device_as_in_taichi():
    devs = [RTX, LLVMPIPE]
    assert taichi_vulkan_device(devs, "1") is LLVMPIPE
    assert taichi_vulkan_device(devs, " 1") is LLVMPIPE  # std::stoi skips blanks
    assert taichi_vulkan_device(devs, "7") is RTX  # out of range: the best score
    assert taichi_vulkan_device(devs, "-1") is RTX
    assert taichi_vulkan_device(devs, "") is RTX
    # Named explicitly, a CPU emulation still counts as what gpu would get.
    arch, _, message = choose_gpu(devs, "1", NO_CUDA)
    assert arch == "cpu" and "TI_VISIBLE_DEVICE=1" in message and "llvmpipe" in message


# ---- the query -------------------------------------------------------------

def test_the_query_returns_a_list_and_never_raises(monkeypatch):
    found = devices.vulkan_devices()
    assert isinstance(found, list) and all(isinstance(d, VulkanDevice) for d in found)
    for d in found:
        assert d.type in devices.DEVICE_TYPES.values() and d.name
    monkeypatch.setattr(devices, "LIBVULKAN", "libvulkan-missing-for-tests.so.9")
    assert devices.vulkan_devices() == []
    assert devices.vulkan_devices("/nonexistent/libvulkan.so.1") == []
    # A library that exists but is no Vulkan loader: no symbol, still [].
    assert devices.vulkan_devices("libc.so.6") == []
    assert devices.cuda_device("libcuda-missing-for-tests.so.9") is None
    assert devices.cuda_device("libc.so.6") is None


def test_the_real_cpu_emulation_is_reported_by_name():
    found = devices.vulkan_devices()
    cpu = [d for d in found if d.is_cpu]
    if not cpu:
        pytest.skip(f"no CPU-type Vulkan device here (found: "
                    f"{', '.join(d.describe() for d in found) or 'none'})")
    assert any(word in cpu[0].name.lower() for word in ("llvmpipe", "lavapipe", "swiftshader"))
    assert cpu[0].has_compute and cpu[0].api_version[0] == 1
    if len(found) == 1:
        arch, _, message = choose_gpu(found, None, NO_CUDA)
        assert arch == "cpu" and cpu[0].name in message


# ---- what is recorded ------------------------------------------------------

def test_describe_and_the_device_record():
    cpu = Architecture("cpu", 2)
    assert cpu.describe() == "cpu (2 threads)" and cpu.device_record() == {}
    vk = Architecture("vulkan", None, LLVMPIPE.name, "cpu")
    assert vk.describe() == "vulkan: llvmpipe (LLVM 15.0.6, 256 bits), a CPU emulation"
    assert vk.device_record() == {"device": LLVMPIPE.name, "device_type": "cpu"}
    cuda = Architecture("cuda", None, "NVIDIA H100 80GB HBM3", "discrete")
    assert cuda.describe() == "cuda: NVIDIA H100 80GB HBM3, a discrete GPU"
    assert Architecture("metal", None).describe() == "metal"
    assert Architecture("metal", None).device_record() == {"device": "unknown",
                                                           "device_type": "unknown"}


def test_params_toml_records_the_device_and_the_checkpoint_arch(tmp_path, monkeypatch,
                                                                params):
    # The run itself is on this process's CPU Taichi; only the reported arch is vulkan.
    fake = Architecture("vulkan", None, LLVMPIPE.name, "cpu")
    monkeypatch.setattr(backend, "init", lambda arch, threads=None: fake)
    out = tmp_path / "run"
    run_job(params(L=8, gamma=8.0, shakes=2),
            RunOptions(arch="vulkan", out=out, movie="none", quiet=True, progress=False,
                       checkpoint_every=1))
    run = tomllib.loads((out / "params.toml").read_text())["run"]
    assert run["arch_used"] == "vulkan" and run["device"] == LLVMPIPE.name
    assert run["device_type"] == "cpu" and "checkpoint_arch" not in run
    load_config(out / "params.toml")  # provenance keys are ignored on load

    # Resumed on the CPU backend: allowed, warned about, and recorded.
    monkeypatch.undo()
    resume_job(out, RunOptions(arch="cpu", quiet=True, progress=False), shakes=3)
    run = tomllib.loads((out / "params.toml").read_text())["run"]
    assert run["arch_used"] == "cpu" and run["checkpoint_arch"] == "vulkan"
    assert "device" not in run and "device_type" not in run
    load_config(out / "params.toml")
