"""The kernels of vertex connection and merging (Georgiev, Krivanek, Davidovic, Slusallek 2012).

One pass is three kernels in the uber layout (each thread walks its whole subpath with the
tracer's traversal): `light_paths` traces N_L light subpaths, keeps every vertex on a surface
with a non-Dirac lobe together with its MIS quantities and, for `lt` / `bdpt` / `vcm`,
connects it to the camera (splatted with atomics); `compact_vertices` packs the kept vertices
for the index that merging queries (merge_index.py); `camera_paths` traces the camera subpaths (spp per
pixel) and at every vertex adds the emission it finds, next-event estimation, connections to
each vertex of its light subpath (camera path c pairs with light path c mod N_L) and merges
with every light vertex within the radius. The two path kernels are made of the blocks of
`path_funcs` (a vertex's arrival, its connections, merges and scatter), which the other kernel
layouts' path kernels share (engine/photon/vcm/wavefront.py).

The MIS quantities are the recursive dVCM, dVC, dVM of the technical report ("Implementing
vertex connection and merging", 2012, eqs. 31-38) with SmallVCM's structure: `mis(x)` is the
balance (x) or power (x^2) heuristic; eta_VCM = pi r^2 N_L / 1 relates a merge to a
connection; vm_weight = [merging] mis(eta_VCM), vc_weight = [connections] mis(1 / eta_VCM).
Techniques that an estimator leaves out get weight zero through these factors and `use_vc`
(bdpt: connections and light tracing; bpm: merging only; lt: light tracing only, every weight
1). Russian roulette is left out of the weights (the same densities for every technique,
so they still sum to one for every path) and is applied to the throughput only.
Every BSDF of engine/materials is evaluated, sampled and its pdf taken in both directions
through the table (radiance mode on camera subpaths, importance mode on light subpaths); a
Lambertian surface takes its (possibly textured) albedo. With shading normals the light
subpaths carry Veach's adjoint correction and Mitsuba's leak test, as the photons do
(engine/photon/tracing.py).
"""
from __future__ import annotations

import collections
import functools
from typing import NamedTuple

import warp as wp

from ...camera import ORTHOGRAPHIC, THINLENS, CameraParams, aperture_point, camera_ray
from ...materials import ANISOTROPIC, TEXTURED, dispatch, lobe_is_delta
from ...materials.microfacet import BsdfSample
from ...sampling import to_local, to_world
from ...scene import DIFFUSE
from ...scene.cutouts import stay_weight
from ...scene.frames import frame_funcs
from ...scene.normals import offset_origin, shading_normal
from ...scene.textures import diffuse_albedo, hit_uv
from ...traversal.common import KdAccel, Side, geometric_normal
from ..bsdf import Surfaces
from ..eye import pass_sample, pixel_slot, tile_pixel
from ..emission import emission_sample
from ..index.kd_cells import KdCells
from ..qmc import render_sample
from ..record import GROUP
from .lights import LightFeatures, VcmLights, light_features, light_funcs
from .merge_index import MergeCtx, for_each_funcs
from .mis import (max3, mis_arrive, mis_camera_start, mis_emit, mis_scatter, survival, weight_camera, weight_connect,
                  weight_hit, weight_merge, weight_nee)


@functools.cache
def vertex_funcs(kinds: tuple):
    """(surface_at, vertex_eval, vertex_sample, vertex_scatter) with the BSDF table's dispatch
    compiled for the scene's kinds only (engine/materials.dispatch): the full one would more
    than double the path kernels' registers for BSDFs a scene does not have."""
    D = dispatch(kinds)
    textured = TEXTURED in kinds
    F = frame_funcs(ANISOTROPIC in kinds)  # the BSDF's tangent frame (Mitsuba's dp/du where anisotropic)

    @wp.func
    def surface_at(accel: KdAccel, sf: Surfaces, prim: int, p: wp.vec3, d: wp.vec3):
        """The BSDF frame where ray direction d reaches point p of triangle prim: (geometric normal,
        shading normal, tangents s, t, z sign (-1: a two-sided BSDF seen from the back), material,
        kind, Lambertian albedo (textured), texture coordinates (where BSDF parameters are textured),
        valid (0: a one-sided BSDF seen from the back, black))."""
        a = accel.v0[prim]
        b = accel.v1[prim]
        c = accel.v2[prim]
        ng = geometric_normal(a, b, c)
        n = shading_normal(sf.nrm, prim, a, b, c, p, ng)
        mat = sf.tri_material[prim]
        kind = sf.mat_kind[mat]
        front = wp.dot(n, d) < 0.0
        zs = float(1.0)
        if not front and sf.mat_twosided[mat] != 0:
            zs = -1.0
        fs, ft = F.basis(n, F.tangent(sf.nrm, prim, n))
        valid = int(1)
        if not front and zs > 0.0 and not D.has_transmission(sf.bsdf, mat):
            valid = 0
        alb = wp.vec3(0.0)
        if kind == DIFFUSE:
            alb = diffuse_albedo(sf.tex, sf.mat_albedo[mat], mat, prim, a, b, c, p)
        uv = wp.vec2(0.0)
        if wp.static(textured):
            uv = hit_uv(sf.tex, prim, a, b, c, p)
        return ng, n, fs, ft, zs, mat, kind, alb, uv, valid


    @wp.func
    def vertex_eval(sf: Surfaces, mat: int, kind: int, alb: wp.vec3, uv: wp.vec2, wi: wp.vec3, wo: wp.vec3,
                    adjoint: int):
        """(f(wi, wo) |cos wo|, pdf of sampling wo from wi, pdf of sampling wi from wo), local frame."""
        if kind == DIFFUSE:
            if wi[2] <= 0.0 or wo[2] <= 0.0:
                return wp.vec3(0.0), 0.0, 0.0
            return alb * (wo[2] / wp.pi), wo[2] / wp.pi, wi[2] / wp.pi
        return (D.eval_mode(sf.bsdf, mat, uv, wi, wo, adjoint), D.pdf(sf.bsdf, mat, uv, wi, wo),
                D.pdf(sf.bsdf, mat, uv, wo, wi))


    @wp.func
    def vertex_sample(sf: Surfaces, mat: int, kind: int, alb: wp.vec3, uv: wp.vec2, wi: wp.vec3, u1: float,
                      u2: wp.vec2, adjoint: int) -> BsdfSample:
        bs = D.sample(sf.bsdf, mat, uv, wi, u1, u2, adjoint)
        if kind == DIFFUSE:
            bs.weight = alb
        return bs

    @wp.func
    def vertex_scatter(sf: Surfaces, mat: int, kind: int, alb: wp.vec3, uv: wp.vec2, wi: wp.vec3, bs: BsdfSample,
                       m: wp.vec3,
                       use_vc: int, vm_weight: float, vc_weight: float, power: int, adjoint: int) -> wp.vec3:
        """The MIS quantities after the subpath scattered by bs (the reverse density evaluated here)."""
        pdf_rev = float(0.0)
        if not lobe_is_delta(bs.lobe):
            f_unused, pdf_unused, pdf_rev = vertex_eval(sf, mat, kind, alb, uv, wi, bs.wo, adjoint)
        return mis_scatter(m, wp.abs(bs.wo[2]), bs.pdf, pdf_rev, lobe_is_delta(bs.lobe), use_vc, vm_weight, vc_weight,
                           power)

    @wp.func
    def merge_visit(c: MergeCtx, j: int) -> wp.vec3:
        """Light vertex j merged at the camera vertex c (0 beyond the radius or the path length)."""
        dq = c.lv_pos[j] - c.p
        if wp.dot(dq, dq) > c.r2 or c.lv_len[j] + c.length > c.max_len:
            return wp.vec3(0.0)
        wo_l = to_local(c.lv_wi[j], c.fs, c.ft, c.n, c.zs)
        fc, pc_dir, pc_rev = vertex_eval(c.sf, c.mat, c.kind, c.alb, c.uv, c.wi, wo_l, 0)
        cos_o = wp.abs(wo_l[2])
        if max3(fc) <= 0.0 or cos_o <= 0.0:
            return wp.vec3(0.0)
        w = weight_merge(c.lv_mis[j], c.m, pc_dir, pc_rev, c.vc_weight, c.power)
        return wp.cw_mul(fc, c.lv_thr[j]) * (w / cos_o)

    return surface_at, vertex_eval, vertex_sample, vertex_scatter, merge_visit


@wp.func
def adjoint_factor(sf: Surfaces, ng: wp.vec3, n: wp.vec3, wo: wp.vec3) -> float:
    """A light subpath leaving along wo: cos_g(wo) / cos_s(wo) of Veach's adjoint BSDF (the
    arrival's cos_s / cos_g is in the vertex's throughput), 0 where the two sides disagree."""
    if sf.nrm.has == 0:
        return 1.0
    cg = wp.dot(ng, wo)
    cs = wp.dot(n, wo)
    if cg * cs <= 0.0:
        return 0.0
    return cg / cs


@wp.func
def raster(cam: CameraParams, cam_inv: wp.mat33, p: wp.vec3) -> wp.vec2:
    """Film position (sx, sy) in [0, 1)^2 of world point p seen by the pinhole (-1: behind it)."""
    q = cam_inv * (p - cam.origin)
    if q[2] <= 0.0:
        return wp.vec2(-1.0, -1.0)
    return wp.vec2(0.5 * (1.0 - q[0] / (q[2] * cam.tan_x)), 0.5 * (1.0 - q[1] / (q[2] * cam.tan_y)))


@wp.func
def raster_lens(cam: CameraParams, cam_inv: wp.mat33, p: wp.vec3, a: wp.vec3) -> wp.vec2:
    """raster through lens point a (camera space, z 0) of a thin lens: the film position of the
    ray's point on the focal plane (another camera: the pinhole's)."""
    if cam.kind != THINLENS:
        return raster(cam, cam_inv, p)
    q = cam_inv * (p - cam.origin)
    if q[2] <= 0.0:
        return wp.vec2(-1.0, -1.0)
    x = (q[0] - a[0]) / q[2] + a[0] / cam.focus_distance
    y = (q[1] - a[1]) / q[2] + a[1] / cam.focus_distance
    return wp.vec2(0.5 * (1.0 - x / cam.tan_x), 0.5 * (1.0 - y / cam.tan_y))


@wp.func
def lens_point(cam: CameraParams, rng: wp.uint32):
    """(a point of the aperture, uniform (camera space, z 0; the pinhole: 0), rng after its draws
    (none for a pinhole))."""
    a = wp.vec3(0.0)
    if cam.kind == THINLENS:
        a = aperture_point(cam, wp.vec2(wp.randf(rng), wp.randf(rng)))
    return a, rng


@wp.struct
class PathVertex:
    """A subpath's vertex on a surface as its blocks below see it: position, triangle, BSDF frame
    (geometric and shading normals, tangents, z sign), material, kind, Lambertian albedo, texture
    coordinates and the direction back along the subpath in the local frame."""
    p: wp.vec3
    prim: int
    ng: wp.vec3
    n: wp.vec3
    fs: wp.vec3
    ft: wp.vec3
    zs: float
    mat: int
    kind: int
    alb: wp.vec3
    uv: wp.vec2          # texture coordinates (where BSDF parameters are textured)
    wi: wp.vec3


class PathFeatures(NamedTuple):
    """What a scene's subpaths need compiled in beyond its BSDF kinds (each costs every path kernel
    registers where it is): its kinds of lights (lights.LightFeatures) and a thin-lens or an
    orthographic camera. The defaults: everything (the generic kernels)."""
    lights: LightFeatures = LightFeatures()
    thinlens: bool = True
    ortho: bool = True


def path_features(scene) -> PathFeatures:
    return PathFeatures(light_features(scene), scene.camera.kind == "thinlens", scene.camera.kind == "orthographic")


@functools.cache
def light_start_func(lights: LightFeatures = LightFeatures()):
    emit = light_funcs(lights)[0]

    @wp.func
    def light_start(L: VcmLights, accel: KdAccel, i: int, seed: int, seq_first: wp.uint32, seq_seed: int,
                    coherent: int, cone: float, hit_weight: float, power: int):
        """Light subpath i's start, its light and direction sampled as the photons' (coherent groups or
        independent): (ok (0: nothing emitted), rng after its draws, origin, direction, throughput,
        MIS quantities, finite)."""
        rng = wp.rand_init(seed, i)
        offset = wp.vec2(0.0)
        if coherent != 0:
            offset = wp.vec2(wp.randf(rng), wp.randf(rng))
        es = emission_sample(i, seq_first, seq_seed, coherent, cone, offset)
        o, d, energy, emission_pdf, direct_pdf, cos_light, finite, delta = emit(L, accel, es[0], es[1], es[2],
                                                                                wp.randf(rng), wp.randf(rng))
        if emission_pdf > 0.0 and max3(energy) > 0.0:
            return 1, rng, o, d, energy / emission_pdf, mis_emit(direct_pdf, emission_pdf, cos_light, finite, delta,
                                                                 hit_weight, power), finite
        return 0, rng, o, d, wp.vec3(0.0), wp.vec3(0.0), finite
    return light_start


light_start = light_start_func()  # every light (wavefront's generic start kernel)


@wp.func
def keep_vertex(lv_pos: wp.array(dtype=wp.vec3), lv_thr: wp.array(dtype=wp.vec3), lv_wi: wp.array(dtype=wp.vec3),
                lv_mis: wp.array(dtype=wp.vec3), lv_prim: wp.array(dtype=wp.int32), lv_len: wp.array(dtype=wp.int32),
                j: int, v: PathVertex, d: wp.vec3, thr: wp.vec3, m: wp.vec3, length: int):
    """A light vertex to slot j (d: the segment's direction that reached it)."""
    lv_pos[j] = v.p
    lv_thr[j] = thr
    lv_wi[j] = -d
    lv_mis[j] = m
    lv_prim[j] = v.prim
    lv_len[j] = length


@functools.cache
def camera_start_func(thinlens: bool = True, ortho: bool = True):
    @wp.func
    def camera_start(cam: CameraParams, a_pix: float, n_light: float, spp: int, c: int, seed: int, pass_k: int,
                     seq_seed: int, power: int):
        """Camera subpath c's first ray (its pixel c / spp in tile order, jittered as the photon mapper's
        eye samples): (ok (0: a tile's pixel off the film), rng, origin, direction, MIS quantities)."""
        xy = tile_pixel(c / spp, cam.width)
        if xy[0] >= cam.width or xy[1] >= cam.height:
            return 0, wp.uint32(0), wp.vec3(0.0), wp.vec3(0.0), wp.vec3(0.0)
        rng = wp.rand_init(seed, c)
        jit = pass_sample(render_sample(c, spp, pass_k), seq_seed, c / spp)  # as the photon mapper's eye samples
        sx = (float(xy[0]) + jit[0]) / float(cam.width)
        sy = (float(xy[1]) + jit[1]) / float(cam.height)
        lens = wp.vec2(0.5, 0.5)
        if wp.static(thinlens):
            if cam.kind == THINLENS:  # the aperture sample, after the pixel position (as the eye paths')
                lens = wp.vec2(wp.randf(rng), wp.randf(rng))
        o, d = camera_ray(cam, sx, sy, lens)
        cos_cam = wp.dot(d, cam.axis)  # a thin lens: the direction's density given the aperture point is
        #                                the pinhole's (the aperture's own density is the light tracing's too)
        if wp.static(thinlens):
            if cam.kind == THINLENS:
                # from the aperture point itself, not near_clip along the ray: the subpath's first
                # segment length enters its MIS quantities (geometry nearer than near_clip is not clipped)
                o = cam.origin + cam.rot * aperture_point(cam, lens)
        if wp.static(ortho):
            if cam.kind == ORTHOGRAPHIC:  # a Dirac in direction: no light subpath connects to it (no light tracing)
                return 1, rng, o, d, wp.vec3(0.0)
        camera_pdf = 1.0 / (a_pix * cos_cam * cos_cam * cos_cam)
        return 1, rng, o, d, mis_camera_start(n_light, spp, camera_pdf, power)
    return camera_start


camera_start = camera_start_func()  # every camera (wavefront's generic start kernel)


@wp.func
def light_partner(c: int, num_light: int) -> int:
    """Camera subpath c's light subpath: a warp's 32 camera subpaths (neighbouring pixels) pair
    with 32 different coherent groups, so that a group's likeness is not a pixel tile's."""
    groups = wp.max(num_light // GROUP, 1)
    return ((c % GROUP) * groups + (c // GROUP) % groups) % num_light


@wp.func
def emission_term(thr: wp.vec3, le: wp.vec3, m: wp.vec3, direct_pdf: float, emission_pdf: float, length: int,
                  use_vc: int, power: int) -> wp.vec3:
    """A camera subpath finding emission le at its length-th vertex (the first: unweighted)."""
    w = float(1.0)
    if length > 1:
        w = weight_hit(m, direct_pdf, emission_pdf, use_vc, power)
    return wp.cw_mul(thr, le) * w


PathFuncs = collections.namedtuple("PathFuncs", "is_delta light_vertex to_camera light_scatter camera_vertex nee "
                                                "connection merge_term camera_scatter")


@functools.cache
def path_funcs(kinds: tuple, merge: str = "kd-cells", features: PathFeatures = PathFeatures()) -> PathFuncs:
    """The blocks of the subpath kernels for the scene's BSDF kinds and the merging index: the uber
    kernels (vcm_kernels) and the other layouts' (engine/photon/vcm/wavefront.py) are made of them.
    Each takes its random numbers from rng in the uber kernels' order and hands rng back; the
    blocks that cast a shadow ray return it with what it brings unoccluded instead of tracing it."""
    surface_at, vertex_eval, vertex_sample, vertex_scatter, merge_visit = vertex_funcs(kinds)
    illuminate = light_funcs(features.lights)[1]
    thinlens, ortho = features.thinlens, features.ortho
    kd_cells_for_each, hashgrid_for_each = for_each_funcs(merge_visit)
    use_cells = merge == "kd-cells"

    @wp.func
    def frame_at(accel: KdAccel, sf: Surfaces, prim: int, p: wp.vec3, d: wp.vec3):
        """(valid, the vertex) where ray direction d reaches point p of triangle prim."""
        ng, n, fs, ft, zs, mat, kind, alb, uv, valid = surface_at(accel, sf, prim, p, d)
        v = PathVertex()
        v.p = p
        v.prim = prim
        v.ng = ng
        v.n = n
        v.fs = fs
        v.ft = ft
        v.zs = zs
        v.mat = mat
        v.kind = kind
        v.alb = alb
        v.uv = uv
        v.wi = to_local(-d, fs, ft, n, zs)
        return valid, v

    @wp.func
    def light_vertex(accel: KdAccel, sf: Surfaces, prim: int, o: wp.vec3, d: wp.vec3, t: float, length: int,
                     finite: int, m: wp.vec3, thr: wp.vec3, power: int):
        """A light subpath's segment o + t d ending on triangle prim: (ok (0: the subpath ends), the
        vertex, its MIS quantities and throughput). With shading normals, Mitsuba's ptracer: no
        leaks, and the arrival half of the adjoint BSDF."""
        valid, v = frame_at(accel, sf, prim, o + d * t, d)
        cos_in = wp.abs(v.wi[2])
        if valid == 0 or cos_in <= 0.0:
            return 0, v, m, thr
        dist2 = float(1.0)
        if length > 1 or finite != 0:
            dist2 = t * t
        m_in = mis_arrive(m, dist2, cos_in, power)
        thr_in = thr
        if sf.nrm.has != 0:
            cg = wp.dot(v.ng, d)
            cs = wp.dot(v.n, d)
            if cg * cs <= 0.0:
                return 0, v, m_in, thr
            thr_in = thr * (cs / cg)
        return 1, v, m_in, thr_in

    @wp.func
    def to_camera(sf: Surfaces, cam: CameraParams, cam_inv: wp.mat33, a_pix: float, n_light: float, spp: int,
                  lt_only: int, vm_weight: float, power: int, v: PathVertex, m: wp.vec3, thr: wp.vec3,
                  rng: wp.uint32):
        """Light tracing: light vertex v seen by the camera (a path of one segment more), through a
        uniform point of a thin lens's aperture (its density cancels against We's): (ok, the
        shadow ray's origin, direction and t_max, what it splats unoccluded, the pixel, rng)."""
        none = wp.vec3(0.0)
        if wp.static(ortho):
            if cam.kind == ORTHOGRAPHIC:  # a Dirac in direction: no connection reaches it
                return 0, none, none, float(0.0), none, int(0), rng
        a = wp.vec3(0.0)
        if wp.static(thinlens):
            a, rng = lens_point(cam, rng)
            sxy = raster_lens(cam, cam_inv, v.p, a)
        else:
            sxy = raster(cam, cam_inv, v.p)
        if sxy[0] >= 0.0 and sxy[0] < 1.0 and sxy[1] >= 0.0 and sxy[1] < 1.0:
            to_cam = cam.origin + cam.rot * a - v.p
            dist2 = wp.dot(to_cam, to_cam)
            dist = wp.sqrt(dist2)
            dc = to_cam / dist
            wo_l = to_local(dc, v.fs, v.ft, v.n, v.zs)
            fcos, pdf_dir, pdf_rev = vertex_eval(sf, v.mat, v.kind, v.alb, v.uv, v.wi, wo_l, 1)
            fcos = fcos * adjoint_factor(sf, v.ng, v.n, dc)
            cos_cam = -wp.dot(dc, cam.axis)
            if max3(fcos) > 0.0 and cos_cam > 0.0:
                to_solid = 1.0 / (a_pix * cos_cam * cos_cam * cos_cam)  # film area -> solid angle
                w = float(1.0)
                if lt_only == 0:
                    camera_ratio = to_solid * wp.abs(wo_l[2]) / dist2 * float(spp) / n_light
                    w = weight_camera(m, camera_ratio, pdf_rev, vm_weight, power)
                c = wp.cw_mul(thr, fcos) * (w * to_solid / (dist2 * n_light))
                px = wp.min(int(sxy[0] * float(cam.width)), cam.width - 1)
                py = wp.min(int(sxy[1] * float(cam.height)), cam.height - 1)
                return (1, offset_origin(v.p, v.ng, dc, sf.eps), dc, dist * (1.0 - 1.0e-4), c, py * cam.width + px,
                        rng)
        return 0, none, none, float(0.0), none, int(0), rng

    @wp.func
    def light_scatter(sf: Surfaces, v: PathVertex, thr: wp.vec3, m: wp.vec3, length: int, rr_depth: int,
                      rng: wp.uint32, use_vc: int, vm_weight: float, vc_weight: float, power: int):
        """A light subpath scattering at v (importance mode, the adjoint BSDF's departure half, Russian
        roulette): (ok (0: it ends), rng, throughput, MIS quantities, next origin and direction)."""
        bs = vertex_sample(sf, v.mat, v.kind, v.alb, v.uv, v.wi, wp.randf(rng), wp.vec2(wp.randf(rng), wp.randf(rng)), 1)
        if bs.pdf <= 0.0 or max3(bs.weight) <= 0.0:
            return 0, rng, thr, m, v.p, v.p
        wo = to_world(bs.wo, v.fs, v.ft, v.n, v.zs)
        adj = adjoint_factor(sf, v.ng, v.n, wo)
        if adj == 0.0:
            return 0, rng, thr, m, v.p, v.p
        keep = survival(bs.weight, length, rr_depth, wp.randf(rng))
        if keep == 0.0:
            return 0, rng, thr, m, v.p, v.p
        return (1, rng, wp.cw_mul(thr, bs.weight) * (adj / keep),
                vertex_scatter(sf, v.mat, v.kind, v.alb, v.uv, v.wi, bs, m, use_vc, vm_weight, vc_weight, power, 1),
                offset_origin(v.p, v.ng, wo, sf.eps), wo)

    @wp.func
    def camera_vertex(accel: KdAccel, sf: Surfaces, prim: int, o: wp.vec3, d: wp.vec3, t: float, m: wp.vec3,
                      power: int):
        """A camera subpath's segment o + t d ending on triangle prim: (ok (0: grazing, it ends),
        valid (0: a one-sided BSDF seen from the back: black), the vertex, its MIS quantities)."""
        valid, v = frame_at(accel, sf, prim, o + d * t, d)
        cos_in = wp.abs(v.wi[2])
        if cos_in <= 0.0:
            return 0, valid, v, m
        return 1, valid, v, mis_arrive(m, t * t, cos_in, power)

    @wp.func
    def nee(L: VcmLights, accel: KdAccel, sf: Surfaces, v: PathVertex, m: wp.vec3, thr: wp.vec3, rng: wp.uint32,
            vm_weight: float, power: int):
        """Next-event estimation at camera vertex v, a vertex on a light (technique s = 1): (ok, rng,
        the shadow ray's origin, direction and t_max, what it brings unoccluded)."""
        none = wp.vec3(0.0)
        wl, dist, lr, l_direct, l_emission, cos_l, l_delta, pick = illuminate(
            L, accel, v.p, wp.randf(rng), wp.randf(rng), wp.randf(rng))
        if l_direct > 0.0 and max3(lr) > 0.0:
            wo_l = to_local(wl, v.fs, v.ft, v.n, v.zs)
            fcos, pdf_dir, pdf_rev = vertex_eval(sf, v.mat, v.kind, v.alb, v.uv, v.wi, wo_l, 0)
            if max3(fcos) > 0.0:
                if l_delta != 0:
                    pdf_dir = 0.0
                w = weight_nee(m, pdf_dir, pdf_rev, pick * l_direct,
                               l_emission * wp.abs(wo_l[2]) / (l_direct * cos_l), vm_weight, power)
                tmax = dist * (1.0 - 1.0e-4)
                if dist > 1.0e37:
                    tmax = 3.0e38
                return (1, rng, offset_origin(v.p, v.ng, wl, sf.eps), wl, tmax,
                        wp.cw_mul(thr, wp.cw_mul(fcos, lr)) * (w / (pick * l_direct)))
        return 0, rng, none, none, float(0.0), none

    @wp.func
    def connection(accel: KdAccel, sf: Surfaces, v: PathVertex, m: wp.vec3, thr: wp.vec3, j: int,
                   lv_pos: wp.array(dtype=wp.vec3), lv_thr: wp.array(dtype=wp.vec3), lv_wi: wp.array(dtype=wp.vec3),
                   lv_mis: wp.array(dtype=wp.vec3), lv_prim: wp.array(dtype=wp.int32), vm_weight: float, power: int):
        """Camera vertex v connected to light vertex j (s >= 2): (ok, the shadow ray's origin,
        direction and t_max, what it brings unoccluded)."""
        none = wp.vec3(0.0)
        q = lv_pos[j]
        dv = q - v.p
        dist2 = wp.dot(dv, dv)
        if dist2 <= 0.0:
            return 0, none, none, float(0.0), none
        dist = wp.sqrt(dist2)
        dv = dv / dist
        wo_l = to_local(dv, v.fs, v.ft, v.n, v.zs)
        fc, pc_dir, pc_rev = vertex_eval(sf, v.mat, v.kind, v.alb, v.uv, v.wi, wo_l, 0)
        if max3(fc) <= 0.0:
            return 0, none, none, float(0.0), none
        lwi = lv_wi[j]
        lprim = lv_prim[j]
        lng, ln, lfs, lft, lzs, lmat, lkind, lalb, luv, lvalid = surface_at(accel, sf, lprim, q, -lwi)
        lwi_l = to_local(lwi, lfs, lft, ln, lzs)
        lwo_l = to_local(-dv, lfs, lft, ln, lzs)
        fl, pl_dir, pl_rev = vertex_eval(sf, lmat, lkind, lalb, luv, lwi_l, lwo_l, 1)
        fl = fl * adjoint_factor(sf, lng, ln, -dv)
        if max3(fl) <= 0.0:
            return 0, none, none, float(0.0), none
        lm = lv_mis[j]
        cam_pdf_a = pc_dir * wp.abs(lwo_l[2]) / dist2
        light_pdf_a = pl_dir * wp.abs(wo_l[2]) / dist2
        w = weight_connect(lm, m, cam_pdf_a, light_pdf_a, pl_rev, pc_rev, vm_weight, power)
        return (1, offset_origin(v.p, v.ng, dv, sf.eps), dv, dist * (1.0 - 1.0e-4),
                wp.cw_mul(thr, wp.cw_mul(wp.cw_mul(fc, fl), lv_thr[j])) * (w / dist2))

    @wp.func
    def merge_term(sf: Surfaces, v: PathVertex, m: wp.vec3, thr: wp.vec3, length: int, max_len: int,
                   vc_weight: float, power: int, vm_norm: float, radius: float, cells: KdCells, grid: wp.uint64,
                   merge_slot: wp.array(dtype=wp.int32), lv_pos: wp.array(dtype=wp.vec3),
                   lv_thr: wp.array(dtype=wp.vec3), lv_wi: wp.array(dtype=wp.vec3), lv_mis: wp.array(dtype=wp.vec3),
                   lv_len: wp.array(dtype=wp.int32)) -> wp.vec3:
        """Camera vertex v merged with the light vertices of every subpath within the radius."""
        mc = MergeCtx()
        mc.sf = sf
        mc.p = v.p
        mc.fs = v.fs
        mc.ft = v.ft
        mc.n = v.n
        mc.zs = v.zs
        mc.mat = v.mat
        mc.kind = v.kind
        mc.alb = v.alb
        mc.uv = v.uv
        mc.wi = v.wi
        mc.m = m
        mc.r2 = radius * radius
        mc.length = length
        mc.max_len = max_len
        mc.vc_weight = vc_weight
        mc.power = power
        mc.lv_pos = lv_pos
        mc.lv_thr = lv_thr
        mc.lv_wi = lv_wi
        mc.lv_mis = lv_mis
        mc.lv_len = lv_len
        acc = wp.vec3(0.0)
        if wp.static(use_cells):
            acc = kd_cells_for_each(cells, merge_slot, v.p, radius, mc)
        else:
            acc = hashgrid_for_each(grid, merge_slot, v.p, radius, mc)
        return wp.cw_mul(thr, acc) * vm_norm

    @wp.func
    def camera_scatter(sf: Surfaces, v: PathVertex, thr: wp.vec3, m: wp.vec3, length: int, rr_depth: int,
                       rng: wp.uint32, use_vc: int, vm_weight: float, vc_weight: float, power: int):
        """A camera subpath scattering at v (radiance mode, Russian roulette): (ok (0: it ends), rng,
        throughput, MIS quantities, next origin and direction)."""
        bs = vertex_sample(sf, v.mat, v.kind, v.alb, v.uv, v.wi, wp.randf(rng), wp.vec2(wp.randf(rng), wp.randf(rng)), 0)
        if bs.pdf <= 0.0 or max3(bs.weight) <= 0.0:
            return 0, rng, thr, m, v.p, v.p
        keep = survival(bs.weight, length, rr_depth, wp.randf(rng))
        if keep == 0.0:
            return 0, rng, thr, m, v.p, v.p
        thr_out = wp.cw_mul(thr, bs.weight) / keep
        wo = to_world(bs.wo, v.fs, v.ft, v.n, v.zs)
        return (1, rng, thr_out,
                vertex_scatter(sf, v.mat, v.kind, v.alb, v.uv, v.wi, bs, m, use_vc, vm_weight, vc_weight, power, 0),
                offset_origin(v.p, v.ng, wo, sf.eps), wo)

    return PathFuncs(dispatch(kinds).is_delta, light_vertex, to_camera, light_scatter, camera_vertex, nee, connection,
                     merge_term, camera_scatter)


@wp.func
def cutout_merge_weight(accel: KdAccel, v: PathVertex) -> float:
    """A merge at camera vertex v weighs 1 / opacity there (engine/scene/cutouts.py: both subpaths
    stopped on the partly opaque surface; the connections' vertices need no such weight)."""
    return stay_weight(accel.cut, v.prim, accel.v0[v.prim], accel.v1[v.prim], accel.v2[v.prim], v.p)


@functools.cache
def vcm_kernels(closest, any_hit, kinds: tuple, merge: str = "kd-cells", features: PathFeatures = PathFeatures()):
    """(light_paths, camera_paths) for the tracer's closest-hit and any-hit walks, the scene's
    BSDF kinds (every kind used, engine/photon/vcm/runner.used_kinds), the merging index
    (engine/photon/vcm/merge_index.py: kd-cells or hashgrid) and its lights and camera (path_features)."""
    F = path_funcs(kinds, merge, features)
    light_start = light_start_func(features.lights)
    camera_start = camera_start_func(features.thinlens, features.ortho)
    radiance_hit = light_funcs(features.lights)[2]
    is_delta, light_vertex, to_camera, light_scatter = F.is_delta, F.light_vertex, F.to_camera, F.light_scatter
    camera_vertex, nee, connection, merge_term, camera_scatter = (F.camera_vertex, F.nee, F.connection,
                                                                  F.merge_term, F.camera_scatter)

    @wp.kernel(module="unique")
    def light_paths(accel: KdAccel, sf: Surfaces, L: VcmLights, cam: CameraParams, cam_inv: wp.mat33, a_pix: float,
                    n_light: float, spp: int, seed: int, seq_first: wp.uint32, seq_seed: int, coherent: int,
                    cone: float, max_len: int, rr_depth: int, slots: int, power: int,
                    vm_weight: float, vc_weight: float, hit_weight: float, use_vc: int, store: int, connect: int,
                    lt_only: int,
                    side: Side, splat: wp.array(dtype=wp.vec3),
                    lv_pos: wp.array(dtype=wp.vec3), lv_thr: wp.array(dtype=wp.vec3), lv_wi: wp.array(dtype=wp.vec3),
                    lv_mis: wp.array(dtype=wp.vec3), lv_prim: wp.array(dtype=wp.int32),
                    lv_len: wp.array(dtype=wp.int32), lv_count: wp.array(dtype=wp.int32)):
        i = wp.tid()
        ok, rng, o, d, thr, m, finite = light_start(L, accel, i, seed, seq_first, seq_seed, coherent, cone,
                                                    hit_weight, power)
        count = int(0)
        rays = int(0)
        if ok != 0:
            for length in range(1, max_len):
                t, prim = closest(accel, side, i, o, d, 0.0, 3.0e38)
                rays += 1
                if prim < 0:
                    break
                alive, v, m, thr = light_vertex(accel, sf, prim, o, d, t, length, finite, m, thr, power)
                if alive == 0:
                    break
                if not is_delta(sf.bsdf, v.mat):
                    if store != 0 and count < slots:
                        keep_vertex(lv_pos, lv_thr, lv_wi, lv_mis, lv_prim, lv_len, i * slots + count, v, d, thr, m,
                                    length)
                        count += 1
                    if connect != 0:
                        seen, so, sd, st, c, pixel, rng = to_camera(sf, cam, cam_inv, a_pix, n_light, spp,
                                                                    lt_only, vm_weight, power, v, m, thr, rng)
                        if seen != 0:
                            ts, ps = any_hit(accel, side, i, so, sd, 0.0, st)
                            rays += 1
                            if ps < 0:
                                wp.atomic_add(splat, pixel, c)
                if length + 2 > max_len:
                    break
                alive, rng, thr, m, o, d = light_scatter(sf, v, thr, m, length, rr_depth, rng, use_vc, vm_weight,
                                                         vc_weight, power)
                if alive == 0:
                    break
        lv_count[i] = count
        wp.atomic_add(side.rays, 0, wp.int64(rays))

    @wp.kernel(module="unique")
    def camera_paths(accel: KdAccel, sf: Surfaces, L: VcmLights, cam: CameraParams, a_pix: float, n_light: float,
                     num_light: int, spp: int, seed: int, pass_k: int, seq_seed: int, max_len: int, rr_depth: int, slots: int, power: int,
                     vm_weight: float, vc_weight: float, use_vc: int, use_vm: int, lt_only: int, vm_norm: float,
                     radius: float, cells: KdCells, grid: wp.uint64, merge_slot: wp.array(dtype=wp.int32),
                     side: Side,
                     lv_pos: wp.array(dtype=wp.vec3), lv_thr: wp.array(dtype=wp.vec3), lv_wi: wp.array(dtype=wp.vec3),
                     lv_mis: wp.array(dtype=wp.vec3), lv_prim: wp.array(dtype=wp.int32),
                     lv_len: wp.array(dtype=wp.int32), lv_count: wp.array(dtype=wp.int32),
                     out: wp.array(dtype=wp.vec3)):
        c = wp.tid()
        out[c] = wp.vec3(0.0)
        ok, rng, o, d, m = camera_start(cam, a_pix, n_light, spp, c, seed, pass_k, seq_seed, power)
        if ok == 0:
            return
        thr = wp.vec3(1.0)
        color = wp.vec3(0.0)
        lp = light_partner(c, num_light)
        rays = int(0)
        for length in range(1, max_len + 1):
            t, prim = closest(accel, side, c, o, d, 0.0, 3.0e38)
            rays += 1
            if prim < 0:
                le, direct_pdf, emission_pdf = radiance_hit(L, accel, prim, o, d)
                if max3(le) > 0.0:
                    color += emission_term(thr, le, m, direct_pdf, emission_pdf, length, use_vc, power)
                break
            alive, valid, v, m = camera_vertex(accel, sf, prim, o, d, t, m, power)
            if alive == 0:
                break
            le, direct_pdf, emission_pdf = radiance_hit(L, accel, prim, v.p, d)
            if max3(le) > 0.0:
                color += emission_term(thr, le, m, direct_pdf, emission_pdf, length, use_vc, power)
            if lt_only != 0 or length >= max_len or valid == 0:
                break
            if not is_delta(sf.bsdf, v.mat):
                if use_vc != 0:
                    lit, rng, so, sd, st, cn = nee(L, accel, sf, v, m, thr, rng, vm_weight, power)
                    if lit != 0:
                        ts, ps = any_hit(accel, side, c, so, sd, 0.0, st)
                        rays += 1
                        if ps < 0:
                            color += cn
                    # connections to every vertex of the paired light subpath (s >= 2)
                    for k in range(lv_count[lp]):
                        j = lp * slots + k
                        if lv_len[j] + 1 + length > max_len:
                            break
                        linked, so, sd, st, cc = connection(accel, sf, v, m, thr, j, lv_pos, lv_thr, lv_wi, lv_mis,
                                                            lv_prim, vm_weight, power)
                        if linked != 0:
                            ts, ps = any_hit(accel, side, c, so, sd, 0.0, st)
                            rays += 1
                            if ps < 0:
                                color += cc
                if use_vm != 0:
                    color += merge_term(sf, v, m, thr * cutout_merge_weight(accel, v), length, max_len, vc_weight,
                                        power, vm_norm, radius, cells, grid, merge_slot, lv_pos, lv_thr, lv_wi,
                                        lv_mis, lv_len)
            alive, rng, thr, m, o, d = camera_scatter(sf, v, thr, m, length, rr_depth, rng, use_vc, vm_weight,
                                                      vc_weight, power)
            if alive == 0:
                break
        out[c] = color
        wp.atomic_add(side.rays, 0, wp.int64(rays))

    return light_paths, camera_paths


@wp.kernel
def compact_vertices(slots: int, lv_count: wp.array(dtype=wp.int32), offsets: wp.array(dtype=wp.int32),
                     lv_pos: wp.array(dtype=wp.vec3), merge_pos: wp.array(dtype=wp.vec3),
                     merge_slot: wp.array(dtype=wp.int32)):
    """Light path i's vertices to merge_pos[offsets[i] ...] (an exclusive scan of the counts):
    the same order whichever thread ran first."""
    i = wp.tid()
    base = offsets[i]
    for k in range(lv_count[i]):
        j = i * slots + k
        merge_pos[base + k] = lv_pos[j]
        merge_slot[base + k] = j


@wp.kernel
def resolve_vcm(colors: wp.array(dtype=wp.vec3), splat: wp.array(dtype=wp.vec3), spp: int, width: int,
                img: wp.array(dtype=wp.vec3)):
    """Pixel p: the mean of its camera subpaths plus the light tracing splatted onto it."""
    p = wp.tid()
    x = p % width
    y = p // width
    j = pixel_slot(x, y, width)  # its camera paths: j * spp ... (tile order, engine/photon/eye.py)
    s = wp.vec3(0.0)
    for k in range(spp):
        s += colors[j * spp + k]
    img[p] = s / float(spp) + splat[p]
