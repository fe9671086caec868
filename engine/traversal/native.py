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
