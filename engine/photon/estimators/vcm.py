"""`vcm`, `bdpt`, `bpm`, `lt`: vertex connection and merging and its special cases.

Vertex connection and merging (Georgiev, Krivanek, Davidovic, Slusallek 2012; the same as
Hachisuka, Pantaleoni and Jensen 2012's unified path sampling) combines bidirectional path
tracing's connections with photon mapping's merging by multiple importance sampling: it
converges like bidirectional path tracing where a connection can sample a path, and like
progressive photon mapping where only merging can (caustics seen through glass). Each is an
estimator of render_photonmap with its own pass runner (engine/photon/vcm: light subpaths,
camera subpaths, the light vertices indexed for merging by --photon-index):

  vcm   every technique: camera subpaths hitting lights, next-event estimation, connections
        to the vertices of a light subpath, light tracing to the camera, merging
  bdpt  connections only (bidirectional path tracing; unbiased)
  bpm   merging only (bidirectional photon mapping: merges at every camera vertex, weighed
        against each other and the camera subpath's own light hits)
  lt    light tracing: light subpaths connected to the camera, every weight 1 (unbiased; what
        light tracing cannot sample, the lights seen directly, comes from the camera rays)

`photons` are the light subpaths (photons / passes a pass, N_L), `spp` the camera subpaths per
pixel and pass, `radius` the first merging radius (shrinking with alpha from pass to pass, as
progressive photon mapping's), `max_depth` and `rr_depth` as for the photon estimators.
`heuristic`: the MIS heuristic, power (beta 2, Georgiev et al.'s) or balance (SmallVCM's).
They render in every kernel layout of the traversal strategy (uber: the walks inside the path
kernels; split, multipass, wavefront: the subpaths cut at every ray, engine/photon/vcm/wavefront.py),
from point, spot, projector, directional, area and environment lights (constant or a map:
engine/photon/vcm/lights.py), through a perspective, thin-lens (light tracing through a
uniform point of its aperture) or orthographic camera (no light tracing: `lt` is refused); anything
else is refused (a layout the strategy does not run in by the pass runner, which knows the strategy).
"""
from __future__ import annotations

from dataclasses import dataclass

from ...errors import PhotonbenchError
from .registry import Estimator, EstimatorParams, register

HEURISTICS = ("power", "balance")


@dataclass(frozen=True)
class VcmParams(EstimatorParams):
    heuristic: str = "power"  # MIS heuristic: power (beta 2) or balance

    def check(self):
        if self.heuristic not in HEURISTICS:
            raise ValueError(f"heuristic must be one of {', '.join(HEURISTICS)} (got {self.heuristic!r})")


class Bidirectional(Estimator):
    """The bidirectional estimators: their own pass runner (engine/photon/vcm/runner.py)."""
    Params = VcmParams
    bidirectional = True
    technique = ""
    merges = False

    @classmethod
    def check(cls, pm, params):
        if pm.progressive:
            raise PhotonbenchError(f"photon mapping: {cls.name} shrinks its merging radius itself (alpha); "
                                   f"--progressive is for the photon-map estimators")

    @classmethod
    def pass_radii(cls, pm, r0: float) -> list[float]:
        return pm.radii(r0, progressive=cls.merges)


# Default merging radii over the photon maps' default (radius_factor x diagonal / sqrt(photons
# a pass)), measured on the CPU (cornell-glass and cornell-box, 64x64, 16K light subpaths x 2
# spp x 8 passes, relMSE against the 16K-spp references): vcm 0.0067 / 0.0054 at 0.1-0.2x
# against 0.016 / 0.012 at 1x (merging there blurs what connections sample well); bpm 0.013
# at 0.5x against 0.016 at 1x on cornell-glass.
@register
class Vcm(Bidirectional):
    name = technique = "vcm"
    merges = True
    radius_scale = 0.15


@register
class Bdpt(Bidirectional):
    name = technique = "bdpt"


@register
class Bpm(Bidirectional):
    name = technique = "bpm"
    merges = True
    radius_scale = 0.5


@register
class LightTracing(Bidirectional):
    name = technique = "lt"
