"""Photon mapping (paper sections 3-6), one module per stage:

  record.py     the photon record (56 bytes, structure of arrays) and the photon block
  emission.py   lights chosen by power, photons emitted in coherent groups
  tracing.py    one segment per photon in flight, diffuse / specular bounces
  eye.py        eye rays through specular chains to visible points
  index/        photon indexes by name: kd-cells (the paper's), hashgrid (Warp's)
  gather.py     the photon test of a fixed-radius gather
  bsdf.py       surfaces and scattering functions (Mitsuba's formulas)
  estimators/   radiance estimators by name: direct-vis (the paper's), nee, final-gather, sppm,
                and the bidirectional vcm, bdpt, bpm, lt
  vcm/          vertex connection and merging: lights with their densities, the subpath
                kernels, one device's passes (the bidirectional estimators' pass runner)
  images.py     pass images summed into the image
  seeds.py      the random streams of a render
  mapper.py     parameters, passes, blocks, devices: render_photonmap

The public names below load lazily (engine.direct imports bsdf.py, and mapper.py imports
engine.direct's light sampling).
"""
from __future__ import annotations

import importlib

_PUBLIC = {
    "mapper": ("PhotonParams", "render_photonmap", "add_photon_args", "params_from_args", "photon_tracers",
               "parse_count", "parse_bytes", "min_memory_budget", "check_max_depth", "frame_stats",
               "sum_in_pass_order", "STAGES"),
    "record": ("PHOTON_BYTES", "PHOTON_FIELDS", "WORK_BYTES", "GROUP_SIZE", "PhotonBlock"),
    "emission": ("light_powers", "total_power", "upload_lights", "emit_photons"),
    "index": ("INDEXES", "get_index"),
    "estimators": ("ESTIMATORS", "get_estimator", "estimator_params"),
}
_WHERE = {name: mod for mod, names in _PUBLIC.items() for name in names}
__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
