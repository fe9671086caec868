"""Image comparison: metrics between a test EXR and a reference EXR, the panel of both and
their error maps, and limits on the metrics (the verdict of ``photonbench compare --max/--min``).

Library use::

    from harness.report.compare import compare_files
    m = compare_files("out/pm.exr", "reference/cornell.exr", out_dir="out/cmp")
    m["relMSE"], m["FLIP"], ...

:func:`compare_files` reads and checks both images, computes every metric of
:data:`harness.report.metrics.METRICS` and, with ``out_dir``, writes the panel
``DIR/<test stem>_vs_<ref stem>.png`` (test | reference | relative error | FLIP).
:func:`format_metrics` gives the ``name value`` lines (6 significant digits) or one JSON
object. :func:`parse_limits` turns ``NAME=VALUE`` bounds (names as printed, any case) into
:class:`Limit` s: an upper bound on an error, a lower one on SSIM (higher is better),
both on ``mean_ratio`` (1 = unbiased), for a band around 1; a bad limit (unknown name,
wrong direction, a value that is not a finite number) raises a one-line error before any
image is read. :func:`check_limits` gives each limit's verdict (a NaN value exceeds every
limit). Errors are raised as :class:`ImageError` / :class:`MetricError` (both
``ValueError``) with one-line messages; the CLI (harness/cli/compare.py) turns them into
``error: ...`` and exit code 2.
"""

from __future__ import annotations

import io
import json
import math
import os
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
    "json_value",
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


def json_value(v: float):
    """A metric for JSON: non-finite values become None (``null``)."""
    return v if math.isfinite(v) else None


def format_metrics(metrics: dict[str, float], as_json: bool = False) -> str:
    """Text for stdout: ``name value`` lines (``%.6g``) or one JSON object.

    In JSON, non-finite values (e.g. an infinite ``mean_ratio``) become
    ``null`` so the output stays valid JSON.
    """
    if as_json:
        return json.dumps({k: json_value(v) for k, v in metrics.items()}, allow_nan=False)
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
