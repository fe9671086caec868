"""Registers, local memory and theoretical occupancy of compiled CUDA kernels.

Read from the CUDA driver (cuFuncGetAttribute, cuOccupancyMaxActiveBlocksPerMultiprocessor)
on the CUfunction that Warp loaded, so the numbers are those of the code that ran; or, with no
GPU, from an ahead-of-time compile for a given architecture (offline_attributes: Warp's NVRTC
writes the cubin, whose .nv.info section holds each function's register count and frame size,
and whose .nv.shared.<function> sections the sizes of their static shared memory).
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


def _sections(data: bytes):
    """[(name, sh_type, offset, size, link)] of an ELF64 file's sections."""
    shoff = struct.unpack_from("<Q", data, 0x28)[0]
    shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    secs = [struct.unpack_from("<IIQQQQIIQQ", data, shoff + i * shentsize) for i in range(shnum)]
    names = secs[shstrndx][4]
    return [(data[names + nm:data.index(b"\0", names + nm)].decode(), typ, off, size, link)
            for nm, typ, _, _, off, size, link, *_ in secs]


def _symbol_names(data: bytes, secs) -> dict:
    """{symbol index: name} from the ELF's symbol table (SHT_SYMTAB, 24-byte Elf64_Sym)."""
    for _, typ, off, size, link in secs:
        if typ == 2:
            strtab = secs[link][2]
            firsts = (struct.unpack_from("<I", data, off + 24 * k)[0] for k in range(size // 24))
            return {k: data[strtab + nm:data.index(b"\0", strtab + nm)].decode() for k, nm in enumerate(firsts)}
    return {}


def cubin_resources(data: bytes) -> dict:
    """{kernel symbol: {'registers', 'local_bytes', 'shared_bytes'}} from a cubin: registers and
    frame (local) size from its .nv.info section, static shared memory from the size of its
    .nv.shared.<symbol> section (NOBITS: no room in the file; absent when it declares none)."""
    secs = _sections(data)
    syms = _symbol_names(data, secs)
    out: dict = {}
    for name, _, off, size, _ in secs:
        if name != ".nv.info":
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
                out.setdefault(syms.get(sym, str(sym)), {"registers": 0, "local_bytes": 0, "shared_bytes": 0})[
                    "registers" if attr == EIATTR_REGCOUNT else "local_bytes"] = val
            p += 4 + n
    for name, _, _, size, _ in secs:
        if (sym := name.removeprefix(".nv.shared.")) in out:
            out[sym]["shared_bytes"] = size
    return out


def offline_attributes(kernel, arch: int = 90) -> dict:
    """{'kernel', 'registers', 'local_bytes', 'shared_bytes'} of a Warp kernel compiled ahead of
    time for sm_<arch> (no GPU needed: Warp's bundled NVRTC): its forward entry point among those
    of its module's cubin."""
    with tempfile.TemporaryDirectory() as d:
        wp.compile_aot_module(kernel.module, arch=arch, module_dir=d, use_ptx=False)
        cubin, = Path(d).glob("*.cubin")
        res = cubin_resources(cubin.read_bytes())
    entry = f"{kernel.get_mangled_name()}_cuda_kernel_forward"
    if entry not in res:
        raise ValueError(f"{kernel.key}: no entry point {entry} in its module's cubin (found {', '.join(sorted(res))})")
    return {"kernel": kernel.key.split(".")[-1], **res[entry]}
