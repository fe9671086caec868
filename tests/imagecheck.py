"""Test helper: compare a rendered image against a reference and, on failure,
leave the evidence on disk.

    from imagecheck import assert_image_close
    assert_image_close(img, ref, name="cornell_pm", relmse_max=0.02,
                       mean_ratio_tol=0.03, out_dir=tmp_path)

On failure it writes, under ``out_dir``:

* ``<name>_test.exr`` / ``.png``   the image under test
* ``<name>_ref.exr`` / ``.png``    the reference
* ``<name>_relerr.exr`` / ``.png`` per-pixel relative squared error (grey)
* ``<name>_panel.png``             test | reference | rel. error | FLIP panel

and raises ``AssertionError`` whose message lists the failed checks, every
metric, and the paths written.  On success it writes nothing and returns the
metrics dict.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from harness.report.compare import write_panel
from engine.imageio import write_image
from harness.report.metrics import METRICS, MetricError, check_pair, relative_error_map

__all__ = ["assert_image_close"]


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", str(name)).strip("._") or "image"


def _metrics_tolerant(t: np.ndarray, r: np.ndarray) -> dict[str, float]:
    """Every metric; one that cannot be computed (e.g. SSIM on a tiny image) is NaN."""
    out = {}
    for key, fn in METRICS.items():
        try:
            out[key] = float(fn(t, r))
        except MetricError:
            out[key] = math.nan
    return out


def _write_evidence(test, ref, out_dir: Path, stem: str, label: str, paired: bool,
                    metrics: dict[str, float]) -> list[Path]:
    """Write test/ref (EXR+PNG) and, for same-shape pairs, the error map and panel."""
    written: list[Path] = []
    t = np.asarray(test, dtype=np.float32)
    r = np.asarray(ref, dtype=np.float32)
    for suffix, img in (("test", t), ("ref", r)):
        if img.ndim == 3 and img.shape[2] == 3 and img.size:
            written += write_image(out_dir / f"{stem}_{suffix}.exr", img)
    if paired:
        # NaN/inf pixels are kept in the EXRs above but zeroed for the maps.
        tc = np.nan_to_num(t.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        rc = np.nan_to_num(r.astype(np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        rel = relative_error_map(tc, rc).astype(np.float32)
        written += write_image(out_dir / f"{stem}_relerr.exr", np.repeat(rel[:, :, None], 3, axis=2))
        written.append(write_panel(tc, rc, out_dir / f"{stem}_panel.png",
                                   test_label=f"{label}: test", ref_label=f"{label}: reference",
                                   metrics=metrics or None))
    return written


def assert_image_close(
    test,
    ref,
    *,
    name: str,
    relmse_max: float | None = None,
    mean_ratio_tol: float | None = None,
    out_dir,
) -> dict[str, float]:
    """Assert ``relMSE(test, ref) <= relmse_max`` and ``|mean_ratio - 1| <= mean_ratio_tol``.

    Either bound may be ``None`` (not checked); the pair must always have
    equal shapes and finite pixels.  Returns the metrics on success; on
    failure writes the images and error panels (see module doc) and raises
    ``AssertionError`` listing the metrics and the written paths.
    """
    out_dir = Path(out_dir)
    stem = _safe_name(name)
    failures: list[str] = []
    metrics: dict[str, float] = {}
    paired = True
    try:
        t, r = check_pair(test, ref)
    except MetricError as exc:
        failures.append(str(exc))
        # Sizes differ or shapes are wrong: no per-pixel error maps possible.
        ts, rs = np.shape(test), np.shape(ref)
        paired = ts == rs and len(ts) == 3 and ts[2] == 3
    else:
        metrics = _metrics_tolerant(t, r)
        if relmse_max is not None and not metrics["relMSE"] <= relmse_max:
            failures.append(f"relMSE {metrics['relMSE']:.6g} > {relmse_max:.6g}")
        if mean_ratio_tol is not None and not abs(metrics["mean_ratio"] - 1.0) <= mean_ratio_tol:
            failures.append(
                f"mean_ratio {metrics['mean_ratio']:.6g} outside 1 +/- {mean_ratio_tol:.6g}"
            )

    if not failures:
        return metrics

    try:
        written = _write_evidence(test, ref, out_dir, stem, name, paired, metrics)
        written_msg = ", ".join(str(p) for p in written) or "(nothing)"
    except Exception as exc:  # never hide the real failure behind a write error
        written_msg = f"(could not write images: {type(exc).__name__}: {exc})"

    metric_msg = " ".join(f"{k}={v:.6g}" for k, v in metrics.items()) or "(not computed)"
    raise AssertionError(
        f"image {name!r} does not match reference: {'; '.join(failures)}\n"
        f"  metrics: {metric_msg}\n"
        f"  written: {written_msg}"
    )
