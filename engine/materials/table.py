"""Per-material BSDF parameters on the device and one dispatching interface over every BSDF
kind, so an integrator calls bsdf_eval / bsdf_pdf / bsdf_sample without knowing the plugin.

Host side: `params_from_mitsuba` reads a loaded Mitsuba BSDF (scalar_rgb) into one material's
parameter dict, `make_params` builds one from values (and does the load-time precomputation:
plastic's sampling weight and fdr_int, roughplastic's rough-coating tables), and
`upload_bsdf_table` packs a list of dicts into a `BsdfTable`.

Kind codes 0-2 are the existing engine's DIFFUSE / MIRROR (smooth conductor) / DIELECTRIC.
"""
from __future__ import annotations

import re

import numpy as np
import warp as wp

from . import microfacet as mf
from . import plastic as pl
from . import roughconductor as rc
from . import roughdielectric as rd
from . import thindielectric as td
from .microfacet import BsdfSample

DIFFUSE, CONDUCTOR, DIELECTRIC = 0, 1, 2
ROUGHCONDUCTOR, ROUGHDIELECTRIC, PLASTIC, ROUGHPLASTIC, THINDIELECTRIC = 3, 4, 5, 6, 7
KIND_NAMES = {DIFFUSE: "diffuse", CONDUCTOR: "conductor", DIELECTRIC: "dielectric",
              ROUGHCONDUCTOR: "roughconductor", ROUGHDIELECTRIC: "roughdielectric", PLASTIC: "plastic",
              ROUGHPLASTIC: "roughplastic", THINDIELECTRIC: "thindielectric"}
MITSUBA_CLASSES = {"SmoothDiffuse": DIFFUSE, "SmoothConductor": CONDUCTOR, "SmoothDielectric": DIELECTRIC,
                   "RoughConductor": ROUGHCONDUCTOR, "RoughDielectric": ROUGHDIELECTRIC,
                   "SmoothPlastic": PLASTIC, "RoughPlastic": ROUGHPLASTIC, "ThinDielectric": THINDIELECTRIC}

_DIFFUSE, _CONDUCTOR, _DIELECTRIC = wp.constant(DIFFUSE), wp.constant(CONDUCTOR), wp.constant(DIELECTRIC)
_ROUGHCONDUCTOR, _ROUGHDIELECTRIC = wp.constant(ROUGHCONDUCTOR), wp.constant(ROUGHDIELECTRIC)
_PLASTIC, _ROUGHPLASTIC, _THINDIELECTRIC = wp.constant(PLASTIC), wp.constant(ROUGHPLASTIC), wp.constant(THINDIELECTRIC)

# Mitsuba's defaults (bk7 / air for the dielectrics, polypropylene / air for the plastics)
_ETA_GLASS = float(np.float32(1.5046) / np.float32(1.000277))
_ETA_PLASTIC = float(np.float32(1.49) / np.float32(1.000277))
DEFAULTS = {"diffuse_reflectance": (0.5, 0.5, 0.5), "specular_reflectance": (1.0, 1.0, 1.0),
            "specular_transmittance": (1.0, 1.0, 1.0), "eta": None, "conductor_eta": (0.0, 0.0, 0.0),
            "conductor_k": (1.0, 1.0, 1.0), "distribution": mf.BECKMANN, "alpha_u": 0.1, "alpha_v": 0.1,
            "sample_visible": 1, "nonlinear": 0}


@wp.struct
class BsdfTable:
    kind: wp.array(dtype=wp.int32)
    diffuse_reflectance: wp.array(dtype=wp.vec3)      # diffuse 'reflectance'; plastics' base
    specular_reflectance: wp.array(dtype=wp.vec3)
    specular_transmittance: wp.array(dtype=wp.vec3)
    eta: wp.array(dtype=float)                        # dielectrics / plastics: int_ior / ext_ior
    conductor_eta: wp.array(dtype=wp.vec3)            # conductors: complex IOR (eta + i k), RGB
    conductor_k: wp.array(dtype=wp.vec3)
    distribution: wp.array(dtype=wp.int32)            # mf.BECKMANN / mf.GGX
    alpha_u: wp.array(dtype=float)                    # roughplastic: alpha_u = alpha_v = alpha
    alpha_v: wp.array(dtype=float)
    sample_visible: wp.array(dtype=wp.int32)
    nonlinear: wp.array(dtype=wp.int32)
    specular_sampling_weight: wp.array(dtype=float)
    fdr_int: wp.array(dtype=float)                    # plastic
    internal_reflectance: wp.array(dtype=float)       # roughplastic
    transmittance_offset: wp.array(dtype=wp.int32)    # roughplastic: start in external_transmittance
    external_transmittance: wp.array(dtype=float)     # ROUGH_TRANSMITTANCE_RES per roughplastic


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
    `alpha` sets alpha_u = alpha_v (isotropic), as in Mitsuba."""
    values = dict(values)
    alpha = values.pop("alpha", None)
    if alpha is not None:
        values.update(alpha_u=alpha, alpha_v=alpha)
    unknown = set(values) - set(DEFAULTS)
    if unknown:
        raise ValueError(f"{KIND_NAMES.get(kind, kind)}: unknown parameters {sorted(unknown)}")
    p = dict(DEFAULTS)
    p.update({k: v for k, v in values.items() if v is not None})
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
    return p


def _texture(params, name: str, plugin: str):
    """A constant texture's value from mi.traverse (None if absent); anything else is refused."""
    key = f"{name}.value"
    if key in params:
        v = params[key]
        return float(v) if isinstance(v, (int, float)) else np.asarray(v, np.float32).reshape(-1).tolist()
    if name in params:
        return params[name]
    if any(k.startswith(name + ".") for k in params.keys()):
        raise ValueError(f"{plugin}: parameter '{name}' is a non-constant texture, which this "
                         "BSDF table cannot represent")
    return None


def _scalar(v, plugin: str, name: str):
    if v is None or isinstance(v, float):
        return v
    if len(v) == 1:
        return float(v[0])
    raise ValueError(f"{plugin}: parameter '{name}' must be a scalar")


def _repr_field(text: str, field: str, plugin: str) -> str:
    """Plugin settings that mi.traverse does not expose, read from the plugin's to_string()."""
    m = re.search(rf"\b{field} = (\w+)", text)
    if not m:
        raise ValueError(f"{plugin}: cannot find '{field}' in the plugin's description")
    return m.group(1)


def params_from_mitsuba(mi, bsdf, prefix: str = "", cls: str | None = None) -> dict:
    """One material's parameters from a loaded Mitsuba BSDF object (scalar_rgb variant).
    A `twosided` wrapper's inner BSDF: prefix "brdf_0." (its mi.traverse keys) and cls its
    class name (the plugin's description then holds the inner one's settings)."""
    cls = cls or bsdf.class_name()
    if cls not in MITSUBA_CLASSES:
        raise ValueError(f"{cls}: no Warp counterpart for this Mitsuba BSDF plugin")
    kind = MITSUBA_CLASSES[cls]
    plugin = KIND_NAMES[kind]
    params = mi.traverse(bsdf)
    text = str(bsdf)
    tex = {n: _texture(params, prefix + n, plugin) for n in ("reflectance", "diffuse_reflectance", "specular_reflectance",
                                                      "specular_transmittance", "eta", "k", "alpha",
                                                      "alpha_u", "alpha_v")}
    v = {"specular_reflectance": tex["specular_reflectance"]}
    if kind == DIFFUSE:
        v["diffuse_reflectance"] = tex["reflectance"]
    if kind in (CONDUCTOR, ROUGHCONDUCTOR):
        v["conductor_eta"], v["conductor_k"] = tex["eta"], tex["k"]
    else:
        v["eta"] = _scalar(tex["eta"], plugin, "eta")
    if kind in (DIELECTRIC, ROUGHDIELECTRIC, THINDIELECTRIC):
        v["specular_transmittance"] = tex["specular_transmittance"]
    if kind in (PLASTIC, ROUGHPLASTIC):
        v["diffuse_reflectance"] = tex["diffuse_reflectance"]
        v["nonlinear"] = int(_repr_field(text, "nonlinear", plugin))
    if kind in (ROUGHCONDUCTOR, ROUGHDIELECTRIC, ROUGHPLASTIC):
        dist = _repr_field(text, "distribution", plugin).lower()
        if dist not in ("beckmann", "ggx"):
            raise ValueError(f"{plugin}: unknown microfacet distribution {dist!r}")
        v["distribution"] = mf.BECKMANN if dist == "beckmann" else mf.GGX
        v["sample_visible"] = int(_repr_field(text, "sample_visible", plugin))
        a = _scalar(tex["alpha"], plugin, "alpha")
        v["alpha_u"] = a if a is not None else _scalar(tex["alpha_u"], plugin, "alpha_u")
        v["alpha_v"] = a if a is not None else _scalar(tex["alpha_v"], plugin, "alpha_v")
    return make_params(kind, **v)


def mitsuba_dict(p: dict) -> dict:
    """One material's parameters back as a Mitsuba BSDF dict (the inverse of params_from_mitsuba,
    for references rendered from the converted scene)."""
    def rgb(v):
        return {"type": "rgb", "value": [float(x) for x in v]}
    kind = p["kind"]
    d = {"type": KIND_NAMES[kind]}
    if kind == DIFFUSE:
        d["reflectance"] = rgb(p["diffuse_reflectance"])
        return d
    d["specular_reflectance"] = rgb(p["specular_reflectance"])
    if kind in (CONDUCTOR, ROUGHCONDUCTOR):
        d.update(eta=rgb(p["conductor_eta"]), k=rgb(p["conductor_k"]))
    else:
        d.update(int_ior=float(p["eta"]), ext_ior=1.0)
    if kind in (DIELECTRIC, ROUGHDIELECTRIC, THINDIELECTRIC):
        d["specular_transmittance"] = rgb(p["specular_transmittance"])
    if kind in (PLASTIC, ROUGHPLASTIC):
        d.update(diffuse_reflectance=rgb(p["diffuse_reflectance"]), nonlinear=bool(p["nonlinear"]))
    if kind in (ROUGHCONDUCTOR, ROUGHDIELECTRIC, ROUGHPLASTIC):
        d.update(distribution="beckmann" if p["distribution"] == mf.BECKMANN else "ggx",
                 sample_visible=bool(p["sample_visible"]))
        if kind == ROUGHPLASTIC:
            d["alpha"] = float(p["alpha_u"])
        else:
            d.update(alpha_u=float(p["alpha_u"]), alpha_v=float(p["alpha_v"]))
    return d


def upload_bsdf_table(materials: list, device) -> BsdfTable:
    """Pack parameter dicts (make_params / params_from_mitsuba) into a device BsdfTable."""
    if not materials:
        raise ValueError("upload_bsdf_table: no materials")
    t = BsdfTable()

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
    flat = np.concatenate(tables) if tables else np.zeros(1, np.float32)
    t.transmittance_offset = wp.array(np.array(offsets, np.int32), dtype=wp.int32, device=device)
    t.external_transmittance = wp.array(flat, dtype=float, device=device)
    return t


# ---------------------------------------------------------------------------------------------
# device side: gather one material's parameters into its module's struct

@wp.func
def _diffuse(tab: BsdfTable, mat: int) -> pl.DiffuseParams:
    p = pl.DiffuseParams()
    p.reflectance = tab.diffuse_reflectance[mat]
    return p


@wp.func
def _conductor(tab: BsdfTable, mat: int) -> rc.ConductorParams:
    p = rc.ConductorParams()
    p.eta = tab.conductor_eta[mat]
    p.k = tab.conductor_k[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    return p


@wp.func
def _roughconductor(tab: BsdfTable, mat: int) -> rc.RoughConductorParams:
    p = rc.RoughConductorParams()
    p.eta = tab.conductor_eta[mat]
    p.k = tab.conductor_k[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.distribution = tab.distribution[mat]
    p.alpha_u = tab.alpha_u[mat]
    p.alpha_v = tab.alpha_v[mat]
    p.sample_visible = tab.sample_visible[mat]
    return p


@wp.func
def _dielectric(tab: BsdfTable, mat: int) -> rd.DielectricParams:
    p = rd.DielectricParams()
    p.eta = tab.eta[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.specular_transmittance = tab.specular_transmittance[mat]
    return p


@wp.func
def _roughdielectric(tab: BsdfTable, mat: int) -> rd.RoughDielectricParams:
    p = rd.RoughDielectricParams()
    p.eta = tab.eta[mat]
    p.distribution = tab.distribution[mat]
    p.alpha_u = tab.alpha_u[mat]
    p.alpha_v = tab.alpha_v[mat]
    p.sample_visible = tab.sample_visible[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.specular_transmittance = tab.specular_transmittance[mat]
    return p


@wp.func
def _plastic(tab: BsdfTable, mat: int) -> pl.PlasticParams:
    p = pl.PlasticParams()
    p.diffuse_reflectance = tab.diffuse_reflectance[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.eta = tab.eta[mat]
    p.nonlinear = tab.nonlinear[mat]
    p.specular_sampling_weight = tab.specular_sampling_weight[mat]
    p.fdr_int = tab.fdr_int[mat]
    return p


@wp.func
def _roughplastic(tab: BsdfTable, mat: int) -> pl.RoughPlasticParams:
    p = pl.RoughPlasticParams()
    p.diffuse_reflectance = tab.diffuse_reflectance[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.eta = tab.eta[mat]
    p.distribution = tab.distribution[mat]
    p.alpha = tab.alpha_u[mat]
    p.sample_visible = tab.sample_visible[mat]
    p.nonlinear = tab.nonlinear[mat]
    p.specular_sampling_weight = tab.specular_sampling_weight[mat]
    p.internal_reflectance = tab.internal_reflectance[mat]
    p.external_transmittance = tab.external_transmittance
    p.offset = tab.transmittance_offset[mat]
    return p


@wp.func
def _thindielectric(tab: BsdfTable, mat: int) -> td.ThinDielectricParams:
    p = td.ThinDielectricParams()
    p.eta = tab.eta[mat]
    p.specular_reflectance = tab.specular_reflectance[mat]
    p.specular_transmittance = tab.specular_transmittance[mat]
    return p


# ---------------------------------------------------------------------------------------------
# dispatch

@wp.func
def bsdf_eval_mode(tab: BsdfTable, mat: int, wi: wp.vec3, wo: wp.vec3, adjoint: int) -> wp.vec3:
    """f(wi, wo) |cos theta_o| in the local frame; adjoint = 1: importance transport."""
    kind = tab.kind[mat]
    if kind == _DIFFUSE:
        return pl.eval(_diffuse(tab, mat), wi, wo)
    if kind == _ROUGHCONDUCTOR:
        return rc.eval(_roughconductor(tab, mat), wi, wo)
    if kind == _ROUGHDIELECTRIC:
        return rd.eval(_roughdielectric(tab, mat), wi, wo, adjoint)
    if kind == _PLASTIC:
        return pl.eval(_plastic(tab, mat), wi, wo)
    if kind == _ROUGHPLASTIC:
        return pl.eval(_roughplastic(tab, mat), wi, wo)
    return wp.vec3(0.0)   # the Dirac-only kinds


@wp.func
def bsdf_eval(tab: BsdfTable, mat: int, wi: wp.vec3, wo: wp.vec3) -> wp.vec3:
    """f(wi, wo) |cos theta_o|, radiance transport (Mitsuba's default BSDFContext)."""
    return bsdf_eval_mode(tab, mat, wi, wo, 0)


@wp.func
def bsdf_pdf(tab: BsdfTable, mat: int, wi: wp.vec3, wo: wp.vec3) -> float:
    """Solid-angle density of bsdf_sample's continuous lobes (the same in both modes)."""
    kind = tab.kind[mat]
    if kind == _DIFFUSE:
        return pl.pdf(_diffuse(tab, mat), wi, wo)
    if kind == _ROUGHCONDUCTOR:
        return rc.pdf(_roughconductor(tab, mat), wi, wo)
    if kind == _ROUGHDIELECTRIC:
        return rd.pdf(_roughdielectric(tab, mat), wi, wo)
    if kind == _PLASTIC:
        return pl.pdf(_plastic(tab, mat), wi, wo)
    if kind == _ROUGHPLASTIC:
        return pl.pdf(_roughplastic(tab, mat), wi, wo)
    return 0.0


@wp.func
def bsdf_sample(tab: BsdfTable, mat: int, wi: wp.vec3, u1: float, u2: wp.vec2, adjoint: int) -> BsdfSample:
    """Sample wo: u1 picks the lobe, u2 the direction (Mitsuba's sample1 / sample2)."""
    kind = tab.kind[mat]
    if kind == _DIFFUSE:
        return pl.sample(_diffuse(tab, mat), wi, u1, u2)
    if kind == _CONDUCTOR:
        return rc.sample(_conductor(tab, mat), wi, u1, u2)
    if kind == _DIELECTRIC:
        return rd.sample(_dielectric(tab, mat), wi, u1, u2, adjoint)
    if kind == _ROUGHCONDUCTOR:
        return rc.sample(_roughconductor(tab, mat), wi, u1, u2)
    if kind == _ROUGHDIELECTRIC:
        return rd.sample(_roughdielectric(tab, mat), wi, u1, u2, adjoint)
    if kind == _PLASTIC:
        return pl.sample(_plastic(tab, mat), wi, u1, u2)
    if kind == _ROUGHPLASTIC:
        return pl.sample(_roughplastic(tab, mat), wi, u1, u2)
    return td.sample(_thindielectric(tab, mat), wi, u1, u2, adjoint)


@wp.func
def is_delta(tab: BsdfTable, mat: int) -> bool:
    """Every lobe a Dirac (no photon is stored here): smooth conductor / dielectric, thindielectric."""
    kind = tab.kind[mat]
    return kind == _CONDUCTOR or kind == _DIELECTRIC or kind == _THINDIELECTRIC


@wp.func
def has_delta(tab: BsdfTable, mat: int) -> bool:
    """Some lobe is a Dirac (adds smooth plastic's coating reflection)."""
    return is_delta(tab, mat) or tab.kind[mat] == _PLASTIC


@wp.func
def has_diffuse(tab: BsdfTable, mat: int) -> bool:
    kind = tab.kind[mat]
    return kind == _DIFFUSE or kind == _PLASTIC or kind == _ROUGHPLASTIC


@wp.func
def has_glossy(tab: BsdfTable, mat: int) -> bool:
    kind = tab.kind[mat]
    return kind == _ROUGHCONDUCTOR or kind == _ROUGHDIELECTRIC or kind == _ROUGHPLASTIC
