"""Arguments shared by several verbs: the scene, the traversal strategy, the kd-tree builder and
--out, with the helpers that turn them into what the engine takes, and the stage-time lines."""
from __future__ import annotations

from pathlib import Path


def add_scene_args(p, resolution=True):
    p.add_argument("scene", help="built-in scene name (see `scenes`), a Mitsuba .xml file, or a .py file exposing `scene` (a dict)")
    if resolution:
        p.add_argument("--width", type=int, default=None, help="film width (default: the scene's)")
        p.add_argument("--height", type=int, default=None, help="film height (default: the scene's)")
    add_tessellation_arg(p)
    add_define_arg(p)


def add_define_arg(p):
    p.add_argument("-D", "--define", action="append", default=[], metavar="NAME=VALUE",
                   help="value of the XML scene's parameter $NAME, as Mitsuba's -D (repeatable); a sensor's "
                        "sample count or film size written as $NAME needs none")


def defines(args) -> dict[str, str]:
    """--define NAME=VALUE options as a dict (a malformed one: one line)."""
    from engine.scene.parse import parse_defines
    return parse_defines(getattr(args, "define", None))


def add_tessellation_arg(p):
    p.add_argument("--tessellation", type=float, default=None, metavar="REL",
                   help="analytic shapes (sphere, disk, cylinder) become triangles at most REL times "
                        "the scene's bounding-box diagonal from the true surface (default: "
                        "$PHOTONBENCH_TESSELLATION, else 1e-3)")


def add_strategy_args(p):
    p.add_argument("--strategy", default="local-stack",
                   help="traversal algorithm, or ALGO/LAYOUT (see `strategies`), e.g. short-stack/split")
    p.add_argument("--layout", default=None, help="kernel layout: uber (default), split, multipass")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                   help="strategy parameter, e.g. depth=4 for short-stack, builder=lbvh for warp-bvh (repeatable)")
    p.add_argument("--device", default="best", help="cpu, cuda:0, ... or best (GPU if Warp sees one, else CPU)")
    add_kd_builder_arg(p)


def add_kd_builder_arg(p, what: str = "the kd-tree"):
    p.add_argument("--kd-builder", default=None, metavar="cpu|gpu",
                   help=f"who builds {what}: cpu (numpy), gpu (Warp kernels on the tracer's device, also on "
                        "Warp's CPU device) or auto (the default: gpu on a CUDA device, else cpu)")


def kd_params(args):
    """KdParams with --kd-builder (an unknown name: one line listing the known ones)."""
    from engine.accel import KdParams
    b = getattr(args, "kd_builder", None)
    return KdParams() if b is None else KdParams(builder=b)


def parse_strategy(args):
    """-> (algorithm, layout, params) from --strategy/--layout/--param, checked."""
    from engine.errors import PhotonbenchError
    from engine.layouts import get_layout, parse_pair
    from engine.traversal import get_strategy
    algo, layout = parse_pair(args.strategy, args.layout)
    params = {}
    for kv in args.param:
        if "=" not in kv:
            raise PhotonbenchError(f"--param {kv}: expected KEY=VALUE")
        k, v = kv.split("=", 1)
        params[k] = v
    strat = get_strategy(algo, params)
    get_layout(layout)
    if layout not in strat.layouts:
        raise PhotonbenchError(f"{algo} does not run in the {layout} layout (it runs in: {', '.join(strat.layouts)})")
    return algo, layout, params


def check_out(path: str, suffixes: tuple[str, ...]) -> Path:
    """--out as a Path, refused (one line) unless it ends in one of `suffixes`."""
    from engine.errors import PhotonbenchError
    p = Path(path)
    if p.suffix.lower() not in suffixes:
        raise PhotonbenchError(f"--out {path}: expected a {' or '.join(suffixes)} file")
    return p


def load_scene_arg(args):
    """The scene of add_scene_args (at --width/--height, --tessellation, --define), its resolution
    checked."""
    from engine.scene import load_scene
    from engine.tracer import check_resolution
    s = load_scene(args.scene, getattr(args, "width", None), getattr(args, "height", None),
                   tessellation=getattr(args, "tessellation", None), defines=defines(args))
    check_resolution(s.camera.width, s.camera.height)
    return s


def print_stages(stages: dict, rays: int | None = None, seconds: float | None = None):
    for k, v in stages.items():
        print(f"  {k:<14s} {v * 1e3:10.2f} ms")
    if rays is not None and seconds:
        print(f"  {'Mrays/s':<14s} {rays / seconds / 1e6:10.2f}   ({rays} rays in {seconds * 1e3:.2f} ms)")
