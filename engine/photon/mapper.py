"""The photon mapper (paper sections 3-6): parameters, passes, blocks, devices, estimators.

A render is `passes` passes; pass k emits its share of the photons (photons / passes) with
seeds that depend on (seed, k) only, in blocks sized to `memory_budget`; each block is traced
generation by generation and gathered after every generation into the pass's visible points
(engine/photon/: emission, tracing, index, gather, eye). The image is the mean of the per-pass estimates,
with a fixed radius, or with the radius of progressive photon mapping (Knaus & Zwicker 2011,
"Progressive photon mapping: a probabilistic approach"): r_{i+1}^2 = r_i^2 (i + alpha) / (i + 1),
i = 1, 2, ... the pass number, so the average's bias and variance both vanish.
Several tracers on different devices share the passes round robin (paper section 5: a Tesla
cluster "simply"); per-pass images are summed on the host in pass order, so the result
equals the single-device one (one device sums on the device, in the same order and float64).
Photon and eye rays use the tracer's traversal algorithm in the chosen kernel layout: the
uber layout walks inside the photon and eye kernels; split and multipass get the segments as
rays, trace them with their own kernels and hand the hits back (the same image, bit for bit,
on the CPU).
What the passes estimate is the estimator's (engine/photon/estimators, by name: direct-vis,
the paper's and the default; nee; final-gather; sppm): its gather points, shadow and gather
rays, photon maps and image; photon tracing, indexes and gathers are the same for all. The
bidirectional estimators (vcm, bdpt, bpm, lt) bring their own pass runner
(engine/photon/vcm/runner.py), which the passes, devices and cluster drive the same way.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import re
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from ..errors import PhotonbenchError, check_params, unknown
from ..materials import ANISOTROPIC, TEXTURED
from ..launcher import Launcher
from ..timing import StageTimer
from ..traversal.common import make_side
from ..traversal.cutout import trace_cutouts
from .bsdf import non_lambertian, upload_surfaces
from .emission import emit_photons, total_power, upload_lights
from .estimators import ESTIMATORS, estimator_params, get_estimator
from .eye import (EYE_MAX_SEGMENTS, EyePath, VisiblePoints, eye_advance_kernel, eye_begin, eye_end, eye_flags, eye_kernel,
                  resolve_pixels, tiled_pixels)
from .images import STAGES, PassSum, accumulate_image, sum_in_pass_order  # noqa: F401  (sum_in_pass_order: public)
from .index import INDEXES, get_index
from .index.base import MAX_MAPS
from .record import CLASS_NAMES, GROUP_SIZE, PHOTON_BYTES, UNLIMITED, WORK_BYTES, PhotonBlock, permute_records
from .seeds import BOUNCE, BOUNCE_GROUP, EMIT, EMIT_SEQUENCE, EYE, EYE_SEQUENCE, WHOLE_RENDER, mix as _mix
from .tracing import apply_hits_kernel, bounce_kernel, photon_rays, trace_kernel
from .vcm.runner import BidirectionalRunner

log = logging.getLogger("photonbench")

PHOTON_GROUPS = ("coherent", "independent")
_SUFFIX = {"": 1, "k": 10 ** 3, "m": 10 ** 6, "g": 10 ** 9}
_BYTE_SUFFIX = {"": 1, "k": 2 ** 10, "m": 2 ** 20, "g": 2 ** 30}


def parse_count(value, what: str = "photons") -> int:
    """260000, "260K", "1M", "2.5M", "70M", "1e6" -> int (K, M, G are powers of 1000)."""
    if isinstance(value, bool):
        raise PhotonbenchError(f"{what}: expected a count, got {value!r}")
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, float) and value.is_integer():
        return int(value)
    m = re.fullmatch(r"\s*([-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)\s*([kKmMgG]?)\s*", str(value).replace("_", ""))
    if not m:
        raise PhotonbenchError(f'{what}: "{value}" is not a count (e.g. 260000, 260K, 1M, 70M)')
    n = float(m.group(1)) * _SUFFIX[m.group(2).lower()]
    if not n.is_integer():
        raise PhotonbenchError(f'{what}: "{value}" is not a whole number')
    return int(n)


def parse_bytes(value, what: str = "memory_budget") -> int:
    """1048576, "256M", "256MiB", "1G" -> bytes (K, M, G are powers of 1024)."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return int(value)
    m = re.fullmatch(r"\s*(\d+(?:\.\d*)?)\s*([kKmMgG]?)(?:i?B)?\s*", str(value))
    if not m:
        raise PhotonbenchError(f'{what}: "{value}" is not a size in bytes (e.g. 268435456, 256M, 1G)')
    return int(float(m.group(1)) * _BYTE_SUFFIX[m.group(2).lower()])


@dataclass
class PhotonParams:
    """Every photon-mapping parameter and its default."""
    photons: int = 1_000_000        # photons per image, over all passes ("260K", "1M", "70M")
    passes: int = 1                 # photons_per_pass = photons / passes
    radius: float | None = None     # gather radius; None: radius_factor * scene diagonal / sqrt(photons_per_pass)
    radius_factor: float = 4.0      # ~50 photons per gather on the Cornell box's walls
    max_depth: int | None = None    # Mitsuba's max_depth (segments, camera's included; -1 unlimited); None: the scene's
    progressive: bool = False       # shrink the radius per pass (Knaus & Zwicker 2011)
    alpha: float = 2.0 / 3.0        # progressive and sppm: fraction of photons kept per pass
    estimator: str = "direct-vis"   # radiance estimator (engine/photon/estimators): direct-vis | nee | final-gather | sppm | vcm | bdpt | bpm | lt
    estimator_params: dict | None = None  # the estimator's own parameters (its Params dataclass), e.g. {gather_rays = 16}
    photon_index: str = "kd-cells"  # kd-cells (the paper's) | hashgrid (wp.HashGrid)
    cell_factor: float = 1.0        # photon-index cell edge / gather radius ("comparable to the radius")
    cut_factor: float = 16.0        # kd-cells: subtrees within cut_factor cells become one grid leaf (0: the tree's leaves, the paper)
    photon_groups: str = "coherent"  # coherent: groups of 32 share a sample (paper section 3) | independent
    layout: str = "uber"            # kernel layout of the photon and eye rays (engine/layouts)
    cone_angle: float = 0.05        # coherent groups: spread of a group's directions, radians
    rr_depth: int = 3               # Russian roulette from this many photon segments on
    seed: int = 0
    spp: int = 4                    # eye samples per pixel (box filter)
    memory_budget: int = 256 * 2 ** 20  # bytes for a block of photons (WORK_BYTES each)

    def __post_init__(self):
        def bad(msg):
            raise PhotonbenchError(f"photon mapping: {msg}")
        self.photons = parse_count(self.photons)
        self.memory_budget = parse_bytes(self.memory_budget)
        for name in ("passes", "rr_depth", "seed", "spp"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                bad(f"{name} must be an integer, got {v!r}")
            setattr(self, name, int(v))
        if self.photons <= 0:
            bad(f"photons must be > 0 (got {self.photons})")
        if self.passes <= 0:
            bad(f"passes must be > 0 (got {self.passes})")
        if self.passes > self.photons:
            bad(f"passes ({self.passes}) cannot exceed photons ({self.photons})")
        if -(-self.photons // self.passes) >= 2 ** 31:
            bad(f"at most 2^31 - 1 photons per pass (photon ids are int32); use more passes")
        if self.radius is not None:
            self.radius = float(self.radius)
            if not math.isfinite(self.radius) or self.radius <= 0:
                bad(f"radius must be > 0 (got {self.radius:g})")
        if not self.radius_factor > 0:
            bad(f"radius_factor must be > 0 (got {self.radius_factor})")
        if self.max_depth is not None:
            if isinstance(self.max_depth, bool) or int(self.max_depth) != self.max_depth:
                bad(f"max_depth must be an integer, got {self.max_depth!r}")
            self.max_depth = int(self.max_depth)
            check_max_depth(self.max_depth)
        self.progressive = bool(self.progressive)
        self.alpha = float(self.alpha)
        if not 0.0 < self.alpha < 1.0:
            bad(f"alpha must be in (0, 1) (got {self.alpha:g})")
        if self.photon_index not in INDEXES:
            raise unknown("photon index", self.photon_index, INDEXES)
        from ..layouts import names as layout_names
        if self.layout not in layout_names():
            raise unknown("layout", self.layout, layout_names())
        if self.photon_groups not in PHOTON_GROUPS:
            raise unknown("photon grouping", self.photon_groups, PHOTON_GROUPS)
        self.cell_factor = float(self.cell_factor)
        if not (math.isfinite(self.cell_factor) and 0.25 <= self.cell_factor <= 16):
            bad(f"cell_factor must be in [0.25, 16] (got {self.cell_factor:g})")
        self.cut_factor = float(self.cut_factor)
        if not (math.isfinite(self.cut_factor) and 0.0 <= self.cut_factor <= 1024):
            bad(f"cut_factor must be in [0, 1024] (got {self.cut_factor:g})")
        self.cone_angle = float(self.cone_angle)
        if not 0.0 <= self.cone_angle <= math.pi:
            bad(f"cone_angle must be in [0, pi] (got {self.cone_angle:g})")
        if self.rr_depth < 1:
            bad(f"rr_depth must be >= 1 (got {self.rr_depth})")
        if self.spp < 1:
            bad(f"spp must be >= 1 (got {self.spp})")
        if not 0 <= self.seed < 2 ** 31:
            bad(f"seed must be in [0, 2^31) (got {self.seed})")
        if self.memory_budget < min_memory_budget():
            bad(f"memory_budget {self.memory_budget} bytes is too small for one block "
                f"(at least {min_memory_budget()} bytes: {GROUP_SIZE} photons x {WORK_BYTES} bytes)")
        if self.estimator_params is not None and not isinstance(self.estimator_params, dict):
            bad(f"estimator_params must be a table of parameters, got {self.estimator_params!r}")
        est = estimator_params(self.estimator, self.estimator_params)  # unknown names and bad values fail here
        ESTIMATORS[self.estimator].check(self, est)

    @classmethod
    def from_params(cls, d: dict | None) -> "PhotonParams":
        return cls(**check_params(cls, d, "photon mapping"))

    def replace(self, **kw) -> "PhotonParams":
        return dataclasses.replace(self, **kw)

    def estimator_config(self):
        """The estimator's Params (a frozen dataclass with every default filled in)."""
        return estimator_params(self.estimator, self.estimator_params)

    # -- derived quantities -----------------------------------------------------------------
    def pass_photons(self) -> list[int]:
        """Photons of each pass: photons / passes, the remainder spread over the first passes."""
        q, r = divmod(self.photons, self.passes)
        return [q + (k < r) for k in range(self.passes)]

    def block_photons(self) -> int:
        """Photons per block: the memory budget over WORK_BYTES, in whole groups of 32."""
        return (self.memory_budget // WORK_BYTES) // GROUP_SIZE * GROUP_SIZE

    def default_radius(self, scene) -> float:
        """radius_factor x the scene's diagonal / sqrt(photons per pass), times the estimator's
        radius_scale (vcm merges at a fraction of a photon map's radius)."""
        diag = float(np.linalg.norm(scene.bounds[1].astype(np.float64) - scene.bounds[0]))
        scale = ESTIMATORS[self.estimator].radius_scale
        return self.radius_factor * scale * diag / math.sqrt(max(self.pass_photons()))

    def radii(self, r0: float, progressive: bool | None = None) -> list[float]:
        """Gather radius of every pass: fixed, or shrinking (progressive)."""
        shrink = self.progressive if progressive is None else progressive
        out = [r0]
        for k in range(1, self.passes):
            r = out[-1]
            out.append(r * math.sqrt((k + self.alpha) / (k + 1)) if shrink else r)
        return out

    def pass_radii(self, r0: float) -> list[float]:
        """Gather radius of every pass, as the estimator has it."""
        return ESTIMATORS[self.estimator].pass_radii(self, r0)


def min_memory_budget() -> int:
    return GROUP_SIZE * WORK_BYTES


def check_max_depth(d: int):
    if d != -1 and d < 1:
        raise PhotonbenchError(f"photon mapping: max_depth must be >= 1 or -1 (unlimited), got {d}")




def runner_for(tracer, params: PhotonParams, max_depth: int, block_photons: int) -> "_PassRunner":
    """The tracer's pass runner, reused across frames: buffers, uploads and the kd-cell layout
    are made once per (index, spp, block size, depth), not per frame (section 4: the index is
    "built once for given geometry"); counters and timers restart every frame."""
    cache = tracer.__dict__.setdefault("_photon_runners", {})
    key = (params.photon_index, params.cell_factor, params.cut_factor, params.spp, block_photons, max_depth,
           params.layout, params.estimator, params.estimator_config())
    r = cache.get(key)
    if r is None:
        cls = BidirectionalRunner if ESTIMATORS[params.estimator].bidirectional else _PassRunner
        r = cache[key] = cls(tracer, params, max_depth, block_photons)
    r.params = params
    r.timer.reset()
    r.counts = {k: 0 for k in r.counts}
    r.side.rays.zero_()
    r.stored.zero_()
    return r


class _PassRunner(PassSum):
    """One device's buffers and kernels; renders whole passes."""

    def __init__(self, tracer, params: PhotonParams, max_depth: int, block_photons: int):
        self.tracer = tracer
        self.params = params
        self.max_depth = max_depth
        self.device = dev = tracer.device
        scene = tracer.scene
        cam = scene.camera
        self.pixels = cam.width * cam.height
        self.rr_power_total = total_power(scene)
        self.walk = walk = tracer.walk("closest")
        kinds = non_lambertian(scene)
        self.k_trace = trace_kernel(walk, bool(kinds))
        self.k_apply_hits = apply_hits_kernel(bool(kinds))
        self.k_bounce = bounce_kernel(kinds)
        self.eye_flags = eye_flags(scene)
        self.k_eye = eye_kernel(walk, *self.eye_flags)
        self.k_advance = eye_advance_kernel(*self.eye_flags)
        # Split and multipass: photon and eye segments become rays that the layout traces
        # (its own kernels), between kernels that set them up and apply the hits.
        self.layout = None
        self.no_timer = StageTimer(dev, enabled=False)
        if params.layout != "uber":
            from ..layouts import strategy_layout
            self.layout = strategy_layout(tracer.strategy, params.layout)
            n_rays = max(block_photons, tiled_pixels(cam.width, cam.height) * params.spp)
            self.ray_o = wp.empty(n_rays, dtype=wp.vec3, device=dev)
            self.ray_d = wp.empty(n_rays, dtype=wp.vec3, device=dev)
            self.ray_tmax = wp.empty(n_rays, dtype=wp.float32, device=dev)
            self.eye_paths = wp.empty(tiled_pixels(cam.width, cam.height) * params.spp, dtype=EyePath, device=dev)
            self.eye_active = wp.zeros(1, dtype=wp.int32, device=dev)
        self.sf = upload_surfaces(scene, dev)
        self.lights = upload_lights(scene, dev)
        self.block = PhotonBlock(block_photons, dev)
        self.index = get_index(params.photon_index, tracer, params.cell_factor, params.cut_factor)
        # some BSDF is textured or anisotropic: visible points keep their uv and tangent (eye.VisiblePoints)
        self.point_surface = TEXTURED in kinds or ANISOTROPIC in kinds
        self.vp = VisiblePoints(tiled_pixels(cam.width, cam.height) * params.spp, dev, self.sf.bsdf,
                                self.point_surface)
        self.img = wp.empty(self.pixels, dtype=wp.vec3, device=dev)
        self.side = make_side(1, False, 0, dev)
        self.cam = cam.warp_params()
        self.acc = None  # float64 sum of the pass images (one device, several passes)
        self.stored = wp.zeros(1 + MAX_MAPS, dtype=wp.int64, device=dev)  # photons stored (in any map, per map), on the device
        self.timer = StageTimer(dev)  # CUDA events on a GPU: no host synchronisation between stages
        self.launch = Launcher(dev)  # every launch of a pass, recorded (engine/launcher.py)
        self.counts = dict(photons_emitted=0, blocks=0, generations=0)
        self.pass_info = (0, 0, 0.0, 0.0)  # (pass, photons, radius, first radius) of the pass being rendered
        self.estimator = get_estimator(params.estimator, params.estimator_params)
        self.estimator.setup(self)

    def compile(self) -> float:
        """Load (compile) every module a pass uses, so that no stage of the first frame times a compile."""
        t0 = time.perf_counter()
        kernels = (self.k_trace, self.k_eye, emit_photons, self.k_bounce, permute_records, resolve_pixels,
                   accumulate_image, *self.index.kernels, *self.estimator.kernels(self),
                   *([self.k_advance, self.k_apply_hits] if self.layout is not None else []))
        for k in kernels:
            wp.load_module(k.module, device=self.device)
        return time.perf_counter() - t0

    def _stage(self, name: str):
        return self.timer.stage(name)

    def times(self) -> dict[str, float]:
        """Seconds per stage of this frame (synchronises)."""
        ms = self.timer.ms()
        return {name: ms.get(name, 0.0) * 1e-3 for name in STAGES}

    # -- what the estimators call (engine/photon/estimators) ---------------------------------
    def render_seed(self, purpose: int) -> int:
        """The seed of a stream of the whole render (the same in every pass): from this render's
        parameters, as the runner serves every render of its configuration (_runner)."""
        return _mix(self.params.seed, WHOLE_RENDER, purpose)

    def trace_eye(self, pass_seed: int):
        """The pass's eye samples to their visible points (self.vp), in the runner's layout."""
        vp, seed = self.vp, _mix(pass_seed, EYE)
        k, seq_seed = self.pass_info[0], self.render_seed(EYE_SEQUENCE)
        if self.layout is None:
            self.launch(self.k_eye, vp.n, [
                self.tracer.accel, self.sf, self.cam, self.side, self.params.spp, seed, k, seq_seed,
                self.max_depth, vp.pos, vp.nrm, vp.wo, vp.weight, vp.max_seg, vp.acc, vp.surf])
        else:
            n = vp.n
            o, d, tm = self.ray_o[:n], self.ray_d[:n], self.ray_tmax[:n]
            self.launch(eye_begin, n, [self.cam, self.params.spp, seed, k, seq_seed, self.eye_paths, o, d, tm])
            self.follow_in_layout(self.eye_paths, o, d, tm, vp)

    def follow_in_layout(self, paths, o, d, tm, points):
        """Split and multipass: paths (EyePath, first rays in o, d, tm) through their specular
        chains, segment by segment in the layout's kernels, to the diffuse hits in points."""
        n = points.n
        for _ in range(EYE_MAX_SEGMENTS):
            t, prim = trace_cutouts(self.layout, self.tracer, o, d, tm, "closest", self.no_timer)
            self.eye_active.zero_()
            self.launch(self.k_advance, n, [self.tracer.accel, self.sf, self.side, self.max_depth, paths, t, prim, o,
                                         d, tm, self.eye_active])
            if int(self.eye_active.numpy()[0]) == 0:
                break
        self.launch(eye_end, n, [paths, points.pos, points.nrm, points.wo, points.weight, points.max_seg, points.acc,
                                 points.surf])

    def trace_rays(self, o, d, tm, kind: str):
        """Ray arrays (shadow rays: kind 'any') through the runner's layout: (t, prim)."""
        return trace_cutouts(self._ray_layout(), self.tracer, o, d, tm, kind, self.no_timer)

    def _ray_layout(self):
        if self.layout is None:
            from ..layouts import get_layout
            self.layout_uber = getattr(self, "layout_uber", None) or get_layout("uber")
            return self.layout_uber
        return self.layout

    def ray_kernels(self, kind: str) -> list:
        """The uber layout's kernel for ray arrays of this kind (trace_rays), to load up front."""
        if self.layout is not None:
            return []
        from ..layouts.uber import rays_kernel
        lay = self._ray_layout()
        return [rays_kernel(self.tracer.strategy.walk(kind, False), lay.params.compile_key())]

    def resolve_visible_points(self):
        """self.img = the mean of every pixel's visible points' acc."""
        self.launch(resolve_pixels, self.pixels, [self.vp.acc, self.params.spp, self.tracer.scene.camera.width,
                                                  self.img])

    def photon_segments(self) -> int:
        """The most segments a photon path may have (0: no photons at this max_depth)."""
        return self.max_depth - 1

    def _photons_in_layout(self, n: int):
        b = self.block
        o, d, tm = self.ray_o[:n], self.ray_d[:n], self.ray_tmax[:n]
        self.launch(photon_rays, n, [b.pos, b.dir, b.flags, o, d, tm])
        t, prim = trace_cutouts(self.layout, self.tracer, o, d, tm, "closest", self.no_timer)
        self.launch(self.k_apply_hits, n, [self.tracer.accel, self.sf, self.side, o, d, t, prim, b.pos, b.power,
                                           b.prim, b.flags])

    def run_pass(self, k: int, n_photons: int, radius: float, radius_base: float) -> wp.array:
        """Render pass k into self.img (on the device)."""
        p = self.params
        est = self.estimator
        self.pass_info = (k, n_photons, radius, radius_base)
        seed = _mix(p.seed, k)
        coherent = int(p.photon_groups == "coherent")
        # Emission samples: pass k's units (groups, or photons) are points k * stride ... of the
        # render's R3 sequence (engine/photon/emission.py), so the passes together spread them;
        # the stride is the largest pass's units (the first passes carry the remainder).
        most = -(-p.photons // p.passes)
        seq_first = (k * (-(-most // GROUP_SIZE) if coherent else most)) % (1 << 32)  # a uint32
        max_seg = self.photon_segments()  # a photon path leaves at least one segment to the eye
        block, index, sf, accel = self.block, self.index, self.sf, self.tracer.accel
        # Every launch names its device: wp.ScopedDevice sets a process-wide default, and the
        # passes of several devices run in threads.
        with self._stage("eye_s"):
            est.eye(self, seed)
        with self._stage("index_s"):
            index.set_maps(est.maps(radius, radius_base))
        rr_power = self.rr_power_total / n_photons
        for start in range(0, n_photons if max_seg >= 1 else 0, block.capacity):
            n = min(block.capacity, n_photons - start)
            self.counts["blocks"] += 1
            self.counts["photons_emitted"] += n
            with self._stage("emit_s"):
                self.launch(emit_photons, n, [
                    self.lights, accel, sf, start, _mix(seed, EMIT), seq_first, self.render_seed(EMIT_SEQUENCE),
                    coherent, p.cone_angle, 1.0 / n_photons, block.pos, block.dir, block.power, block.prim, block.flags,
                    block.id])
            seg = 1
            while True:  # one generation: trace a segment, index, gather, bounce the survivors
                self.counts["generations"] += 1
                with self._stage("trace_s"):
                    if self.layout is None:
                        self.launch(self.k_trace, n, [accel, sf, self.side, block.pos, block.dir, block.power,
                                                      block.prim, block.flags])
                    else:
                        self._photons_in_layout(n)
                last = seg + 1 > max_seg
                with self._stage("index_s"):
                    index.build(block, n, self.stored, last)
                with self._stage("gather_s"):
                    est.gather(self, radius)
                if last:
                    break
                if seg + 2 > max_seg:
                    n_alive = n  # the next generation is the last: no host round trip; its dead photons idle
                else:
                    n_alive = index.tally()[1]  # the host round trip of a generation: shrink to the survivors
                    if n_alive == 0:
                        break
                with self._stage("trace_s"):
                    self.launch(self.k_bounce, n_alive, [
                        accel, sf, _mix(seed, BOUNCE, seg), _mix(seed, BOUNCE_GROUP, seg), coherent,
                        p.cone_angle, p.rr_depth, rr_power, block.pos, block.dir, block.power, block.prim,
                        block.flags, block.id])
                n = n_alive
                seg += 1
        with self._stage("gather_s"):
            est.resolve(self)
        return self.img


def frame_stats(params, counts, radii, depth, block_photons, stage_times: list, work_counts: list, stored: int,
                rays: int, index: dict, devices, compile_s: float, frame_s: float, readback_s: float,
                t_start: float) -> dict:
    """render_photonmap's stats from what its passes report (per runner or per pass): stage
    seconds and work counts summed, photons stored, rays (photon segments + eye rays)."""
    stats: dict = {name: sum(t[name] for t in stage_times) for name in STAGES}
    for name in work_counts[0]:
        stats[name] = sum(c[name] for c in work_counts)
    stats["photons_stored"] = int(stored)
    stats.update(
        photons=params.photons, passes=params.passes,
        photons_per_pass=counts[0] if len(set(counts)) == 1 else counts,
        radius=radii, radius_default=params.radius is None, max_depth=depth,
        block_photons=block_photons, photon_bytes=PHOTON_BYTES, work_bytes_per_photon=WORK_BYTES,
        memory_budget=params.memory_budget, photon_index=params.photon_index,
        photon_groups=params.photon_groups, progressive=params.progressive, alpha=params.alpha,
        estimator=params.estimator, estimator_params=params.estimator_config().as_dict(),
        spp=params.spp, seed=params.seed, devices=devices, compile_s=compile_s,
        index=index, frame_s=frame_s, readback_s=readback_s,
        render_s=time.perf_counter() - t_start, rays=int(rays))
    return stats


def render_photonmap(tracer_or_tracers, params: PhotonParams | dict | None = None,
                     progress: bool = True, run_passes=None) -> tuple[np.ndarray, dict]:
    """Photon-map the tracer's scene: (linear RGB (H, W, 3) float32, stats).

    `tracer_or_tracers`: a Tracer, or a list of Tracers of the same scene (one per device;
    passes are dealt round robin). stats: per-stage seconds (eye, emit, trace, index, gather;
    summed over devices), photons emitted / stored, radius per pass, blocks, and so on.
    `run_passes`: passes rendered elsewhere (harness/bench/cluster.py): called once the passes are
    planned, as run_passes(params, counts, radii, r0, depth, depth_eff, block_photons, progress,
    t_start) -> (img, stats); the tracers then only lend their scene.
    """
    from ..tracer import check_resolution
    t_start = time.perf_counter()
    tracers = list(tracer_or_tracers) if isinstance(tracer_or_tracers, (list, tuple)) else [tracer_or_tracers]
    if not tracers:
        raise PhotonbenchError("photon mapping: no tracer given")
    if params is None:
        params = PhotonParams()
    elif isinstance(params, dict):
        params = PhotonParams.from_params(params)
    scene = tracers[0].scene
    if any(t.scene is not scene and t.scene.content_hash() != scene.content_hash() for t in tracers[1:]):
        raise PhotonbenchError("photon mapping: all tracers must hold the same scene")
    cam = scene.camera
    check_resolution(cam.width, cam.height)
    if "_total_power" not in scene.__dict__:  # per scene, not per frame
        scene.__dict__["_total_power"] = total_power(scene)
    if not scene.__dict__["_total_power"] > 0:
        raise PhotonbenchError(f"photon mapping: scene '{scene.name}' has no lights (no point light and no "
                               f"emitting triangle with non-zero power)")
    depth = params.max_depth if params.max_depth is not None else int(scene.max_depth)
    check_max_depth(depth)
    depth_eff = UNLIMITED if depth == -1 else depth

    counts = params.pass_photons()
    r0 = params.radius
    if r0 is None:
        r0 = params.default_radius(scene)
        scale = ESTIMATORS[params.estimator].radius_scale
        msg = (f"photon mapping: gather radius {r0:.4g} (default: {params.radius_factor:g}"
               f"{f' x {scale:g}' if scale != 1 else ''} x scene diagonal / sqrt({max(counts)} photons per pass))")
        log.info(msg)
        if progress:
            print(msg, file=sys.stderr)
    radii = params.pass_radii(r0)
    block_photons = min(params.block_photons(), -(-max(counts) // GROUP_SIZE) * GROUP_SIZE)
    stateful = ESTIMATORS[params.estimator].stateful
    if stateful and (run_passes is not None or len(tracers) > 1):
        raise PhotonbenchError(f"photon mapping: estimator {params.estimator} keeps per-pixel statistics from "
                               f"pass to pass on one device: it renders on one device, not on several or a cluster")
    if run_passes is not None:
        return run_passes(params, counts, radii, r0, depth, depth_eff, block_photons, progress, t_start)

    runners = [runner_for(t, params, depth_eff, block_photons) for t in tracers]
    compile_s = sum(r.compile() for r in runners)  # serially: module loading is not thread safe

    images: dict[int, np.ndarray] = {}
    single = len(runners) == 1
    shape = (cam.height, cam.width, 3)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=params.passes, desc="photon passes", unit="pass", file=sys.stderr)
    lock = threading.Lock()

    def work(ri: int):
        r = runners[ri]
        for k in range(ri, params.passes, len(runners)):
            img = r.run_pass(k, counts[k], radii[k], r0)
            host = None
            if not single:  # several devices: the host sums the passes in pass order
                host = img.numpy().reshape(shape).copy()  # on the CPU numpy() is a view of the reused buffer
            elif params.passes > 1 and not stateful:
                r.add_to_sum(k == 0)
            with lock:
                if host is not None:
                    images[k] = host
                if bar is not None:
                    bar.update(1)

    try:
        devices = [r.device for r in runners]
        if _one_thread_per_device(devices):
            # One host thread per device: Warp calls release the GIL, so the devices overlap.
            errs: list[BaseException] = []
            threads = []
            for i in range(len(runners)):
                th = threading.Thread(target=_capture, args=(work, i, errs), daemon=True)
                th.start()
                threads.append(th)
            for th in threads:
                th.join()
            if errs:
                raise errs[0]
        else:
            for i in range(len(runners)):
                work(i)
    finally:
        if bar is not None:
            bar.close()

    if single:
        r = runners[0]
        if stateful:
            r.estimator.final_image(r)
            dev_img = r.img
        else:
            dev_img = r.img if params.passes == 1 else r.mean_of_sum(params.passes)
        wp.synchronize_device(r.device)
        frame_s = time.perf_counter() - t_start  # the image is in device memory
        t0 = time.perf_counter()
        img = dev_img.numpy().reshape(shape).copy()
        readback_s = time.perf_counter() - t0
    else:
        img = sum_in_pass_order(images, params.passes, shape)
        frame_s = time.perf_counter() - t_start
        readback_s = 0.0  # inside the passes

    stats = frame_stats(params, counts, radii, depth, block_photons, [r.times() for r in runners],
                        [r.counts for r in runners], sum(int(r.stored.numpy()[0]) for r in runners),
                        sum(int(r.side.rays.numpy()[0]) for r in runners), runners[0].index.stats(), devices,
                        compile_s, frame_s, readback_s, t_start)
    maps = runners[0].index.maps
    per_map = np.sum([r.stored.numpy()[1:1 + len(maps)] for r in runners], axis=0)
    stats["maps"] = {m.name: dict(classes=[c for i, c in enumerate(CLASS_NAMES) if m.classes >> i & 1],
                                  photons_stored=int(n)) for m, n in zip(maps, per_map)}
    stats.update(runners[0].estimator.stats())
    return img, stats


def _one_thread_per_device(devices: list[str]) -> bool:
    """Several distinct devices: each gets a host thread (tests force it on one device)."""
    return len(devices) > 1 and len(set(devices)) == len(devices)


def _capture(fn, i, errs):
    try:
        fn(i)
    except BaseException as e:  # re-raised in the calling thread
        errs.append(e)


# -- command line ---------------------------------------------------------------------------------
def _add(parser, flag: str, **kw):
    """Add a flag unless the parser already has it (--seed, --spp, --device are shared)."""
    if flag not in parser._option_string_actions:
        parser.add_argument(flag, **kw)


def add_photon_args(parser, estimator: str | None = None):
    """The photon-mapping flags (defaults: PhotonParams; `estimator`: this verb's own default)."""
    d = PhotonParams
    _add(parser, "--photons", default=None, help=f"photons per image, e.g. 260K, 1M, 70M (default {d.photons:,})")
    _add(parser, "--passes", type=int, default=None, help=f"passes (photons per pass = photons / passes; default {d.passes})")
    _add(parser, "--radius", type=float, default=None, help="gather radius (default: from the scene size and photons per pass)")
    _add(parser, "--max-depth", type=int, default=None, help="Mitsuba's max_depth: path segments, -1 unlimited (default: the scene's)")
    _add(parser, "--progressive", action="store_true", help="progressive photon mapping: shrink the radius every pass")
    _add(parser, "--alpha", type=float, default=None, help=f"progressive: radius shrink parameter (default {d.alpha:.3f})")
    _add(parser, "--photon-index", default=None, choices=sorted(INDEXES), help=f"photon index (default {d.photon_index})")
    _add(parser, "--cell-factor", type=float, default=None,
         help=f"photon-index cell edge over the gather radius (default {d.cell_factor:g})")
    _add(parser, "--cut-factor", type=float, default=None,
         help=f"kd-cells: merge subtrees that fit in this many cells into one grid leaf, 0 = the tree's leaves "
              f"(default {d.cut_factor:g})")
    _add(parser, "--photon-groups", default=None, choices=PHOTON_GROUPS, help=f"photon emission (default {d.photon_groups})")
    _add(parser, "--seed", type=int, default=None, help=f"random seed (default {d.seed})")
    _add(parser, "--spp", type=int, default=None, help=f"eye samples per pixel (default {d.spp})")
    _add(parser, "--memory-budget", default=None, help="bytes for one block of photons, e.g. 256M (default 256M)")
    _add(parser, "--estimator", default=estimator, choices=sorted(ESTIMATORS),
         help=f"radiance estimator (default {estimator or d.estimator}): " + "; ".join(
             f"{name}: {estimator_help(name)}" for name in sorted(ESTIMATORS)))
    _add(parser, "--estimator-param", action="append", default=None, metavar="KEY=VALUE",
         help="an estimator parameter (repeatable), e.g. gather_rays=32 for final-gather")
    _add(parser, "--device", default="best", help="cpu, cuda:0, ..., best, or all (every GPU, passes round robin)")


def estimator_help(name: str) -> str:
    """An estimator's parameters and defaults, for --help (from its Params dataclass)."""
    fields = dataclasses.fields(ESTIMATORS[name].Params)
    return ", ".join(f"{f.name}={str(f.default).lower() if isinstance(f.default, bool) else f.default}"
                     for f in fields) or "no parameters"


def params_from_args(args) -> PhotonParams:
    d = {}
    for name in ("photons", "passes", "radius", "max_depth", "alpha", "photon_index", "cell_factor", "cut_factor", "photon_groups", "seed",
                 "spp", "memory_budget", "estimator"):
        v = getattr(args, name, None)
        if v is not None:
            d[name] = v
    if getattr(args, "progressive", False):
        d["progressive"] = True
    ep = {}
    for kv in getattr(args, "estimator_param", None) or []:
        if "=" not in kv:
            raise PhotonbenchError(f"--estimator-param {kv}: expected KEY=VALUE")
        k, v = kv.split("=", 1)
        ep[k.strip()] = v.strip()
    if ep:
        d["estimator_params"] = ep
    return PhotonParams.from_params(d)


def photon_tracers(scene, strategy: str = "local-stack", device: str | None = "best", **kw) -> list:
    """Tracers for --device: one device, or 'all' (every CUDA device Warp sees; the CPU if none)."""
    from ..tracer import Tracer, init_warp
    if device == "all":
        init_warp()
        devs = [d.alias for d in wp.get_cuda_devices()] or ["cpu"]
        return [Tracer(scene, strategy, d, **kw) for d in devs]
    return [Tracer(scene, strategy, device, **kw)]
