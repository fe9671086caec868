"""`photonbench scenes`: the built-in scenes and the external ones found; `scenes --check FILE`:
what a scene holds and whether photonbench loads it."""
from __future__ import annotations

from harness.cli.args import add_define_arg, add_tessellation_arg, defines


def add_parser(sub):
    p = sub.add_parser("scenes", help="list built-in scenes and the external ones found; --check FILE: what a "
                                      "scene holds and whether it loads")
    p.add_argument("--check", metavar="FILE", default=None,
                   help="load FILE (.xml, .py or a built-in name) and print its shapes, triangles, materials, "
                        "emitters, textures and sensor, then 'loads: yes', or 'loads: no' and the reason (exit 2)")
    p.add_argument("--width", type=int, default=None, help="--check: film width (default: the scene's)")
    p.add_argument("--height", type=int, default=None, help="--check: film height (default: the scene's)")
    add_tessellation_arg(p)
    add_define_arg(p)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if args.check is None:
        if args.define or args.width or args.height or args.tessellation is not None:
            from engine.errors import PhotonbenchError
            raise PhotonbenchError("--define, --width, --height and --tessellation go with --check FILE")
        from engine.scene import builtin as scenes
        for name, status in scenes.available():
            print(f"{name:<20s} {status}")
        return 0
    return check(args)


def _counts(c) -> str:
    return ", ".join(f"{name} {n}" for name, n in sorted(c.items(), key=lambda kv: (-kv[1], kv[0]))) if c else "none"


def _textured_parameters(s) -> list[str]:
    """Per material with textured BSDF parameters (engine/materials/params.py): 'name (kind):
    slot (texture), ...', a blend's nested BSDFs as name/bsdf_0, name/bsdf_1."""
    from engine.materials import KIND_NAMES

    def texture(k: int) -> str:
        off, w, h, wrap, filt = (int(x) for x in s.tex_info[k])
        return "checkerboard" if filt == 2 else f"bitmap {w}x{h}"

    def walk(p: dict, name: str):
        if p.get("textures"):
            slots = ", ".join(f"{slot} ({texture(k)})" for slot, k in sorted(p["textures"].items()))
            yield f"{name} ({KIND_NAMES[p['kind']]}): {slots}"
        for i, child in enumerate(p.get("children") or []):
            yield from walk(child, f"{name}/bsdf_{i}")
    return [x for i, p in enumerate(s.materials.params) for x in walk(p, s.materials.names[i])]


def check(args) -> int:
    from engine.errors import SceneError
    from engine.materials import is_anisotropic
    from engine.scene.check import check_scene
    c = check_scene(args.check, args.width, args.height, args.tessellation, defines(args))
    rows = []
    if c.params:
        rows.append(("parameters", ", ".join(f"{n}={v} ({src})" for n, v, src in c.params)))
    if c.integrators:
        rows.append(("integrator", f"{', '.join(c.integrators)} (ignored: photonbench never renders with it)"))
    if c.plugins or c.film:
        rows.append(("shapes", _counts(c.plugins.get("shapes"))
                     + (f" ({c.instances} instance(s) flattened into their shapegroups' shapes)" if c.instances
                        else "")))
        s = c.scene
        if s is not None:
            tess = s.tessellation
            extra = [f"{sum(x['triangles'] for x in tess['shapes']):,} from {len(tess['shapes'])} tessellated "
                     f"analytic shape(s), within {tess['tolerance']:.3g} of the surface"] if tess else []
            if s.dropped_degenerate:
                extra.append(f"{s.dropped_degenerate:,} zero-area dropped")
            rows.append(("triangles", f"{s.num_triangles:,}" + (f" ({'; '.join(extra)})" if extra else "")))
        else:
            rows.append(("triangles", f"{c.mesh_triangles:,} in meshes"
                         + (f", {c.analytic_shapes} analytic shape(s) not tessellated" if c.analytic_shapes else "")))
        rows.append(("materials", _counts(c.plugins.get("materials"))))
        if s is not None and getattr(s, "tri_mask", None) is not None:
            def opacity(k):
                off, w, h, wrap, filt = (int(x) for x in s.mask_info[k])
                if w == 0:
                    return "constant opacity %.3g" % s.mask_opacity[k]
                what = "checkerboard opacity" if filt == 2 else f"bitmap opacity {w}x{h}"
                return f"{what}, mean {s.mask_opacity[k]:.3g}"
            kinds = [opacity(k) for k in range(len(s.mask_opacity))]
            rows.append(("cut-outs", f"{len(kinds)} mask(s) on {int((s.tri_mask >= 0).sum()):,} triangles "
                                     f"({'; '.join(kinds)}): alpha-tested in traversal"))
        if s is not None and s.materials.params is not None:
            textured = _textured_parameters(s)
            if textured:
                rows.append(("textured", "; ".join(textured) + ": looked up at each hit's uv"))
            aniso = [s.materials.names[i] for i, p in enumerate(s.materials.params) if is_anisotropic([p])]
            if aniso:
                rows.append(("anisotropic", ", ".join(aniso) + ": shaded in Mitsuba's tangent frame (the shapes' "
                                                              "dp/du)"))
        em = _counts(c.plugins.get("emitters"))
        if s is not None and s.tri_emission.any():
            em += f" ({int((s.tri_emission.max(1) > 0).sum()):,} emitting triangles)"
        rows.append(("emitters", em))
        tex = _counts(c.plugins.get("textures"))
        if c.bitmaps:
            tex += f" ({', '.join(c.bitmaps)})"
        rows.append(("textures", tex))
        sensor = ", ".join(c.plugins.get("sensors", {})) or "none"
        if c.x_fov is not None:
            sensor += f", x fov {c.x_fov:.4g} deg"
        if c.film:
            sensor += f", film {c.film[0]}x{c.film[1]}"
        if s is not None and (s.camera.width, s.camera.height) != c.film:
            sensor += f" (rendered at {s.camera.width}x{s.camera.height}: --width/--height)"
        rows.append(("sensor", sensor))
    print(c.source)
    for k, v in rows:
        print(f"  {k:<11s} {v}")
    print(f"loads: {'yes' if c.loads else 'no'}")
    if not c.loads:
        raise SceneError(c.error)  # one `error:` line on stderr, exit 2
    return 0
