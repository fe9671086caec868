"""Equal-time study: error against a Mitsuba reference as a function of GPU time.

For a scene, (a) Mitsuba's path tracer at growing spp and (b) the photon mapper at growing
photon counts, with a fixed radius and progressively (Knaus & Zwicker 2011), each timed
after a warm-up render on the same device. `--estimators` adds a curve for each of the other
radiance estimators (engine/photon/estimators: nee, final-gather, sppm), over the passes of the
first progressive series (nee and final-gather with the progressive global radius, sppm with
its per-pixel radii), of each eye series (fewer photons, more eye samples per pass), and of
the estimator's own series (ESTIMATOR_SERIES: final gathering with one gather ray per eye
sample, path tracing's one bounce ending in the photon map); every row says its estimator
(empty for the path tracer). The reference is an independent high-spp
Mitsuba render (its own seed). Writes reports/equal-time/<scene>.csv (atomically; every row
carries the device name, Warp / Mitsuba / driver versions, the git commit and the date; without a
commit the study refuses to run) and a log-log plot of relMSE against seconds, and prints the
table. README.md there says where the target holds, and warns when the rows' commit differs from
the working tree's engine/ (harness.report.provenance).

    python -m harness equal-time cornell-glass [--device cuda:0] [--width 256 --height 256] [--estimators all]
"""
from __future__ import annotations

import datetime as _dt
import textwrap
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def run_study(scene: str, device: str = "best", width: int = 256, height: int = 256, ref_spp: int = 8192,
              spps=(1, 4, 16, 64, 256, 1024, 4096), photons=(65536, 262144, 1 << 20, 1 << 22),
              progressive=((1 << 20, (1, 4, 16, 64)), (1 << 18, (4, 16, 64, 256))), max_depth: int = 8,
              out_dir: Path | None = None, progress: bool = True, estimators=("direct-vis",),
              eye_series=None, estimator_series=None, bidirectional_series=None, defines: dict[str, str] | None = None):
    import drjit as dr
    import pandas as pd

    from engine.mitsuba_util import best_variant
    from engine.photon import PhotonParams, render_photonmap
    from engine.photon.estimators import ESTIMATORS
    from engine.scene import load_scene
    from engine.tracer import Tracer, resolve_device
    from engine.imageio import write_atomic_text
    from harness.report.metrics import mean_ratio, relmse
    from reference.mitsuba import load_mitsuba, render

    import warp as wp

    from engine.errors import unknown
    from harness.provenance import git_commit
    estimators = list(dict.fromkeys(estimators))
    for e in estimators:
        if e not in ESTIMATORS:
            raise unknown("estimator", e, ESTIMATORS)
    commit = git_commit()  # refuses (one line) before anything runs when no commit can be told
    device = resolve_device(device)
    device_name = wp.get_device(device).name
    env = environment(device)
    variant = best_variant(prefer_cuda=device.startswith("cuda"))
    integ = {"type": "path", "max_depth": max_depth}
    ms = load_mitsuba(scene, variant, width, height, integrator=integ, defines=defines)
    chunk = max(1, min(ref_spp, (1 << 24) // (width * height)))
    ref = mean_render(ms, ref_spp // chunk, chunk, seed=10_000)  # reference: its own seeds, never reused below

    rows = []

    def add(method, setting, secs, img, estimator=None):
        e, m = relmse(img, ref), mean_ratio(img, ref)
        ok, how = check_point(e, m)
        rows.append(dict(scene=scene, method=method, setting=setting, seconds=secs, relMSE=e, mean_ratio=m,
                         validated=ok, validation=how, estimator=estimator, device=device, device_name=device_name,
                         git_commit=commit, **env, variant=variant, width=width, height=height, max_depth=max_depth,
                         ref_spp=ref_spp, date=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")))
        if progress:
            print(f"{scene:14s} {method:24s} {setting:>10}  {secs * 1e3:10.2f} ms  relMSE {rows[-1]['relMSE']:.5f}")

    render(ms, spp=1, seed=1)  # JIT warm-up
    for spp in spps:
        # Beyond PATH_CHUNK spp, renders of PATH_CHUNK averaged, timed together.
        n = max(1, spp // PATH_CHUNK)
        t0 = time.perf_counter()
        img = mean_render(ms, n, spp // n, seed=1)
        dr.sync_thread()
        add("mitsuba path", spp, time.perf_counter() - t0, img)

    tr = Tracer(load_scene(scene, width, height, defines=defines), "local-stack", device)
    base = dict(max_depth=max_depth, spp=1, seed=0)
    if "direct-vis" in estimators:  # the paper's direct visualisation: fixed radius, then progressive
        render_photonmap(tr, PhotonParams.from_params(dict(base, photons=photons[0])), progress=False)  # compile
        for n in photons:
            t0 = time.perf_counter()
            img, _ = render_photonmap(tr, PhotonParams.from_params(dict(base, photons=n)), progress=False)
            add("photon map (fixed r)", n, time.perf_counter() - t0, img, "direct-vis")
        for per_pass, passes in progressive:  # (photons per pass, pass counts): each series its own curve
            r0 = PhotonParams.from_params(dict(base, photons=per_pass)).default_radius(tr.scene) * RADIUS_SCALE
            for k in passes:
                p = PhotonParams.from_params(dict(base, photons=per_pass * k, passes=k, progressive=True, radius=r0))
                t0 = time.perf_counter()
                img, _ = render_photonmap(tr, p, progress=False)
                add(f"{PROGRESSIVE} {_count(per_pass)}/pass", k, time.perf_counter() - t0, img, "direct-vis")
    # The other estimators: the first progressive series (1 eye sample per pixel per pass), then
    # each eye series (fewer photons, more eye samples per pass: the estimators' direct light and
    # first hits are eye-side work, which one sample per pass leaves noisy while the photons cost
    # most of the pass).
    eye_series = EYE_SERIES if eye_series is None else eye_series
    series = [(progressive[0][0], 1, progressive[0][1], RADIUS_SCALE, None), *((*s, None) for s in eye_series)]
    own = ESTIMATOR_SERIES if estimator_series is None else estimator_series
    for e in [e for e in estimators if e != "direct-vis"]:
        bidir = ESTIMATORS[e].bidirectional  # its own series; sppm and the merging ones shrink their own radii
        shrink = {} if ESTIMATORS[e].stateful or bidir else {"progressive": True}
        bidir_plan = BIDIRECTIONAL_SERIES if bidirectional_series is None else bidirectional_series
        plan = ([(*s, None) for s in bidir_plan] if bidir
                else series + [(*s, ep) for ep in own.get(e, ()) for s in eye_series])
        for per_pass, spp, passes, scale, ep in plan:
            r0 = PhotonParams.from_params(dict(base, photons=per_pass, estimator=e)).default_radius(tr.scene) * scale
            est = dict(base, estimator=e, radius=r0, spp=spp, **shrink, **({"estimator_params": ep} if ep else {}))
            render_photonmap(tr, PhotonParams.from_params(dict(est, photons=per_pass)), progress=False)  # compile
            for k in passes:
                p = PhotonParams.from_params(dict(est, photons=per_pass * k, passes=k))
                t0 = time.perf_counter()
                img, _ = render_photonmap(tr, p, progress=False)
                add(estimator_method(e, per_pass, spp, ep, scale), k, time.perf_counter() - t0, img, e)
                if rows[-1]["seconds"] > SERIES_STOP_S:  # past the longest budget compared: more passes say nothing
                    break

    df = pd.DataFrame(rows)
    out_dir = Path(out_dir or ROOT / "reports" / "equal-time")
    out_dir.mkdir(parents=True, exist_ok=True)
    name = Path(scene).stem if Path(scene).suffix in (".xml", ".py") else scene  # a scene file: its name
    write_atomic_text(out_dir / f"{name}.csv", df.to_csv(index=False))
    plot(df, out_dir / f"{name}.png")
    write_readme(out_dir)
    return df


def mean_render(ms, n: int, spp: int, seed: int) -> np.ndarray:
    """The mean of n Mitsuba renders of spp samples per pixel, seeds seed .. seed + n - 1: many
    samples in renders of a few (Mitsuba's wavefront holds every sample of a render at once)."""
    from reference.mitsuba import render
    return sum(render(ms, spp=spp, seed=seed + k)[0] / n for k in range(n))


PROGRESSIVE = "photon map (progressive)"
PATH_CHUNK = 1024  # the path tracer's most samples per pixel in one render
RADIUS_SCALE = 2.0  # the progressive series' first radius over the default for their photons per pass
# The estimators' eye series: (photons per pass, eye samples per pixel per pass, pass counts,
# first radius over the default). Two first radii: the bias falls with the radius and the
# noise grows, so the best radius shrinks with the budget; measured on the CPU (64x64, 64K
# photons x 8 spp a pass, mean relMSE over 2-4 seeds, radius x1 against x2): cornell-box nee 4
# passes 0.0021 / 0.0017, 64 passes 0.00026 / 0.00035; cornell-glass SPPM 4 passes 0.0039 /
# 0.0049, 64 passes 0.00047 / 0.00103; final-gather (one gather ray) cornell-box 4 passes
# 0.0028 / 0.0025, 64 passes 0.000115 / 0.000136.
EYE_SERIES = ((1 << 18, 8, (1, 4, 16, 64, 192), RADIUS_SCALE), (1 << 18, 8, (1, 4, 16, 64, 192), 1.0))
# An estimator's own curves beside the shared series, over the eye series: parameters that
# change its cost per sample. Final gathering with one gather ray per eye sample (instead of
# 16) is a path tracer's first bounce ending in the photon map: as cheap per sample as nee
# plus one ray, with the map's blur one bounce from the eye.
ESTIMATOR_SERIES = {"final-gather": ({"gather_rays": 1},)}
# The bidirectional estimators' series (vcm, bdpt, bpm, lt): light subpaths per pass (their
# photons; a pass keeps all its light vertices, so fewer than the photon maps' photons), camera
# subpaths per pixel per pass, pass counts, first merging radius over the default. One light
# subpath per pixel at 256x256 (SmallVCM's choice), and 4x as many with 4 camera subpaths.
BIDIRECTIONAL = ("vcm", "bdpt", "bpm", "lt")
BIDIRECTIONAL_SERIES = ((1 << 16, 1, (1, 4, 16, 64, 256, 1024), 1.0), (1 << 18, 4, (1, 4, 16, 64, 256), 1.0))


def estimator_method(estimator: str, per_pass: int, spp: int = 1, params: dict | None = None,
                     radius_scale: float = RADIUS_SCALE) -> str:
    """The method (curve) name of an estimator's rows: its name, photons per pass and, where
    more than one, eye samples per pixel per pass; then its own parameters where set, and its
    first radius where it is not the shared series' (RADIUS_SCALE x the default)."""
    return (f"{estimator} {_count(per_pass)}/pass" + (f", {spp} spp" if spp != 1 else "")
            + "".join(f", {k}={v}" for k, v in (params or {}).items())
            + (f", radius x{radius_scale:g}" if radius_scale != RADIUS_SCALE else ""))
TARGET = 0.5  # the equal-time target (issue 5): progressive PM at most half the path tracer's relMSE
# Issue 14's goals: an estimator's relMSE over the path tracer's at every budget from 10 ms to 1 s.
ESTIMATOR_GOALS = {"cornell-glass": 0.5, "cornell-box": 1.0}
GOAL_BUDGETS = (0.010, 1.0)
SERIES_STOP_S = 2 * GOAL_BUDGETS[1]  # an estimator series stops after its first point beyond this
# Each point is checked before it is compared (a check that can fail): a finite relMSE and the
# image's mean within MEAN_TOLERANCE of the reference's. Measured at cb6999e on the H100, every
# point's mean was within 1.1% (the photon maps' bias and the path tracer's noise at 1 spp): a
# wrong emission, power or gather moves it by far more.
MEAN_TOLERANCE = 0.03


def check_point(relmse: float, mean_ratio: float, tolerance: float = MEAN_TOLERANCE) -> tuple[bool, str]:
    """(validated, validation) of one point of the study."""
    ok = bool(np.isfinite(relmse) and np.isfinite(mean_ratio) and abs(mean_ratio - 1.0) <= tolerance)
    return ok, f"finite relMSE and the image's mean within {tolerance:.0%} of the reference's"


def checked(df):
    """The study's rows with `validated` (check_point, computed for rows written before the study
    recorded it) -> (all rows, the validated ones)."""
    df = df.copy()
    if "validated" not in df or df["validated"].isna().any():
        df["validated"] = [check_point(e, m)[0] for e, m in zip(df.relMSE, df.mean_ratio)]
    from harness.report import truthy
    df["validated"] = df["validated"].map(truthy)
    return df, df[df["validated"]]


PROVENANCE = ("device_name", "warp_version", "mitsuba_version", "driver_version", "git_commit", "date")


def environment(device: str) -> dict:
    """Versions of the libraries and the driver for every row (the bench rows carry the same)."""
    import warp as wp

    from harness.provenance import version
    driver = "none (CPU)"
    if wp.get_device(device).is_cuda:
        try:
            driver = ".".join(map(str, wp.get_cuda_driver_version()))
        except Exception:
            driver = "not reported"
    return {"warp_version": version("warp-lang"), "mitsuba_version": version("mitsuba"), "driver_version": driver}


def ratios(df, prefix: str = PROGRESSIVE) -> list[tuple[str, float, float]]:
    """(progressive series x passes, seconds, relMSE of the progressive photon map over the path
    tracer's at the same time) for every progressive point within the time range of the path
    tracer's points (its error interpolated log-log between them). prefix: the methods (curves)
    to take, by default the progressive direct visualisation's."""
    import numpy as np
    path = df[df.method == "mitsuba path"].sort_values("seconds")
    prog = df[df.method.str.startswith(prefix)]
    out = []
    if len(path) < 1:
        return out
    for _, r in prog.iterrows():
        if path.seconds.min() <= r.seconds <= path.seconds.max():
            pe = _loglog(path, r.seconds)
            out.append((f"{r.method.removeprefix(prefix).strip()} x {r.setting}", float(r.seconds),
                        float(r.relMSE / pe)))
    return out


def _ms_list(ts) -> str:
    return ", ".join(f"{t * 1e3:.0f}" for t in sorted(ts)) + " ms"


def verdict(rs: list[tuple[str, float, float]], target: str = "Target") -> str:
    """What the ratios say, by budget: where the target (at most 0.5) holds, where the photon
    mapper is ahead but misses it (0.5-1), where the path tracer is ahead (above 1)."""
    if not rs:
        return (f"{target} (at most {TARGET}): not determined: no progressive point lies within the time range of "
                "the path-tracer points.")
    best = min(rs, key=lambda x: x[2])
    good = [t for _, t, v in rs if v <= TARGET]
    ahead = [t for _, t, v in rs if TARGET < v < 1.0]
    behind = [t for _, t, v in rs if v >= 1.0]
    parts = [f"{target} (at most {TARGET}): **{'met' if good else 'not met'}** (best {best[2]:.2f} at "
             f"{best[1] * 1e3:.0f} ms)."]
    if good:
        parts.append(f"At most {TARGET} at {_ms_list(good)}.")
    if ahead:
        parts.append(f"Between {TARGET} and 1 (the photon mapper ahead, the target missed) at {_ms_list(ahead)}.")
    if behind:
        parts.append(f"1 or above (the path tracer ahead) at {_ms_list(behind)}.")
    return " ".join(parts)


def slope(df, method: str) -> float:
    """Least-squares slope of log relMSE against log seconds of one curve (-1: the 1/N of an
    unbiased Monte Carlo estimator at a constant cost per sample); nan with fewer than 2 points."""
    import numpy as np
    c = df[df.method == method]
    if len(c) < 2:
        return float("nan")
    return float(np.polyfit(np.log(c.seconds), np.log(c.relMSE), 1)[0])


def curve_ratios(df, method: str, lo: float = 0.0, hi: float = float("inf")
                 ) -> tuple[list[tuple[float, float]], tuple[float, float] | None]:
    """([(seconds, relMSE of the curve over the path tracer's)], (first, last) seconds compared) at
    every point of either curve where both are measured (the overlap of their time ranges, within
    [lo, hi]), each interpolated log-log between its own points. Both curves' points count: a
    curve that skips a budget where the path tracer catches up must not pass for meeting it there."""
    path = df[df.method == "mitsuba path"].sort_values("seconds")
    curve = df[df.method == method].sort_values("seconds")
    if path.empty or curve.empty:
        return [], None
    a = max(lo, float(path.seconds.min()), float(curve.seconds.min()))
    b = min(hi, float(path.seconds.max()), float(curve.seconds.max()))
    if a > b:
        return [], None
    ts = sorted({float(t) for t in np.concatenate([path.seconds, curve.seconds]) if a <= t <= b})
    return [(t, float(_loglog(curve, t) / _loglog(path, t))) for t in ts], (a, b)


def _loglog(curve, t: float) -> float:
    """A curve's relMSE at time t, interpolated log-log between its points (sorted by seconds)."""
    return float(np.exp(np.interp(np.log(t), np.log(curve.seconds), np.log(curve.relMSE))))


def goal_verdict(df, estimator: str, prefix: str) -> str:
    """Issue 14's goal for one estimator on one scene, per curve (photons and eye samples per
    pass): where its ratio to the path tracer is within the goal, where not and by how much (at
    the points of both curves, curve_ratios), the range of 10 ms - 1 s that could be compared
    (where both have points), and the curves' slopes, which say why the ratio moves. The goal is
    met where one curve meets it at every budget compared (a user picks one setting, not the best
    point of each)."""
    sc = str(df.scene.iloc[0])
    goal = ESTIMATOR_GOALS.get(sc)
    if goal is None:
        return ""
    lo, hi = GOAL_BUDGETS
    s_path = slope(df, "mitsuba path")
    curves = []
    for m in [m for m in dict.fromkeys(df.method) if m.startswith(prefix)]:
        rs, span = curve_ratios(df, m, lo, hi)
        if rs:
            curves.append((m, [(t, v) for t, v in rs if v > goal], span, slope(df, m)))
    if not curves:
        return f"Issue 14's goal for {estimator} (at most {goal:g}x from 10 ms to 1 s): not determined (no point in range)."
    met = [m for m, bad, _, _ in curves if not bad]
    parts = [f"Issue 14's goal for {estimator} (at most {goal:g}x the path tracer's relMSE from 10 ms to 1 s): "
             + (f"**met** by {', '.join(met)} at every budget compared" if met else "**not met** by any curve")
             + " (compared at both curves' points where both were measured)."]
    for m, bad, (a, b), s_est in curves:
        parts.append(f"{m} ({a * 1e3:.0f} to {b * 1e3:.0f} ms): "
                     + ("within the goal" if not bad else
                        ", ".join(f"{v:.2f} at {t * 1e3:.0f} ms ({v / goal:.1f}x the goal)" for t, v in bad))
                     + f"; relMSE falls as time^{s_est:.2f} (the path tracer's time^{s_path:.2f}), so the ratio "
                     + ("grows" if s_est > s_path else "shrinks") + " with the budget.")
    return " ".join(parts)


def _count(n: int) -> str:
    return f"{n >> 20}M" if n % (1 << 20) == 0 else f"{n >> 10}K" if n % 1024 == 0 else str(n)


def other_estimators(df) -> list[str]:
    """The estimators besides direct-vis with rows in a study (none in CSVs from before them)."""
    if "estimator" not in df:
        return []
    return [e for e in dict.fromkeys(df.estimator.dropna()) if e != "direct-vis"]


def write_readme(out_dir: Path):
    """reports/equal-time/README.md from every <scene>.csv there: the table, the plots, and
    the issue's target (progressive PM at most half the path tracer's relMSE at equal time), and
    a warning block where the rows' commit differs from the working tree's engine/."""
    import pandas as pd

    from engine.imageio import write_atomic_text
    frames = [(csv, pd.read_csv(csv, dtype={"git_commit": str, "driver_version": str})) for csv in
              sorted(Path(out_dir).glob("*.csv"))]
    own = any(df.method.str.contains("gather_rays=1", regex=False).any() for _, df in frames)
    lines = ["# Equal-time study: error against GPU time", "",
             "relMSE against an independent high-spp Mitsuba `path` render, as a function of the time of "
             "(a) Mitsuba's path tracer at growing spp and (b) the photon mapper at growing photon counts "
             "(fixed radius) and progressively (Knaus & Zwicker 2011, alpha 2/3, 1M or 256K photons per pass, "
             "1 eye sample per pixel per pass), and, where the study ran them (`--estimators`), the other "
             "radiance estimators (nee, final-gather, sppm) over the passes of the 1M-photon series (1 eye "
             "sample per pixel per pass) and of two 256K-photon series with 8 eye samples per pixel per pass (the "
             "first radius twice the default, as in the other series, or the default: `radius x1`)"
             + (", and final gathering also with one gather ray per eye sample (`gather_rays=1`: a path "
                "tracer's first bounce ending in the photon map) beside its default 16" if own else "")
             + ". Same GPU, same resolution, timed after a warm-up render. Regenerate with "
             "`python -m harness equal-time cornell-box cornell-glass --estimators all --device cuda:0 --ref-spp 32768`.", ""]
    from harness.report import provenance, provenance_lines
    prov = provenance([r for _, df in frames for r in df.to_dict("records")])
    if prov_lines := provenance_lines(prov, "these results"):
        lines[1:1] = ["", *prov_lines[:-1]]
    for csv, df in frames:
        sc = df.scene.iloc[0]
        dev = df.device_name.iloc[0] if "device_name" in df else df.device.iloc[0]
        commit = f", commit {df.git_commit.iloc[0]}" if "git_commit" in df else ", commit not recorded"
        ref = f", reference {df.ref_spp.iloc[0]} spp" if "ref_spp" in df else ""
        lines += [f"## {sc} ({dev}{commit}, {df.width.iloc[0]}x{df.height.iloc[0]}, max_depth {df.max_depth.iloc[0]}{ref})",
                  ""]
        recorded = {c: ", ".join(str(v) for v in df[c].dropna().unique()) for c in PROVENANCE[1:] if c in df}
        missing = [c for c in PROVENANCE if c not in df or df[c].isna().all()]
        info = [f"{c.replace('_', ' ')}: {v}" for c, v in recorded.items() if v]
        if missing:
            info.append(f"not recorded in {csv.name}: {', '.join(missing)}")
        lines += ["; ".join(info) + ".", ""]
        df, good = checked(df)
        lines += [f"Every point is checked before it is compared: {check_point(0, 1)[1]} "
                  f"({len(good)} of {len(df)} points pass; ✗ marks the others, left out of every ratio).", ""]
        lines += ["| method | setting | ms | relMSE | mean ratio | check |", "|---|---|---|---|---|---|"]
        for _, r in df.iterrows():
            lines.append(f"| {r.method} | {r.setting} | {r.seconds * 1e3:.2f} | {r.relMSE:.5f} | {r.mean_ratio:.4f} | "
                         f"{'ok' if r.validated else '✗'} |")
        df = good
        rs = ratios(df)
        lines += ["", "Progressive photon mapping over the path tracer at equal time (relMSE ratio): "
                  + (", ".join(f"{k} passes {v:.2f} ({t * 1e3:.0f} ms)" for k, t, v in rs) + ". " if rs else "")
                  + verdict(rs)]
        for est in other_estimators(df):
            er = ratios(df, f"{est} ")
            lines += ["", f"Estimator {est} over the path tracer at equal time (relMSE ratio): "
                      + (", ".join(f"{k} passes {v:.2f} ({t * 1e3:.0f} ms)" for k, t, v in er) if er else
                         "no point within the time range of the path-tracer points") + ". "
                      + goal_verdict(df, est, f"{est} ")]
        lines += ["", f"![{sc}]({sc}.png)", ""]
    write_atomic_text(Path(out_dir) / "README.md", "\n".join(lines) + "\n")


# Curve styles: a colour per estimator (the path tracer black; the direct visualisation's
# fixed-radius and progressive curves each their own), a line per series (1 eye sample a pass
# solid, more dashed, the default first radius dotted), final gathering's one-ray curves in
# triangles.
COLOURS = {"path": "black", "nee": "tab:green", "final-gather": "tab:purple", "sppm": "tab:blue", "vcm": "tab:cyan",
           "bdpt": "tab:olive", "bpm": "navy", "lt": "darkgoldenrod"}
DIRECT_VIS_COLOURS = ("tab:brown", "tab:orange", "tab:red", "tab:pink")


def curve_style(method: str, estimator, direct_vis_seen: int = 0) -> dict:
    est = estimator if isinstance(estimator, str) and estimator else "path"
    colour = (DIRECT_VIS_COLOURS[direct_vis_seen % len(DIRECT_VIS_COLOURS)] if est == "direct-vis"
              else COLOURS.get(est, "tab:gray"))
    style = dict(color=colour, ls="-", marker="o", ms=4)
    if " spp" in method:
        style["ls"] = "--"
    if "radius x" in method:
        style["ls"] = "-." if (" spp" in method and estimator in BIDIRECTIONAL) else ":"
    if "gather_rays=1" in method:
        style["marker"] = "^"
    return style


def plot(df, path: Path):
    from matplotlib.figure import Figure
    fig = Figure(figsize=(9, 5), layout="constrained")
    ax = fig.subplots()
    seen = 0
    for method, g in df.groupby("method", sort=False):
        est = g.estimator.iloc[0] if "estimator" in g else None
        ax.loglog(g.seconds, g.relMSE, label=method, **curve_style(method, est, seen))
        seen += est == "direct-vis"
        for _, r in g.iterrows():
            ax.annotate(str(r.setting), (r.seconds, r.relMSE), fontsize=6, xytext=(3, 3), textcoords="offset points")
    sc = df.scene.iloc[0]
    dev = df.device_name.iloc[0] if "device_name" in df else df.device.iloc[0]
    ax.set(xlabel="seconds (same GPU)", ylabel="relMSE vs Mitsuba reference")
    ax.set_title(textwrap.fill(f"{sc}: error against time ({dev}, {df.width.iloc[0]}x{df.height.iloc[0]})", 48),
                 fontsize=9)
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    from engine.imageio import atomic_output
    with atomic_output(path) as f:
        fig.savefig(f, format="png", dpi=130)
