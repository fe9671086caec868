"""Image-error metrics between a test render and a reference (ground truth).

Every metric is a plain function ``f(test, ref) -> float`` over ``(H, W, 3)``
linear-RGB float arrays; lower is better except SSIM (1 = identical) and
``mean_ratio`` (1 = same overall brightness).  Inputs are validated by
:func:`check_pair` (same shape, all finite) and computed in float64.

"Tone-mapped sRGB" below always means :func:`engine.imageio.to_srgb` at
exposure 0: clip linear values to [0, 1], then the sRGB OETF.  The
perceptual metrics (SSIM, CIEDE2000) are computed on that display image, so
they ignore differences above 1.0; relMSE/RMSE/SMAPE/mean_ratio/FLIP work on
the linear HDR values.

Libraries: scikit-image (RMSE via ``mean_squared_error``, SSIM), NVIDIA
``flip_evaluator`` (HDR-FLIP), colour-science (sRGB -> XYZ -> CIELAB,
CIEDE2000).  relMSE and SMAPE have no library implementation and are
written out in numpy.
"""

from __future__ import annotations

import math
from typing import Callable, Iterable

import numpy as np

from engine.imageio import to_srgb

__all__ = [
    "MetricError",
    "RELMSE_EPS",
    "check_pair",
    "relmse",
    "rmse",
    "smape",
    "ssim",
    "flip",
    "ciede2000_mean",
    "ciede2000_p95",
    "mean_ratio",
    "METRICS",
    "compute_all",
    "relative_error_map",
    "flip_map",
]

RELMSE_EPS = 0.01
SSIM_SIGMA = 1.5
SSIM_MIN_SIZE = 11  # Gaussian window width for sigma=1.5 (skimage: 2*int(3.5*sigma+0.5)+1)


class MetricError(ValueError):
    """The two images cannot be compared (one-line, user-facing message)."""


# ----------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------


def _as_image(a, what: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise MetricError(f"{what} image must have shape (H, W, 3), got {arr.shape}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise MetricError(f"{what} image is empty (shape {arr.shape})")
    if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise MetricError(f"{what} image must be numeric, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def _nonfinite_report(arr: np.ndarray, what: str) -> str | None:
    bad = ~np.isfinite(arr).all(axis=2)
    n = int(bad.sum())
    if n == 0:
        return None
    y, x = (int(v) for v in np.argwhere(bad)[0])
    px = ", ".join(f"{v:.6g}" for v in arr[y, x])
    return (
        f"{what} image has {n} non-finite pixel(s) (NaN/inf) of {bad.size}; "
        f"first at x={x}, y={y}: ({px})"
    )


def check_pair(test, ref) -> tuple[np.ndarray, np.ndarray]:
    """Validate a (test, reference) pair and return both as float64 ``(H, W, 3)`` arrays.

    Raises :class:`MetricError` (one line) when either is not ``(H, W, 3)``,
    the sizes differ, or any pixel has a NaN/inf channel (reports how many
    pixels and the first one in row-major order, as x/y).
    """
    t = _as_image(test, "test")
    r = _as_image(ref, "reference")
    if t.shape != r.shape:
        raise MetricError(
            f"image size mismatch: test is {t.shape[1]}x{t.shape[0]}, "
            f"reference is {r.shape[1]}x{r.shape[0]} (width x height)"
        )
    problems = [m for m in (_nonfinite_report(t, "test"), _nonfinite_report(r, "reference")) if m]
    if problems:
        raise MetricError("; ".join(problems))
    return t, r


# ----------------------------------------------------------------------------
# Metrics
# ----------------------------------------------------------------------------


def relative_error_map(test, ref, eps: float = RELMSE_EPS) -> np.ndarray:
    """Per-pixel relative squared error, ``(H, W)`` float64.

    ``mean_c (t_c - r_c)^2 / (r_c^2 + eps)``, i.e. the channel-mean of the
    relMSE integrand, so ``relative_error_map(t, r).mean() == relmse(t, r)``.
    """
    t, r = check_pair(test, ref)
    return np.mean((t - r) ** 2 / (r * r + eps), axis=2)


def relmse(test, ref) -> float:
    """Relative MSE: ``mean over pixels and channels of (t - r)^2 / (r^2 + 0.01)``.

    The ``r^2 + eps`` form of Rousselle et al. 2011 used throughout the
    denoising literature (eps = 0.01 keeps dark pixels from dominating).
    Note: pbrt-v4's ``imgtool diff --metric MRSE`` (``Image::MRSE``) divides
    by ``(r + 0.01)^2`` instead; the two agree only approximately.
    """
    t, r = check_pair(test, ref)
    return float(np.mean((t - r) ** 2 / (r * r + RELMSE_EPS)))


def rmse(test, ref) -> float:
    """Root-mean-square error over all pixels and channels of the linear images:
    ``sqrt(mean (t - r)^2)`` (``skimage.metrics.mean_squared_error``, then sqrt)."""
    from skimage.metrics import mean_squared_error

    t, r = check_pair(test, ref)
    return float(math.sqrt(mean_squared_error(r, t)))


def smape(test, ref) -> float:
    """Symmetric mean absolute percentage error, bounded variant in [0, 1]:

    ``mean over pixels and channels of |t - r| / (|t| + |r|)``, with 0/0 := 0
    and no epsilon.  This is half of the Makridakis (1993) SMAPE
    ``2|t - r| / (|t| + |r|)`` (range [0, 2]); it is *not* the version with an
    additive epsilon in the denominator (as in e.g. tev).
    """
    t, r = check_pair(test, ref)
    num = np.abs(t - r)
    den = np.abs(t) + np.abs(r)
    q = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    return float(np.mean(q))


def ssim(test, ref) -> float:
    """Structural similarity (1 = identical) on the tone-mapped sRGB images.

    ``skimage.metrics.structural_similarity`` with the Wang et al. 2004
    settings (Gaussian window sigma = 1.5, ``use_sample_covariance=False``,
    K1 = 0.01, K2 = 0.03), ``data_range=1``, on the float (unquantised) sRGB
    [0, 1] values, with ``channel_axis=-1``: SSIM per R, G, B channel,
    averaged.  Needs images of at least 11x11 pixels.
    """
    from skimage.metrics import structural_similarity

    t, r = check_pair(test, ref)
    h, w = t.shape[:2]
    if min(h, w) < SSIM_MIN_SIZE:
        raise MetricError(
            f"SSIM needs images of at least {SSIM_MIN_SIZE}x{SSIM_MIN_SIZE} pixels, got {w}x{h}"
        )
    return float(
        structural_similarity(
            to_srgb(t),
            to_srgb(r),
            data_range=1.0,
            channel_axis=-1,
            gaussian_weights=True,
            sigma=SSIM_SIGMA,
            use_sample_covariance=False,
        )
    )


# flip_evaluator terminates the whole process (exit 255, "Start exposure must
# be smaller than stop exposure!") when its automatic exposure range is empty:
# that happens when the reference's peak luminance is below the ~1.2e-7 floor
# it applies to the median (all-black or extremely dim references).  HDR-FLIP
# with automatic exposures is invariant to a common scale of both images, so
# dim pairs are rescaled first.  0.0722 (Rec.709 blue weight) bounds Y below.
_FLIP_MIN_PEAK = 1e-5 / 0.0722


def _flip(t: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float]:
    """HDR-FLIP error map (H, W) and its mean, on already checked float64 arrays."""
    import flip_evaluator

    # HDR-FLIP requires non-negative linear input.
    t = np.maximum(t, 0.0)
    r = np.maximum(r, 0.0)
    rmax, tmax = float(r.max()), float(t.max())
    if rmax == 0.0 and tmax == 0.0:
        return np.zeros(t.shape[:2], dtype=np.float32), 0.0
    params: dict = {}
    if rmax < _FLIP_MIN_PEAK:
        scale = 1.0 / (rmax if rmax > 0.0 else tmax)
        t = np.minimum(t * scale, 1e30)
        r = np.minimum(r * scale, 1e30)
    t32 = np.ascontiguousarray(t, dtype=np.float32)
    r32 = np.ascontiguousarray(r, dtype=np.float32)
    if rmax == 0.0:
        # All-black reference: no exposure range can be derived from it, so
        # use the range FLIP picks for the test image.
        _, _, auto = flip_evaluator.evaluate(t32, t32, "HDR", applyMagma=False)
        params = {k: auto[k] for k in ("startExposure", "stopExposure", "numExposures")}
    emap, mean, _ = flip_evaluator.evaluate(
        r32, t32, "HDR", applyMagma=False, computeMeanError=True, parameters=params
    )
    return np.asarray(emap, dtype=np.float32).reshape(t.shape[:2]), float(mean)


def flip_map(test, ref) -> np.ndarray:
    """Per-pixel HDR-FLIP error, ``(H, W)`` float32 in [0, 1] (see :func:`flip`)."""
    t, r = check_pair(test, ref)
    return _flip(t, r)[0]


def flip(test, ref) -> float:
    """Mean HDR-FLIP error (NVIDIA ``flip_evaluator``, Andersson et al. 2021), in [0, 1].

    ``flip_evaluator.evaluate(ref, test, "HDR")`` on the linear images with
    the library defaults (67 pixels per degree, ACES tone mapper, exposure
    range computed from the reference).  Negative values are clamped to 0
    (HDR-FLIP needs non-negative input).  Very dim pairs (reference peak
    < ~1.4e-4) are rescaled by a common factor, which leaves HDR-FLIP
    unchanged, and an all-black reference borrows the exposure range of the
    test image: in both cases the library would otherwise abort the process.
    """
    t, r = check_pair(test, ref)
    return _flip(t, r)[1]


def _delta_e_2000(t: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Per-pixel CIEDE2000 between the tone-mapped sRGB renderings (H, W)."""
    import colour

    def lab(x):
        # to_srgb -> (decode sRGB, RGB->XYZ, D65 white) -> CIELAB with D65 white.
        return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(to_srgb(x)))

    return colour.difference.delta_E_CIE2000(lab(r), lab(t))


def ciede2000_mean(test, ref) -> float:
    """Mean CIEDE2000 colour difference (ΔE00, kL = kC = kH = 1) over pixels.

    Linear RGB -> tone-mapped sRGB [0, 1] -> CIE XYZ
    (``colour.sRGB_to_XYZ``) -> CIELAB, D65 white, L* in [0, 100]
    (``colour.XYZ_to_Lab``) -> ``colour.difference.delta_E_CIE2000``.
    """
    t, r = check_pair(test, ref)
    return float(np.mean(_delta_e_2000(t, r)))


def ciede2000_p95(test, ref) -> float:
    """95th percentile (numpy linear interpolation) of per-pixel CIEDE2000,
    same pipeline as :func:`ciede2000_mean`."""
    t, r = check_pair(test, ref)
    return float(np.percentile(_delta_e_2000(t, r), 95.0))


def mean_ratio(test, ref) -> float:
    """Brightness bias: ``mean(test) / mean(ref)`` over all pixels and channels.

    1 means unbiased overall energy.  If ``mean(ref) == 0``: 1.0 when
    ``mean(test)`` is also 0, else +/-inf.
    """
    t, r = check_pair(test, ref)
    mt, mr = float(np.mean(t)), float(np.mean(r))
    if mr == 0.0:
        return 1.0 if mt == 0.0 else math.copysign(math.inf, mt)
    return mt / mr


METRICS: dict[str, Callable[[np.ndarray, np.ndarray], float]] = {
    "relMSE": relmse,
    "RMSE": rmse,
    "SMAPE": smape,
    "SSIM": ssim,
    "FLIP": flip,
    "CIEDE2000": ciede2000_mean,
    "CIEDE2000_p95": ciede2000_p95,
    "mean_ratio": mean_ratio,
}


def compute_all(test, ref, names: Iterable[str] | None = None) -> dict[str, float]:
    """All metrics of :data:`METRICS` (or just ``names``), in registry order.

    Validates the pair once with :func:`check_pair` (raises
    :class:`MetricError`).  Unknown names raise :class:`MetricError`.
    """
    t, r = check_pair(test, ref)
    if names is None:
        selected = list(METRICS)
    else:
        selected = list(names)
        unknown = [n for n in selected if n not in METRICS]
        if unknown:
            raise MetricError(
                f"unknown metric(s) {', '.join(unknown)}; known: {', '.join(METRICS)}"
            )
    return {name: float(METRICS[name](t, r)) for name in selected}
