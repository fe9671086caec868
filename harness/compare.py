"""``photonbench compare``: metrics between a test EXR and a reference EXR.

Library use::

    from harness.compare import compare_files
    m = compare_files("out/pm.exr", "reference/cornell.exr", out_dir="out/cmp")
    m["relMSE"], m["FLIP"], ...

CLI (registered by the lead's ``harness.cli`` via :func:`add_parser`)::

    photonbench compare TEST.exr REF.exr [--out DIR] [--json]
                        [--max NAME=VALUE ...] [--min NAME=VALUE ...]

prints one ``name value`` line per metric (6 significant digits), or one JSON
object with ``--json``.  ``--max relMSE=0.01 --max flip=0.05`` (repeatable,
names as printed, any case) turns it into a check for a CI: after the metrics
it prints one ``compare: NAME VALUE > LIMIT (limit): failed`` line per limit
exceeded (a NaN value exceeds every limit) and exits 1, or one line saying
the limits held and exits 0.  SSIM, where higher is better, takes ``--min``
instead; ``mean_ratio`` (1 = unbiased) takes both, for a band around 1.  A
bad limit (unknown name, wrong direction, a value that is not a finite
number) is refused before any image is read.  With ``--json`` the verdict
is the object's ``"limits"`` list (``metric``, ``value``, ``limit``,
``kind``, ``ok``) and the lines go to stderr, so stdout stays one JSON
object.  With ``--out`` it also writes the panel
``DIR/<test stem>_vs_<ref stem>.png`` (test | reference | relative error |
FLIP) and reports its path on stderr.  Errors are raised as
:class:`ImageError` / :class:`MetricError` (both ``ValueError``) with one-line
messages; the CLI wrapper turns them into ``error: ...`` and exit code 2.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.imageio import ImageError, read_exr, to_srgb, write_atomic_bytes
from harness.report.metrics import (
    MetricError,
    METRICS,
    check_pair,
    compute_all,
    flip_map,
    relative_error_map,
)

__all__ = [
    "ImageError",
    "MetricError",
    "compare_files",
    "compare_arrays",
    "panel_path",
    "write_panel",
    "format_metrics",
    "Limit",
    "parse_limits",
    "check_limits",
    "add_parser",
    "run",
    "main",
]


def panel_path(test_path: str | os.PathLike, ref_path: str | os.PathLike,
               out_dir: str | os.PathLike) -> Path:
    """Where :func:`compare_files` puts the panel: ``out_dir/<test stem>_vs_<ref stem>.png``."""
    return Path(out_dir) / f"{Path(test_path).stem}_vs_{Path(ref_path).stem}.png"


def write_panel(
    test: np.ndarray,
    ref: np.ndarray,
    path: str | os.PathLike,
    *,
    test_label: str = "test",
    ref_label: str = "reference",
    metrics: dict[str, float] | None = None,
    exposure: float = 0.0,
) -> Path:
    """Write a 1x4 PNG panel atomically and return its path.

    Panels: test and reference (sRGB tone-mapped at ``exposure``), per-pixel
    relative squared error ``(t-r)^2/(r^2+0.01)`` (channel mean, log colour
    scale, with a colourbar) and the HDR-FLIP error map (magma, [0, 1], with
    a colourbar).  ``metrics`` (if given) are printed as the figure title.
    Uses matplotlib's object API (no pyplot), so it is safe in threads and
    needs no display.
    """
    from matplotlib import colors
    from matplotlib.figure import Figure

    t, r = check_pair(test, ref)
    rel = relative_error_map(t, r)
    fmap = flip_map(t, r)
    h, w = t.shape[:2]

    panel_w = 4.0
    panel_h = max(1.5, panel_w * h / w)
    fig = Figure(figsize=(4 * panel_w + 1.5, panel_h + 1.2), dpi=100, layout="constrained")
    axes = fig.subplots(1, 4)
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])

    axes[0].imshow(to_srgb(t, exposure), interpolation="nearest")
    axes[0].set_title(test_label, fontsize=9)
    axes[1].imshow(to_srgb(r, exposure), interpolation="nearest")
    axes[1].set_title(ref_label, fontsize=9)

    positive = rel[rel > 0]
    if positive.size:
        vmax = float(np.percentile(positive, 99.5))
        vmin = max(float(np.percentile(positive, 1.0)), vmax * 1e-6)
        if not vmax > vmin:
            vmin = vmax / 10.0
        norm = colors.LogNorm(vmin=vmin, vmax=vmax, clip=True)
        rel_show = np.maximum(rel, vmin)
    else:  # identical images
        norm = colors.Normalize(vmin=0.0, vmax=1.0)
        rel_show = rel
    im = axes[2].imshow(rel_show, cmap="inferno", norm=norm, interpolation="nearest")
    axes[2].set_title("relative sq. error (t-r)²/(r²+0.01)", fontsize=9)
    fig.colorbar(im, ax=axes[2], shrink=0.8)

    im = axes[3].imshow(fmap, cmap="magma", vmin=0.0, vmax=1.0, interpolation="nearest")
    axes[3].set_title("HDR-FLIP", fontsize=9)
    fig.colorbar(im, ax=axes[3], shrink=0.8)

    if metrics:
        fig.suptitle("   ".join(f"{k} {v:.4g}" for k, v in metrics.items()), fontsize=9)

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return write_atomic_bytes(path, buf.getvalue())


def compare_arrays(test: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    """:func:`harness.report.metrics.compute_all` (kept here so callers need one import)."""
    return compute_all(test, ref)


def compare_files(
    test_path: str | os.PathLike,
    ref_path: str | os.PathLike,
    out_dir: str | os.PathLike | None = None,
) -> dict[str, float]:
    """Read two EXRs, validate, and return ``{metric name: value}`` (see ``METRICS``).

    If ``out_dir`` is given, also writes the panel PNG at
    :func:`panel_path` (``<test stem>_vs_<ref stem>.png``), atomically.
    Raises :class:`ImageError` for missing/bad files and
    :class:`MetricError` for size mismatches or NaN/inf pixels; both messages
    name the file(s).
    """
    test = read_exr(test_path)
    ref = read_exr(ref_path)
    try:
        check_pair(test, ref)
    except MetricError as exc:
        raise MetricError(f"{exc} [test: {test_path}, reference: {ref_path}]") from None
    metrics = compute_all(test, ref)
    if out_dir is not None:
        write_panel(
            test,
            ref,
            panel_path(test_path, ref_path, out_dir),
            test_label=f"test: {Path(test_path).name}",
            ref_label=f"reference: {Path(ref_path).name}",
            metrics=metrics,
        )
    return metrics


def _json_value(v: float):
    return v if math.isfinite(v) else None


def format_metrics(metrics: dict[str, float], as_json: bool = False) -> str:
    """Text for stdout: ``name value`` lines (``%.6g``) or one JSON object.

    In JSON, non-finite values (e.g. an infinite ``mean_ratio``) become
    ``null`` so the output stays valid JSON.
    """
    if as_json:
        return json.dumps({k: _json_value(v) for k, v in metrics.items()}, allow_nan=False)
    return "\n".join(f"{k} {v:.6g}" for k, v in metrics.items())


# -- limits: compare as a check (exit 1 when a metric is out of bounds) -------------------
# The direction in which each metric may be bounded: an upper bound on an error, a lower one
# on a similarity; mean_ratio (1 = unbiased) takes both, for a band around 1.
HIGHER_IS_BETTER = ("SSIM",)
TWO_SIDED = ("mean_ratio",)


@dataclass(frozen=True)
class Limit:
    """``metric <= limit`` (kind ``max``) or ``metric >= limit`` (kind ``min``)."""
    metric: str
    limit: float
    kind: str  # "max" | "min"

    def ok(self, value: float) -> bool:
        if math.isnan(value):  # a NaN metric meets no limit
            return False
        return value <= self.limit if self.kind == "max" else value >= self.limit


def _parse_limit(item: str, kind: str) -> Limit:
    from engine.errors import PhotonbenchError, UnknownNameError  # lazy: engine imports Warp
    opt = f"--{kind} {item}"
    name, sep, text = item.partition("=")
    name, text = name.strip(), text.strip()
    if not sep or not name or not text:
        raise PhotonbenchError(f"{opt}: expected NAME=VALUE, e.g. --{kind} "
                               f"{'SSIM=0.95' if kind == 'min' else 'relMSE=0.01'}")
    by_lower = {m.lower(): m for m in METRICS}
    metric = by_lower.get(name.lower())
    if metric is None:
        raise UnknownNameError(f'{opt}: "{name}": metric unknown (known: {", ".join(METRICS)})')
    try:
        limit = float(text)
    except ValueError:
        limit = math.nan
    if not math.isfinite(limit):
        raise PhotonbenchError(f"{opt}: the limit must be a finite number, got {text!r}")
    if metric not in TWO_SIDED:
        higher = metric in HIGHER_IS_BETTER
        if kind == "max" and higher:
            raise PhotonbenchError(f"{opt}: higher {metric} is better; bound it from below with --min {metric}={text}")
        if kind == "min" and not higher:
            raise PhotonbenchError(f"{opt}: lower {metric} is better; bound it from above with --max {metric}={text}")
    return Limit(metric, limit, kind)


def parse_limits(max_items=(), min_items=()) -> list[Limit]:
    """``--max`` / ``--min`` arguments (``NAME=VALUE``, names of :data:`METRICS` in any case)
    as :class:`Limit` s; a bad one raises a one-line ``engine.errors.PhotonbenchError``."""
    return [_parse_limit(i, "max") for i in max_items or ()] + [_parse_limit(i, "min") for i in min_items or ()]


def check_limits(metrics: dict[str, float], limits: list[Limit]) -> list[dict]:
    """The verdict of each limit: ``{"metric", "value", "limit", "kind", "ok"}``."""
    return [{"metric": lim.metric, "value": metrics[lim.metric], "limit": lim.limit, "kind": lim.kind,
             "ok": lim.ok(metrics[lim.metric])} for lim in limits]


def _verdict_lines(verdicts: list[dict]) -> list[str]:
    def shown(value, limit):  # enough digits that a value just past its limit does not print equal to it
        a, b = f"{value:.6g}", f"{limit:.10g}"
        return (f"{value:.10g}" if a == b else a), b

    failed = [v for v in verdicts if not v["ok"]]
    lines = []
    for v in failed:
        op, ok_op = (">", "<=") if v["kind"] == "max" else ("<", ">=")
        val, lim = shown(v["value"], v["limit"])
        if math.isnan(v["value"]):
            lines.append(f"compare: {v['metric']} nan, not {ok_op} {lim} (limit): failed")
        else:
            lines.append(f"compare: {v['metric']} {val} {op} {lim} (limit): failed")
    if not failed:
        held = ", ".join(f"{v['metric']} {'<=' if v['kind'] == 'max' else '>='} {v['limit']:.10g}" for v in verdicts)
        lines.append(f"compare: all {len(verdicts)} limit(s) held ({held})")
    return lines


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``compare TEST.exr REF.exr [--out DIR] [--json] [--max NAME=VALUE] [--min NAME=VALUE]``
    on an argparse subparsers object."""
    p = subparsers.add_parser(
        "compare",
        help="error metrics between a test EXR and a reference EXR",
        description=(
            "Compute relMSE, RMSE, SMAPE, SSIM, HDR-FLIP, CIEDE2000 (mean, p95) and "
            "mean_ratio between a test render and a reference, both EXR."
        ),
    )
    p.add_argument("test", metavar="TEST.exr", help="image under test")
    p.add_argument("ref", metavar="REF.exr", help="reference (ground truth) image")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="also write <test stem>_vs_<ref stem>.png (side-by-side panel) here")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of lines")
    lower = [m for m in METRICS if m not in HIGHER_IS_BETTER]
    p.add_argument("--max", action="append", default=[], metavar="NAME=VALUE",
                   help=f"fail (exit 1) when metric NAME exceeds VALUE, e.g. relMSE=0.01 (repeatable; NAME, any "
                        f"case: {', '.join(lower)})")
    p.add_argument("--min", action="append", default=[], metavar="NAME=VALUE",
                   help=f"fail (exit 1) when metric NAME is below VALUE, e.g. SSIM=0.95 (repeatable; NAME: "
                        f"{', '.join(HIGHER_IS_BETTER + TWO_SIDED)})")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Execute the ``compare`` verb; returns the exit code: 0, or 1 when a ``--max`` / ``--min``
    limit is not met. Errors (bad limits first, before any image is read) propagate as
    ValueError subclasses."""
    limits = parse_limits(getattr(args, "max", None), getattr(args, "min", None))
    metrics = compare_files(args.test, args.ref, args.out)
    verdicts = check_limits(metrics, limits)
    if args.json and limits:
        obj = {k: _json_value(v) for k, v in metrics.items()}
        obj["limits"] = [{**v, "value": _json_value(v["value"])} for v in verdicts]
        print(json.dumps(obj, allow_nan=False))
    else:
        print(format_metrics(metrics, as_json=args.json))
    if args.out is not None:
        print(f"wrote {panel_path(args.test, args.ref, args.out)}", file=sys.stderr)
    if not limits:
        return 0
    for line in _verdict_lines(verdicts):
        print(line, file=sys.stderr if args.json else sys.stdout)
    return 0 if all(v["ok"] for v in verdicts) else 1


def main(argv: list[str] | None = None) -> int:
    """Standalone entry point (``python -m harness.compare``): the CLI verb, with its error handling."""
    from harness.cli import main as cli_main
    return cli_main(["compare", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
