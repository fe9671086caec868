"""Scenes as people write them for Mitsuba, read by Mitsuba's own parser (`mi.parser`) with three
changes before anything is built:

- Scene parameters: a `$name` in the XML takes its value from `--define NAME=VALUE` (Mitsuba's
  `-D`), else from the file's `<default name=... value=.../>`. A sensor's sample count or film
  size written as `$name` with neither gets a harmless value (photonbench takes its samples
  and resolution from its own options); any other parameter without a value is an error that
  names it and `--define`.
- The integrator: photonbench never renders with the scene's, so it is dropped unbuilt (a
  `direct_projective` or `stokes` integrator cannot be built in scalar_rgb). Its max_depth is
  kept as the scene's, and a reference render puts its own integrator in its place.
- Instances: each `instance` of a `shapegroup` becomes copies of the group's shapes under the
  instance's transform (named instance/shape), so the converter sees plain shapes; references
  keep Mitsuba's own instancing (reference/mitsuba.py loads with flatten=False).
"""
from __future__ import annotations

import logging
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SceneError

log = logging.getLogger("photonbench")

# Mitsuba's integrators written in Python register for the AD variants only: in scalar_rgb a
# dict entry of one of these types has no known plugin type, so it is recognised by name.
PY_INTEGRATORS = frozenset({"prb", "prb_basic", "prb_projective", "prbvolpath", "direct_projective",
                            "volprim_rf_basic"})

# hdrfilm's own size where the XML leaves it unset: the value of a film `$width` left open.
FILM_DEFAULT = {"width": 768, "height": 576}

# Mitsuba substitutes `$name` in attribute values; `${name}` is not its syntax.
_PARAM = re.compile(r"\$([A-Za-z_]\w*)")
_NAME = re.compile(r"[A-Za-z_]\w*\Z")


def parse_defines(items) -> dict[str, str]:
    """`NAME=VALUE` strings (repeatable --define) -> {NAME: VALUE}; a malformed one is a one-line
    error. A later definition of the same name wins, as for Mitsuba's -D."""
    out = {}
    for kv in items or ():
        name, eq, value = str(kv).partition("=")
        name = name.strip().lstrip("$")
        if not eq or not _NAME.match(name):
            raise SceneError(f"--define {kv}: expected NAME=VALUE, NAME a scene parameter as in $NAME")
        out[name] = value
    return out


def _role(el: ET.Element, attr: str, above: tuple[str, ...]) -> str:
    """What a `$name` in attribute `attr` of `el` sets: a sensor's sample count or film width or
    height (which photonbench does not take from the scene), or something else."""
    prop = el.get("name")
    if el.tag == "integer" and attr == "value" and "sensor" in above:
        if above[-1] == "sampler" and prop in ("sample_count", "sampleCount"):  # 0.6 scenes: camelCase
            return "sample_count"
        if above[-1] == "film" and prop in ("width", "height"):
            return prop
    return "other"


def scan_parameters(path: Path) -> tuple[dict[str, str], dict[str, set[str]]] | None:
    """The XML's `<default>` values and, for every `$name` in it, what it sets (_role: a set of
    "sample_count", "width", "height", "other"); None where the file does not parse."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError):
        return None
    declared = {el.get("name"): el.get("value") for el in root.iter("default")}
    roles: dict[str, set[str]] = {}
    stack = [(root, ())]
    while stack:
        el, above = stack.pop()
        if el.tag != "default":
            for attr, v in el.attrib.items():
                for name in _PARAM.findall(v):
                    roles.setdefault(name, set()).add(_role(el, attr, above))
        stack.extend((c, above + (el.tag,)) for c in reversed(el))
    return declared, roles


def xml_parameters(path: Path, defines: dict | None = None, width: int | None = None,
                   height: int | None = None) -> dict[str, str]:
    """The parameters handed to Mitsuba's parser for the XML at `path`: `defines`, plus a value
    for each sensor sample count (1) or film size (`width`/`height`, else hdrfilm's default)
    written as `$name` with no <default> and no define. Any other parameter left without a
    value is a SceneError naming it and --define."""
    params = {k: str(v) for k, v in (defines or {}).items()}
    scan = scan_parameters(path)
    if scan is None:
        return params  # Mitsuba's parser says what is wrong with the file
    declared, roles = scan
    missing = []
    for name, r in roles.items():
        if name in params or name in declared:
            continue
        if r == {"sample_count"}:
            params[name] = "1"
            log.info("%s: sensor sample count $%s set to 1 (photonbench takes its samples from its own "
                     "options)", path, name)
        elif r <= {"width", "height"}:
            given = width if r == {"width"} else height if r == {"height"} else (width or height)
            params[name] = str(given or FILM_DEFAULT["height" if r == {"height"} else "width"])
            log.info("%s: film %s $%s set to %s (%s)", path, " and ".join(sorted(r)), name, params[name],
                     "--width/--height" if given else "hdrfilm's default")
        else:
            missing.append(name)
    if missing:
        one = len(missing) == 1
        raise SceneError(f"{path}: the scene needs parameter{'' if one else 's'} "
                         f"{', '.join('$' + n for n in missing)} (no <default> in the file): give "
                         f"{'it' if one else 'them'} with {' '.join(f'--define {n}=VALUE' for n in missing)}")
    return params


@dataclass
class Parsed:
    """A Mitsuba scene built from a parser state, without the scene's integrator."""
    scene: object                  # mi.Scene
    # Every object built, as the parser typed it: (type, plugin name, file name or None), e.g.
    # ("BSDF", "diffuse", None), ("Texture", "bitmap", "wood.png"); for `scenes --check`.
    plugins: list[tuple[str, str, str | None]] = field(default_factory=list)
    integrators: list[str] = field(default_factory=list)  # plugin names of the integrators dropped
    max_depth: int | None = None   # the dropped integrator's max_depth, where it gives one
    instances: int = 0             # `instance` shapes flattened into their shapegroups' shapes


def _config(mi):
    cfg = mi.parser.ParserConfig(mi.variant())
    cfg.merge_equivalent = cfg.merge_meshes = False  # load_file(optimize=False): materials stay per shape
    return cfg


def _mitsuba(source: str, fn, params: dict | None = None):
    """fn() with Mitsuba's multi-line errors as one-line SceneErrors."""
    try:
        return fn()
    except SceneError:
        raise
    except Exception as e:
        msg = " ".join(str(e).split())
        unused = re.findall(r"\$(\w+)=", msg) if "unused parameters" in msg else []
        if unused:
            values = params or {}
            given = ", ".join(f"--define {n}={values.get(n, '')}" for n in unused)
            raise SceneError(f"{source}: {given}: the scene has no parameter "
                             f"{', '.join('$' + n for n in unused)}") from None
        m = re.search(r"undefined parameter: \$(\w+)", msg)
        if m:  # a parameter the text scan did not see (an <include>d file)
            raise SceneError(f"{source}: the scene needs parameter ${m[1]} (no <default> in the file): "
                             f"give it with --define {m[1]}=VALUE") from None
        raise SceneError(f"{source}: Mitsuba could not load the scene: {msg[:400]}") from None


def _ref(mi, props, key):
    return props[key].index() if props.type(key) == mi.Properties.Type.ResolvedReference else None


def children(mi, state, i, nodes=None):
    """(key, node index) of node i's child objects (nodes: a copy of state.nodes to read, where a
    caller reads many: each state.nodes is another copy)."""
    props = (state.nodes if nodes is None else nodes)[i].props
    return [(k, j) for k in props.keys() if (j := _ref(mi, props, k)) is not None]


def _add_child(mi, state, parent: int, key: str, d: dict) -> int:
    """The plugin dict `d` parsed and appended to the state as child `key` of node `parent`."""
    P = mi.parser
    cfg = _config(mi)
    sub = P.parse_dict(cfg, {"type": "scene", key: d})
    P.transform_all(cfg, sub)
    nodes = state.nodes
    base = len(nodes) - 1  # sub's node 1 becomes node len(nodes)
    for node in list(sub.nodes)[1:]:
        node = P.SceneNode(node)
        for k in node.props.keys():
            if (j := _ref(mi, node.props, k)) is not None:
                node.props[k] = mi.Properties.ResolvedReference(j + base)
        nodes.append(node)
    state.nodes = nodes
    state.nodes[parent].props[key] = mi.Properties.ResolvedReference(base + 1)
    return base + 1


def _drop_integrators(mi, state) -> tuple[list[str], int | None]:
    """Unlink the scene's integrators from its root (unlinked nodes are never built); -> their
    plugin names and the max_depth the first one gives."""
    names, depth = [], None
    root = state.nodes[0].props
    for key, j in children(mi, state, 0):
        node = state.nodes[j]
        name = node.props.plugin_name()
        if node.type == mi.ObjectType.Integrator or (node.type == mi.ObjectType.Unknown and name in PY_INTEGRATORS):
            names.append(name)
            del root[key]
            # The depth of the integrator or of one it wraps (moment, aov); parents come first.
            for n in [node] + [state.nodes[c] for _, c in children(mi, state, j)]:
                if depth is None and "max_depth" in n.props:
                    depth = int(n.props["max_depth"])
    return names, depth


def _set_film(mi, state, width: int | None, height: int | None):
    """The first sensor's film at width x height (where given) with a box pixel filter, as the
    references of dict scenes are rendered (reference/mitsuba.py)."""
    T = mi.ObjectType
    sensor = next((j for _, j in children(mi, state, 0) if state.nodes[j].type == T.Sensor), None)
    if sensor is None:
        return
    film = next((j for _, j in children(mi, state, sensor) if state.nodes[j].type == T.Film), None)
    if film is None:
        film = _add_child(mi, state, sensor, "film", {"type": "hdrfilm"})
    props = state.nodes[film].props
    for key, value in (("width", width), ("height", height)):
        if value:
            props[key] = int(value)
    for key, j in children(mi, state, film):
        if state.nodes[j].type == T.ReconstructionFilter:
            del props[key]
    _add_child(mi, state, film, "rfilter", {"type": "box"})


# analytic shapes, which Mitsuba builds from their own transform's rotation, uniform scale and offset
_ANALYTIC = frozenset({"sphere", "disk", "cylinder"})


def _flatten_instances(mi, state) -> int:
    """Each `instance` among the root's shapes replaced by copies of its shapegroup's shapes, each
    with the instance's to_world before its own (what Mitsuba renders: the group's shapes so
    moved; their BSDFs shared), and the shapegroups unlinked; -> the instances flattened.
    SceneError for an instance inside a shapegroup, and for an analytic shape under an instance
    transform that is not a rotation, uniform scale and translation (Mitsuba's sphere, disk and
    cylinder cannot take one as their own to_world)."""
    import numpy as np
    P = mi.parser
    nodes = state.nodes  # one copy of the node list (each state.nodes is another), read by index

    def kids(i):
        return children(mi, state, i, nodes)
    added, unlink, count = [], [], 0  # (root key, node) to append; root keys to remove; instances
    for key, j in kids(0):
        props = nodes[j].props
        name, inst_id = props.plugin_name(), props.id()
        if name == "shapegroup":
            unlink.append(key)
        if name != "instance":
            continue
        # (the reference's key: "shapegroup" in a dict, a generated one for an XML <ref>)
        g = next((c for _, c in kids(j) if nodes[c].props.plugin_name() == "shapegroup"), None)
        if g is None:
            raise SceneError(f"instance '{inst_id}': its shapegroup could not be resolved")
        inst = props["to_world"] if "to_world" in props else mi.ScalarTransform4d()
        m = np.array(inst.matrix, np.float64)[:3, :3]
        s2 = abs(np.linalg.det(m)) ** (2 / 3)  # a rotation times a uniform scale s: m m^T = s^2 I
        rigid = s2 > 0 and np.allclose(m @ m.T, s2 * np.eye(3), rtol=0, atol=1e-6 * s2)
        for ckey, c in kids(g):
            node = P.SceneNode(nodes[c])
            cname, cid = node.props.plugin_name(), node.props.id()
            if cname in ("instance", "shapegroup"):
                raise SceneError(f"instance '{inst_id}': its shapegroup holds a shape of type {cname} ('{cid}'); nested "
                                 f"instancing is not supported")
            if cname in _ANALYTIC and not rigid:
                raise SceneError(f"instance '{inst_id}': a {cname} ('{cid}') under a transform that shears or scales "
                                 f"unevenly is not supported (flattened, it would be another shape)")
            own = node.props["to_world"] if "to_world" in node.props else mi.ScalarTransform4d()
            node.props["to_world"] = inst @ own
            node.props.set_id(f"{inst_id}/{cid}")  # one shape per copy: named by both
            added.append((f"{key}/{ckey}", node))
        unlink.append(key)
        count += 1
    if not unlink:
        return 0
    first = len(nodes)  # (the copy, assigned back once: the state's node list is replaced)
    nodes.extend(node for _, node in added)
    state.nodes = nodes
    root = state.nodes[0].props
    for k, (key, _) in enumerate(added):
        root[key] = mi.Properties.ResolvedReference(first + k)
    for key in unlink:
        del root[key]
    return count


def _plugins(mi, state) -> list[tuple[str, str, str | None]]:
    """(type, plugin name, file name) of the nodes reachable from the root, depth first (building
    the scene replaces the references with the objects, so this is read before)."""
    out, seen, stack = [], set(), [0]
    while stack:
        i = stack.pop()
        if i in seen:
            continue
        seen.add(i)
        node = state.nodes[i]
        if i:
            props = node.props
            out.append((node.type.name, props.plugin_name(),
                        str(props["filename"]) if "filename" in props else None))
        stack.extend(j for _, j in reversed(children(mi, state, i)))
    return out


def _build(mi, state, integrator, film, flatten: bool = True) -> Parsed:
    P = mi.parser
    cfg = _config(mi)
    P.transform_all(cfg, state)
    names, depth = _drop_integrators(mi, state)
    if callable(integrator):
        integrator = integrator(depth)
    if integrator is not None:
        _add_child(mi, state, 0, "integrator", integrator)
    if film is not None:
        _set_film(mi, state, *film)
    plugins = _plugins(mi, state)  # (as written: instances and shapegroups listed)
    instances = _flatten_instances(mi, state) if flatten else 0
    return Parsed(P.instantiate(cfg, state), plugins, names, depth, instances)


def load_xml(mi, path: Path, params: dict | None = None, integrator: dict | None = None,
             film: tuple | None = None, flatten: bool = True) -> Parsed:
    """The Mitsuba XML at `path` with `params` for its `$name`s (xml_parameters), built in the
    current variant without its integrator. `integrator`: a plugin dict put in its place, or a
    function of the dropped one's max_depth (None where it gives none) returning one; `film`:
    (width, height) to set (None: the file's), with a box filter. Relative file names resolve
    against the file's folder, as in mi.load_file. flatten: instances made their groups' shapes
    (_flatten_instances; False: Mitsuba's own instancing, for references)."""
    params = dict(params or {})

    def build():
        # mi.load_file puts the file's folder first on the resolver for what the file names;
        # mi.parser.parse_file does not, and the files are read when the scene is built.
        fr = mi.file_resolver()
        saved = [str(fr[i]) for i in range(len(fr))]
        fr.prepend(str(Path(path).resolve().parent))
        try:
            return _build(mi, mi.parser.parse_file(_config(mi), str(path), **params), integrator, film, flatten)
        finally:
            fr.clear()
            for folder in saved:
                fr.append(folder)

    return _mitsuba(str(path), build, params)


def load_dict(mi, d: dict, source: str, integrator: dict | None = None, flatten: bool = True) -> Parsed:
    """A Mitsuba scene dict built in the current variant without its integrator (entries whose
    type is an integrator plugin); `integrator` as for load_xml."""
    return _mitsuba(source, lambda: _build(mi, mi.parser.parse_dict(_config(mi), d), integrator, None, flatten))
