"""Metrics on tiny hand-computed images (harness/report/metrics.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from harness.report import metrics as M
from harness.report.metrics import MetricError


def const(value, h=16, w=16):
    return np.full((h, w, 3), value, dtype=np.float32)


def srgb_oetf(x):
    """Hand-written IEC 61966-2-1 encoding, independent of the code under test."""
    return 12.92 * x if x <= 0.0031308 else 1.055 * x ** (1 / 2.4) - 0.055


def lab_L(y):
    """CIE L* of relative luminance y (white Y = 1)."""
    d = 6 / 29
    f = y ** (1 / 3) if y > d**3 else y / (3 * d * d) + 4 / 29
    return 116 * f - 16


@pytest.fixture(scope="module")
def noisy_pair():
    rng = np.random.default_rng(7)
    ref = rng.random((24, 32, 3)).astype(np.float32)
    test = np.clip(ref * 1.05 + rng.normal(0, 0.05, ref.shape), 0, None).astype(np.float32)
    return test, ref


# --------------------------------------------------------------------------- registry


def test_registry_names():
    assert list(M.METRICS) == [
        "relMSE", "RMSE", "SMAPE", "SSIM", "FLIP", "CIEDE2000", "CIEDE2000_p95", "mean_ratio",
    ]
    for fn in M.METRICS.values():
        assert fn.__doc__ and len(fn.__doc__) > 40


def test_identical_images(noisy_pair):
    _, ref = noisy_pair
    got = M.compute_all(ref, ref.copy())
    expected = {k: 0.0 for k in M.METRICS}
    expected["SSIM"] = 1.0
    expected["mean_ratio"] = 1.0
    assert got.keys() == expected.keys()
    for k, v in expected.items():
        assert got[k] == pytest.approx(v, abs=1e-9), k
        assert isinstance(got[k], float)


def test_compute_all_subset_and_unknown(noisy_pair):
    test, ref = noisy_pair
    got = M.compute_all(test, ref, names=["RMSE", "relMSE"])
    assert list(got) == ["RMSE", "relMSE"]
    assert got["RMSE"] == M.rmse(test, ref)
    with pytest.raises(MetricError, match="unknown metric.*bogus"):
        M.compute_all(test, ref, names=["bogus"])


# --------------------------------------------------------------------------- relMSE / RMSE / SMAPE


def test_relmse_constant_offset():
    # (1.1 - 1)^2 / (1^2 + 0.01) = 0.01 / 1.01
    assert M.relmse(const(1.1, 2, 2), const(1.0, 2, 2)) == pytest.approx(0.01 / 1.01, rel=1e-6)


def test_relmse_mixed_pixels():
    ref = np.array([[[0.0, 0.0, 0.0], [2.0, 2.0, 2.0]]])
    test = np.array([[[0.1, 0.1, 0.1], [2.0, 2.0, 3.0]]])
    # channels: 3 x (0.01 / 0.01) = 1 each; 0, 0, 1 / 4.01
    expected = (1 + 1 + 1 + 0 + 0 + 1 / 4.01) / 6
    assert M.relmse(test, ref) == pytest.approx(expected, rel=1e-12)


def test_relative_error_map_mean_is_relmse(noisy_pair):
    test, ref = noisy_pair
    emap = M.relative_error_map(test, ref)
    assert emap.shape == ref.shape[:2]
    assert emap.mean() == pytest.approx(M.relmse(test, ref), rel=1e-12)


def test_rmse():
    assert M.rmse(const(0.6, 3, 3), const(0.5, 3, 3)) == pytest.approx(0.1, rel=1e-6)
    ref = np.zeros((2, 2, 3))
    test = ref.copy()
    test[1, 0, 2] = 2.0  # one of 12 values off by 2 -> sqrt(4 / 12)
    assert M.rmse(test, ref) == pytest.approx(math.sqrt(4 / 12), rel=1e-12)


def test_smape():
    assert M.smape(const(1.1, 2, 2), const(1.0, 2, 2)) == pytest.approx(0.1 / 2.1, rel=1e-6)
    # 0/0 -> 0; |3-1|/(3+1) = 0.5; one vs zero -> 1
    ref = np.array([[[0.0, 1.0, 0.0]]])
    test = np.array([[[0.0, 3.0, 5.0]]])
    assert M.smape(test, ref) == pytest.approx((0 + 0.5 + 1) / 3, rel=1e-12)
    assert M.smape(np.zeros((1, 1, 3)), np.zeros((1, 1, 3))) == 0.0


# --------------------------------------------------------------------------- SSIM


def test_ssim_constant_images():
    # Constant images: variances/covariance are 0, so SSIM reduces to the
    # luminance term (2 a b + C1) / (a^2 + b^2 + C1), C1 = (0.01 * 1)^2,
    # with a, b the sRGB-encoded values.
    a, b = srgb_oetf(float(np.float32(0.3))), srgb_oetf(float(np.float32(0.25)))
    c1 = 0.01**2
    expected = (2 * a * b + c1) / (a * a + b * b + c1)
    assert M.ssim(const(0.3), const(0.25)) == pytest.approx(expected, rel=1e-9)


def test_ssim_uses_tone_mapped_values():
    # Everything above 1.0 clips to white: SSIM cannot see it.
    assert M.ssim(const(5.0), const(1.0)) == pytest.approx(1.0)


def test_ssim_noise_lowers_score(noisy_pair):
    test, ref = noisy_pair
    assert 0.0 < M.ssim(test, ref) < 1.0


def test_ssim_too_small():
    with pytest.raises(MetricError, match="at least 11x11"):
        M.ssim(const(0.3, 8, 8), const(0.2, 8, 8))


# --------------------------------------------------------------------------- FLIP


def test_flip_matches_library_and_map(noisy_pair):
    import flip_evaluator

    test, ref = noisy_pair
    _, lib_mean, _ = flip_evaluator.evaluate(ref, test, "HDR")
    value = M.flip(test, ref)
    assert value == pytest.approx(float(lib_mean), rel=1e-6)
    assert 0.0 < value < 1.0
    fmap = M.flip_map(test, ref)
    assert fmap.shape == ref.shape[:2]
    assert float(fmap.mean()) == pytest.approx(value, rel=1e-5)


def test_flip_black_and_dim_images_do_not_abort(noisy_pair):
    # flip_evaluator exits the interpreter for an empty exposure range; the
    # wrapper must avoid that.
    test, ref = noisy_pair
    black = np.zeros_like(ref)
    assert M.flip(black, black) == 0.0
    assert 0.0 < M.flip(test, black) <= 1.0
    assert 0.0 < M.flip(black, ref) <= 1.0
    # HDR-FLIP is scale invariant, so a very dim pair scores like the original.
    k = np.float32(1e-9)
    assert M.flip(test * k, ref * k) == pytest.approx(M.flip(test, ref), rel=1e-3)


# --------------------------------------------------------------------------- CIEDE2000


def test_ciede2000_neutral_greys():
    # For neutral colours a* = b* = 0 (to ~1e-2), so CIEDE2000 reduces to
    # |dL| / S_L with S_L = 1 + 0.015 (Lm - 50)^2 / sqrt(20 + (Lm - 50)^2).
    # Linear grey 0.18 / 0.20 stays linear after the sRGB round trip.
    l1, l2 = lab_L(0.20), lab_L(0.18)
    lm = (l1 + l2) / 2
    s_l = 1 + 0.015 * (lm - 50) ** 2 / math.sqrt(20 + (lm - 50) ** 2)
    expected = abs(l1 - l2) / s_l
    assert M.ciede2000_mean(const(0.20, 4, 4), const(0.18, 4, 4)) == pytest.approx(expected, abs=2e-3)
    assert M.ciede2000_p95(const(0.20, 4, 4), const(0.18, 4, 4)) == pytest.approx(expected, abs=2e-3)


def test_ciede2000_p95_interpolates():
    # 20 pixels, one differs: percentile 95 -> index 0.95 * 19 = 18.05 -> 0.05 * d
    ref = np.full((1, 20, 3), 0.18)
    test = ref.copy()
    test[0, 7] = 0.20
    d = M.ciede2000_mean(test[:, 7:8], ref[:, 7:8])
    assert M.ciede2000_mean(test, ref) == pytest.approx(d / 20, rel=1e-9)
    assert M.ciede2000_p95(test, ref) == pytest.approx(0.05 * d, rel=1e-9)


# --------------------------------------------------------------------------- mean_ratio


def test_mean_ratio():
    assert M.mean_ratio(const(1.1, 2, 2), const(1.0, 2, 2)) == pytest.approx(1.1, rel=1e-6)
    ref = np.array([[[1.0, 2.0, 3.0]]])
    test = np.array([[[0.0, 0.0, 3.0]]])
    assert M.mean_ratio(test, ref) == pytest.approx(0.5)
    zero = np.zeros((1, 1, 3))
    assert M.mean_ratio(zero, zero) == 1.0
    assert M.mean_ratio(ref, zero) == math.inf


# --------------------------------------------------------------------------- check_pair


def test_check_pair_size_mismatch():
    with pytest.raises(MetricError, match=r"size mismatch: test is 5x4, reference is 6x4"):
        M.check_pair(np.zeros((4, 5, 3)), np.zeros((4, 6, 3)))
    with pytest.raises(MetricError, match=r"size mismatch"):
        M.relmse(np.zeros((4, 5, 3)), np.zeros((4, 6, 3)))


def test_check_pair_bad_shape():
    with pytest.raises(MetricError, match=r"must have shape \(H, W, 3\), got \(4, 4\)"):
        M.check_pair(np.zeros((4, 4)), np.zeros((4, 4, 3)))
    with pytest.raises(MetricError, match=r"reference image must have shape"):
        M.check_pair(np.zeros((4, 4, 3)), np.zeros((4, 4, 4)))


def test_check_pair_nonfinite():
    ref = np.ones((4, 5, 3), dtype=np.float32)
    test = ref.copy()
    test[2, 3, 1] = np.nan
    test[3, 0, 0] = np.inf
    with pytest.raises(MetricError) as info:
        M.check_pair(test, ref)
    msg = str(info.value)
    assert "\n" not in msg
    assert "test image has 2 non-finite pixel(s)" in msg
    assert "first at x=3, y=2" in msg and "nan" in msg
    with pytest.raises(MetricError, match=r"reference image has 1 non-finite"):
        M.check_pair(ref, np.where(test == np.inf, 1, test))
    with pytest.raises(MetricError, match="non-finite"):
        M.compute_all(test, ref)


def test_metric_error_is_value_error():
    assert issubclass(MetricError, ValueError)


# --------------------------------------------------------------------------- properties

_img = arrays(np.float64, (2, 3, 3), elements=st.floats(0, 100, allow_nan=False, width=32))


@settings(max_examples=40, deadline=None)
@given(_img, _img)
def test_cheap_metric_properties(a, b):
    assert M.relmse(a, b) >= 0
    assert M.rmse(a, b) == pytest.approx(M.rmse(b, a))
    s = M.smape(a, b)
    assert 0 <= s <= 1 and s == pytest.approx(M.smape(b, a))
    assert M.relmse(a, a) == 0 and M.smape(a, a) == 0
