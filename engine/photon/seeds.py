"""Random streams of a render: one seed per (seed, pass, purpose), whatever the device."""
from __future__ import annotations


def mix(*xs: int) -> int:
    """splitmix64 over the inputs -> a seed in [0, 2^31): streams per (seed, pass, purpose)."""
    h = 0x9E3779B97F4A7C15
    for x in xs:
        h = (h ^ (int(x) & 0xFFFFFFFFFFFFFFFF)) * 0xBF58476D1CE4E5B9 & 0xFFFFFFFFFFFFFFFF
        h = (h ^ (h >> 31)) * 0x94D049BB133111EB & 0xFFFFFFFFFFFFFFFF
        h ^= h >> 29
    return int(h & 0x7FFFFFFF)


# Purposes of a pass's streams (mix(pass seed, purpose)).
# SHADOW: retired (LIGHT_SEQUENCE); EMIT_GROUP: retired (EMIT_SEQUENCE).
EYE, EMIT, EMIT_GROUP, BOUNCE, BOUNCE_GROUP, SHADOW, GATHER_RAYS = range(7)
# A stream of the whole render, the same in every pass: mix(seed, -1, purpose).
WHOLE_RENDER = -1
EYE_SEQUENCE = 0    # the per-pixel shifts of the eye samples' sequence over passes (eye.pass_sample)
LIGHT_SEQUENCE = 1  # ... and of their light samples' (estimators/nee.py, shadow_rays_setup)
GATHER_SEQUENCE = 2  # ... and of their gather rays' directions (estimators/final_gather.py)
EMIT_SEQUENCE = 3    # the photons' emission samples over passes (emission.py: emitter, direction)
BSDF_SEQUENCE = 4    # ... and the eye samples' BSDF samples for MIS next-event (estimators/nee.py)
