"""Vertex connection and merging on the device: one device's passes, for render_photonmap.

`BidirectionalRunner` is the pass runner of the estimators `vcm`, `bdpt`, `bpm` and `lt`
(engine/photon/estimators/vcm.py) with the photon mapper's runner interface, so that
render_photonmap's passes, devices (--device all) and the Ray cluster serve them unchanged:
pass k traces N_L light subpaths (the pass's photons, photons / passes) and spp camera subpaths
per pixel (engine/photon/vcm/kernels.py). Merging (vcm, bpm) takes the pass's radius: the
render's first radius shrunk as progressive photon mapping shrinks it (alpha; Knaus & Zwicker
2011), so that merging's bias vanishes over the passes (Georgiev et al. 2012, section 4.3) while
the weights of merges against connections follow it (eta_VCM = pi r^2 N_L). Light vertices are
merged through the photon maps' index (--photon-index: the paper's kd-cells, or a hash grid;
merge_index.py) rebuilt every pass over the compacted vertices. A
pass keeps all its light vertices at once (VERTEX_BYTES each, max_depth - 1 per subpath):
`memory_budget` bounds them, and a pass that would exceed it is refused with the passes it needs.
The subpaths run in the tracer's kernel layout (--layout): uber walks them inside the two path
kernels (kernels.py); split, multipass and wavefront cut them at every ray, traced by the
layout's own kernels (wavefront.py: the same blocks, random numbers and images, up to the
order of light tracing's splats); a layout the traversal strategy does not run in is refused.
"""
from __future__ import annotations

import math
import time

import numpy as np
import warp as wp

from ...errors import PhotonbenchError
from ...launcher import Launcher
from ...timing import StageTimer
from ...traversal.common import make_side
from ...materials import material_kinds
from ..bsdf import upload_surfaces
from ..eye import tiled_pixels
from ..images import STAGES, PassSum, accumulate_image
from ..record import GROUP_SIZE, UNLIMITED
from ..seeds import EMIT, EMIT_SEQUENCE, EYE, EYE_SEQUENCE, WHOLE_RENDER, mix
from .kernels import compact_vertices, path_features, resolve_vcm, vcm_kernels
from .lights import upload_vcm_lights
from .merge_index import MergeIndex, dummy_cells
from .wavefront import WavefrontPaths

# The techniques of each estimator: (connections: next-event, light subpath vertices, light
# tracing; merging; light tracing alone, every weight 1).
TECHNIQUES = {"vcm": (1, 1, 0), "bdpt": (1, 0, 0), "bpm": (0, 1, 0), "lt": (0, 0, 1)}
MAX_SEGMENTS = 32   # max_depth -1 (unlimited): at most this many segments (Russian roulette ends paths far sooner)
VERTEX_BYTES = 4 * 12 + 2 * 4  # position, throughput, direction, MIS triple; prim, length


def path_segments(depth: int) -> int:
    """The longest path in segments for a max_depth (UNLIMITED: MAX_SEGMENTS)."""
    return MAX_SEGMENTS if depth >= UNLIMITED else int(depth)


def used_kinds(scene) -> tuple:
    """Every BSDF kind a triangle's material has, a blend's two nested ones included: the kinds
    the path kernels' dispatch is compiled for."""
    return material_kinds(scene.materials, scene.tri_material)


def check_camera(scene, estimator: str):
    cam = scene.camera
    if cam.kind == "orthographic":
        if estimator == "lt":  # (vcm, bdpt and bpm go without that technique)
            raise PhotonbenchError("lt: light tracing cannot reach an orthographic camera (a Dirac in direction); "
                                   "vcm, bdpt and bpm render it without light tracing")
        return
    r = np.asarray(cam.to_world, np.float64)[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=1e-4):
        raise PhotonbenchError(f"{estimator}: light tracing projects onto the film through the camera's "
                               f"to_world, which must be a rotation (no scale or shear)")


class BidirectionalRunner(PassSum):
    """One device's buffers and kernels for a bidirectional estimator; renders whole passes."""

    def __init__(self, tracer, params, max_depth: int, block_photons: int):
        from ..estimators import get_estimator
        self.tracer = tracer
        self.params = params
        self.device = dev = tracer.device
        scene = tracer.scene
        name = params.estimator
        check_camera(scene, name)
        self.estimator = get_estimator(name, params.estimator_params)
        self.use_vc, self.use_vm, self.lt_only = TECHNIQUES[self.estimator.technique]
        self.max_len = path_segments(max_depth)
        cam = scene.camera
        self.cam = cam.warp_params()
        self.cam_inv = wp.mat33(*np.linalg.inv(np.asarray(cam.to_world, np.float64)[:3, :3]).ravel().tolist())
        self.a_pix = 4.0 * self.cam.tan_x * self.cam.tan_y / (cam.width * cam.height)  # a pixel at unit distance
        self.pixels = cam.width * cam.height
        self.n_camera = tiled_pixels(cam.width, cam.height) * params.spp
        self.sf = upload_surfaces(scene, dev)
        self.lights = upload_vcm_lights(scene, self.sf, dev, name)
        merge = params.photon_index  # the photon maps' index serves the merges (merge_index.py)
        kinds = used_kinds(scene)
        features = path_features(scene)  # its lights and camera: what the path kernels compile in
        self.k_light, self.k_camera = vcm_kernels(tracer.walk("closest"),
                                                  tracer.walk("any"), kinds, merge, features)
        self.store = int(self.use_vc or self.use_vm)
        self.slots = max(self.max_len - 1, 1) if self.store else 1
        self.wave = None  # split, multipass, wavefront: the subpaths cut at every ray (wavefront.py)
        if params.layout != "uber":
            from ...layouts import strategy_layout
            self.wave = WavefrontPaths(self, strategy_layout(tracer.strategy, params.layout), kinds, merge, features)
        self.capacity = 0
        self.splat = wp.zeros(self.pixels, dtype=wp.vec3, device=dev)
        self.colors = wp.zeros(self.n_camera, dtype=wp.vec3, device=dev)
        self.img = wp.zeros(self.pixels, dtype=wp.vec3, device=dev)
        self.side = make_side(1, False, 0, dev)
        self.stored = wp.zeros(3, dtype=wp.int64, device=dev)  # [0]: light vertices kept (the photon mapper's slot)
        self.merge = MergeIndex(tracer, merge, params.cell_factor, params.cut_factor) if self.use_vm else None
        self.no_cells = dummy_cells(dev)
        self.index = self  # the runner interface's index: its stats()
        self.timer = StageTimer(dev)
        self.launch = Launcher(dev)
        self.counts = dict(light_paths=0, camera_paths=0)

    def check_pass(self, n_light: int):
        need = n_light * self.slots * VERTEX_BYTES if self.store else 0
        if need > self.params.memory_budget:
            per_pass = max(self.params.memory_budget // (self.slots * VERTEX_BYTES), 1)
            raise PhotonbenchError(
                f"{self.params.estimator}: {n_light} light subpaths a pass keep up to {need / 2**20:.0f} MiB of light "
                f"vertices ({self.slots} each), over memory_budget {self.params.memory_budget / 2**20:.0f} MiB: at most "
                f"{per_pass} photons a pass (more passes, or a larger --memory-budget)")

    def _alloc(self, n_light: int):
        if n_light <= self.capacity:
            return
        self.check_pass(n_light)
        dev, n = self.device, int(n_light)
        m = n * self.slots if self.store else 1
        self.lv_pos = wp.empty(m, dtype=wp.vec3, device=dev)
        self.lv_thr = wp.empty(m, dtype=wp.vec3, device=dev)
        self.lv_wi = wp.empty(m, dtype=wp.vec3, device=dev)
        self.lv_mis = wp.empty(m, dtype=wp.vec3, device=dev)
        self.lv_prim = wp.empty(m, dtype=wp.int32, device=dev)
        self.lv_len = wp.empty(m, dtype=wp.int32, device=dev)
        self.lv_count = wp.zeros(n, dtype=wp.int32, device=dev)
        self.offsets = wp.zeros(n, dtype=wp.int32, device=dev)
        self.merge_pos = wp.empty(m, dtype=wp.vec3, device=dev)
        self.merge_slot = wp.zeros(m, dtype=wp.int32, device=dev)
        self.capacity = n

    def compile(self) -> float:
        t0 = time.perf_counter()
        paths = [self.k_light, self.k_camera] if self.wave is None else self.wave.kernels()
        for k in (*paths, compact_vertices, resolve_vcm, accumulate_image):
            wp.load_module(k.module, device=self.device)
        return time.perf_counter() - t0

    def times(self) -> dict[str, float]:
        ms = self.timer.ms()
        return {name: ms.get(name, 0.0) * 1e-3 for name in STAGES}

    maps: tuple = ()  # the runner interface's index: no photon maps

    def stats(self) -> dict:
        return self.merge.stats() if self.merge is not None else {}

    def _merge_args(self, use_vm: int) -> list:
        """The camera kernel's (cells, grid, slots) of this pass's merging index."""
        m = self.merge
        if not use_vm:
            return [self.no_cells, wp.uint64(0), self.merge_slot]
        return [m.cells if m.cells is not None else self.no_cells, wp.uint64(m.grid_id), m.slots]

    def _seq_first(self, k: int) -> wp.uint32:
        """Pass k's first point of the emission sequence, as the photon mapper's (run_pass): the
        passes' groups (or subpaths) together spread over the lights and their directions."""
        p = self.params
        most = -(-p.photons // p.passes)
        return wp.uint32((k * (-(-most // GROUP_SIZE) if p.photon_groups == "coherent" else most)) % (1 << 32))

    def run_pass(self, k: int, n_light: int, radius: float, radius_base: float) -> wp.array:
        """Pass k (n_light light subpaths, merging radius) into self.img (on the device)."""
        self._alloc(n_light)
        p = self.params
        pass_seed = mix(p.seed, k)
        eta = math.pi * radius * radius * n_light
        heuristic = self.estimator.params.heuristic
        power = int(heuristic == "power")
        mis = (lambda x: x * x) if power else (lambda x: x)
        vm_weight = mis(eta) if self.use_vm else 0.0
        vc_weight = mis(1.0 / eta) if self.use_vc and self.use_vm else 0.0
        hit_weight = mis(1.0 / eta) if self.use_vm else 0.0  # the light hit against merging (kernels.mis_emit)
        connect = int(self.use_vc or self.lt_only)
        coherent = int(p.photon_groups == "coherent")
        accel = self.tracer.accel
        lv = [self.lv_pos, self.lv_thr, self.lv_wi, self.lv_mis, self.lv_prim, self.lv_len, self.lv_count]
        weights = dict(power=power, vm_weight=vm_weight, vc_weight=vc_weight, hit_weight=hit_weight)
        self.splat.zero_()
        with self.timer.stage("trace_s"):
            if self.wave is not None:
                self.wave.light_paths(n_light, mix(pass_seed, EMIT), self._seq_first(k),
                                      mix(p.seed, WHOLE_RENDER, EMIT_SEQUENCE), coherent, weights, lv)
            else:
                self.launch(self.k_light, n_light, [
                    accel, self.sf, self.lights, self.cam, self.cam_inv, self.a_pix, float(n_light), p.spp,
                    mix(pass_seed, EMIT), self._seq_first(k), mix(p.seed, WHOLE_RENDER, EMIT_SEQUENCE), coherent,
                    p.cone_angle, self.max_len, p.rr_depth, self.slots, power, vm_weight, vc_weight, hit_weight,
                    self.use_vc,
                    self.store, connect, self.lt_only, self.side, self.splat, *lv])
        use_vm = self.use_vm
        if self.use_vm:
            with self.timer.stage("index_s"):
                wp.utils.array_scan(self.lv_count[:n_light], self.offsets[:n_light], inclusive=False)
                last = slice(n_light - 1, n_light)
                total = int(self.offsets[last].numpy()[0]) + int(self.lv_count[last].numpy()[0])
                self.stored[:1].assign(self.stored[:1].numpy() + total)
                if total > 0:
                    self.launch(compact_vertices, n_light, [self.slots, self.lv_count, self.offsets, self.lv_pos,
                                                            self.merge_pos, self.merge_slot])
                    self.merge.build(self.launch, self.merge_pos, self.merge_slot, total, radius, radius_base)
                else:
                    use_vm = 0
        self.counts["light_paths"] += n_light
        self.counts["camera_paths"] += self.n_camera
        with self.timer.stage("eye_s"):
            if self.wave is not None:
                self.wave.camera_paths(n_light, mix(pass_seed, EYE), k, mix(p.seed, WHOLE_RENDER, EYE_SEQUENCE),
                                       weights, use_vm, 1.0 / eta, radius, self._merge_args(use_vm), lv)
            else:
                self.launch(self.k_camera, self.n_camera, [
                    accel, self.sf, self.lights, self.cam, self.a_pix, float(n_light), int(n_light), p.spp,
                    mix(pass_seed, EYE), k, mix(p.seed, WHOLE_RENDER, EYE_SEQUENCE), self.max_len, p.rr_depth, self.slots, power, vm_weight, vc_weight, self.use_vc,
                    use_vm, self.lt_only, 1.0 / eta, float(radius), *self._merge_args(use_vm), self.side, *lv,
                    self.colors])
            self.launch(resolve_vcm, self.pixels, [self.colors, self.splat, p.spp, self.tracer.scene.camera.width,
                                                   self.img])
        return self.img
