"""Per-material BSDF parameters on the device and one dispatching interface over every BSDF
kind, so an integrator calls bsdf_eval / bsdf_pdf / bsdf_sample without knowing the plugin.

Host side: `make_params` builds one material's parameter dict from values (and does the
load-time precomputation: plastic's sampling weight and fdr_int, roughplastic's rough-coating
tables; engine/materials/mitsuba_io.py reads one from a loaded Mitsuba BSDF), and
`upload_bsdf_table` packs a list of dicts into a `BsdfTable`.

Kind codes 0-2 are the existing engine's DIFFUSE / MIRROR (smooth conductor) / DIELECTRIC.

`blendbsdf` (BLEND) mixes two other materials of the table: Warp functions cannot recurse, so
its two nested BSDFs are rows of their own (upload_bsdf_table appends them after the listed
materials; `children` holds their rows) and the public bsdf_eval / bsdf_pdf / bsdf_sample
handle BLEND around a leaf dispatch (_leaf_eval / _leaf_pdf / _leaf_sample) over every other
kind, as Mitsuba's blendbsdf.cpp does. A blend's children may not be blends themselves.
`dispatch(kinds)` builds the same functions with only the given kinds' branches compiled in
(the photon mapper's kernel variant per set of kinds a scene uses); the module-level ones are
dispatch(ALL_KINDS)'s.
`principled` (PRINCIPLED, principled.py) keeps its parameters in the flat float array that
roughplastic's tables use (`external_transmittance`, from `transmittance_offset`).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
import warp as wp

from . import microfacet as mf
from . import plastic as pl
from . import principled as pr
from . import roughconductor as rc
from . import roughdielectric as rd
from . import thindielectric as td
from .microfacet import BsdfSample
from .params import ANISOTROPIC, SLOT_NAMES, TEX_SLOTS, TEXTURED, BsdfTable, gatherers

DIFFUSE, CONDUCTOR, DIELECTRIC = 0, 1, 2
ROUGHCONDUCTOR, ROUGHDIELECTRIC, PLASTIC, ROUGHPLASTIC, THINDIELECTRIC = 3, 4, 5, 6, 7
BLEND, PRINCIPLED = 8, 9
KIND_NAMES = {DIFFUSE: "diffuse", CONDUCTOR: "conductor", DIELECTRIC: "dielectric",
              ROUGHCONDUCTOR: "roughconductor", ROUGHDIELECTRIC: "roughdielectric", PLASTIC: "plastic",
              ROUGHPLASTIC: "roughplastic", THINDIELECTRIC: "thindielectric", BLEND: "blendbsdf",
              PRINCIPLED: "principled"}
MITSUBA_CLASSES = {"SmoothDiffuse": DIFFUSE, "SmoothConductor": CONDUCTOR, "SmoothDielectric": DIELECTRIC,
                   "RoughConductor": ROUGHCONDUCTOR, "RoughDielectric": ROUGHDIELECTRIC,
                   "SmoothPlastic": PLASTIC, "RoughPlastic": ROUGHPLASTIC, "ThinDielectric": THINDIELECTRIC,
                   "BlendBSDF": BLEND, "Principled": PRINCIPLED}

_DIFFUSE, _CONDUCTOR, _DIELECTRIC = wp.constant(DIFFUSE), wp.constant(CONDUCTOR), wp.constant(DIELECTRIC)
_ROUGHCONDUCTOR, _ROUGHDIELECTRIC = wp.constant(ROUGHCONDUCTOR), wp.constant(ROUGHDIELECTRIC)
_PLASTIC, _ROUGHPLASTIC, _THINDIELECTRIC = wp.constant(PLASTIC), wp.constant(ROUGHPLASTIC), wp.constant(THINDIELECTRIC)
_BLEND, _PRINCIPLED = wp.constant(BLEND), wp.constant(PRINCIPLED)
_PR_SPEC_TRANS = wp.constant(2 + pr.FIELDS.index("spec_trans"))   # in principled's block (base_color: 3 floats)

# Mitsuba's defaults (bk7 / air for the dielectrics, polypropylene / air for the plastics)
_ETA_GLASS = float(np.float32(1.5046) / np.float32(1.000277))
_ETA_PLASTIC = float(np.float32(1.49) / np.float32(1.000277))
DEFAULTS = {"diffuse_reflectance": (0.5, 0.5, 0.5), "specular_reflectance": (1.0, 1.0, 1.0),
            "specular_transmittance": (1.0, 1.0, 1.0), "eta": None, "conductor_eta": (0.0, 0.0, 0.0),
            "conductor_k": (1.0, 1.0, 1.0), "distribution": mf.BECKMANN, "alpha_u": 0.1, "alpha_v": 0.1,
            "sample_visible": 1, "nonlinear": 0}
# the kinds' own parameters (only their dicts carry them): blendbsdf's weight and its two nested
# BSDFs' parameter dicts, principled's (Mitsuba's names and defaults; `specular` sets eta)
KIND_DEFAULTS = {
    BLEND: {"weight": 0.5, "children": None},
    PRINCIPLED: {"base_color": (0.5, 0.5, 0.5), "roughness": 0.5, "anisotropic": 0.0, "metallic": 0.0,
                 "spec_trans": 0.0, "specular": None, "spec_tint": 0.0, "sheen": 0.0, "sheen_tint": 0.0,
                 "flatness": 0.0, "clearcoat": 0.0, "clearcoat_gloss": 0.0, "main_specular_sampling_rate": 1.0,
                 "clearcoat_sampling_rate": 1.0, "diffuse_reflectance_sampling_rate": 1.0},
}




# ---------------------------------------------------------------------------------------------
# host side

def _rgb(v) -> tuple:
    a = np.asarray(v, np.float32).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.size != 3:
        raise ValueError(f"expected a float or an RGB triple, got {v!r}")
    return tuple(float(x) for x in a)


def _mean(rgb) -> np.float32:
    a = np.asarray(rgb, np.float32)
    return np.float32(np.float32(a[0] + a[1] + a[2]) / np.float32(3))


def make_params(kind: int, **values) -> dict:
    """One material's full parameter dict: defaults filled, derived values precomputed.
    `alpha` sets alpha_u = alpha_v (isotropic), as in Mitsuba. BLEND: `weight` and `children`
    (bsdf_0's and bsdf_1's dicts, neither a blend); PRINCIPLED: Mitsuba's parameter names
    (KIND_DEFAULTS; `eta` or `specular`). `textures`: {slot name (params.SLOT_NAMES): texture
    index} of the parameters that are textures (their constants in the dict: each texture's
    mean, as Mitsuba's plastics take a texture's mean for their sampling weight)."""
    values = dict(values)
    textures = {str(k): int(v) for k, v in (values.pop("textures", None) or {}).items()}
    bad = sorted(set(textures) - set(SLOT_NAMES))
    if bad:
        raise ValueError(f"{KIND_NAMES.get(kind, kind)}: unknown textured parameters {bad}")
    alpha = values.pop("alpha", None)
    if alpha is not None:
        values.update(alpha_u=alpha, alpha_v=alpha)
    own = KIND_DEFAULTS.get(kind, {})
    unknown = set(values) - set(DEFAULTS) - set(own)
    if unknown:
        raise ValueError(f"{KIND_NAMES.get(kind, kind)}: unknown parameters {sorted(unknown)}")
    p = dict(DEFAULTS)
    p.update(own)
    p.update({k: v for k, v in values.items() if v is not None})
    if kind == PRINCIPLED:
        p["eta"] = _principled_eta(values.get("eta"), values.get("specular"), p["spec_trans"])
    if p["eta"] is None:
        p["eta"] = _ETA_PLASTIC if kind in (PLASTIC, ROUGHPLASTIC) else _ETA_GLASS
    for k in ("diffuse_reflectance", "specular_reflectance", "specular_transmittance", "conductor_eta",
              "conductor_k"):
        p[k] = _rgb(p[k])
    f = np.float32
    p.update(kind=int(kind), eta=float(f(p["eta"])), alpha_u=float(f(p["alpha_u"])), alpha_v=float(f(p["alpha_v"])),
             distribution=int(p["distribution"]), sample_visible=int(bool(p["sample_visible"])),
             nonlinear=int(bool(p["nonlinear"])), specular_sampling_weight=0.0, fdr_int=0.0,
             internal_reflectance=0.0, external_transmittance=None)
    if kind in (PLASTIC, ROUGHPLASTIC):
        s_mean = _mean(p["specular_reflectance"])
        p["specular_sampling_weight"] = float(s_mean / (_mean(p["diffuse_reflectance"]) + s_mean))
    if kind == PLASTIC:
        p["fdr_int"] = pl.fresnel_diffuse_reflectance(float(f(1) / f(p["eta"])))
    if kind == ROUGHPLASTIC:
        if p["alpha_u"] != p["alpha_v"]:
            raise ValueError("roughplastic: anisotropic roughness is not supported (nor by Mitsuba)")
        p["external_transmittance"], p["internal_reflectance"] = pl.roughplastic_tables(
            p["distribution"], p["alpha_u"], p["eta"])
    if kind == BLEND:
        p["weight"] = float(f(p["weight"]))
        kids = p["children"]
        if kids is None or len(kids) != 2 or not all(isinstance(c, dict) and "kind" in c for c in kids):
            raise ValueError("blendbsdf: needs exactly two nested BSDFs ('children': two make_params dicts)")
        for i, c in enumerate(kids):
            if c["kind"] == BLEND:
                raise ValueError(f"blendbsdf: nested BSDF 'bsdf_{i}' is itself a blendbsdf; only one level of "
                                 "blending is supported")
        p["children"] = [dict(c) for c in kids]
    if kind == PRINCIPLED:
        p["base_color"] = _rgb(p["base_color"])
        for k in pr.FIELDS[1:]:
            if k != "eta":
                p[k] = float(f(p[k]))
        del p["specular"]   # an input only: eta (computed from it) is the parameter
    if textures:
        p["textures"] = textures
    return p


def texture_slots(p: dict) -> list:
    """A material's TEX_SLOTS texture indices (-1: the constant) from its dict's `textures`."""
    out = [-1] * TEX_SLOTS
    for name, k in (p.get("textures") or {}).items():
        out[SLOT_NAMES.index(name)] = int(k)
    return out


def is_textured(params: list) -> bool:
    """Whether any of the materials (or a blend's nested BSDFs) has a textured parameter."""
    return any(p.get("textures") or is_textured(p.get("children") or []) for p in params)


def is_anisotropic(params: list) -> bool:
    """Whether any of the materials (or a blend's nested BSDFs) may have anisotropic roughness
    (alpha_u != alpha_v or two textures for them, principled's anisotropic != 0 or textured): its BSDF then turns
    with the tangent frame, which the kernels must build as Mitsuba does (engine/scene/frames.py)."""
    for p in params:
        tex = p.get("textures") or {}
        if p["kind"] in (ROUGHCONDUCTOR, ROUGHDIELECTRIC) and (p["alpha_u"] != p["alpha_v"]
                                                              or tex.get("alpha_u") != tex.get("alpha_v")):
            return True  # (`alpha` textured: one texture for both, isotropic)
        if p["kind"] == PRINCIPLED and (p["anisotropic"] != 0.0 or "anisotropic" in tex):
            return True
        if is_anisotropic(p.get("children") or []):
            return True
    return False


def material_kinds(materials, tri_material, table_only: bool = False) -> tuple:
    """The BSDF kinds a scene's kernels dispatch on, sorted: every kind of a material some
    triangle has, a blend's two nested kinds included, and the pseudo-kinds TEXTURED where one
    of them has a textured parameter and ANISOTROPIC where one may be anisotropic (last).
    table_only: only the rough and layered kinds (those read through the table;
    engine/photon/bsdf.non_lambertian) and their nested kinds."""
    used = [int(i) for i in np.unique(tri_material)]
    kinds = set()
    for i in used:
        k = int(materials.kind[i])
        if not table_only or k >= ROUGHCONDUCTOR:
            kinds.add(k)
        if k == BLEND:
            kinds.update(int(c["kind"]) for c in materials.params[i]["children"])
    if materials.params is not None:
        params = [materials.params[i] for i in used]
        if is_textured(params):
            kinds.add(TEXTURED)
        if is_anisotropic(params):
            kinds.add(ANISOTROPIC)
    return tuple(sorted(kinds))


def _principled_eta(eta, specular, spec_trans) -> float:
    """principled's int_ior / ext_ior as its constructor sets it: `eta`, or from `specular`
    (default 0.5) by 2 / (1 - sqrt(0.08 specular)) - 1; with a transmission lobe eta = 1 becomes
    1.001 and specular = 0 becomes 1e-3 (float32, as Mitsuba computes it)."""
    f = np.float32
    if eta is not None and specular is not None:
        raise ValueError("principled: give either 'eta' or 'specular', not both (as in Mitsuba)")
    has_spec_trans = float(spec_trans or 0.0) != 0.0
    if eta is not None:
        eta = f(eta)
        return float(f(1.001) if has_spec_trans and eta == 1 else eta)
    s = f(0.5 if specular is None else specular)
    if has_spec_trans and s == 0:
        s = f(1e-3)
    return float(f(2) * (f(1) / (f(1) - np.sqrt(f(0.08) * s))) - f(1))


def upload_bsdf_table(materials: list, device, textures=None) -> BsdfTable:
    """Pack parameter dicts (make_params / params_from_mitsuba) into a device BsdfTable.
    textures: the texture table (texels (K,3), info (T,5), to_uv (T,2,3): the Scene's tex_data,
    tex_info, tex_to_uv) that the dicts' `textures` ({slot name: texture index}) refer to."""
    if not materials:
        raise ValueError("upload_bsdf_table: no materials")
    t = BsdfTable()
    # a blend's nested BSDFs become rows of their own after the listed materials
    materials = list(materials)
    children = [(-1, -1)] * len(materials)
    weights = [0.0] * len(materials)
    for i in range(len(materials)):
        m = materials[i]
        if m["kind"] != BLEND:
            continue
        kids = m.get("children") or []
        if len(kids) != 2 or any(c["kind"] == BLEND for c in kids):
            raise ValueError("upload_bsdf_table: a blendbsdf needs two nested BSDFs that are not blends")
        children[i] = (len(materials), len(materials) + 1)
        weights[i] = float(np.clip(np.float32(m["weight"]), 0, 1))
        materials += list(kids)
        children += [(-1, -1)] * 2
        weights += [0.0, 0.0]
    t.children = wp.array(np.array(children, np.int32).reshape(-1, 2), dtype=wp.vec2i, device=device)
    t.blend_weight = wp.array(np.array(weights, np.float32), dtype=float, device=device)

    def col(key, dtype, np_dtype):
        return wp.array(np.array([m[key] for m in materials], np_dtype), dtype=dtype, device=device)

    t.kind = col("kind", wp.int32, np.int32)
    for key in ("diffuse_reflectance", "specular_reflectance", "specular_transmittance", "conductor_eta",
                "conductor_k"):
        setattr(t, key, col(key, wp.vec3, np.float32))
    for key in ("eta", "alpha_u", "alpha_v", "specular_sampling_weight", "fdr_int", "internal_reflectance"):
        setattr(t, key, col(key, float, np.float32))
    for key in ("distribution", "sample_visible", "nonlinear"):
        setattr(t, key, col(key, wp.int32, np.int32))
    offsets, tables, n = [], [], 0
    for m in materials:
        offsets.append(n)
        if m["kind"] == ROUGHPLASTIC:
            tables.append(np.asarray(m["external_transmittance"], np.float32))
            n += pl.ROUGH_TRANSMITTANCE_RES
        elif m["kind"] == PRINCIPLED:
            tables.append(np.concatenate([np.asarray(m["base_color"], np.float32),
                                          np.array([m[k] for k in pr.FIELDS[1:]], np.float32)]))
            n += pr.SIZE
    flat = np.concatenate(tables) if tables else np.zeros(1, np.float32)
    t.transmittance_offset = wp.array(np.array(offsets, np.int32), dtype=wp.int32, device=device)
    t.external_transmittance = wp.array(flat, dtype=float, device=device)
    slots = np.array([texture_slots(m) for m in materials], np.int32).reshape(-1)
    if (slots >= 0).any() and textures is None:
        raise ValueError("upload_bsdf_table: a material has textured parameters but no texture table was given")
    texels, info, to_uv = textures if textures is not None and (slots >= 0).any() else (
        np.zeros((1, 3), np.float32), np.zeros((1, 5), np.int32), np.zeros((1, 2, 3), np.float32))
    t.tex_slot = wp.array(slots, dtype=wp.int32, device=device)
    t.tex_texels = wp.array(np.ascontiguousarray(texels, np.float32).reshape(-1, 3), dtype=wp.vec3, device=device)
    t.tex_info = wp.array(np.ascontiguousarray(info, np.int32).reshape(-1), dtype=wp.int32, device=device)
    t.tex_to_uv = wp.array(np.ascontiguousarray(to_uv, np.float32).reshape(-1), dtype=wp.float32, device=device)
    return t



# ---------------------------------------------------------------------------------------------
# the kinds' flags (any material: the Dirac-only and transmitting kinds are tested by kind)

@wp.func
def _kind_is_delta(kind: int) -> bool:
    return kind == _CONDUCTOR or kind == _DIELECTRIC or kind == _THINDIELECTRIC


@wp.func
def _kind_has_delta(kind: int) -> bool:
    return _kind_is_delta(kind) or kind == _PLASTIC


@wp.func
def _kind_has_diffuse(kind: int) -> bool:
    return kind == _DIFFUSE or kind == _PLASTIC or kind == _ROUGHPLASTIC or kind == _PRINCIPLED


@wp.func
def _leaf_has_transmission(tab: BsdfTable, mat: int) -> bool:
    kind = tab.kind[mat]
    if kind == _PRINCIPLED:
        return tab.external_transmittance[tab.transmittance_offset[mat] + _PR_SPEC_TRANS] != 0.0
    return kind == _DIELECTRIC or kind == _ROUGHDIELECTRIC or kind == _THINDIELECTRIC


@wp.func
def _kind_has_transmission(kind: int) -> bool:
    return kind == _DIELECTRIC or kind == _ROUGHDIELECTRIC or kind == _THINDIELECTRIC


@wp.func
def _kind_has_glossy(kind: int) -> bool:
    return kind == _ROUGHCONDUCTOR or kind == _ROUGHDIELECTRIC or kind == _ROUGHPLASTIC or kind == _PRINCIPLED


# ---------------------------------------------------------------------------------------------
# dispatch: a leaf dispatch over every kind but BLEND, and blendbsdf around the leaves (one call
# site of each leaf function, so a kernel's code and registers grow little for scenes without
# blends); `dispatch(kinds)` compiles only the given kinds' branches. The BSDF functions take the
# hit's texture coordinates uv, read only where a material has textured parameters
# (engine/materials/params.py; anything, e.g. wp.vec2(0.0), in a dispatch without TEXTURED).

ALL_KINDS = tuple(sorted(KIND_NAMES))


class BsdfDispatch(NamedTuple):
    """One dispatch's Warp functions (the module-level bsdf_eval_mode ... has_transmission are
    dispatch(ALL_KINDS)'s)."""
    kinds: tuple
    eval_mode: object
    eval: object
    pdf: object
    sample: object
    is_delta: object
    has_delta: object
    has_diffuse: object
    has_glossy: object
    has_transmission: object
    leaf_eval: object
    leaf_pdf: object
    leaf_sample: object
    blend_weight: object


def dispatch(kinds, sample_kinds=None) -> BsdfDispatch:
    """bsdf_eval_mode / bsdf_eval / bsdf_pdf / bsdf_sample and the flags compiled for the given
    kinds only (a kernel variant per set of kinds a scene uses: engine/photon/bsdf.non_lambertian
    lists them, a blend's nested BSDFs' kinds included, and the pseudo-kind TEXTURED where some
    material has a textured parameter: only then is the hit's uv read). A material
    of another kind evaluates as black and samples nothing, except in the flags, which test the
    Dirac-only and transmitting kinds by kind for any material (a blend or a principled material
    of a kind left out reads as a plain one). sample_kinds: the kinds that sample may pick a
    lobe of, if fewer (a blend's other BSDF is still evaluated with every kind).
    dispatch(ALL_KINDS) is the full one, untextured."""
    kinds = tuple(sorted(set(int(k) for k in kinds)))
    sampled = kinds if sample_kinds is None else tuple(sorted(set(int(k) for k in sample_kinds) & set(kinds)))
    return _dispatch(kinds, sampled)


@functools.cache
def _dispatch(kinds: tuple, sampled: tuple) -> BsdfDispatch:
    G = gatherers(TEXTURED in kinds)
    kinds = tuple(k for k in kinds if k not in (TEXTURED, ANISOTROPIC))
    sampled = tuple(k for k in sampled if k not in (TEXTURED, ANISOTROPIC))
    diffuse, roughconductor, roughdielectric = DIFFUSE in kinds, ROUGHCONDUCTOR in kinds, ROUGHDIELECTRIC in kinds
    plastic, roughplastic = PLASTIC in kinds, ROUGHPLASTIC in kinds
    blend, principled = BLEND in kinds, PRINCIPLED in kinds
    s_diffuse, s_conductor, s_dielectric = DIFFUSE in sampled, CONDUCTOR in sampled, DIELECTRIC in sampled
    s_roughconductor, s_roughdielectric = ROUGHCONDUCTOR in sampled, ROUGHDIELECTRIC in sampled
    s_plastic, s_roughplastic = PLASTIC in sampled, ROUGHPLASTIC in sampled
    s_thindielectric, s_principled = THINDIELECTRIC in sampled, PRINCIPLED in sampled
    every = set(sampled) >= set(ALL_KINDS) - {BLEND}   # every leaf kind sampled: none to test for last
    blend_weight = G.blend_weight

    @wp.func
    def leaf_eval(tab: BsdfTable, mat: int, uv: wp.vec2, wi: wp.vec3, wo: wp.vec3, adjoint: int) -> wp.vec3:
        kind = tab.kind[mat]
        if wp.static(diffuse):
            if kind == _DIFFUSE:
                return pl.eval(G.diffuse(tab, mat, uv), wi, wo)
        if wp.static(roughconductor):
            if kind == _ROUGHCONDUCTOR:
                return rc.eval(G.roughconductor(tab, mat, uv), wi, wo)
        if wp.static(roughdielectric):
            if kind == _ROUGHDIELECTRIC:
                return rd.eval(G.roughdielectric(tab, mat, uv), wi, wo, adjoint)
        if wp.static(plastic):
            if kind == _PLASTIC:
                return pl.eval(G.plastic(tab, mat, uv), wi, wo)
        if wp.static(roughplastic):
            if kind == _ROUGHPLASTIC:
                return pl.eval(G.roughplastic(tab, mat, uv), wi, wo)
        if wp.static(principled):
            if kind == _PRINCIPLED:
                return pr.eval(G.principled(tab, mat, uv), wi, wo, adjoint)
        return wp.vec3(0.0)   # the Dirac-only kinds

    @wp.func
    def leaf_pdf(tab: BsdfTable, mat: int, uv: wp.vec2, wi: wp.vec3, wo: wp.vec3) -> float:
        kind = tab.kind[mat]
        if wp.static(diffuse):
            if kind == _DIFFUSE:
                return pl.pdf(G.diffuse(tab, mat, uv), wi, wo)
        if wp.static(roughconductor):
            if kind == _ROUGHCONDUCTOR:
                return rc.pdf(G.roughconductor(tab, mat, uv), wi, wo)
        if wp.static(roughdielectric):
            if kind == _ROUGHDIELECTRIC:
                return rd.pdf(G.roughdielectric(tab, mat, uv), wi, wo)
        if wp.static(plastic):
            if kind == _PLASTIC:
                return pl.pdf(G.plastic(tab, mat, uv), wi, wo)
        if wp.static(roughplastic):
            if kind == _ROUGHPLASTIC:
                return pl.pdf(G.roughplastic(tab, mat, uv), wi, wo)
        if wp.static(principled):
            if kind == _PRINCIPLED:
                return pr.pdf(G.principled(tab, mat, uv), wi, wo)
        return 0.0

    @wp.func
    def leaf_sample(tab: BsdfTable, mat: int, uv: wp.vec2, wi: wp.vec3, u1: float, u2: wp.vec2,
                    adjoint: int) -> BsdfSample:
        kind = tab.kind[mat]
        if wp.static(s_diffuse):
            if kind == _DIFFUSE:
                return pl.sample(G.diffuse(tab, mat, uv), wi, u1, u2)
        if wp.static(s_conductor):
            if kind == _CONDUCTOR:
                return rc.sample(G.conductor(tab, mat, uv), wi, u1, u2)
        if wp.static(s_dielectric):
            if kind == _DIELECTRIC:
                return rd.sample(G.dielectric(tab, mat, uv), wi, u1, u2, adjoint)
        if wp.static(s_roughconductor):
            if kind == _ROUGHCONDUCTOR:
                return rc.sample(G.roughconductor(tab, mat, uv), wi, u1, u2)
        if wp.static(s_roughdielectric):
            if kind == _ROUGHDIELECTRIC:
                return rd.sample(G.roughdielectric(tab, mat, uv), wi, u1, u2, adjoint)
        if wp.static(s_plastic):
            if kind == _PLASTIC:
                return pl.sample(G.plastic(tab, mat, uv), wi, u1, u2)
        if wp.static(s_roughplastic):
            if kind == _ROUGHPLASTIC:
                return pl.sample(G.roughplastic(tab, mat, uv), wi, u1, u2)
        if wp.static(s_principled):
            if kind == _PRINCIPLED:
                return pr.sample(G.principled(tab, mat, uv), wi, u1, u2, adjoint)
        if wp.static(s_thindielectric and every):
            return td.sample(G.thindielectric(tab, mat, uv), wi, u1, u2, adjoint)   # the last kind left
        else:
            if wp.static(s_thindielectric):
                if kind == _THINDIELECTRIC:
                    return td.sample(G.thindielectric(tab, mat, uv), wi, u1, u2, adjoint)
            return BsdfSample()

    @wp.func
    def blend_eval_mode(tab: BsdfTable, mat: int, uv: wp.vec2, wi: wp.vec3, wo: wp.vec3,
                        adjoint: int) -> wp.vec3:
        """f(wi, wo) |cos theta_o| in the local frame; adjoint = 1: importance transport.
        A blend: (1 - w) f_0 + w f_1."""
        kind = tab.kind[mat]
        n = int(1)
        w = float(0.0)
        if kind == _BLEND:
            n = 2
            w = blend_weight(tab, mat, uv)
        result = wp.vec3(0.0)
        for i in range(n):
            m = mat
            s = float(1.0)
            if kind == _BLEND:
                c = tab.children[mat]
                m = c[0]
                s = 1.0 - w
                if i == 1:
                    m = c[1]
                    s = w
            result = result + leaf_eval(tab, m, uv, wi, wo, adjoint) * s
        return result

    @wp.func
    def blend_pdf(tab: BsdfTable, mat: int, uv: wp.vec2, wi: wp.vec3, wo: wp.vec3) -> float:
        """Solid-angle density of bsdf_sample's continuous lobes (the same in both modes).
        A blend: (1 - w) pdf_0 + w pdf_1."""
        kind = tab.kind[mat]
        n = int(1)
        w = float(0.0)
        if kind == _BLEND:
            n = 2
            w = blend_weight(tab, mat, uv)
        result = float(0.0)
        for i in range(n):
            m = mat
            s = float(1.0)
            if kind == _BLEND:
                c = tab.children[mat]
                m = c[0]
                s = 1.0 - w
                if i == 1:
                    m = c[1]
                    s = w
            result = result + leaf_pdf(tab, m, uv, wi, wo) * s
        return result

    @wp.func
    def blend_sample(tab: BsdfTable, mat: int, uv: wp.vec2, wi: wp.vec3, u1: float, u2: wp.vec2,
                     adjoint: int) -> BsdfSample:
        """Sample wo: u1 picks the lobe, u2 the direction (Mitsuba's sample1 / sample2).
        A blend (Mitsuba's blendbsdf): u1 > w samples bsdf_0 with u1 -> (u1 - w) / (1 - w), else
        bsdf_1 with u1 / w; the other BSDF's eval and pdf at the sampled wo then make the sample a
        one-sample mixture: pdf = (1 - w) pdf_0 + w pdf_1, weight = ((1 - w) f_0 + w f_1) / pdf
        (the chosen one's f = its weight times its pdf). lobe / component: the chosen BSDF's."""
        kind = tab.kind[mat]
        m = mat
        other = mat
        u = u1
        w_self = float(1.0)
        w_other = float(0.0)
        if kind == _BLEND:
            c = tab.children[mat]
            w = blend_weight(tab, mat, uv)
            if u1 > w:
                m = c[0]
                other = c[1]
                u = (u1 - w) / (1.0 - w)
                w_self = 1.0 - w
                w_other = w
            else:
                m = c[1]
                other = c[0]
                u = u1 / w
                w_self = w
                w_other = 1.0 - w
        bs = leaf_sample(tab, m, uv, wi, u, u2, adjoint)
        if kind == _BLEND:
            f_other = leaf_eval(tab, other, uv, wi, bs.wo, adjoint)
            pdf_other = leaf_pdf(tab, other, uv, wi, bs.wo)
            pdf_weighted = w_other * pdf_other + w_self * bs.pdf
            inv = float(0.0)
            if pdf_weighted > 0.0:
                inv = 1.0 / pdf_weighted
            bs.weight = (w_other * f_other + w_self * bs.weight * bs.pdf) * inv
            bs.pdf = pdf_weighted
        return bs

    eval_mode, pdf, sample = (blend_eval_mode, blend_pdf, blend_sample) if blend else (leaf_eval, leaf_pdf,
                                                                                       leaf_sample)

    @wp.func
    def eval_radiance(tab: BsdfTable, mat: int, uv: wp.vec2, wi: wp.vec3, wo: wp.vec3) -> wp.vec3:
        """f(wi, wo) |cos theta_o|, radiance transport (Mitsuba's default BSDFContext)."""
        return eval_mode(tab, mat, uv, wi, wo, 0)

    @wp.func
    def is_delta(tab: BsdfTable, mat: int) -> bool:
        """Every lobe a Dirac (no photon is stored here): smooth conductor / dielectric, thindielectric
        (a blend: both of its BSDFs)."""
        kind = tab.kind[mat]
        if wp.static(blend):
            if kind == _BLEND:
                c = tab.children[mat]
                return _kind_is_delta(tab.kind[c[0]]) and _kind_is_delta(tab.kind[c[1]])
        return _kind_is_delta(kind)

    @wp.func
    def has_delta(tab: BsdfTable, mat: int) -> bool:
        """Some lobe is a Dirac (adds smooth plastic's coating reflection; a blend: either BSDF's)."""
        kind = tab.kind[mat]
        if wp.static(blend):
            if kind == _BLEND:
                c = tab.children[mat]
                return _kind_has_delta(tab.kind[c[0]]) or _kind_has_delta(tab.kind[c[1]])
        return _kind_has_delta(kind)

    @wp.func
    def has_diffuse(tab: BsdfTable, mat: int) -> bool:
        kind = tab.kind[mat]
        if wp.static(blend):
            if kind == _BLEND:
                c = tab.children[mat]
                return _kind_has_diffuse(tab.kind[c[0]]) or _kind_has_diffuse(tab.kind[c[1]])
        return _kind_has_diffuse(kind)

    @wp.func
    def has_glossy(tab: BsdfTable, mat: int) -> bool:
        kind = tab.kind[mat]
        if wp.static(blend):
            if kind == _BLEND:
                c = tab.children[mat]
                return _kind_has_glossy(tab.kind[c[0]]) or _kind_has_glossy(tab.kind[c[1]])
        return _kind_has_glossy(kind)

    @wp.func
    def has_transmission(tab: BsdfTable, mat: int) -> bool:
        """Some lobe transmits (Mitsuba's BSDFFlags::Transmission): the dielectrics, principled with
        spec_trans, a blend with such a BSDF; wi and wo may then lie on opposite sides."""
        if wp.static(blend):
            if tab.kind[mat] == _BLEND:
                c = tab.children[mat]
                if wp.static(principled):
                    return _leaf_has_transmission(tab, c[0]) or _leaf_has_transmission(tab, c[1])
                else:
                    return _kind_has_transmission(tab.kind[c[0]]) or _kind_has_transmission(tab.kind[c[1]])
        if wp.static(principled):
            return _leaf_has_transmission(tab, mat)
        else:
            return _kind_has_transmission(tab.kind[mat])

    return BsdfDispatch(kinds, eval_mode, eval_radiance, pdf, sample, is_delta, has_delta, has_diffuse, has_glossy,
                        has_transmission, leaf_eval, leaf_pdf, leaf_sample, blend_weight)


# the full dispatch: every kind (engine/direct.py, the photon mapper's VCM, the tests)
_FULL = dispatch(ALL_KINDS)
_leaf_eval, _leaf_pdf, _leaf_sample = _FULL.leaf_eval, _FULL.leaf_pdf, _FULL.leaf_sample
bsdf_eval_mode, bsdf_eval, bsdf_pdf, bsdf_sample = _FULL.eval_mode, _FULL.eval, _FULL.pdf, _FULL.sample
is_delta, has_delta, has_diffuse, has_glossy = _FULL.is_delta, _FULL.has_delta, _FULL.has_diffuse, _FULL.has_glossy
has_transmission = _FULL.has_transmission
