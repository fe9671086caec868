"""Issue 16's number: what `render --cluster local` costs over `render --device cuda:0`.

The same render (Conference, 2M photons in 8 passes, the same seeds) on one device in this
process and through a local Ray instance (harness/bench/cluster.py: one pass actor per GPU), alternated
for several repeats after a warm-up pair (kernels compiled, caches filled: recorded, marked
`warmup`, left out of the medians). Each row: wall time (device: tracer build + render;
cluster: ray.init and the cluster checks + render + ray.shutdown, what the CLI pays beyond
loading the scene), the render call alone, the photon-pass time (emit + trace + index + eye +
gather, summed over passes, as the workers timed them), compile time, and whether the image is
bit-identical to the first device image.

  python -m harness.studies.cluster_overhead run --out reports/cluster/results.csv       (on the GPU machine)
  python -m harness.studies.cluster_overhead run --tiny --out /tmp/t.csv                  (CPU, seconds)
  python -m harness.studies.cluster_overhead report reports/cluster/results.csv          (README.md + plot)
harness/gpu_host/gpu_cluster_overhead.sh runs the first on the GPU machine.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import platform
import sys
import time
from pathlib import Path

import numpy as np

MODES = ("device", "cluster")
PASS_STAGES = ("emit_s", "trace_s", "index_s", "eye_s", "gather_s")
DEFAULTS = dict(scene="conference", width=None, height=None, photons="2M", passes=8, seed=1, repeats=3, warmup=1,
                device="cuda:0", strategy="local-stack")
TINY = dict(scene="cornell-box", width=16, height=16, photons="4000", passes=4, seed=3, repeats=1, warmup=0,
            device="cpu")


def _environment(device: str) -> dict:
    from harness.provenance import device_environment, git_commit, version
    env = {"device_name": platform.processor() or "cpu", "driver_version": "", "gpu_memory_gb": float("nan")}
    try:
        env.update({k: v for k, v in device_environment(device).items() if k in env})
    except Exception:  # noqa: BLE001  (no CUDA here: the CPU row says so)
        pass
    return {**env, "warp_version": version("warp-lang"), "ray_version": version("ray"),
            "git_commit": git_commit(), "date": _dt.datetime.now().isoformat(timespec="seconds")}


def _photon_pass_s(st: dict) -> float:
    return float(sum(st.get(k, 0.0) for k in PASS_STAGES))


def run_device(scene, strategy, device, params) -> tuple[np.ndarray, dict]:
    from engine.photon import photon_tracers, render_photonmap
    t0 = time.perf_counter()
    tracers = photon_tracers(scene, strategy, device)
    t1 = time.perf_counter()
    img, st = render_photonmap(tracers, params, progress=False)
    t2 = time.perf_counter()
    return img, {"wall_s": t2 - t0, "setup_s": t1 - t0, "render_s": t2 - t1, "shutdown_s": 0.0,
                 "photon_pass_s": _photon_pass_s(st), "frame_s": st["frame_s"], "compile_s": st["compile_s"],
                 "workers": 1, "where": ", ".join(t.device for t in tracers)}


def run_cluster(scene, strategy, device, params, address: str = "local") -> tuple[np.ndarray, dict]:
    from harness.bench import cluster
    t0 = time.perf_counter()
    cm = cluster.connect(address, need_gpu=str(device).startswith("cuda"), device=device)
    cm.__enter__()
    t1 = time.perf_counter()
    try:
        img, st = cluster.render(scene, strategy, device, None, params, progress=False)
        t2 = time.perf_counter()
    finally:
        t2b = time.perf_counter()
        cm.__exit__(None, None, None)
    t3 = time.perf_counter()
    return img, {"wall_s": t3 - t0, "setup_s": t1 - t0, "render_s": t2 - t1, "shutdown_s": t3 - t2b,
                 "photon_pass_s": _photon_pass_s(st), "frame_s": st["frame_s"], "compile_s": st["compile_s"],
                 "workers": st["workers"], "where": ", ".join(st["devices"])}


def measure(scene="conference", width=None, height=None, photons="2M", passes=8, seed=1, repeats=3, warmup=1,
            device="cuda:0", strategy="local-stack", out: Path | None = None, log=print):
    """Rows (a DataFrame) of warm-up + repeats, device and cluster alternated; written to `out`
    after every row (a timeout keeps what is done)."""
    import pandas as pd
    from engine.photon import PhotonParams
    from engine.scene import load_scene
    sc = load_scene(scene, width, height)
    params = PhotonParams.from_params(dict(photons=photons, passes=passes, seed=seed))
    env = _environment(device)
    rows, ref = [], None
    for r in range(warmup + repeats):
        for mode in MODES:
            run = run_device if mode == "device" else run_cluster
            img, m = run(sc, strategy, device, params)
            if ref is None:
                ref = img
            row = {**env, "scene": scene, "width": sc.camera.width, "height": sc.camera.height,
                   "photons": params.photons, "passes": passes, "seed": seed, "strategy": strategy,
                   "device": device, "mode": mode, "repeat": r - warmup, "warmup": r < warmup, **m,
                   "identical": bool(img.tobytes() == ref.tobytes())}
            rows.append(row)
            log(f"{mode:<8s} repeat {r - warmup:>2d}{' (warm-up)' if r < warmup else ''}: wall {m['wall_s']:.3f} s, "
                f"render {m['render_s']:.3f} s, photon passes {m['photon_pass_s']:.3f} s, "
                f"identical {row['identical']}")
            if out is not None:
                out.parent.mkdir(parents=True, exist_ok=True)
                tmp = out.with_suffix(".tmp")
                pd.DataFrame(rows).to_csv(tmp, index=False)
                tmp.replace(out)
    return pd.DataFrame(rows)


# -- report -----------------------------------------------------------------------------------
COLUMNS = (("wall_s", "wall"), ("setup_s", "connect / tracer build"), ("render_s", "render call"),
           ("photon_pass_s", "photon passes"), ("compile_s", "compile"), ("shutdown_s", "ray.shutdown"))


def _spread(s) -> str:
    return f"{s.median():.3f} ({s.min():.3f}–{s.max():.3f})" if len(s) > 1 else f"{s.median():.3f}"


def _timed(df):
    """The timed rows (the warm-up pairs are left out; all rows where there are no others)."""
    timed = df[~df["warmup"].astype(bool)]
    return df if timed.empty else timed


def headline(df) -> str:
    """The overhead of `--cluster local` over one device, the photon passes' own ratio and
    whether every image was bit-identical (each row's check), under the report's ratio rule:
    medians of the timed repeats with their min–max, ≈ where the ranges overlap, no plain ratio
    for a mode whose images differ. Empty without timed rows of both modes."""
    from harness.report import Q, ratio, truthy
    timed = _timed(df)
    d, c = timed[timed["mode"] == "device"], timed[timed["mode"] == "cluster"]
    if d.empty or c.empty:
        return ""

    def q(g, col, name) -> Q:
        v = g[col].astype(float).dropna()
        state = ("unchecked" if "identical" not in g else "ok" if g["identical"].map(truthy).all() else "failed")
        lo, hi = (float(v.min()), float(v.max())) if len(v) > 1 else (float("nan"), float("nan"))
        return Q(float(v.median()), lo, hi, state, name)

    def secs(x: Q) -> str:
        return f"{x.value:.3f}" + (f" ({x.lo:.3f}–{x.hi:.3f})" if x.has_spread and x.lo < x.hi else "") + " s"
    wd, wc = q(d, "wall_s", "device"), q(c, "wall_s", "cluster")
    pd_, pc = q(d, "photon_pass_s", "device"), q(c, "photon_pass_s", "cluster")
    ident = df["identical"].map(truthy).all() if "identical" in df else None
    return (f"**Overhead of `--cluster local`: {wc.value - wd.value:+.3f} s per render** ({ratio(wc, wd).times()} "
            f"the device's wall time: {secs(wc)} against {secs(wd)}); the photon passes themselves: {secs(pc)} "
            f"against {secs(pd_)} ({ratio(pc, pd_).times()}); medians (min–max) of {min(len(d), len(c))} timed "
            "repeat(s) per mode. Images: " + ("not compared" if ident is None else "bit-identical in every run"
                                              if ident else "NOT all bit-identical")
            + " (each against the first device image).")


def report(csv: Path, out_dir: Path) -> Path:
    """reports/cluster/README.md and cluster_overhead.png from measure()'s CSV."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd
    df = pd.read_csv(csv)
    out_dir.mkdir(parents=True, exist_ok=True)
    timed = _timed(df)
    e = df.iloc[0]
    med = {m: timed[timed["mode"] == m] for m in MODES}
    lines = ["# `--cluster local` against one device (issue 16)", "",
             f"{e['scene']} {e['width']}x{e['height']}, {int(e['photons']):,} photons in {e['passes']} passes "
             f"(seed {e['seed']}), strategy {e['strategy']}, `--device {e['device']}`; {len(med['device'])} timed "
             f"repeat(s) per mode after {int(df['warmup'].astype(bool).sum() // 2)} warm-up pair(s), alternated. "
             "Seconds, median (min–max). `device`: tracer build + `render_photonmap` in the process; "
             "`cluster`: `ray.init` of a local instance and the cluster checks (the connect column) + the "
             "passes on one pass actor per GPU + `ray.shutdown`: what `render --cluster local` pays beyond "
             "loading the scene.", "",
             "| mode | " + " | ".join(h for _, h in COLUMNS) + " | workers | bit-identical |",
             "|---|" + "---|" * (len(COLUMNS) + 2)]
    for m in MODES:
        g = med[m]
        if g.empty:
            continue
        ident = "yes" if g["identical"].astype(bool).all() else f"**no** ({(~g['identical'].astype(bool)).sum()} differ)"
        lines.append(f"| {m} | " + " | ".join(_spread(g[c]) for c, _ in COLUMNS)
                     + f" | {int(g['workers'].iloc[0])} | {ident} |")
    if head := headline(df):
        lines += ["", head]
    warm = df[df["warmup"].astype(bool)]
    if not warm.empty:
        lines += ["", "Warm-up (first) runs, not in the medians: "
                  + ", ".join(f"{r['mode']} {r['wall_s']:.3f} s (compile {r['compile_s']:.3f} s)" for _, r in warm.iterrows())
                  + "."]
    lines += ["", "![wall time and photon-pass time per mode](cluster_overhead.png)", "",
              "## Environment", "",
              f"- device: {e['device_name']}" + (f", {e['gpu_memory_gb']} GB" if str(e.get('gpu_memory_gb')) != "nan" else ""),
              f"- warp-lang {e['warp_version']}, ray {e['ray_version']}, driver {e.get('driver_version', '') or '-'}",
              f"- commit(s): {', '.join(sorted(map(str, df['git_commit'].unique())))}",
              f"- date(s): {', '.join(sorted(map(str, df['date'].unique())))}",
              f"- results: `{csv.name}` (one row per run); regenerate with "
              f"`python -m harness.studies.cluster_overhead report {csv}`", ""]
    from engine.imageio import write_atomic_text
    readme = write_atomic_text(out_dir / "README.md", "\n".join(lines))
    # Plot: median wall time split into connect / render / shutdown, beside the photon passes.
    fig, ax = plt.subplots(figsize=(6, 3.2))
    y = np.arange(len(MODES))
    for i, m in enumerate(MODES):
        g = med[m]
        if g.empty:
            continue
        left = 0.0
        for col, lab, colr in (("setup_s", "connect / tracer build", "#bbb"), ("render_s", "render call", "#4a7"),
                               ("shutdown_s", "ray.shutdown", "#d84")):
            v = g[col].median()
            ax.barh(i, v, left=left, color=colr, label=lab if i == 1 or (i == 0 and col != "shutdown_s") else None)
            left += v
        ax.plot([g["photon_pass_s"].median()], [i], "k|", ms=18, mew=2, label="photon passes" if i == 0 else None)
        ax.errorbar([g["wall_s"].median()], [i], xerr=[[g["wall_s"].median() - g["wall_s"].min()],
                                                        [g["wall_s"].max() - g["wall_s"].median()]],
                    fmt="none", ecolor="k", capsize=3)
    ax.set_yticks(y, MODES)
    ax.set_xlabel("seconds (median, min–max of wall)")
    ax.set_title(f"{e['scene']}, {int(e['photons']):,} photons x {e['passes']} passes, {e['device_name']}", fontsize=9)
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax.legend(uniq.values(), uniq.keys(), fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(out_dir / "cluster_overhead.png", dpi=110)
    plt.close(fig)
    return readme


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m harness.studies.cluster_overhead", description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="verb", required=True)
    p = sub.add_parser("run", help="measure (device, cluster) pairs into a CSV")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--tiny", action="store_true", help="cornell-box 16x16, 4000 photons in 4 passes, --device cpu")
    for k, v in DEFAULTS.items():
        p.add_argument(f"--{k}", default=None, type=type(v) if v is not None and not isinstance(v, str) else
                       (int if k in ("width", "height") else str), help=f"default {v} (--tiny: {TINY.get(k, v)})")
    p = sub.add_parser("report", help="README.md + plot from a CSV")
    p.add_argument("csv", type=Path)
    p.add_argument("--out-dir", type=Path, default=None, help="default: the CSV's folder")
    a = ap.parse_args(argv)
    from engine.errors import PhotonbenchError
    try:
        if a.verb == "run":
            kw = {**DEFAULTS, **(TINY if a.tiny else {})}
            kw.update({k: getattr(a, k) for k in DEFAULTS if getattr(a, k) is not None})
            measure(**kw, out=a.out)
            print(f"-> {a.out}")
        else:
            print(f"-> {report(a.csv, a.out_dir or a.csv.parent)}")
    except PhotonbenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
