"""The few CUDA intrinsics the traversal kernels need, as `wp.func_native` snippets.

Every snippet has a plain C++ branch for Warp's CPU backend, which runs one thread at a
time: there a "warp" is one lane, so a vote returns the lane's own predicate and the work
counter hands out one ray per call. Only intrinsics that both NVRTC and the cuda_crt.h of
Warp's Clang CUDA path define are used (__ldg, float2/float4, __ballot_sync, __shfl_sync).

Why vector loads need native code: Warp's vec types are 4-byte aligned, so `a[i]` of a
wp.vec2i or wp.vec3 array compiles to 2 or 3 scalar ld.global; a float2 / float4 pointer
tells the compiler the address is 8- / 16-byte aligned (Warp's allocations are 256-byte
aligned, and the element size keeps every element aligned), giving one ld.global.nc.v2 /
.v4 through the read-only data cache. The arrays must stay unchanged while a kernel runs.
"""
import functools

import warp as wp

_LDG_NODE = """
#if defined(__CUDA_ARCH__)
    const float2 v = __ldg(reinterpret_cast<const float2*>(nodes.data) + i);
    return wp::vec2i(__float_as_int(v.x), __float_as_int(v.y));
#else
    return nodes.data[i];
#endif
"""


@wp.func_native(_LDG_NODE)
def ldg_node(nodes: wp.array(dtype=wp.vec2i), i: int) -> wp.vec2i:
    """nodes[i] in one 64-bit load."""
    ...


_LDG_VEC4 = """
#if defined(__CUDA_ARCH__)
    const float4 v = __ldg(reinterpret_cast<const float4*>(a.data) + i);
    return wp::vec4(v.x, v.y, v.z, v.w);
#else
    return a.data[i];
#endif
"""


@wp.func_native(_LDG_VEC4)
def ldg_vec4(a: wp.array(dtype=wp.vec4), i: int) -> wp.vec4:
    """a[i] in one 128-bit load."""
    ...


_FLOAT_AS_INT = """
#if defined(__CUDA_ARCH__)
    return __float_as_int(x);
#else
    int r;
    memcpy(&r, &x, sizeof(r));
    return r;
#endif
"""


@wp.func_native(_FLOAT_AS_INT)
def float_as_int(x: float) -> int:
    """The bits of x as an int (an int stored in a float slot)."""
    ...


_WARP_ANY = """
#if defined(__CUDA_ARCH__)
    return __ballot_sync(__activemask(), pred) != 0;
#else
    return pred;
#endif
"""


@wp.func_native(_WARP_ANY)
def warp_any(pred: bool) -> bool:
    """Is pred true in any active lane of the warp?"""
    ...


_NEXT_WORK = """
#if defined(__CUDA_ARCH__)
    // One atomic per warp: the lowest active lane takes as many items as there are active
    // lanes and each lane gets the item of its rank among them.
    const unsigned int mask = __activemask();
    const unsigned int lane = threadIdx.x & 31;
    const int leader = __ffs(mask) - 1;
    int base = 0;
    if (lane == leader)
        base = atomicAdd(counter.data, __popc(mask));
    base = __shfl_sync(mask, base, leader);
    return base + __popc(mask & ((1u << lane) - 1u));
#else
    return (*counter.data)++;
#endif
"""


@wp.func_native(_NEXT_WORK)
def next_work(counter: wp.array(dtype=wp.int32)) -> int:
    """The next unclaimed work item (ray or pixel index) from a global counter."""
    ...


# A stack in shared memory (Aila & Laine 2009 kept theirs in local memory; whether shared memory
# is faster on a given GPU is a measurement): `entries` slots for each of the first SHARED_THREADS
# threads of a block, slot (sp, thread) at sp * SHARED_THREADS + threadIdx.x, so that the lanes
# of a warp hit 32 different banks whatever their sp. The walk keeps deeper entries, and those of
# threads beyond SHARED_THREADS (wider blocks), in its local stack. The CPU runs one thread at a
# time and one walk per thread: there a static array of `entries` is the block's.
SHARED_THREADS = 256
# 16 entries x 256 threads x (int + float) = 32 KiB of a block's 48 KiB of static shared memory,
# beside the 1-2 KiB that Warp's kernels hold already (24 entries do not fit: ptxas refuses
# 0xc400 bytes)
SHARED_STACK_MAX = 16

_SHARED_HOLDS = """
#if defined(__CUDA_ARCH__)
    return sp < {n} && threadIdx.x < {threads};
#else
    return sp < {n};
#endif
"""

_SHARED_SLOT = """
#if defined(__CUDA_ARCH__)
    __shared__ {t} s[{n} * {threads}];
    {t}* e = s + sp * {threads} + threadIdx.x;
#else
    static {t} s[{n}];
    {t}* e = s + sp;
#endif
    if (store)
        *e = v;
    return *e;
"""


class _Named:
    """`@_Named(name).func_native(snippet)`: wp.func_native under a name of its own. Warp keys
    functions by qualified name (each entry count below is a different snippet, so each needs its
    own) and recognises a native stub by its decorator's attribute name, func_native."""

    def __init__(self, name: str):
        self.name = name

    def func_native(self, snippet: str):
        def decorate(stub):
            stub.__name__ = stub.__qualname__ = self.name
            return wp.func_native(snippet)(stub)
        return decorate


@wp.func
def _never_holds(sp: int) -> bool:
    return False


@wp.func
def _no_push(sp: int, node: int, far: float):
    pass


@wp.func
def _no_pop(sp: int):
    return int(0), float(0.0)


@functools.cache
def shared_stack(entries: int):
    """(holds(sp), push(sp, node, far), pop(sp) -> (node, far)) for a shared-memory stack of
    `entries` entries per thread: holds says whether slot sp is in shared memory for this thread.
    One native function per array, so that each array is one __shared__ variable of the block.
    With 0 entries holds is constant false (the compiler drops the branch) and nothing is shared."""
    if entries == 0:
        return _never_holds, _no_push, _no_pop
    fmt = {"n": entries, "threads": SHARED_THREADS}

    @_Named(f"shared_stack_holds_{entries}").func_native(_SHARED_HOLDS.format(**fmt))
    def holds(sp: int) -> bool:
        ...

    @_Named(f"shared_stack_node_{entries}").func_native(_SHARED_SLOT.format(t="int", **fmt))
    def slot_node(sp: int, v: int, store: bool) -> int:
        ...

    @_Named(f"shared_stack_far_{entries}").func_native(_SHARED_SLOT.format(t="float", **fmt))
    def slot_far(sp: int, v: float, store: bool) -> float:
        ...

    @wp.func
    def push(sp: int, node: int, far: float):
        slot_node(sp, node, True)
        slot_far(sp, far, True)

    @wp.func
    def pop(sp: int):
        return slot_node(sp, 0, False), slot_far(sp, 0.0, False)

    return holds, push, pop
