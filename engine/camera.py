"""Cameras that reproduce Mitsuba 3's `perspective`, `orthographic` and `thinlens` sensors.

perspective: Mitsuba maps a film position sample (sx, sy) in [0,1]^2 through
camera_to_sample = scale(-0.5, -0.5*aspect, 1) * translate(-1, -1/aspect, 0) * perspective(x_fov),
so the camera-space direction through (sx, sy) is
    d = normalize(((1 - 2 sx) tan(x_fov/2), (1 - 2 sy) tan(x_fov/2) / aspect, 1)),
with aspect = W / H, and the world ray is (to_world.translation, to_world * d). Mitsuba then
starts the ray `near_clip` along the optical axis (t is measured from that point); our rays
start at the camera position, so our t = Mitsuba's t + near_clip / d_z.
`x_fov` is read from the loaded sensor, so `fov_axis` (x, y, diagonal, smaller, larger) is
already resolved by Mitsuba.

orthographic (src/sensors/orthographic.cpp): the same film mapping without the perspective
divide, on the near plane: camera-space origin ((1 - 2 sx), (1 - 2 sy) / aspect, near_clip),
world origin to_world * that point (to_world's scale sizes the film plane), direction
normalize(to_world * (0, 0, 1)) for every ray. The ray starts on the near plane, as Mitsuba's.

thinlens (src/sensors/thinlens.cpp): the perspective film point scaled onto the focal plane,
focus_p = focus_distance * ((1 - 2 sx) tan_x, (1 - 2 sy) tan_y, 1); the aperture point
a = aperture_radius * square_to_uniform_disk_concentric(lens) (z = 0); direction
normalize(focus_p - a) in camera space; origin to_world * a moved near_clip / d_z along the
ray, as Mitsuba's (to_world has no scale: Mitsuba refuses one).

`camera_ray(cam, sx, sy, lens)` gives (origin, direction) for every kind; the perspective one is
(cam.origin, camera_ray_dir(cam, sx, sy)), bit for bit what it always was.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from .sampling import square_to_uniform_disk_concentric

KINDS = ("perspective", "orthographic", "thinlens")  # index: CameraParams.kind
PERSPECTIVE, ORTHOGRAPHIC, THINLENS = (wp.constant(k) for k in range(3))


@dataclass
class Camera:
    to_world: np.ndarray  # float64 (4,4)
    x_fov: float          # degrees, horizontal (perspective, thinlens; 0 for orthographic)
    width: int
    height: int
    near_clip: float = 1e-2
    far_clip: float = 1e4
    kind: str = "perspective"      # one of KINDS
    aperture_radius: float = 0.0   # thinlens
    focus_distance: float = 0.0    # thinlens: camera-space z of the focal plane

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"camera kind {self.kind!r}: one of {', '.join(KINDS)}")

    @property
    def origin(self) -> np.ndarray:
        return self.to_world[:3, 3].copy()

    @property
    def tan_half(self) -> tuple[float, float]:
        """tan of half the field of view on x and on y."""
        tx = math.tan(math.radians(self.x_fov) * 0.5)
        return tx, tx * self.height / self.width

    @property
    def film_half(self) -> tuple[float, float]:
        """Camera-space half extents of the film on x and y: tan_half (perspective, thinlens; at
        unit distance) or (1, 1 / aspect) for orthographic (before to_world's scale)."""
        if self.kind == "orthographic":
            return 1.0, self.height / self.width
        return self.tan_half

    def directions(self, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
        """World-space unit directions (float64) for film samples sx, sy in [0,1] (perspective)."""
        tx, ty = self.tan_half
        d = np.stack([(1.0 - 2.0 * sx) * tx, (1.0 - 2.0 * sy) * ty, np.ones_like(sx)], axis=-1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        w = d @ self.to_world[:3, :3].T
        return w / np.linalg.norm(w, axis=-1, keepdims=True)

    def rays(self, sx: np.ndarray, sy: np.ndarray, lens: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World-space origins and unit directions (float64) for film samples sx, sy in [0,1] and
        lens samples (..., 2) in [0,1]^2 (None: the lens centre), as camera_ray."""
        sx, sy = np.asarray(sx, np.float64), np.asarray(sy, np.float64)
        m = self.to_world
        if self.kind == "perspective":
            d = self.directions(sx, sy)
            return np.broadcast_to(self.origin, d.shape).copy(), d
        hx, hy = self.film_half
        fx, fy = (1.0 - 2.0 * sx) * hx, (1.0 - 2.0 * sy) * hy
        if self.kind == "orthographic":
            p = np.stack([fx, fy, np.full_like(fx, self.near_clip)], axis=-1)
            z = m[:3, 2] / np.linalg.norm(m[:3, 2])
            return p @ m[:3, :3].T + m[:3, 3], np.broadcast_to(z, p.shape).copy()
        lens = np.full(sx.shape + (2,), 0.5) if lens is None else np.asarray(lens, np.float64)
        a = self.aperture_radius * disk_concentric(lens)
        a3 = np.concatenate([a, np.zeros(a.shape[:-1] + (1,))], axis=-1)
        f = self.focus_distance
        dc = np.stack([fx * f, fy * f, np.full_like(fx, f)], axis=-1) - a3
        dc /= np.linalg.norm(dc, axis=-1, keepdims=True)
        d = dc @ m[:3, :3].T
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        o = a3 @ m[:3, :3].T + m[:3, 3] + d * (self.near_clip / dc[..., 2:3])
        return o, d

    def pixel_centre_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """One ray per pixel centre ((x+0.5)/W, (y+0.5)/H), row-major (H*W): origins, directions
        (thinlens: through the lens centre)."""
        ys, xs = np.mgrid[0:self.height, 0:self.width]
        sx, sy = (xs.ravel() + 0.5) / self.width, (ys.ravel() + 0.5) / self.height
        if self.kind != "perspective":
            o, d = self.rays(sx, sy)
            return o.astype(np.float32), d.astype(np.float32)
        d = self.directions(sx, sy)
        o = np.broadcast_to(self.origin, d.shape)
        return np.ascontiguousarray(o, np.float32), d.astype(np.float32)

    def warp_params(self) -> "CameraParams":
        tx, ty = self.film_half
        m = self.to_world
        p = CameraParams()
        p.origin = wp.vec3(*self.origin.astype(float))
        p.rot = wp.mat33(*m[:3, :3].ravel().astype(float))
        p.tan_x = float(tx)
        p.tan_y = float(ty)
        p.width = int(self.width)
        p.height = int(self.height)
        p.kind = KINDS.index(self.kind)
        p.near_clip = float(self.near_clip)
        p.aperture_radius = float(self.aperture_radius)
        p.focus_distance = float(self.focus_distance)
        z = m[:3, 2] / max(np.linalg.norm(m[:3, 2]), 1e-30)
        p.axis = wp.vec3(*z.astype(float))
        return p

    def to_dict(self) -> dict:
        d = dict(to_world=self.to_world.tolist(), x_fov=self.x_fov, width=self.width,
                 height=self.height, near_clip=self.near_clip, far_clip=self.far_clip)
        if self.kind != "perspective":
            d.update(kind=self.kind, aperture_radius=self.aperture_radius, focus_distance=self.focus_distance)
        return d


def disk_concentric(u: np.ndarray) -> np.ndarray:
    """Mitsuba's warp::square_to_uniform_disk_concentric of samples (..., 2) in [0,1]^2."""
    x, y = 2.0 * u[..., 0] - 1.0, 2.0 * u[..., 1] - 1.0
    q13 = np.abs(x) < np.abs(y)
    r, rp = np.where(q13, y, x), np.where(q13, x, y)
    with np.errstate(divide="ignore", invalid="ignore"):
        phi = 0.25 * np.pi * rp / r
    phi = np.where(q13, 0.5 * np.pi - phi, phi)
    phi = np.where((x == 0) & (y == 0), 0.0, phi)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


@wp.struct
class CameraParams:
    origin: wp.vec3
    rot: wp.mat33
    tan_x: float          # film half extent on x (perspective, thinlens: at unit distance)
    tan_y: float
    width: int
    height: int
    kind: int             # PERSPECTIVE, ORTHOGRAPHIC, THINLENS
    near_clip: float      # orthographic, thinlens: where the rays start
    aperture_radius: float
    focus_distance: float
    axis: wp.vec3         # orthographic: normalize(to_world * (0, 0, 1))


@wp.func
def camera_ray_dir(cam: CameraParams, sx: float, sy: float) -> wp.vec3:
    """Same mapping as Camera.directions, in float32 on the device (perspective)."""
    d = wp.normalize(wp.vec3((1.0 - 2.0 * sx) * cam.tan_x, (1.0 - 2.0 * sy) * cam.tan_y, 1.0))
    return wp.normalize(cam.rot * d)


@wp.func
def aperture_point(cam: CameraParams, lens: wp.vec2) -> wp.vec3:
    """A thin lens's aperture point (camera space, z 0) for the lens sample `lens` in [0,1]^2, as
    Mitsuba maps it (uniform over the disk)."""
    a2 = square_to_uniform_disk_concentric(lens) * cam.aperture_radius
    return wp.vec3(a2[0], a2[1], 0.0)


@wp.func
def camera_ray(cam: CameraParams, sx: float, sy: float, lens: wp.vec2):
    """(origin, unit direction) of the ray through film sample (sx, sy) in [0,1]^2 and, for
    thinlens, lens sample `lens` in [0,1]^2 (the others ignore it); as Camera.rays."""
    if cam.kind == ORTHOGRAPHIC:
        p = wp.vec3((1.0 - 2.0 * sx) * cam.tan_x, (1.0 - 2.0 * sy) * cam.tan_y, cam.near_clip)
        return cam.origin + cam.rot * p, cam.axis
    if cam.kind == THINLENS:
        a = aperture_point(cam, lens)
        f = cam.focus_distance
        dc = wp.normalize(wp.vec3((1.0 - 2.0 * sx) * cam.tan_x * f, (1.0 - 2.0 * sy) * cam.tan_y * f, f) - a)
        d = wp.normalize(cam.rot * dc)
        return cam.origin + cam.rot * a + d * (cam.near_clip / dc[2]), d
    return cam.origin, camera_ray_dir(cam, sx, sy)


def look_at(origin, target, up) -> np.ndarray:
    """Mitsuba's look_at: camera +z towards target, +y towards up, x = up x dir (left)."""
    o, t, u = (np.asarray(a, np.float64) for a in (origin, target, up))
    d = t - o
    d /= np.linalg.norm(d)
    left = np.cross(u, d)
    left /= np.linalg.norm(left)
    new_up = np.cross(d, left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, new_up, d, o
    return m
