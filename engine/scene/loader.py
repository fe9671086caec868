"""Loading a scene from a spec (a built-in name, a Mitsuba XML file, a Python file exposing a
dict), through the on-disk cache of converted scenes."""
from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

from ..errors import SceneError
from . import builtin
from .convert import CONVERTER_VERSION, dict_from_python, scene_from_dict, scene_from_xml
from .parse import xml_parameters
from .paths import cache_dir
from .record import Scene
from .tessellate import check_rel, default_rel

log = logging.getLogger("photonbench")


def load_scene(spec: str, width: int | None = None, height: int | None = None,
               use_cache: bool = True, tessellation: float | None = None,
               defines: dict[str, str] | None = None) -> Scene:
    """Load a built-in scene name, a Mitsuba XML file or a Python file exposing a dict.

    The converted scene is cached on disk, keyed by a hash of the spec, the files it reads,
    the tessellation accuracy and the XML's parameters; width/height override the film size.
    `tessellation`: the largest distance of a triangle from an analytic shape's surface,
    relative to the scene's bounding-box diagonal (default: $PHOTONBENCH_TESSELLATION, else
    1e-3). `defines`: values of the XML's `$name` parameters, as Mitsuba's -D (engine/scene/
    parse.py; a sensor's sample count or film size left open needs none).
    """
    rel = default_rel() if tessellation is None else check_rel(tessellation)
    p = Path(spec)
    if defines and p.suffix.lower() != ".xml":
        raise SceneError(f"--define {next(iter(defines))}=...: only Mitsuba XML scenes have $name parameters "
                         f"(\"{spec}\" is not an .xml file)")
    if spec in builtin.names() or builtin.parametric(spec):
        key_src, maker = builtin.cache_key(spec), (lambda: builtin.make(spec, rel))
    elif p.suffix.lower() == ".xml":
        params = xml_parameters(p, defines, width, height)
        key_src = f"{_file_key(p)}|{json.dumps(params, sort_keys=True)}"
        maker = lambda: scene_from_xml(p, rel, params)  # noqa: E731
    elif p.suffix.lower() == ".py":
        key_src, maker = _file_key(p), (lambda: scene_from_dict(dict_from_python(p), p.stem, str(p), rel))
    else:
        raise SceneError(f'"{spec}": not a built-in scene, .xml or .py file '
                         f'(built-in: {", ".join(builtin.names())}, chairs-N)')
    if use_cache:
        key = hashlib.sha256(f"{CONVERTER_VERSION}|{rel!r}|{key_src}".encode()).hexdigest()[:20]
        path = cache_dir() / f"scene-{key}.npz"
        s = None
        if path.exists():
            try:
                s = Scene.load(path)
            except Exception:
                path.unlink(missing_ok=True)
        if s is None:
            s = maker()
            s.save(path)
    else:
        s = maker()
    _log_tessellation(s)
    for name in s.ignored_integrators:  # on every load, like the tessellation, cached or not
        log.info("%s: the scene's integrator '%s' is ignored (photonbench never renders with it)", s.source, name)
    return s.with_resolution(width, height)


def _log_tessellation(s: Scene):
    t = s.tessellation
    if t:
        log.info("%s: %d analytic shapes as %d triangles, max distance from the true surface %.3g "
                 "<= %.3g (%.3g of the bounding-box diagonal)", s.name, len(t["shapes"]),
                 sum(x["triangles"] for x in t["shapes"]), max(x["max_error"] for x in t["shapes"]),
                 t["tolerance"], t["rel"])


def _file_key(p: Path) -> str:
    if not p.is_file():
        raise SceneError(f"scene file not found: {p}")
    h = hashlib.sha256(p.read_bytes())
    # Files it references (meshes next to the XML) enter through their size and mtime.
    for q in sorted(p.parent.glob("*")):
        if q.is_file() and q != p:
            st = q.stat()
            h.update(f"{q.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    return f"{p.resolve()}|{h.hexdigest()}"
