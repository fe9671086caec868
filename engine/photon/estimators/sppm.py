"""`sppm`: stochastic progressive photon mapping (Hachisuka & Jensen 2009).

Every pass re-traces the eye samples with new jitter (the visible points move within their
pixel and through glass by the Fresnel choice) and emits a fresh set of photons. Each eye
sample slot i (spp per pixel) keeps its own statistics: radius R_i (R_0: the render's radius),
photon count N_i and unnormalised flux tau_i. After pass k, whose photons found M photons of
flux Phi at the slot's visible point within R_i,

    N' = N + alpha M,   R'^2 = R^2 N' / (N + M),   tau' = (tau + Phi) R'^2 / R^2,

and the slot's radiance is its direct part (emission seen, and with `nee` the direct light of
shadow rays, averaged over the passes) plus tau / (N_e pi R^2), N_e the photons emitted so far.
Radii shrink only where photons arrive, so bright regions sharpen first; bias and variance
both vanish. `alpha` is the render's (--alpha, default 2/3). nee = true (default, as pbrt's
SPPM): direct light by shadow rays (estimators/nee.py), photons only after a bounce; false:
every photon is gathered (direct light from the photons too).

The statistics stay on one device from pass to pass: sppm renders on one device, not on
several (--device all) or a Ray cluster. The photon index's cells follow the radius that the
global-radius progressive mode would have (R_0 shrunk by (k + alpha) / (k + 1) per pass), a
guess at the typical R_i: any radius is gathered correctly with any cells.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from ...errors import PhotonbenchError
from ..eye import pixel_slot
from ..index.base import MapSpec
from ..record import ALL_CLASSES, class_mask
from .nee import ShadowRays, check_light_samples
from .registry import Estimator, EstimatorParams, register


@wp.kernel
def sppm_reset(r0: float, radius: wp.array(dtype=wp.float32), count: wp.array(dtype=wp.float32),
               tau: wp.array(dtype=wp.vec3d), direct: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    radius[i] = r0
    count[i] = 0.0
    tau[i] = wp.vec3d()
    direct[i] = wp.vec3d()


@wp.kernel
def sppm_update(alpha: float, photons: float, vp_acc: wp.array(dtype=wp.vec3), found: wp.array(dtype=wp.int32),
                flux: wp.array(dtype=wp.vec3), radius: wp.array(dtype=wp.float32),
                count: wp.array(dtype=wp.float32), tau: wp.array(dtype=wp.vec3d),
                direct: wp.array(dtype=wp.vec3d)):
    """After a pass: the direct part summed, then the radius, count and flux update."""
    i = wp.tid()
    e = vp_acc[i]
    direct[i] = direct[i] + wp.vec3d(wp.float64(e[0]), wp.float64(e[1]), wp.float64(e[2]))
    m = found[i]
    if m > 0:
        n = count[i]
        n_new = n + alpha * float(m)
        ratio = n_new / (n + float(m))              # R'^2 / R^2
        phi = flux[i] * photons                     # photon powers are Phi_light / photons of the pass
        t = tau[i] + wp.vec3d(wp.float64(phi[0]), wp.float64(phi[1]), wp.float64(phi[2]))
        tau[i] = t * wp.float64(ratio)
        radius[i] = radius[i] * wp.sqrt(ratio)
        count[i] = n_new


@wp.kernel
def resolve_sppm(direct: wp.array(dtype=wp.vec3d), tau: wp.array(dtype=wp.vec3d),
                 radius: wp.array(dtype=wp.float32), spp: int, width: int, passes: float, emitted: float,
                 out: wp.array(dtype=wp.vec3)):
    p = wp.tid()
    j = pixel_slot(p % width, p // width, width)
    s = wp.vec3d()
    for k in range(spp):
        i = j * spp + k
        r = wp.float64(radius[i])
        s += direct[i] / wp.float64(passes)
        if emitted > 0.0:
            s += tau[i] / (wp.float64(emitted) * wp.float64(wp.pi) * r * r)
    s = s / wp.float64(spp)
    out[p] = wp.vec3(wp.float32(s[0]), wp.float32(s[1]), wp.float32(s[2]))


@dataclass(frozen=True)
class SppmParams(EstimatorParams):
    nee: bool = True               # direct light by shadow rays, photons after a bounce (pbrt's SPPM)
    light_samples: int = 1         # nee: area-light (and environment) shadow rays per visible point
    mis: bool = True               # nee: and one BSDF sample, MIS-weighted (nee.ShadowRays)

    def check(self):
        check_light_samples(self.light_samples)


@register
class Sppm(Estimator):
    name = "sppm"
    Params = SppmParams
    stateful = True

    @classmethod
    def check(cls, pm, params):
        if pm.progressive:
            raise PhotonbenchError("photon mapping: sppm shrinks its own per-pixel radii; --progressive "
                                   "(one global radius) is for the other estimators")

    @classmethod
    def pass_radii(cls, pm, r0: float) -> list[float]:
        return pm.radii(r0, progressive=True)  # the cells' radius per pass (see above)

    def setup(self, runner):
        n, dev = runner.vp.n, runner.device
        self.radius = wp.empty(n, dtype=wp.float32, device=dev)
        self.count = wp.empty(n, dtype=wp.float32, device=dev)
        self.tau = wp.empty(n, dtype=wp.vec3d, device=dev)
        self.direct = wp.empty(n, dtype=wp.vec3d, device=dev)
        self.found = wp.empty(n, dtype=wp.int32, device=dev)
        self.flux = wp.empty(n, dtype=wp.vec3, device=dev)
        self.shadow = ShadowRays(runner, n, self.params.light_samples, self.params.mis) if self.params.nee else None
        self.passes = 0
        self.emitted = 0

    def eye(self, runner, seed: int):
        k, _, _, r0 = runner.pass_info
        if k == 0:  # a new frame: fresh statistics
            runner.launch(sppm_reset, runner.vp.n, [float(r0), self.radius, self.count, self.tau, self.direct])
            self.passes = 0
            self.emitted = 0
        runner.trace_eye(seed)
        if self.shadow is not None:
            self.shadow.add_direct(runner.vp)
        self.found.zero_()
        self.flux.zero_()

    def kernels(self, runner) -> list:
        return [sppm_update, *([*self.shadow.kernels(), *runner.ray_kernels("any")] if self.params.nee else [])]

    def maps(self, radius: float, base: float) -> list[MapSpec]:
        classes = class_mask("caustic", "indirect") if self.params.nee else ALL_CLASSES
        return [MapSpec("global", classes, radius, base)]

    def gather(self, runner, radius: float):
        runner.index.gather_counted(runner.vp, self.radius, self.found, self.flux, runner.block, 0)

    def resolve(self, runner):
        _, n_photons, _, _ = runner.pass_info
        emitted = n_photons if runner.photon_segments() >= 1 else 0
        runner.launch(sppm_update, runner.vp.n, [
            float(runner.params.alpha), float(n_photons), runner.vp.acc, self.found, self.flux, self.radius,
            self.count, self.tau, self.direct])
        self.passes += 1
        self.emitted += emitted

    def final_image(self, runner):
        cam = runner.tracer.scene.camera
        runner.launch(resolve_sppm, runner.pixels, [
            self.direct, self.tau, self.radius, runner.params.spp, cam.width, float(self.passes),
            float(self.emitted), runner.img])

    def stats(self) -> dict:
        """Per-slot radii where photons have arrived (the others still have R_0)."""
        r = self.radius.numpy()[self.count.numpy() > 0]
        if not len(r):
            return dict(sppm_radius_mean=float("nan"), sppm_radius_min=float("nan"))
        return dict(sppm_radius_mean=float(np.mean(r)), sppm_radius_min=float(np.min(r)))
