"""Materials to and from Mitsuba: one material's parameter dict read from a loaded Mitsuba BSDF
(scalar_rgb: mi.traverse for the values, the plugin's description for the settings that
traverse does not expose) and written back as a Mitsuba BSDF dict (for references rendered
from a converted scene). engine/materials/table.py makes the dicts and packs them for the device."""
from __future__ import annotations

import re

import numpy as np

from . import microfacet as mf
from . import principled as pr
from .table import (BLEND, CONDUCTOR, DIELECTRIC, DIFFUSE, KIND_NAMES, MITSUBA_CLASSES, PLASTIC, PRINCIPLED,
                    ROUGHCONDUCTOR, ROUGHDIELECTRIC, ROUGHPLASTIC, THINDIELECTRIC, make_params)


def _texture(params, name: str, plugin: str):
    """A constant texture's value from mi.traverse (None if absent); anything else is refused."""
    key = f"{name}.value"
    if key in params:
        v = params[key]
        return float(v) if isinstance(v, (int, float)) else np.asarray(v, np.float32).reshape(-1).tolist()
    if name in params:
        return params[name]
    if _is_texture(params, name):
        raise ValueError(f"{plugin}: parameter '{name.rsplit('.', 1)[-1]}' is a non-constant texture, which this "
                         "BSDF table cannot represent here")
    return None


def _is_texture(params, name: str) -> bool:
    return f"{name}.value" not in params and name not in params and any(k.startswith(name + ".")
                                                                       for k in params.keys())


# the parameters that may be textures (bitmap, checkerboard), per kind: {Mitsuba name: (slot, grey)}
_RGB, _GREY = False, True
TEXTURABLE = {
    DIFFUSE: {"reflectance": ("reflectance", _RGB)},
    CONDUCTOR: {"specular_reflectance": ("specular_reflectance", _RGB)},
    ROUGHCONDUCTOR: {"specular_reflectance": ("specular_reflectance", _RGB), "alpha": (("alpha_u", "alpha_v"), _GREY),
                     "alpha_u": ("alpha_u", _GREY), "alpha_v": ("alpha_v", _GREY)},
    DIELECTRIC: {"specular_reflectance": ("specular_reflectance", _RGB),
                 "specular_transmittance": ("specular_transmittance", _RGB)},
    ROUGHDIELECTRIC: {"specular_reflectance": ("specular_reflectance", _RGB),
                      "specular_transmittance": ("specular_transmittance", _RGB),
                      "alpha": (("alpha_u", "alpha_v"), _GREY), "alpha_u": ("alpha_u", _GREY),
                      "alpha_v": ("alpha_v", _GREY)},
    THINDIELECTRIC: {"specular_reflectance": ("specular_reflectance", _RGB),
                     "specular_transmittance": ("specular_transmittance", _RGB)},
    PLASTIC: {"diffuse_reflectance": ("reflectance", _RGB), "specular_reflectance": ("specular_reflectance", _RGB)},
    ROUGHPLASTIC: {"diffuse_reflectance": ("reflectance", _RGB),
                   "specular_reflectance": ("specular_reflectance", _RGB)},
    PRINCIPLED: {"base_color": ("reflectance", _RGB), "roughness": ("alpha_u", _GREY), "metallic": ("metallic", _GREY),
                 **{name: (name, _GREY) for name in ("anisotropic", "spec_tint", "sheen", "sheen_tint", "flatness",
                                                      "clearcoat", "clearcoat_gloss")}},
    BLEND: {"weight": ("weight", _GREY)},
}


def _textured_values(bsdf, params, prefix: str, kind: int, texture) -> tuple[dict, dict]:
    """({Mitsuba name: the texture's mean}, {slot: texture index}) of the parameters of one BSDF
    that are textures, through texture(bsdf, params, prefix, name, grey) -> (index, mean);
    ValueError for a texture where TEXTURABLE allows none (or texture is None)."""
    means, slots = {}, {}
    allowed = TEXTURABLE.get(kind, {})
    for name in sorted({k[len(prefix):].split(".", 1)[0] for k in params.keys() if k.startswith(prefix)}):
        if not _is_texture(params, prefix + name) or name.startswith(("brdf_", "bsdf_", "nested")):
            continue
        if name not in allowed or texture is None:
            raise ValueError(f"{KIND_NAMES[kind]}: parameter '{name}' is a non-constant texture, which this BSDF "
                             "table cannot represent (textures are supported on: "
                             f"{', '.join(sorted(allowed)) or 'none of its parameters'})")
        slot, grey = allowed[name]
        k, mean = texture(bsdf, params, prefix, name, grey)
        means[name] = mean
        for sl in (slot if isinstance(slot, tuple) else (slot,)):
            slots[sl] = int(k)
    return means, slots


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


def params_from_mitsuba(mi, bsdf, prefix: str = "", cls: str | None = None, texture=None) -> dict:
    """One material's parameters from a loaded Mitsuba BSDF object (scalar_rgb variant).
    A `twosided` wrapper's inner BSDF: prefix "brdf_0." (its mi.traverse keys) and cls its
    class name (the plugin's description then holds the inner one's settings). texture: where
    given, parameters that are textures (TEXTURABLE) are converted by
    texture(bsdf, params, prefix, name, grey) -> (texture index, mean): the dict's `textures`
    names their slots and its constants hold the means; without, a texture is refused."""
    cls = cls or bsdf.class_name()
    if cls not in MITSUBA_CLASSES:
        raise ValueError(f"{cls}: no Warp counterpart for this Mitsuba BSDF plugin")
    kind = MITSUBA_CLASSES[cls]
    plugin = KIND_NAMES[kind]
    params = mi.traverse(bsdf)
    means, slots = _textured_values(bsdf, params, prefix, kind, texture)
    if kind == BLEND:
        return _blend_from_mitsuba(mi, params, prefix, means, slots, texture)
    if kind == PRINCIPLED:
        return _principled_from_mitsuba(params, prefix, means, slots)
    text = str(bsdf)
    tex = {n: means[n] if n in means else _texture(params, prefix + n, plugin)
           for n in ("reflectance", "diffuse_reflectance", "specular_reflectance", "specular_transmittance", "eta", "k",
                     "alpha", "alpha_u", "alpha_v")}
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
    return make_params(kind, textures=slots, **v)


def _blend_from_mitsuba(mi, params, prefix: str, means: dict, slots: dict, texture) -> dict:
    """blendbsdf: its weight, and its two nested BSDFs read from their own plugin objects (the
    BSDF nodes one level below the blend in mi.traverse's hierarchy, in bsdf_0, bsdf_1 order)."""
    w = means["weight"] if "weight" in means else _scalar(_texture(params, prefix + "weight", "blendbsdf"),
                                                          "blendbsdf", "weight")
    depth = prefix.count(".") + 1   # its nested BSDFs: one level below the blend (at its prefix's depth)
    nodes = [n for n, (_, d) in params.hierarchy.items() if d == depth and isinstance(n, mi.BSDF)]
    if len(nodes) == 1:             # the same BSDF (a reference) in both places
        nodes = nodes * 2
    if len(nodes) != 2:
        raise ValueError(f"blendbsdf: expected two nested BSDFs, found {len(nodes)}")
    kids = []
    for i, n in enumerate(nodes):
        cls = n.class_name()
        if cls == "BlendBSDF":
            raise ValueError(f"blendbsdf: nested BSDF 'bsdf_{i}' is itself a blendbsdf; only one level of "
                             "blending is supported")
        if cls not in MITSUBA_CLASSES:
            raise ValueError(f"blendbsdf: nested BSDF 'bsdf_{i}' ({cls}) has no Warp counterpart (supported "
                             f"inside a blend: {', '.join(KIND_NAMES[k] for k in sorted(KIND_NAMES) if k != BLEND)})")
        try:
            kids.append(params_from_mitsuba(mi, n, texture=texture))
        except ValueError as e:
            raise ValueError(f"blendbsdf: nested BSDF 'bsdf_{i}': {e}") from None
    return make_params(BLEND, weight=w, children=kids, textures=slots)


def _principled_from_mitsuba(params, prefix: str, means: dict, slots: dict) -> dict:
    plugin = "principled"

    def value(name):
        return means[name] if name in means else _texture(params, prefix + name, plugin)
    v = {"base_color": value("base_color")}
    for name in pr.FIELDS[1:]:
        if name != "eta":
            v[name] = _scalar(value(name), plugin, name)
    # only one of eta / specular is exposed: the one the plugin was given (already adjusted
    # for a transmission lobe by Mitsuba)
    v["eta"] = _scalar(_texture(params, prefix + "eta", plugin), plugin, "eta")
    v["specular"] = _scalar(_texture(params, prefix + "specular", plugin), plugin, "specular")
    return make_params(PRINCIPLED, textures=slots, **v)


# where a textured slot goes back, per kind: {slot: (Mitsuba name, grey)} (TEXTURABLE inverted)
_SLOT_PARAMS = {kind: {slot: (name, grey) for name, (slot, grey) in names.items() if isinstance(slot, str)}
                for kind, names in TEXTURABLE.items()}


def mitsuba_dict(p: dict, texture=None) -> dict:
    """One material's parameters back as a Mitsuba BSDF dict (the inverse of params_from_mitsuba,
    for references rendered from the converted scene). texture(index, grey) -> a Mitsuba texture
    dict: how a textured parameter (the dict's `textures`) is written; without, its mean is."""
    d = _mitsuba_dict(p, texture)
    if texture is not None:
        for slot, k in (p.get("textures") or {}).items():
            name, grey = _SLOT_PARAMS[p["kind"]][slot]
            d[name] = texture(int(k), grey)
    return d


def _mitsuba_dict(p: dict, texture) -> dict:
    def rgb(v):
        return {"type": "rgb", "value": [float(x) for x in v]}
    kind = p["kind"]
    d = {"type": KIND_NAMES[kind]}
    if kind == BLEND:
        a, b = p["children"]
        d.update(weight=float(p["weight"]), bsdf_0=mitsuba_dict(a, texture), bsdf_1=mitsuba_dict(b, texture))
        return d
    if kind == PRINCIPLED:   # eta as the engine has it (equivalent to the specular it may come from)
        d["base_color"] = rgb(p["base_color"])
        d.update({k: float(p[k]) for k in pr.FIELDS[1:]})
        return d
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
