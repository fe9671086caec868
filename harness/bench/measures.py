"""The measures by row kind, one module each: the registry the bench runner looks a point's
kind up in (an experiment's `kind`, harness.bench.schema's KINDS, names the same kinds), and
the preloads it runs before the points (kernels compiled in parallel)."""
from __future__ import annotations

from harness.bench.build import measure_build
from harness.bench.kernels import measure_kernels
from harness.bench.mitsuba import measure_mitsuba_rays
from harness.bench.photons import measure_photons
from harness.bench.rays import measure_rays, preload_kernels

__all__ = ["MEASURES", "PRELOADS"]

MEASURES = {"rays": measure_rays, "photons": measure_photons, "mitsuba-rays": measure_mitsuba_rays,
            "kernels": measure_kernels, "build": measure_build}

PRELOADS = {"rays": preload_kernels}  # by point kind: the runner calls it before the points run
