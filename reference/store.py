"""Where Mitsuba ground-truth references live and how they are read back.

A reference is four files in ``<root>/<scene>/`` (``root`` defaults to this ``reference/``
folder), all named by the *settings string* of the render, e.g.
``path_d8_64x64_spp1024_s0``:

* ``<settings>.exr``      the reference image: linear RGB, float32, the mean of all ``spp``
                          samples per pixel;
* ``<settings>_var.exr``  the per-pixel, per-channel variance *of that mean* (the squared
                          standard error), estimated from independent chunks, see below;
* ``<settings>.png``      an sRGB preview of the image (for people, never read back);
* ``<settings>.json``     the sidecar: Mitsuba/Dr.Jit/photonbench versions, variant, every
                          render setting, render time, the scene's content hash, the SHA-256
                          of both EXRs and the exact command that regenerates the files.

Settings string: ``{integrator}[_d{max_depth}]_{W}x{H}_spp{spp}_s{seed}``; the depth part is
only there for ``path`` (``dinf`` for ``max_depth = -1``); ``direct`` has no depth.

How the image and its variance are made (``python -m harness reference``): the ``spp`` samples
are rendered as ``K = spp / chunk_spp >= 2`` independent Mitsuba renders of ``chunk_spp``
samples, chunk ``k`` with seed ``seed * 1000003 + k``. The stored image is the mean ``m`` of
the chunk images ``c_k`` (that is, all ``spp`` samples, not half of them) and the variance map
is the unbiased between-chunk estimate of the variance of that mean,
``sum_k (c_k - m)^2 / (K (K - 1))``; for ``K = 2`` (two renders ``a``, ``b`` of equal spp and
different seeds) this is exactly ``(a - b)^2 / 4``. More chunks give a less noisy variance map
(its relative noise is about ``sqrt(2 / (K - 1))``).

:func:`load_reference` refuses a missing, stale (scene content hash or settings differ) or
inconsistent (files changed after writing) reference with a one-line
:class:`~engine.errors.PhotonbenchError` that ends with the command line that regenerates it.
"""
from __future__ import annotations

import hashlib
import json
import re
import shlex
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from engine.errors import PhotonbenchError

ROOT = Path(__file__).resolve().parent          # the default root: this reference/ folder
PROJECT = ROOT.parent
FORMAT = 1                                      # sidecar format version
INTEGRATORS = ("path", "direct")
DEFAULT_SPP = 1024                              # used in the command of a "missing" error
SEED_STRIDE = 1000003                           # chunk k of seed s renders with s*STRIDE + k

__all__ = ["Settings", "MissingReferenceError", "StaleReferenceError", "ROOT", "scene_dir_name",
           "settings_string", "parse_settings", "reference_path", "variance_path", "sidecar_path",
           "preview_path", "regenerate_command", "resolve_settings", "load_reference",
           "find_references", "file_sha256"]


class MissingReferenceError(PhotonbenchError):
    """No reference with these settings (or its files are incomplete)."""


class StaleReferenceError(PhotonbenchError):
    """A reference exists but no longer matches the scene or the requested settings."""


@dataclass(frozen=True)
class Settings:
    """Everything that names a reference. ``max_depth`` is None for ``direct``."""
    integrator: str
    max_depth: int | None
    width: int
    height: int
    spp: int
    seed: int

    def __post_init__(self):
        check_settings(self)

    def string(self) -> str:
        return settings_string(self)

    def integrator_dict(self) -> dict:
        if self.integrator == "path":
            return {"type": "path", "max_depth": int(self.max_depth)}
        return {"type": "direct"}


def check_settings(s: Settings):
    if s.integrator not in INTEGRATORS:
        raise PhotonbenchError(f'"{s.integrator}": integrator unknown (known: {", ".join(INTEGRATORS)})')
    if s.integrator == "path":
        if s.max_depth is None or not (s.max_depth >= 1 or s.max_depth == -1):
            raise PhotonbenchError(f"--max-depth must be >= 1 or -1 (unlimited), got {s.max_depth}")
    elif s.max_depth is not None:
        raise PhotonbenchError("--max-depth applies to the path integrator only (direct has none)")
    if s.width < 1 or s.height < 1:
        raise PhotonbenchError(f"resolution must be positive, got {s.width}x{s.height}")
    if s.spp < 2:
        raise PhotonbenchError(f"--spp must be >= 2 (the variance needs two independent chunks), got {s.spp}")
    if s.seed < 0 or (s.seed + 1) * SEED_STRIDE > 2 ** 32:
        raise PhotonbenchError(f"--seed must be in [0, {2 ** 32 // SEED_STRIDE - 1}], got {s.seed}")


def settings_string(s: Settings) -> str:
    depth = ""
    if s.integrator == "path":
        depth = "_dinf" if s.max_depth == -1 else f"_d{s.max_depth}"
    return f"{s.integrator}{depth}_{s.width}x{s.height}_spp{s.spp}_s{s.seed}"


_SETTINGS_RE = re.compile(r"^(path|direct)(?:_d(inf|\d+))?_(\d+)x(\d+)_spp(\d+)_s(\d+)$")


def parse_settings(text: str) -> Settings:
    m = _SETTINGS_RE.match(text)
    if not m:
        raise PhotonbenchError(f'"{text}": not a reference settings string '
                               f"(e.g. path_d8_64x64_spp1024_s0)")
    integ, d, w, h, spp, seed = m.groups()
    depth = None if d is None else (-1 if d == "inf" else int(d))
    return Settings(integ, depth, int(w), int(h), int(spp), int(seed))


def scene_dir_name(spec: str) -> str:
    """The folder of a scene's references: the built-in name, or a scene file's stem."""
    from engine.scene import builtin as scenes
    if spec in scenes.names() or scenes.parametric(spec):
        return spec
    return Path(spec).stem


CONVERTED_SUFFIX = "+converted"  # folder of `reference --as-converted` references: <scene>+converted/


def _root(root) -> Path:
    return ROOT if root is None else Path(root)


def _scene_dir(spec: str, as_converted: bool = False) -> str:
    return scene_dir_name(spec) + (CONVERTED_SUFFIX if as_converted else "")


def reference_path(scene: str, settings: Settings | None = None, *, root=None, as_converted: bool = False,
                   **kw) -> Path:
    """``<root>/<scene>/<settings>.exr``; settings as a :class:`Settings` or as keywords
    (integrator, max_depth, width, height, spp, seed) — keywords are taken literally here,
    use :func:`resolve_settings` to fill in the scene's defaults."""
    if settings is None:
        kw.setdefault("integrator", "path")
        kw.setdefault("seed", 0)
        if kw["integrator"] == "direct":
            kw.setdefault("max_depth", None)
        settings = Settings(**kw)
    return _root(root) / _scene_dir(scene, as_converted) / f"{settings.string()}.exr"


def variance_path(exr: Path) -> Path:
    return exr.with_name(exr.stem + "_var.exr")


def sidecar_path(exr: Path) -> Path:
    return exr.with_suffix(".json")


def preview_path(exr: Path) -> Path:
    return exr.with_suffix(".png")


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def display_path(p: Path) -> str:
    try:
        return str(Path(p).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def regenerate_command(spec: str, s: Settings, *, root=None, variant: str | None = None,
                       chunk_spp: int | None = None, threads: int = 1, as_converted: bool = False,
                       defines: dict | None = None) -> str:
    """The exact command line that (re)renders this reference."""
    parts = ["python", "-m", "harness", "reference", spec, "--integrator", s.integrator]
    if s.integrator == "path":
        parts += ["--max-depth", str(s.max_depth)]
    parts += ["--width", str(s.width), "--height", str(s.height), "--spp", str(s.spp),
              "--seed", str(s.seed)]
    if chunk_spp is not None:
        parts += ["--chunk-spp", str(chunk_spp)]
    if variant is not None:
        parts += ["--variant", variant]
    if threads != 1:
        parts += ["--threads", str(threads)]
    if as_converted:
        parts += ["--as-converted"]
    for k, v in (defines or {}).items():
        parts += ["--define", f"{k}={v}"]
    if root is not None and Path(root).resolve() != ROOT:
        parts += ["--root", display_path(Path(root))]
    return " ".join(shlex.quote(p) for p in parts)


def resolve_settings(spec: str, *, integrator: str = "path", max_depth: int | None = None,
                     width: int | None = None, height: int | None = None, spp: int = DEFAULT_SPP,
                     seed: int = 0, scene=None) -> tuple[Settings, str]:
    """Fill in the scene's defaults (film size; max_depth from the scene's integrator for
    ``path``) and return ``(Settings, scene content hash at that resolution)``."""
    from engine.scene import load_scene
    if scene is None:
        scene = load_scene(spec, width, height)
    if integrator == "path" and max_depth is None:
        max_depth = int(scene.max_depth)
    s = Settings(integrator, max_depth, int(scene.camera.width), int(scene.camera.height),
                 int(spp), int(seed))
    return s, scene.content_hash()


def find_references(spec: str, *, root=None, as_converted: bool = False) -> list[Settings]:
    """Settings of every complete-looking reference of a scene (image + sidecar present)."""
    d = _root(root) / _scene_dir(spec, as_converted)
    out = []
    for p in sorted(d.glob("*.json")) if d.is_dir() else []:
        try:
            s = parse_settings(p.stem)
        except PhotonbenchError:
            continue
        if p.with_suffix(".exr").is_file():
            out.append(s)
    return out


def load_reference(scene: str, *, root=None, integrator: str = "path",
                   max_depth: int | None = None, width: int | None = None,
                   height: int | None = None, spp: int | None = None, seed: int = 0,
                   check_hash: bool = True, as_converted: bool = False) -> tuple[np.ndarray, np.ndarray, dict]:
    """The reference of ``scene`` (a scene spec, as for ``load_scene``) for these settings
    (``as_converted``: the one Mitsuba rendered of the converted scene, `reference --as-converted`).

    Returns ``(img, var, meta)``: image and variance-of-the-mean, both float32 (H, W, 3),
    and the sidecar dict. Defaults: the scene's film size, the scene's max_depth for
    ``path``; ``spp=None`` picks the highest spp on disk that matches everything else.
    Raises :class:`MissingReferenceError` / :class:`StaleReferenceError` (one line, with the
    command that regenerates the reference) when there is none or it does not match the
    scene's current content hash, the settings, or its own recorded file hashes.
    """
    from engine.imageio import ImageError, read_exr
    want, scene_hash = resolve_settings(scene, integrator=integrator, max_depth=max_depth,
                                        width=width, height=height,
                                        spp=DEFAULT_SPP if spp is None else spp, seed=seed)
    if spp is None:
        same = [s for s in find_references(scene, root=root, as_converted=as_converted)
                if (s.integrator, s.max_depth, s.width, s.height, s.seed)
                == (want.integrator, want.max_depth, want.width, want.height, want.seed)]
        if same:
            want = max(same, key=lambda s: s.spp)
    exr = reference_path(scene, want, root=root, as_converted=as_converted)
    side = sidecar_path(exr)
    var_p = variance_path(exr)
    cmd = regenerate_command(scene, want, root=root, as_converted=as_converted)
    name = f"{_scene_dir(scene, as_converted)}/{want.string()}"
    missing = [p.name for p in (exr, var_p, side) if not p.is_file()]
    if missing:
        what = "no reference" if len(missing) == 3 else f"incomplete reference (missing {', '.join(missing)})"
        others = [s.string() for s in find_references(scene, root=root, as_converted=as_converted) if s != want]
        found = f" (found: {', '.join(others[:4])}{' ...' if len(others) > 4 else ''})" if others else ""
        raise MissingReferenceError(f"{what} for {name} in {display_path(exr.parent)}{found}; "
                                    f"render it with: {cmd}")
    try:
        meta = json.loads(side.read_text())
        got = Settings(meta["integrator"], meta["max_depth"], int(meta["width"]),
                       int(meta["height"]), int(meta["spp"]), int(meta["seed"]))
    except (ValueError, KeyError, TypeError) as e:
        raise StaleReferenceError(f"reference {name}: unreadable sidecar {side.name} ({e}); "
                                  f"regenerate it with: {cmd}") from None
    if meta.get("format") != FORMAT:
        raise StaleReferenceError(f"reference {name}: sidecar format {meta.get('format')} is not "
                                  f"{FORMAT}; regenerate it with: {cmd}")
    exact = regenerate_command(scene, want, root=root, variant=meta.get("variant"),
                               chunk_spp=meta.get("chunk_spp"), as_converted=as_converted)
    if got != want:
        diff = ", ".join(f"{k} {a} != {b}" for k, a, b in
                         ((k, asdict(got)[k], asdict(want)[k]) for k in asdict(want))
                         if a != b)
        raise StaleReferenceError(f"stale reference {name}: its sidecar records other settings "
                                  f"({diff}); regenerate it with: {cmd}")
    if check_hash and meta.get("scene_hash") != scene_hash:
        raise StaleReferenceError(f"stale reference {name}: the scene changed (content hash "
                                  f"{meta.get('scene_hash')} when rendered, {scene_hash} now); "
                                  f"regenerate it with: {exact}")
    files = meta.get("files", {})
    for key, p in (("image", exr), ("variance", var_p)):
        if files.get(key, {}).get("sha256") != file_sha256(p):
            raise StaleReferenceError(f"inconsistent reference {name}: {p.name} is not the file "
                                      f"its sidecar describes (edited, or an interrupted "
                                      f"write?); regenerate it with: {exact}")
    try:
        img, var = read_exr(exr), read_exr(var_p)
    except ImageError as e:
        raise StaleReferenceError(f"reference {name}: {e}; regenerate it with: {exact}") from None
    if img.shape != (want.height, want.width, 3) or var.shape != img.shape:
        raise StaleReferenceError(f"reference {name}: image {img.shape} / variance {var.shape} is not "
                                  f"{want.height}x{want.width}; regenerate it with: {exact}")
    return img, var, meta
