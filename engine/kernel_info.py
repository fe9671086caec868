"""Registers, local memory and theoretical occupancy of compiled CUDA kernels.

Read from the CUDA driver (cuFuncGetAttribute, cuOccupancyMaxActiveBlocksPerMultiprocessor)
on the CUfunction that Warp loaded, so the numbers are those of the code that ran; or, with no
GPU, from an ahead-of-time compile for a given architecture (offline_attributes: Warp's NVRTC
writes the cubin, whose .nv.info section holds each function's register count and frame size).
"""
from __future__ import annotations

import ctypes
import functools
import struct
import tempfile
from pathlib import Path

import warp as wp

CU_FUNC_ATTRIBUTE_SHARED_SIZE_BYTES = 1
CU_FUNC_ATTRIBUTE_LOCAL_SIZE_BYTES = 3
CU_FUNC_ATTRIBUTE_NUM_REGS = 4
CU_DEVICE_ATTRIBUTE_MAX_THREADS_PER_MULTIPROCESSOR = 39


@functools.cache
def _libcuda():
    return ctypes.CDLL("libcuda.so.1")


def kernel_attributes(kernel, device, block_dim: int = 256) -> dict:
    """{'kernel', 'registers', 'local_bytes', 'shared_bytes', 'occupancy'} for a Warp kernel."""
    dev = wp.get_device(device)
    row = {"kernel": kernel.key.split(".")[-1]}
    if not dev.is_cuda:
        return row | {"registers": float("nan"), "local_bytes": float("nan"), "shared_bytes": float("nan"),
                      "occupancy": float("nan")}
    wp.load_module(kernel.module, device=dev)
    hooks = kernel.module.get_kernel_hooks(kernel, dev)
    f = ctypes.c_void_p(hooks.forward)
    cu = _libcuda()
    val = ctypes.c_int()

    def attr(a):
        assert cu.cuFuncGetAttribute(ctypes.byref(val), a, f) == 0
        return val.value

    row["registers"] = attr(CU_FUNC_ATTRIBUTE_NUM_REGS)
    row["local_bytes"] = attr(CU_FUNC_ATTRIBUTE_LOCAL_SIZE_BYTES)
    row["shared_bytes"] = attr(CU_FUNC_ATTRIBUTE_SHARED_SIZE_BYTES)
    blocks = ctypes.c_int()
    assert cu.cuOccupancyMaxActiveBlocksPerMultiprocessor(ctypes.byref(blocks), f, block_dim, ctypes.c_size_t(0)) == 0
    cudev = ctypes.c_int()
    cu.cuDeviceGet(ctypes.byref(cudev), dev.ordinal)
    cu.cuDeviceGetAttribute(ctypes.byref(val), CU_DEVICE_ATTRIBUTE_MAX_THREADS_PER_MULTIPROCESSOR, cudev)
    row["occupancy"] = blocks.value * block_dim / val.value
    return row


# .nv.info attributes (EIATTR_*) of a cubin: 4-byte-aligned records (format, attribute, size, value)
EIATTR_FRAME_SIZE = 0x11
EIATTR_REGCOUNT = 0x2F
_EIFMT_SVAL = 4


def cubin_resources(data: bytes) -> dict:
    """{function symbol index: {'registers', 'local_bytes'}} from a cubin's .nv.info section."""
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    secs = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    names = secs[shstrndx][4]
    out: dict = {}
    for name, _, _, _, off, size, *_ in secs:
        if data[names + name:data.index(b"\0", names + name)] != b".nv.info":
            continue
        p = off
        while p < off + size:
            fmt, attr = data[p], data[p + 1]
            if fmt != _EIFMT_SVAL:
                p += 4
                continue
            n = struct.unpack_from("<H", data, p + 2)[0]
            if n >= 8 and attr in (EIATTR_REGCOUNT, EIATTR_FRAME_SIZE):
                sym, val = struct.unpack_from("<II", data, p + 4)
                out.setdefault(sym, {"registers": 0, "local_bytes": 0})[
                    "registers" if attr == EIATTR_REGCOUNT else "local_bytes"] = val
            p += 4 + n
    return out


def cubin_static_shared(data: bytes) -> int:
    """Bytes of static shared memory in a cubin: the sizes of its .nv.shared.* sections (one per
    kernel that declares __shared__ data, NOBITS, so they take no room in the file)."""
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    secs = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    names = secs[shstrndx][4]
    return sum(size for name, _, _, _, _, size, *_ in secs
               if data[names + name:data.index(b"\0", names + name)].startswith(b".nv.shared."))


def offline_attributes(kernel, arch: int = 90) -> dict:
    """{'kernel', 'registers', 'local_bytes', 'shared_bytes'} of a Warp kernel compiled ahead of
    time for sm_<arch> (no GPU needed: Warp's bundled NVRTC). The kernel must be alone in its
    module (module="unique", as every traversal kernel here), so the cubin's one kernel is this one."""
    with tempfile.TemporaryDirectory() as d:
        wp.compile_aot_module(kernel.module, arch=arch, module_dir=d, use_ptx=False)
        cubin, = Path(d).glob("*.cubin")
        data = cubin.read_bytes()
    res = cubin_resources(data)
    kernels = [v for v in res.values() if v["registers"]]
    if len(kernels) != 1:
        raise ValueError(f"{kernel.key}: expected one kernel in its module's cubin, found {len(kernels)}")
    return {"kernel": kernel.key.split(".")[-1], **kernels[0], "shared_bytes": cubin_static_shared(data)}
