"""Mitsuba 3's rough and layered BSDFs as Warp functions (local shading frame, float32).

Modules: `microfacet` (Beckmann / GGX distribution, Fresnel, warps, BsdfSample, lobe codes),
`roughconductor` (+ smooth conductor), `roughdielectric` (+ smooth dielectric), `plastic`
(diffuse, plastic, roughplastic), `thindielectric`, `principled` (Mitsuba's Disney-style
principled BSDF), `params` (the device table, each kind's parameters gathered from it, textured
parameters looked up at the hit's uv), `table` (per-material arrays and the dispatching bsdf_eval / bsdf_pdf /
bsdf_sample, which also mixes two of them for a `blendbsdf`, and `dispatch(kinds)`, the same
compiled for a set of kinds only) and `mitsuba_io` (a material from a loaded Mitsuba BSDF, and
back as a Mitsuba dict).
"""
from .microfacet import (BECKMANN, GGX, LOBE_DELTA, LOBE_DELTA_REFLECTION, LOBE_DELTA_TRANSMISSION,
                         LOBE_DIFFUSE, LOBE_DIFFUSE_REFLECTION, LOBE_DIFFUSE_TRANSMISSION, LOBE_GLOSSY,
                         LOBE_GLOSSY_REFLECTION, LOBE_GLOSSY_TRANSMISSION, LOBE_NONE, LOBE_NULL,
                         LOBE_REFLECTION, LOBE_TRANSMISSION, BsdfSample, MicrofacetDistribution,
                         lobe_is_delta, lobe_is_diffuse, lobe_is_glossy, lobe_is_transmission)
from .table import (ALL_KINDS, BLEND, CONDUCTOR, DIELECTRIC, DIFFUSE, KIND_NAMES, MITSUBA_CLASSES, PLASTIC,
                    PRINCIPLED, ROUGHCONDUCTOR, ROUGHDIELECTRIC, ROUGHPLASTIC, THINDIELECTRIC, BsdfDispatch, BsdfTable,
                    bsdf_eval, bsdf_eval_mode, bsdf_pdf, bsdf_sample, dispatch, has_delta, has_diffuse, has_glossy,
                    has_transmission, is_anisotropic, is_delta, is_textured, make_params, material_kinds, texture_slots,
                    upload_bsdf_table)
from .params import (ANISOTROPIC, SLOT_NAMES, TEX_ALPHA_U, TEX_ALPHA_V, TEX_METALLIC, TEX_REFLECTANCE, TEX_SLOTS,
                     TEX_SPECULAR, TEX_TRANSMITTANCE, TEX_WEIGHT, TEXTURED, textured_float, textured_rgb)
from .mitsuba_io import mitsuba_dict, params_from_mitsuba

__all__ = [
    "BECKMANN", "GGX", "LOBE_NONE", "LOBE_NULL", "LOBE_DIFFUSE_REFLECTION", "LOBE_DIFFUSE_TRANSMISSION",
    "LOBE_GLOSSY_REFLECTION", "LOBE_GLOSSY_TRANSMISSION", "LOBE_DELTA_REFLECTION", "LOBE_DELTA_TRANSMISSION",
    "LOBE_REFLECTION", "LOBE_TRANSMISSION", "LOBE_DIFFUSE", "LOBE_GLOSSY", "LOBE_DELTA", "BsdfSample",
    "MicrofacetDistribution", "lobe_is_delta", "lobe_is_diffuse", "lobe_is_glossy", "lobe_is_transmission",
    "DIFFUSE", "CONDUCTOR", "DIELECTRIC", "ROUGHCONDUCTOR", "ROUGHDIELECTRIC", "PLASTIC", "ROUGHPLASTIC",
    "THINDIELECTRIC", "BLEND", "PRINCIPLED", "KIND_NAMES", "MITSUBA_CLASSES", "BsdfTable", "make_params",
    "mitsuba_dict", "params_from_mitsuba",
    "upload_bsdf_table", "bsdf_eval", "bsdf_eval_mode", "bsdf_pdf", "bsdf_sample", "is_delta", "has_delta",
    "has_diffuse", "has_glossy", "has_transmission", "ALL_KINDS", "BsdfDispatch", "dispatch",
    "SLOT_NAMES", "TEX_ALPHA_U", "TEX_ALPHA_V", "TEX_METALLIC", "TEX_REFLECTANCE", "TEX_SLOTS", "TEX_SPECULAR",
    "TEX_TRANSMITTANCE", "TEX_WEIGHT", "TEXTURED", "ANISOTROPIC", "is_anisotropic", "is_textured", "material_kinds",
    "texture_slots", "textured_float", "textured_rgb",
]
