"""Low-discrepancy sequences over a whole render (all passes): per pixel for the eye side (eye
samples, light samples, gather directions), and one for the photons' emission (emission.py).

Roberts' R_d sequences (2018, "The unreasonable effectiveness of quasirandom sequences"):
x_k = frac(s + k (1/q, 1/q^2, ..., 1/q^d)), q the unique positive root of x^(d+1) = x + 1 (the
plastic number for d = 2). Each pixel gets its own random shift s (Cranley-Patterson), the same
in every pass, so the samples of all passes together fill the domain evenly while each one stays
uniform (unbiased). Sample index k counts a pixel's samples over the render (pass p, slot j of
spp: k = p spp + j). The arithmetic is 32-bit fixed point, so k may grow without float rounding.
Sequences of different d (the eye's position R2, a light sample R3, a gather direction: R4's
first two coordinates) share k: their generators lie in fields of pairwise coprime degree (3, 4
and 5: x^(d+1) - x - 1 is irreducible, Selmer 1956), so the joint Kronecker sequence is not
degenerate (two R2 sequences of one k would differ by a constant shift: fully correlated).
"""
from __future__ import annotations

import warp as wp

R2_STEP_X = wp.constant(wp.uint32(3242174889))  # round(2^32 / q), q = 1.3247179572 (x^3 = x + 1)
R2_STEP_Y = wp.constant(wp.uint32(2447445414))  # round(2^32 / q^2)
R3_STEP_X = wp.constant(wp.uint32(3518319155))  # round(2^32 / q), q = 1.2207440846 (x^4 = x + 1)
R3_STEP_Y = wp.constant(wp.uint32(2882110345))
R3_STEP_Z = wp.constant(wp.uint32(2360945575))
R4_STEP_X = wp.constant(wp.uint32(3679390609))  # round(2^32 / q), q = 1.1673039783 (x^5 = x + 1)
R4_STEP_Y = wp.constant(wp.uint32(3152041523))
INV_2_24 = wp.constant(1.0 / 16777216.0)


@wp.func
def render_sample(i: int, spp: int, pass_k: int) -> int:
    """k of sample i of pass pass_k (slot i % spp of pixel i // spp): p spp + j."""
    return pass_k * spp + i % spp


@wp.func
def unit(x: wp.uint32) -> float:
    """A 32-bit fixed-point fraction as a float in [0, 1) (its top 24 bits: exact in float32)."""
    return float(x >> wp.uint32(8)) * INV_2_24


@wp.func
def kronecker(k: wp.uint32, step: wp.uint32, seq_seed: int, stream: int) -> float:
    """Coordinate k of a Kronecker sequence with this step, shifted by stream's random offset
    (k modulo 2^32: the sequence repeats after 2^32 points)."""
    return unit(wp.uint32(wp.randi(wp.rand_init(seq_seed, stream))) + k * step)


@wp.func
def coordinate(k: int, step: wp.uint32, seq_seed: int, stream: int) -> float:
    return kronecker(wp.uint32(k), step, seq_seed, stream)


@wp.func
def pixel_pair(k: int, step_x: wp.uint32, step_y: wp.uint32, seq_seed: int, pix: int) -> wp.vec2:
    """Point k of pixel pix's shifted 2-D Kronecker sequence with these steps (pixel pix owns the
    shift streams 4 pix ... 4 pix + 3)."""
    return wp.vec2(coordinate(k, step_x, seq_seed, 4 * pix), coordinate(k, step_y, seq_seed, 4 * pix + 1))


@wp.func
def r2_sample(k: int, seq_seed: int, pix: int) -> wp.vec2:
    """Point k of pixel pix's shifted R2 sequence."""
    return pixel_pair(k, R2_STEP_X, R2_STEP_Y, seq_seed, pix)


@wp.func
def r3_point(k: wp.uint32, seq_seed: int, stream: int) -> wp.vec3:
    """Point k of the R3 sequence shifted by streams stream .. stream + 2."""
    return wp.vec3(kronecker(k, R3_STEP_X, seq_seed, stream), kronecker(k, R3_STEP_Y, seq_seed, stream + 1),
                   kronecker(k, R3_STEP_Z, seq_seed, stream + 2))


@wp.func
def r3_sample(k: int, seq_seed: int, pix: int) -> wp.vec3:
    """Point k of pixel pix's shifted R3 sequence."""
    return r3_point(wp.uint32(k), seq_seed, 4 * pix)


@wp.func
def r4_pair(k: int, seq_seed: int, pix: int) -> wp.vec2:
    """The first two coordinates of point k of pixel pix's shifted R4 sequence: a 2-D sequence
    independent of R2 and R3 of the same k."""
    return pixel_pair(k, R4_STEP_X, R4_STEP_Y, seq_seed, pix)
