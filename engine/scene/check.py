"""What a scene holds and whether photonbench loads it (`photonbench scenes --check FILE`).

Mitsuba's parser state names every plugin the scene uses, so the contents can be listed even
for a scene the converter then refuses; the converted Scene adds what the engine makes of it
(triangles after tessellation, area-light triangles, texture sizes).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SceneError
from ..mitsuba_util import set_variant
from . import builtin, parse
from .convert import convert_mitsuba_scene, dict_from_python
from .record import Scene
from .tessellate import check_rel, default_rel

# Plugin categories listed by `scenes --check`, as Mitsuba's parser types its nodes.
CATEGORIES = {"Shape": "shapes", "BSDF": "materials", "Emitter": "emitters", "Texture": "textures",
              "Sensor": "sensors"}


@dataclass
class SceneCheck:
    source: str
    params: list[tuple[str, str, str]] = field(default_factory=list)  # (name, value, where it comes from)
    integrators: list[str] = field(default_factory=list)  # the scene's, dropped unbuilt
    plugins: dict[str, Counter] = field(default_factory=dict)  # category -> plugin name -> count
    bitmaps: list[str] = field(default_factory=list)     # file names of bitmap textures
    instances: int = 0                                    # instances flattened (engine/scene/parse.py)
    mesh_triangles: int = 0                               # faces of Mitsuba's meshes
    analytic_shapes: int = 0                              # sphere, disk, cylinder, ...
    film: tuple[int, int] | None = None                   # the first sensor's film size, as written
    x_fov: float | None = None
    scene: Scene | None = None                            # converted; None where refused
    error: str | None = None                              # why it does not load: one line

    @property
    def loads(self) -> bool:
        return self.error is None


def _params(path: Path, defines: dict, params: dict) -> list[tuple[str, str, str]]:
    """(name, value, where from) of every parameter of the XML, in the file's order."""
    declared, roles = parse.scan_parameters(path) or ({}, {})
    out = []
    for name in dict.fromkeys([*declared, *roles, *params]):
        if name in defines:
            out.append((name, params[name], "--define"))
        elif name in params:
            what = "sensor sample count" if roles.get(name) == {"sample_count"} else "film size"
            out.append((name, params[name], f"{what}, set by photonbench"))
        elif name in declared:
            out.append((name, declared[name], "<default>"))
    return out


def check_scene(spec: str, width: int | None = None, height: int | None = None,
                tessellation: float | None = None, defines: dict | None = None) -> SceneCheck:
    """Load `spec` (an XML or Python scene file, or a built-in name) as load_scene does, without
    the cache, and list its contents; a refusal is recorded in `.error`, never raised."""
    rel = default_rel() if tessellation is None else check_rel(tessellation)
    defines = dict(defines or {})
    p = Path(spec)
    c = SceneCheck(str(p) if p.suffix.lower() in (".xml", ".py") else f"built-in scene '{spec}'")
    mi = set_variant("scalar_rgb")
    try:
        if p.suffix.lower() == ".xml":
            if not p.is_file():
                raise SceneError(f"scene file not found: {p}")
            params = parse.xml_parameters(p, defines, width, height)
            c.params = _params(p, defines, params)
            parsed = parse.load_xml(mi, p, params)
        else:
            if defines:
                raise SceneError(f"--define: only Mitsuba XML scenes have $name parameters ({spec} is not an .xml file)")
            if p.suffix.lower() == ".py":
                d = dict_from_python(p)
            elif spec in builtin.names() or builtin.parametric(spec):
                d = builtin.scene_dict(spec)
            else:
                raise SceneError(f'"{spec}": not a built-in scene, .xml or .py file')
            parsed = parse.load_dict(mi, d, c.source)
    except SceneError as e:
        c.error = str(e)
        return c
    c.integrators = parsed.integrators
    c.instances = parsed.instances
    for kind, plugin, filename in parsed.plugins:
        cat = CATEGORIES.get(kind)
        if cat:
            c.plugins.setdefault(cat, Counter())[plugin] += 1
        if cat == "textures" and filename:
            c.bitmaps.append(Path(filename).name)
    for shape in parsed.scene.shapes():
        if shape.is_mesh():
            c.mesh_triangles += int(shape.face_count())
        else:
            c.analytic_shapes += 1
    sensors = parsed.scene.sensors()
    if sensors:
        c.film = tuple(int(x) for x in sensors[0].film().size())
        sp = mi.traverse(sensors[0])
        c.x_fov = float(sp["x_fov"]) if "x_fov" in sp else None
    try:
        from ..device import check_resolution
        name = p.stem if p.suffix else spec
        s = convert_mitsuba_scene(mi, parsed.scene, name, c.source,
                                  8 if parsed.max_depth is None else parsed.max_depth, rel)
        s = s.with_resolution(width, height)
        check_resolution(s.camera.width, s.camera.height)
        c.scene = s
    except ValueError as e:  # SceneError, or check_resolution's PhotonbenchError
        c.error = " ".join(str(e).split())
    return c
