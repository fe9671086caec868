"""Estimator study: every radiance estimator at one GPU-time budget against a committed reference.

Issue 14's Conference goal: "Conference 1024x1024 within 1 s of GPU time: relMSE <= 0.002 and
HDR-FLIP <= 0.05 against the committed reference; the soft shadow edges visible", shown "side by
side with the reference and the error maps". For each estimator variant (an estimator of
engine/photon/estimators and its per-pass settings, PASS_SETTINGS) the study renders the scene
at the committed reference's resolution and max_depth, chooses the number of passes by a
calibration (one pass timed after a warm-up render; passes = budget x SAFETY / that time),
renders, and reports the measured GPU time of that final render (the sum of the photon mapper's
stage times, CUDA events on a GPU; a render over the budget, or far under it, is redone once
with the passes scaled by its measured time). Each image is compared with the reference
(relMSE, HDR-FLIP, SSIM, mean ratio; harness/report/metrics.py). Writes atomically into --out-dir
(default reports/estimators): results.csv (one row per variant, with device, versions, commit
and date), <scene>-<variant>.exr/.png, <scene>-panel.png (reference and variants, a crop, the
relative-error and HDR-FLIP maps) and README.md (table, goal verdicts, panel, stale banner).

    python -m harness estimator-study conference --device cuda:0 --budget 1.0
    python -m harness estimator-study cornell-box --tiny        # CPU, the 64x64 reference, seconds

An XML scene's `$name` parameters (`--define NAME=VALUE`, `defines`) go to the scene the photon
mapper renders and to the reference lookup: the committed reference records in its sidecar the
defines it was rendered with (reference/render.py, "defines"), and the study runs only with the
same ones (a mismatch, none given included, is refused in one line naming both); the scene's
content hash is checked against the sidecar's with them. A define on a built-in or .py scene is
refused, as load_scene refuses it. results.csv records them (`defines`, JSON; empty without);
a scene file's outputs are named after its stem.
"""
from __future__ import annotations

import datetime as _dt
import math
import shlex
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_OUT = ROOT / "reports" / "estimators"

# Issue 14's Conference goal: both errors at most these, within the GPU-time budget.
GOAL = {"relMSE": 0.002, "FLIP": 0.05}
SAFETY = 0.9          # passes chosen to fill this fraction of the budget (pass times vary)
MAX_PASSES = 100_000
# What one pass is, per variant (calibration picks the number of passes): the estimator,
# photons per pass, eye samples per pixel per pass, radius over the default for that many
# photons per pass (the equal-time study's progressive series start at 2x), and the
# estimator's own parameters. direct-vis, nee and final-gather shrink one global radius per
# pass (Knaus & Zwicker 2011); sppm keeps per-pixel radii of its own. Each estimator's own
# name runs 1M photons x 1 eye sample a pass; the `-4spp` variants trade photons for eye
# samples (256K x 4), as the equal-time study's eye series do (its best cornell-box curves),
# and final gathering with one gather ray is path tracing's first bounce ending in the map,
# from the default radius (harness/studies/equal_time.py, ESTIMATOR_SERIES, says why).
_ONE = dict(photons_per_pass=1 << 20, spp=1, radius_scale=2.0)
_EYE = dict(photons_per_pass=1 << 18, spp=4, radius_scale=2.0)
_BIDIR = dict(photons_per_pass=1 << 18, spp=1, radius_scale=1.0, memory_budget="2G")
PASS_SETTINGS = {
    "direct-vis": dict(_ONE, estimator="direct-vis", progressive=True),
    "nee": dict(_ONE, estimator="nee", progressive=True),
    "final-gather": dict(_ONE, estimator="final-gather", progressive=True),
    "sppm": dict(_ONE, estimator="sppm", progressive=False),
    "nee-4spp": dict(_EYE, estimator="nee", progressive=True),
    "sppm-4spp": dict(_EYE, estimator="sppm", progressive=False),
    "final-gather-1ray-4spp": dict(_EYE, estimator="final-gather", progressive=True, radius_scale=1.0,
                                   estimator_params={"gather_rays": 1}),
    # the bidirectional estimators: 256K light subpaths and 1 camera subpath a pixel a pass, the
    # merging radius shrinking on its own; a pass keeps its light vertices (memory_budget)
    "vcm": dict(_BIDIR, estimator="vcm", progressive=False),
    "bdpt": dict(_BIDIR, estimator="bdpt", progressive=False),
    "bpm": dict(_BIDIR, estimator="bpm", progressive=False),
    "lt": dict(_BIDIR, estimator="lt", progressive=False),
}
TINY = dict(photons_per_pass=4096, budget=0.4, max_passes=16)  # --tiny: CPU, a small reference
COLUMNS = ("scene", "variant", "estimator", "settings", "photons", "passes", "spp", "seconds", "wall_seconds",
           "pass_seconds", "budget", "relMSE", "FLIP", "SSIM", "mean_ratio", "goal_met", "verdict",
           "reference", "defines", "reference_noise_relMSE", "width", "height", "max_depth", "strategy", "tiny", "device",
           "device_name", "warp_version", "mitsuba_version", "driver_version", "git_commit", "date")


# -- the goal ---------------------------------------------------------------------------------
def goal_verdict(relmse: float, flip: float, seconds: float, budget: float) -> tuple[bool, str]:
    """(met, text): relMSE <= 0.002 and HDR-FLIP <= 0.05 with a render of at most `budget`
    seconds of GPU time; a miss says which part and by how much."""
    misses = []
    for name, v in (("relMSE", relmse), ("FLIP", flip)):
        if not (v <= GOAL[name]):  # NaN misses too
            misses.append(f"{'HDR-FLIP' if name == 'FLIP' else name} {v:.4g} > {GOAL[name]:g} "
                          f"({v / GOAL[name]:.1f}x the goal)")
    if not (seconds <= budget):
        misses.append(f"GPU time {seconds:.3g} s > the {budget:g} s budget ({seconds / budget:.2f}x)")
    if not misses:
        return True, (f"met: relMSE {relmse:.4g} <= {GOAL['relMSE']:g}, HDR-FLIP {flip:.4g} <= {GOAL['FLIP']:g} "
                      f"in {seconds:.3g} s <= {budget:g} s")
    return False, "not met: " + "; ".join(misses)


# -- the reference ----------------------------------------------------------------------------
def scene_name(scene: str) -> str:
    """What the study's files are named after: a built-in name, or a scene file's stem (as the
    reference's folder, reference.store.scene_dir_name, and the equal-time study's files)."""
    return Path(scene).stem if Path(scene).suffix.lower() in (".xml", ".py") else scene


def defines_text(defines: dict | None) -> str:
    """The defines as results.csv records them: JSON with sorted keys, "" without."""
    import json
    return json.dumps(dict(defines), sort_keys=True) if defines else ""


def pick_reference(scene: str, tiny: bool = False, defines: dict | None = None):
    """The committed `path` reference to compare with: one at the scene's own film size if there
    is one, else the largest (tiny: the smallest); the highest spp among equals. `defines`: the
    XML scene's `$name` values, for its own film size."""
    from engine.errors import PhotonbenchError
    from engine.scene import load_scene
    from reference.store import find_references, resolve_settings
    refs = [s for s in find_references(scene) if s.integrator == "path"]
    if not refs:
        raise PhotonbenchError(f"estimator-study: no committed path reference for {scene} in reference/ "
                               f"(render one with: python -m harness reference {scene} --spp 4096)")
    if tiny:
        return min(refs, key=lambda s: (s.width * s.height, -s.spp))
    own, _ = resolve_settings(scene, scene=load_scene(scene, defines=defines or None))
    same = [s for s in refs if (s.width, s.height) == (own.width, own.height)]
    return max(same or refs, key=lambda s: (s.width * s.height, s.spp))


def recorded_defines(scene: str, want) -> dict | None:
    """The defines the committed reference `want` (Settings) was rendered with, from its sidecar
    ({} where it records none; None where the sidecar cannot be read: load_reference says why)."""
    import json

    from reference.store import reference_path, sidecar_path
    try:
        meta = json.loads(sidecar_path(reference_path(scene, want)).read_text())
        return {str(k): str(v) for k, v in (meta.get("defines") or {}).items()}
    except (OSError, ValueError, AttributeError):
        return None


def _defines_words(d: dict) -> str:
    return " ".join(f"--define {k}={v}" for k, v in sorted(d.items())) or "no --define"


def committed_reference(scene: str, want, defines: dict | None = None):
    """(img, var, meta) of the committed reference `want` (Settings), made with `defines` (an XML
    scene's `$name` values) and none other: a reference rendered with other defines (or with
    some where none are given, or none where some are) is refused in one line. Without defines
    this is reference.store.load_reference; with them the same checks (settings, the scene's
    content hash, the files' hashes) on the scene loaded with them, which load_reference, loading
    the scene without defines, cannot make."""
    from engine.errors import PhotonbenchError
    from reference import store
    d = dict(defines or {})
    got = recorded_defines(scene, want)
    name = f"{store.scene_dir_name(scene)}/{want.string()}"
    if got is not None and got != d:
        raise PhotonbenchError(f"estimator-study: the committed reference {name} was rendered with "
                               f"{_defines_words(got)}, the study is given {_defines_words(d)}: give the same "
                               f"(or render the reference again with: "
                               f"{store.regenerate_command(scene, want, defines=d)})")
    if not d:
        return store.load_reference(scene, max_depth=want.max_depth, width=want.width, height=want.height,
                                    spp=want.spp, seed=want.seed)
    return _load_with_defines(scene, want, d)


def _load_with_defines(scene: str, want, defines: dict):
    """reference.store.load_reference's checks for a reference of an XML scene made with
    `defines` (its sidecar's defines already compared): files present, sidecar format and
    settings, the scene's content hash with the defines, the EXRs' hashes and shapes."""
    import json

    from engine.imageio import ImageError, read_exr
    from engine.scene import load_scene
    from reference import store
    exr = store.reference_path(scene, want)
    side, var_p = store.sidecar_path(exr), store.variance_path(exr)
    cmd = store.regenerate_command(scene, want, defines=defines)
    name = f"{store.scene_dir_name(scene)}/{want.string()}"
    missing = [p.name for p in (exr, var_p, side) if not p.is_file()]
    if missing:
        raise store.MissingReferenceError(f"incomplete reference {name} (missing {', '.join(missing)}); "
                                          f"render it with: {cmd}")
    try:
        meta = json.loads(side.read_text())
        got = store.Settings(meta["integrator"], meta["max_depth"], int(meta["width"]), int(meta["height"]),
                             int(meta["spp"]), int(meta["seed"]))
    except (ValueError, KeyError, TypeError) as e:
        raise store.StaleReferenceError(f"reference {name}: unreadable sidecar {side.name} ({e}); "
                                        f"regenerate it with: {cmd}") from None
    if meta.get("format") != store.FORMAT or got != want:
        raise store.StaleReferenceError(f"stale reference {name}: its sidecar (format {meta.get('format')}, "
                                        f"{got.string()}) is not the {want.string()} of format {store.FORMAT}; "
                                        f"regenerate it with: {cmd}")
    exact = store.regenerate_command(scene, want, variant=meta.get("variant"), chunk_spp=meta.get("chunk_spp"),
                                     defines=defines)
    scene_hash = load_scene(scene, want.width, want.height, defines=defines).content_hash()
    if meta.get("scene_hash") != scene_hash:
        raise store.StaleReferenceError(f"stale reference {name}: the scene changed (content hash "
                                        f"{meta.get('scene_hash')} when rendered, {scene_hash} now); "
                                        f"regenerate it with: {exact}")
    for key, p in (("image", exr), ("variance", var_p)):
        if meta.get("files", {}).get(key, {}).get("sha256") != store.file_sha256(p):
            raise store.StaleReferenceError(f"inconsistent reference {name}: {p.name} is not the file its "
                                            f"sidecar describes; regenerate it with: {exact}")
    try:
        img, var = read_exr(exr), read_exr(var_p)
    except ImageError as e:
        raise store.StaleReferenceError(f"reference {name}: {e}; regenerate it with: {exact}") from None
    if img.shape != (want.height, want.width, 3) or var.shape != img.shape:
        raise store.StaleReferenceError(f"reference {name}: image {img.shape} / variance {var.shape} is not "
                                        f"{want.height}x{want.width}; regenerate it with: {exact}")
    return img, var, meta


# -- rendering --------------------------------------------------------------------------------
def _gpu_seconds(stats: dict) -> float:
    """The render's GPU time: the photon mapper's stage times (CUDA events on a GPU)."""
    from engine.photon import STAGES
    return float(sum(stats.get(k, 0.0) for k in STAGES))


def study_params(variant: str, tracer, max_depth: int, passes: int, photons_per_pass: int | None = None,
                 seed: int = 0):
    """PhotonParams of `passes` passes of the variant's PASS_SETTINGS."""
    from engine.photon import PhotonParams
    s = PASS_SETTINGS[variant]
    per_pass = photons_per_pass or s["photons_per_pass"]
    base = PhotonParams.from_params(dict(photons=per_pass, max_depth=max_depth, estimator=s["estimator"],
                                         **({"memory_budget": s["memory_budget"]} if "memory_budget" in s else {})))
    r0 = base.default_radius(tracer.scene) * s["radius_scale"]  # (the estimator's own radius_scale included)
    return PhotonParams.from_params(dict(
        photons=per_pass * passes, passes=passes, radius=r0, max_depth=max_depth, spp=s["spp"],
        progressive=s["progressive"], estimator=s["estimator"], estimator_params=s.get("estimator_params"),
        seed=seed, **({"memory_budget": s["memory_budget"]} if "memory_budget" in s else {})))


def settings_text(p) -> str:
    est = p.estimator_config().as_dict()
    bits = [f"{p.photons // p.passes:,} photons/pass", f"{p.spp} spp/pass", f"radius {p.radius:.4g}"]
    if p.progressive:
        bits.append(f"progressive alpha {p.alpha:.3g}")
    elif p.estimator == "sppm":
        bits.append(f"per-pixel radii alpha {p.alpha:.3g}")
    bits += [f"{k}={v}" for k, v in est.items()]
    return "; ".join(bits)


def calibrate_and_render(tracer, variant: str, budget: float, max_depth: int, photons_per_pass=None,
                         max_passes: int = MAX_PASSES, progress: bool = True):
    """-> (image, params, stats, GPU seconds of one calibration pass). Warm-up (compiles), one
    pass timed, the passes that fill SAFETY x budget rendered; over the budget (or under 80% of
    SAFETY x budget) once more with the passes scaled by the measured time; the image, settings
    and stats returned are those of one render (the larger one only where it fit the budget)."""
    from engine.photon import render_photonmap
    one = study_params(variant, tracer, max_depth, 1, photons_per_pass)
    render_photonmap(tracer, one, progress=False)  # warm-up: compile, buffers, index layout
    _, st = render_photonmap(tracer, one, progress=False)
    t1 = max(_gpu_seconds(st), 1e-6)
    passes = int(min(max_passes, max(1, math.floor(budget * SAFETY / t1))))
    kept = None
    for attempt in range(2):
        p = study_params(variant, tracer, max_depth, passes, photons_per_pass)
        img, st = render_photonmap(tracer, p, progress=False)
        secs = _gpu_seconds(st)
        if progress:
            print(f"  {variant}: one pass {t1 * 1e3:.2f} ms -> {passes} passes: {secs * 1e3:.1f} ms GPU",
                  file=sys.stderr)
        if kept is not None and secs > budget:  # the larger render overran: report the one that fit
            img, p, st = kept
            break
        # Passes of a long render cost other than the calibration pass (the progressive radius
        # shrinks, caches warm up): one correction, down when over the budget, up when far under.
        scale = budget * SAFETY / max(secs, 1e-9)
        if attempt == 1 or (secs <= budget and scale < 1.25) or (secs > budget and passes == 1):
            break
        new = int(min(max_passes, max(1, math.floor(passes * scale))))
        if new == passes or (scale > 1 and passes >= max_passes):
            break
        if secs <= budget:
            kept = (img, p, st)
        passes = new
    return img, p, st, t1


def run_study(scene: str, device: str = "best", budget: float = 1.0, variants=None, out_dir=None,
              tiny: bool = False, strategy: str = "local-stack", crop=None, progress: bool = True,
              defines: dict[str, str] | None = None):
    import pandas as pd
    import warp as wp

    from engine.errors import unknown
    from engine.scene import load_scene
    from engine.tracer import Tracer, resolve_device
    from harness.provenance import git_commit
    from harness.studies.equal_time import environment
    from engine.imageio import write_atomic_text, write_image
    from harness.report.metrics import compute_all

    variants = list(dict.fromkeys(variants or PASS_SETTINGS))
    for v in variants:
        if v not in PASS_SETTINGS:
            raise unknown("estimator variant", v, PASS_SETTINGS)
    defines = dict(defines or {})
    if defines and Path(scene).suffix.lower() != ".xml":
        load_scene(scene, defines=defines)  # refuses (one line): only Mitsuba XML scenes have $name parameters
    commit = git_commit()  # refuses before anything runs when no commit can be told
    want = pick_reference(scene, tiny, defines)
    ref, var, meta = committed_reference(scene, want, defines)
    noise = float(np.mean(var / (ref.astype(np.float64) ** 2 + 0.01)))  # relMSE a noise-free image would get
    device = resolve_device(device)
    env = environment(device)
    tracer = Tracer(load_scene(scene, want.width, want.height, defines=defines or None), strategy, device)
    rows, images = [], {}
    out_dir = Path(out_dir or DEFAULT_OUT)
    name = scene_name(scene)
    for var_name in variants:
        img, p, st, t1 = calibrate_and_render(
            tracer, var_name, budget, want.max_depth, TINY["photons_per_pass"] if tiny else None,
            TINY["max_passes"] if tiny else MAX_PASSES, progress)
        secs = _gpu_seconds(st)
        m = compute_all(img, ref, ("relMSE", "FLIP", "SSIM", "mean_ratio"))
        met, text = goal_verdict(m["relMSE"], m["FLIP"], secs, budget)
        write_image(out_dir / f"{name}-{var_name}.exr", img)
        images[var_name] = img
        rows.append(dict(scene=scene, variant=var_name, estimator=p.estimator, settings=settings_text(p),
                         photons=p.photons, passes=p.passes,
                         spp=p.spp * p.passes, seconds=secs, wall_seconds=float(st["frame_s"]), pass_seconds=t1,
                         budget=budget, **m, goal_met=met, verdict=text, reference=want.string(),
                         defines=defines_text(defines), reference_noise_relMSE=noise, width=want.width, height=want.height,
                         max_depth=want.max_depth, strategy=strategy, tiny=tiny, device=device,
                         device_name=wp.get_device(device).name, **env, git_commit=commit,
                         date=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")))
        if progress:
            print(f"{scene} {var_name:22s} {p.passes:5d} passes {secs * 1e3:9.1f} ms  relMSE {m['relMSE']:.5f}  "
                  f"FLIP {m['FLIP']:.4f}  SSIM {m['SSIM']:.3f}  mean {m['mean_ratio']:.4f}  goal "
                  f"{'met' if met else 'not met'}")
    df = pd.DataFrame(rows, columns=list(COLUMNS))
    write_panel(ref, images, rows, out_dir / f"{name}-panel.png", crop=crop, var=var)
    write_atomic_text(out_dir / "results.csv", df.to_csv(index=False))
    write_readme(out_dir)
    return df


# -- the panel --------------------------------------------------------------------------------
def crop_box(h: int, w: int, crop=None) -> tuple[int, int, int, int]:
    """(x, y, width, height) of the zoomed crop: `crop` as fractions (x0, y0, x1, y1) of the
    image, by default the floor in front of the camera (Conference: the table's and chairs'
    shadows)."""
    x0, y0, x1, y1 = crop or (0.30, 0.58, 0.62, 0.90)
    x, y = int(x0 * w), int(y0 * h)
    return x, y, max(1, int(x1 * w) - x), max(1, int(y1 * h) - y)


def write_panel(ref: np.ndarray, images: dict, rows: list[dict], path: Path, crop=None, var=None) -> Path:
    """One row each for the reference and every estimator: the image, a 2x crop, the relative
    squared error (t-r)^2/(r^2+0.01) on one log scale for all rows, and the HDR-FLIP map; in
    the reference's row its own noise on that scale (variance of its mean over r^2+0.01)."""
    import io

    from matplotlib import colors
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    from engine.imageio import to_srgb, write_atomic_bytes
    from harness.report.metrics import flip_map, relative_error_map
    h, w = ref.shape[:2]
    cx, cy, cw, ch = crop_box(h, w, crop)
    n = 1 + len(images)
    size = 3.2
    fig = Figure(figsize=(4 * size + 1.2, n * size * max(h / w, 0.5) + 0.6), dpi=110, layout="constrained")
    axes = np.atleast_2d(fig.subplots(n, 4))
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    norm = colors.LogNorm(vmin=1e-5, vmax=1e-1, clip=True)
    by_est = {r["variant"]: r for r in rows}
    entries = [("reference", ref, None)] + [(e, img, by_est.get(e)) for e, img in images.items()]
    ims = (None, None)
    for i, (name, img, r) in enumerate(entries):
        a = axes[i]
        a[0].imshow(to_srgb(img), interpolation="nearest")
        a[0].add_patch(Rectangle((cx - 0.5, cy - 0.5), cw, ch, fill=False, ec="cyan", lw=0.8))
        a[1].imshow(to_srgb(img[cy:cy + ch, cx:cx + cw]), interpolation="nearest")
        if r is None:
            a[0].set_title(f"reference ({by_est[next(iter(by_est))]['reference']})" if by_est else "reference",
                           fontsize=8)
            a[1].set_title("crop", fontsize=8)
            if var is not None:
                a[2].imshow(np.maximum(np.mean(var / (ref.astype(np.float64) ** 2 + 0.01), axis=2), norm.vmin),
                            cmap="inferno", norm=norm, interpolation="nearest")
                a[2].set_title("reference noise var/(r²+0.01)", fontsize=8)
            else:
                a[2].axis("off")
            a[3].axis("off")
            continue
        a[0].set_title(f"{name}: {r['passes']} passes, {r['seconds'] * 1e3:.0f} ms GPU", fontsize=8)
        a[1].set_title(f"relMSE {r['relMSE']:.4f}  FLIP {r['FLIP']:.3f}  SSIM {r['SSIM']:.3f}", fontsize=8)
        rel = np.maximum(relative_error_map(img, ref), norm.vmin)
        ims = (a[2].imshow(rel, cmap="inferno", norm=norm, interpolation="nearest"),
               a[3].imshow(flip_map(img, ref), cmap="magma", vmin=0.0, vmax=1.0, interpolation="nearest"))
        a[2].set_title("relative sq. error (t-r)²/(r²+0.01)", fontsize=8)
        a[3].set_title("HDR-FLIP", fontsize=8)
    if ims[0] is not None:
        fig.colorbar(ims[0], ax=list(axes[1:, 2]), shrink=0.6)
        fig.colorbar(ims[1], ax=list(axes[1:, 3]), shrink=0.6)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return write_atomic_bytes(path, buf.getvalue())


# -- the report -------------------------------------------------------------------------------
def read_results(out_dir) -> "pd.DataFrame":
    import pandas as pd
    return pd.read_csv(Path(out_dir) / "results.csv", dtype={"git_commit": str, "driver_version": str,
                                                             "defines": str})


def headline(df) -> str:
    """One paragraph: the budget, each estimator's errors and time, and the goal's verdict."""
    sc, r0 = scene_name(df.scene.iloc[0]), df.iloc[0]
    parts = [f"{r.variant} relMSE {r.relMSE:.4f}, HDR-FLIP {r.FLIP:.3f}, SSIM {r.SSIM:.2f} in "
             f"{r.seconds * 1e3:.0f} ms ({r.passes} passes)" for _, r in df.iterrows()]
    met = [r.variant for _, r in df.iterrows() if bool(r.goal_met)]
    best = df.loc[(df.relMSE / GOAL["relMSE"]).combine(df.FLIP / GOAL["FLIP"], max).idxmin()]
    goal = (f"met by {', '.join(met)}" if met else
            f"not met by any estimator (closest: {best.variant}, relMSE {best.relMSE / GOAL['relMSE']:.1f}x and "
            f"HDR-FLIP {best.FLIP / GOAL['FLIP']:.1f}x the goal)")
    return (f"{sc} {r0.width}x{r0.height}, max_depth {r0.max_depth}, {r0.budget:g} s of GPU time per estimator, "
            f"against the committed reference {r0.reference}: " + "; ".join(parts)
            + f". Issue 14's goal (relMSE <= {GOAL['relMSE']:g} and HDR-FLIP <= {GOAL['FLIP']:g} within "
            f"{r0.budget:g} s): {goal}.")


def _recorded(row) -> dict:
    """The defines a results row records ({} without, or in a results.csv from before them)."""
    import json
    v = row.get("defines") if hasattr(row, "get") else None
    if not isinstance(v, str) or not v.strip():
        return {}
    try:
        return {str(k): str(x) for k, x in json.loads(v).items()}
    except (ValueError, AttributeError):
        return {}


def _tiny(df) -> bool:
    return "tiny" in df and df.tiny.astype(str).str.lower().eq("true").any()


def write_readme(out_dir) -> Path:
    from engine.imageio import write_atomic_text
    from harness.report import provenance, provenance_lines
    out_dir = Path(out_dir)
    df = read_results(out_dir)
    sc, r0 = df.scene.iloc[0], df.iloc[0]
    name = scene_name(sc)
    d = _recorded(r0)
    cli_defines = "".join(f" --define {shlex.quote(f'{k}={v}')}" for k, v in sorted(d.items()))
    lines = ["# Estimator study: every estimator at one GPU-time budget", ""]
    if prov := provenance_lines(provenance(df.to_dict("records")), "these results"):
        lines += prov
    lines += [f"Issue 14's goal: {sc} at {r0.width}x{r0.height} within {r0.budget:g} s of GPU time, relMSE <= "
              f"{GOAL['relMSE']:g} and HDR-FLIP <= {GOAL['FLIP']:g} against the committed reference "
              f"(`reference/{name}/{r0.reference}.exr`, Mitsuba `path`"
              + (f", rendered with{cli_defines}" if d else "") + "), the soft shadow edges visible. Each "
              "estimator's passes were chosen by timing one pass after a warm-up and filling "
              f"{SAFETY:.0%} of the budget; *ms* is the measured GPU time of the final render (the photon "
              "mapper's stage times: CUDA events on a GPU), *wall ms* its host time. Regenerate with "
              f"`python -m harness estimator-study {sc}{cli_defines} "
              + ("--tiny`" if _tiny(df) else f"--device cuda:0 --budget {r0.budget:g}`")
              + (" (a CPU smoke run: the times are the CPU's, the goal is Conference's)." if _tiny(df) else "."), "",
              f"{r0.device_name}; warp {r0.warp_version}, mitsuba {r0.mitsuba_version}, driver {r0.driver_version}; "
              f"commit {r0.git_commit}; {r0.date}; strategy {r0.strategy}, max_depth {r0.max_depth}.", "",
              "| estimator | settings | photons | passes | spp | ms | wall ms | relMSE | HDR-FLIP | SSIM | mean ratio "
              "| goal |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for _, r in df.iterrows():
        lines.append(f"| {r.variant} | {r.settings} | {r.photons:,} | {r.passes} | {r.spp} | {r.seconds * 1e3:.1f} "
                     f"| {r.wall_seconds * 1e3:.1f} | {r.relMSE:.5f} | {r.FLIP:.4f} | {r.SSIM:.3f} | "
                     f"{r.mean_ratio:.4f} | {'met' if bool(r.goal_met) else 'not met'} |")
    lines += ["", "Verdicts:", ""] + [f"- **{r.variant}**: {r.verdict}." for _, r in df.iterrows()]
    lines += ["", headline(df), "",
              f"The reference's own noise: a noise-free image would score relMSE {r0.reference_noise_relMSE:.2g} "
              f"against it (the mean of its variance map over r²+0.01), {r0.reference_noise_relMSE / GOAL['relMSE']:.0%} "
              "of the relMSE goal.", "",
              "Rows: the reference, then each estimator: the image (the cyan box marks the crop), the crop at full "
              "resolution (where the soft shadow edges are to be seen), the relative squared error on one log "
              "scale for all rows, and the HDR-FLIP map.", "", f"![{name}]({name}-panel.png)", ""]
    return write_atomic_text(out_dir / "README.md", "\n".join(lines))
