"""Radiance estimators, selected by name; importing this package registers every one of them."""
from . import direct_vis, final_gather, nee, sppm, vcm  # noqa: F401  (each registers itself)
from .registry import ESTIMATORS, Estimator, estimator_params, get_estimator, names  # noqa: F401
