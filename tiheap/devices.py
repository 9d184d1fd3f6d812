"""Which GPU device Taichi would use, found without Taichi (ctypes only).

`vulkan_devices()` lists the Vulkan physical devices the system's loader
(libvulkan.so.1) reports, in its order, with what Taichi 1.7.4 looks at when it
picks one; `taichi_vulkan_device()` applies Taichi's own rule to that list
(taichi/rhi/vulkan/vulkan_device_creator.cpp, `pick_physical_device` and
`get_device_score`, headless: no surface):

* TI_VISIBLE_DEVICE=i (an index into the loader's list) names the device, if
  it is in range and scores above 0;
* otherwise the device of highest score, the first one on a tie, where the
  score is 1000 for a queue family with compute, + 100 for the wideLines
  feature, + 1000 for a discrete GPU or 500 for an integrated one, + 100 per
  minor version of the device's Vulkan API; a device scoring 0 is never used.

`cuda_device()` names CUDA device 0 (the one Taichi uses) through libcuda.

Device memory: `VulkanDevice.memory` is the size of the device's largest
DEVICE_LOCAL memory heap (vkGetPhysicalDeviceMemoryProperties), and
`cuda_memory()` the total memory of CUDA device 0 (cuDeviceTotalMem_v2), in
bytes; None where it is not known.

Nothing here raises or prints: a missing library, a failing call or no device
gives an empty list or None. This module imports nothing of tiheap.
"""

from __future__ import annotations

import ctypes
import os
import re
import sys
from dataclasses import dataclass

#: The Vulkan loader tried first (Taichi's volk opens the same on Linux);
#: tests point it at a missing library.
LIBVULKAN = {"win32": "vulkan-1.dll"}.get(sys.platform, "libvulkan.so.1")
#: The CUDA driver library.
LIBCUDA = {"win32": "nvcuda.dll"}.get(sys.platform, "libcuda.so.1")

#: VkPhysicalDeviceType -> the word tiheap records.
DEVICE_TYPES = {0: "other", 1: "integrated", 2: "discrete", 3: "virtual", 4: "cpu"}

_VK_SUCCESS = 0
_VK_INCOMPLETE = 5
_VK_STRUCTURE_TYPE_APPLICATION_INFO = 0
_VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO = 1
_VK_QUEUE_COMPUTE_BIT = 0x2
_VK_API_VERSION_1_0 = 1 << 22

# VkPhysicalDeviceProperties (x86-64 and every other ABI Vulkan runs on: only
# 4-byte fields before the 8-byte-aligned limits): the leading fields by offset.
_PROPS_BYTES = 4096  # the struct is 824 bytes; room to spare
_OFF_API_VERSION = 0
_OFF_DEVICE_TYPE = 16
_OFF_DEVICE_NAME = 20
_DEVICE_NAME_BYTES = 256
# VkPhysicalDeviceFeatures: 55 VkBool32 (uint32) in a row; wideLines is the 16th.
_FEATURES_BYTES = 1024
_OFF_WIDE_LINES = 15 * 4
# VkQueueFamilyProperties: queueFlags, queueCount, timestampValidBits, VkExtent3D.
_QUEUE_FAMILY_BYTES = 24
# VkPhysicalDeviceMemoryProperties: u32 memoryTypeCount; VkMemoryType memoryTypes[32]
# (u32 propertyFlags, u32 heapIndex: 8 bytes each); u32 memoryHeapCount at 260; then
# VkMemoryHeap memoryHeaps[16] (VkDeviceSize size, u32 flags, 4 bytes of padding: 16
# bytes each), whose u64 puts it at 264, not 264 - 4: 520 bytes in all.
_MEMORY_PROPS_BYTES = 1024  # room to spare
_OFF_HEAP_COUNT = 4 + 32 * 8
_OFF_HEAPS = 264
_HEAP_BYTES = 16
_MAX_HEAPS = 16
_VK_MEMORY_HEAP_DEVICE_LOCAL_BIT = 0x1


class _VkApplicationInfo(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int32), ("pNext", ctypes.c_void_p),
                ("pApplicationName", ctypes.c_char_p), ("applicationVersion", ctypes.c_uint32),
                ("pEngineName", ctypes.c_char_p), ("engineVersion", ctypes.c_uint32),
                ("apiVersion", ctypes.c_uint32)]


class _VkInstanceCreateInfo(ctypes.Structure):
    _fields_ = [("sType", ctypes.c_int32), ("pNext", ctypes.c_void_p),
                ("flags", ctypes.c_uint32),
                ("pApplicationInfo", ctypes.POINTER(_VkApplicationInfo)),
                ("enabledLayerCount", ctypes.c_uint32),
                ("ppEnabledLayerNames", ctypes.POINTER(ctypes.c_char_p)),
                ("enabledExtensionCount", ctypes.c_uint32),
                ("ppEnabledExtensionNames", ctypes.POINTER(ctypes.c_char_p))]


@dataclass(frozen=True)
class VulkanDevice:
    """One Vulkan physical device: what tiheap records and what Taichi scores."""

    name: str
    type: str  # "discrete", "integrated", "virtual", "cpu" or "other"
    index: int = 0  # its place in the loader's list (TI_VISIBLE_DEVICE counts these)
    api_version: tuple[int, int, int] = (1, 3, 0)
    has_compute: bool = True  # a queue family with VK_QUEUE_COMPUTE_BIT
    wide_lines: bool = False
    memory: int | None = None  # bytes of its largest DEVICE_LOCAL heap (None: not known)

    @property
    def is_cpu(self) -> bool:
        """A CPU emulation (llvmpipe/lavapipe, SwiftShader), not a GPU."""
        return self.type == "cpu"

    def describe(self) -> str:
        return f"{self.name} ({self.type})"

    def taichi_score(self) -> int:
        """Taichi 1.7.4's get_device_score for a headless (no-surface) device."""
        return (1000 * self.has_compute + 100 * self.wide_lines
                + {"discrete": 1000, "integrated": 500}.get(self.type, 0)
                + 100 * self.api_version[1])


def taichi_vulkan_device(devices: list[VulkanDevice],
                         visible: str | None = None) -> VulkanDevice | None:
    """The device Taichi 1.7.4 starts vulkan on, given the loader's list (in
    order) and TI_VISIBLE_DEVICE (`visible`); None if it would find none."""
    m = re.match(r"\s*[+-]?\d+", visible or "")  # std::stoi: the leading number
    if m:
        i = int(m.group())
        if 0 <= i < len(devices) and devices[i].taichi_score() > 0:
            return devices[i]
    best, best_score = None, 0
    for d in devices:
        score = d.taichi_score()
        if score > best_score:  # strictly: the first of equal scores wins
            best, best_score = d, score
    return best


def vulkan_devices(library: str | None = None) -> list[VulkanDevice]:
    """The Vulkan physical devices the loader reports, in its order; [] on
    any failure (no loader, no instance, no device). Never raises."""
    try:
        return _vulkan_devices(library or LIBVULKAN)
    except Exception:  # ctypes and driver failures of every kind: no device known
        return []


def _vulkan_devices(library: str) -> list[VulkanDevice]:
    try:
        vk = ctypes.CDLL(library)
    except OSError:
        return []
    vp = ctypes.c_void_p
    u32p = ctypes.POINTER(ctypes.c_uint32)
    create = _fn(vk, "vkCreateInstance", ctypes.c_int32,
                 ctypes.POINTER(_VkInstanceCreateInfo), vp, ctypes.POINTER(vp))
    destroy = _fn(vk, "vkDestroyInstance", None, vp, vp)
    enum = _fn(vk, "vkEnumeratePhysicalDevices", ctypes.c_int32, vp, u32p, ctypes.POINTER(vp))
    get_props = _fn(vk, "vkGetPhysicalDeviceProperties", None, vp, ctypes.c_char_p)
    get_feats = _fn(vk, "vkGetPhysicalDeviceFeatures", None, vp, ctypes.c_char_p)
    get_queues = _fn(vk, "vkGetPhysicalDeviceQueueFamilyProperties", None, vp, u32p,
                     ctypes.c_char_p)
    get_memory = _fn(vk, "vkGetPhysicalDeviceMemoryProperties", None, vp, ctypes.c_char_p)

    app = _VkApplicationInfo(sType=_VK_STRUCTURE_TYPE_APPLICATION_INFO,
                             pApplicationName=b"tiheap device query", applicationVersion=1,
                             pEngineName=b"tiheap", engineVersion=1,
                             apiVersion=_VK_API_VERSION_1_0)
    info = _VkInstanceCreateInfo(sType=_VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO,
                                 pApplicationInfo=ctypes.pointer(app))
    instance = vp()
    if create(ctypes.byref(info), None, ctypes.byref(instance)) != _VK_SUCCESS \
            or not instance.value:
        return []
    try:
        count = ctypes.c_uint32(0)
        if enum(instance, ctypes.byref(count), None) != _VK_SUCCESS or count.value == 0:
            return []
        handles = (vp * count.value)()
        if enum(instance, ctypes.byref(count), handles) not in (_VK_SUCCESS, _VK_INCOMPLETE):
            return []
        out = []
        for i in range(min(count.value, len(handles))):
            h = handles[i]
            props = ctypes.create_string_buffer(_PROPS_BYTES)
            get_props(h, props)
            api = _u32(props, _OFF_API_VERSION)
            kind = int.from_bytes(props.raw[_OFF_DEVICE_TYPE:_OFF_DEVICE_TYPE + 4], "little",
                                  signed=True)
            raw_name = props.raw[_OFF_DEVICE_NAME:_OFF_DEVICE_NAME + _DEVICE_NAME_BYTES]
            name = raw_name.split(b"\0", 1)[0].decode("utf-8", "replace").strip()
            feats = ctypes.create_string_buffer(_FEATURES_BYTES)
            get_feats(h, feats)
            out.append(VulkanDevice(
                name=name or f"Vulkan device {i}", type=DEVICE_TYPES.get(kind, "other"),
                index=i, api_version=((api >> 22) & 0x7F, (api >> 12) & 0x3FF, api & 0xFFF),
                has_compute=_has_compute(get_queues, h),
                wide_lines=_u32(feats, _OFF_WIDE_LINES) != 0,
                memory=_device_local_memory(get_memory, h)))
        return out
    finally:
        destroy(instance, None)


def _has_compute(get_queues, handle) -> bool:
    n = ctypes.c_uint32(0)
    get_queues(handle, ctypes.byref(n), None)
    if n.value == 0:
        return False
    n_max = min(n.value, 256)
    n = ctypes.c_uint32(n_max)
    buf = ctypes.create_string_buffer(_QUEUE_FAMILY_BYTES * n_max)
    get_queues(handle, ctypes.byref(n), buf)
    return any(_u32(buf, _QUEUE_FAMILY_BYTES * q) & _VK_QUEUE_COMPUTE_BIT
               for q in range(min(n.value, n_max)))


def _device_local_memory(get_memory, handle) -> int | None:
    """Bytes of the largest DEVICE_LOCAL heap of a physical device; None if it
    reports none (or the query fails)."""
    try:
        buf = ctypes.create_string_buffer(_MEMORY_PROPS_BYTES)
        get_memory(handle, buf)
        heaps = [(int.from_bytes(buf.raw[o:o + 8], "little"), _u32(buf, o + 8))
                 for o in (_OFF_HEAPS + _HEAP_BYTES * i
                           for i in range(min(_u32(buf, _OFF_HEAP_COUNT), _MAX_HEAPS)))]
    except Exception:  # a driver without the entry point, a failing call: not known
        return None
    sizes = [size for size, flags in heaps
             if flags & _VK_MEMORY_HEAP_DEVICE_LOCAL_BIT and size > 0]
    return max(sizes) if sizes else None


def _fn(lib, name: str, restype, *argtypes):
    f = getattr(lib, name)
    f.restype = restype
    f.argtypes = list(argtypes)
    return f


def _u32(buf, offset: int) -> int:
    return int.from_bytes(buf.raw[offset:offset + 4], "little")


def _cuda_device0(library: str | None):
    """(the driver library, CUDA device 0's handle) after cuInit. Raises OSError
    where there is none (the callers catch everything and answer None)."""
    cu = ctypes.CDLL(library or LIBCUDA)
    dev = ctypes.c_int(0)
    if cu.cuInit(0) != 0 or cu.cuDeviceGet(ctypes.byref(dev), 0) != 0:
        raise OSError("no CUDA device 0")
    return cu, dev


def cuda_device(library: str | None = None) -> tuple[str, str] | None:
    """(name, "discrete" or "integrated") of CUDA device 0, the one Taichi
    uses; None on any failure. Never raises."""
    try:
        cu, dev = _cuda_device0(library)
        name = ctypes.create_string_buffer(256)
        if cu.cuDeviceGetName(name, len(name), dev) != 0:
            return None
        integrated = ctypes.c_int(0)
        cu_device_attribute_integrated = 18
        if cu.cuDeviceGetAttribute(ctypes.byref(integrated), cu_device_attribute_integrated,
                                   dev) != 0:
            integrated.value = 0
        text = name.value.decode("utf-8", "replace").strip() or "CUDA device 0"
        return text, "integrated" if integrated.value else "discrete"
    except Exception:  # no driver, an old driver without a symbol: unknown
        return None


def cuda_memory(library: str | None = None) -> int | None:
    """Total memory of CUDA device 0 in bytes (cuDeviceTotalMem_v2); None on
    any failure. Never raises."""
    try:
        cu, dev = _cuda_device0(library)
        total = ctypes.c_size_t(0)
        total_mem = _fn(cu, "cuDeviceTotalMem_v2", ctypes.c_int,
                        ctypes.POINTER(ctypes.c_size_t), ctypes.c_int)
        if total_mem(ctypes.byref(total), dev) != 0 or total.value == 0:
            return None
        return int(total.value)
    except Exception:  # no driver, an old driver without the symbol: unknown
        return None


def visible_device() -> str | None:
    """TI_VISIBLE_DEVICE as Taichi reads it (None: not set)."""
    return os.environ.get("TI_VISIBLE_DEVICE")
