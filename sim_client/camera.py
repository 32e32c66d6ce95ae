"""Perspective RGB cameras rendered with OpenCV polygons, painter's order (far to near).

A camera sits on the ego's roof, looking along the ego's yaw plus its own (left +60,
front 0, right -60 degrees), 800x600 with a 100 degree horizontal field of view. The sky
and the grass fill the frame; the ground polygons follow in layer order; then every
visible face of every body, sorted by depth. Polygons are clipped at the near plane, so
a body beside the camera is drawn correctly. Fog blends by depth; rain adds streaks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from m2da.geometry import heading_vector, wrap_angle

from .scene import GRASS, Ground, Panel, Prism
from .weather import Look

NEAR = 0.3
FAR = 90.0


@dataclass(frozen=True)
class CameraSpec:
    name: str
    yaw: float  # radians, relative to the ego (left +)
    width: int = 800
    height: int = 600
    fov: float = math.radians(100)
    mount: tuple[float, float, float] = (1.0, 0.0, 1.7)  # ego frame, m

    @property
    def focal(self) -> float:
        return self.width / 2 / math.tan(self.fov / 2)

    def intrinsics(self) -> np.ndarray:
        return np.array([[self.focal, 0, self.width / 2], [0, self.focal, self.height / 2], [0, 0, 1.0]])


CAMERAS = (CameraSpec("left", math.radians(60)), CameraSpec("front", 0.0), CameraSpec("right", math.radians(-60)))


def camera_pose(spec: CameraSpec, ego: tuple[float, float, float]) -> tuple[np.ndarray, float]:
    """World position (3,) and yaw of the camera on an ego at (x, y, yaw)."""
    x, y, yaw = ego
    c, s = math.cos(yaw), math.sin(yaw)
    mx, my, mz = spec.mount
    return np.array([x + c * mx - s * my, y + s * mx + c * my, mz]), yaw + spec.yaw


def to_camera(points: np.ndarray, position: np.ndarray, yaw: float) -> np.ndarray:
    """World points (N, 3) -> camera frame (N, 3): x right, y down, z forward."""
    d = points - position
    c, s = math.cos(yaw), math.sin(yaw)
    forward = d[:, 0] * c + d[:, 1] * s
    left = -d[:, 0] * s + d[:, 1] * c
    return np.column_stack([-left, -d[:, 2], forward])


def project(spec: CameraSpec, cam: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) with z > 0 -> pixel (u, v) (N, 2)."""
    f = spec.focal
    return np.column_stack([spec.width / 2 + f * cam[:, 0] / cam[:, 2], spec.height / 2 + f * cam[:, 1] / cam[:, 2]])


def _fixed_point_pixels(spec: CameraSpec, cam: np.ndarray) -> np.ndarray:
    """Pixels of camera-frame points (N, 3) as int32 with 2 fractional bits (fillPoly's
    shift=2), depth floored at the near plane; only valid for polygons wholly in front."""
    uv = project(spec, np.column_stack([cam[:, :2], np.maximum(cam[:, 2], NEAR)]))
    return np.round(np.clip(uv, -8000, 8000) * 4).astype(np.int32)


def _clip_near(poly: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman against z >= NEAR for one camera-frame polygon (K, 3)."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= NEAR, b[2] >= NEAR
        if ina:
            out.append(a)
        if ina != inb:
            t = (NEAR - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out)


@dataclass(frozen=True)
class GroundLayer:
    """One colour's ground polygons in flat arrays: verts (N, 3) world m (z 0), sizes (P,)
    vertices per polygon, polygon (N,) each vertex's polygon, and each polygon's bounding
    circle: centres (P, 2) m, radii (P,) m."""

    color: tuple[int, int, int]
    verts: np.ndarray
    sizes: np.ndarray
    polygon: np.ndarray
    centres: np.ndarray
    radii: np.ndarray

    @classmethod
    def of(cls, color, polys: list[np.ndarray]) -> GroundLayer:
        verts = np.concatenate(polys)
        sizes = np.array([len(p) for p in polys])
        polygon = np.repeat(np.arange(len(polys)), sizes)
        centres = np.array([p.mean(0) for p in polys])
        radii = np.array([np.linalg.norm(p - c, axis=1).max() for p, c in zip(polys, centres)])
        return cls(color, np.column_stack([verts, np.zeros(len(verts))]), sizes, polygon, centres, radii)

    def in_depth(self, pos: np.ndarray, yaw: float) -> np.ndarray:
        """(P,) bool: the polygons that may reach depths between NEAR and FAR from a camera at
        `pos` (3,) m looking along `yaw`. A polygon's depths lie within its circle's radius of
        its centre's, and one wholly behind NEAR or beyond FAR is not drawn
        (`Renderer._draw_ground`); of a town's 90,000 ground vertices a camera keeps about a tenth."""
        forward = (self.centres - pos[:2]) @ heading_vector(yaw)
        reach = self.radii + 1e-3  # m: rounding
        return (forward + reach > NEAR) & (forward - reach < FAR)


class Renderer:
    """Renders the three cameras of an ego; holds the town's ground polygons in flat arrays."""

    def __init__(self, ground: Ground, cameras=CAMERAS):
        self.cameras = cameras
        self.layers = [GroundLayer.of(color, polys) for color, polys in ground.layers]
        self.backgrounds: dict[tuple[int, int, Look], np.ndarray] = {}  # `_background`'s

    def render(self, spec: CameraSpec, ego: tuple[float, float, float], prisms: list[Prism], panels: list[Panel],
               look: Look, rng: np.random.Generator | None = None) -> np.ndarray:
        """One camera's image, HxWx3 uint8 RGB."""
        pos, yaw = camera_pose(spec, ego)
        img = self._background(spec.height, spec.width, look).copy()
        for layer in self.layers:
            kept = layer.in_depth(pos, yaw)
            if kept.any():
                shade = 1.0 - 0.35 * look.wet if layer.color[0] < 100 else 1.0
                self._draw_ground(img, spec, pos, yaw, layer.verts[kept[layer.polygon]], layer.sizes[kept],
                                  layer.color, shade, look)
        self._draw_bodies(img, spec, pos, yaw, prisms, panels, look)
        if look.rain > 0 and rng is not None:
            self._rain(img, look, rng)
        return img

    def _background(self, height: int, width: int, look: Look) -> np.ndarray:
        """The sky above the horizon and the grass below it, HxWx3 uint8: made once per size
        and look, as filling 800x600 with a colour takes 3-4 ms and copying it 0.1 ms."""
        key = (height, width, look)
        if key not in self.backgrounds:
            img = np.empty((height, width, 3), np.uint8)
            img[:height // 2] = look.sky
            img[height // 2:] = self._shade(GRASS, 1.0, 40.0, look)
            self.backgrounds[key] = img
        return self.backgrounds[key]

    def _draw_ground(self, img, spec, pos, yaw, verts, sizes, color, lambert, look):
        """One layer's polygons, vertices (N, 3) in order, sizes (P,): those wholly in front
        go to fillPoly in batches by depth band (for fog); those crossing the near plane are
        clipped one by one."""
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        cam = to_camera(verts, pos, yaw)
        z = cam[:, 2]
        zmin, zmax = np.minimum.reduceat(z, starts), np.maximum.reduceat(z, starts)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = spec.width / 2 + spec.focal * cam[:, 0] / np.maximum(z, NEAR)
        umin, umax = np.minimum.reduceat(u, starts), np.maximum.reduceat(u, starts)
        visible = (zmax > NEAR) & (zmin < FAR) & (umax > -spec.width) & (umin < 2 * spec.width)
        uv = _fixed_point_pixels(spec, cam)
        bands: dict[int, list[np.ndarray]] = {}
        near = self._shade(color, lambert, 1.0, look)  # the colour of those crossing the near plane
        for k in np.nonzero(visible)[0]:
            a, n = starts[k], sizes[k]
            if zmin[k] >= NEAR:
                bands.setdefault(int(min(zmin[k], FAR) // 10), []).append(uv[a:a + n])
            else:
                self._fill(img, spec, cam[a:a + n], near)
        for band, polys in bands.items():
            cv2.fillPoly(img, polys, self._shade(color, lambert, band * 10 + 5, look), lineType=cv2.LINE_8, shift=2)

    def _draw_bodies(self, img, spec, pos, yaw, prisms, panels, look):
        """Every camera-facing side and top of the prisms, and the panels, far to near."""
        faces = []
        light_dir = heading_vector(look.sun_azimuth)
        half_fov = spec.fov / 2 + 0.45
        for p in prisms:
            rel = p.footprint.mean(0) - pos[:2]
            dist = float(np.hypot(*rel))
            off_axis = abs(wrap_angle(math.atan2(rel[1], rel[0]) - yaw))
            if dist > FAR or (dist > 4.0 and off_axis > half_fov):
                continue
            fp = p.footprint
            nxt = np.roll(fp, -1, axis=0)
            edge = nxt - fp
            normal = np.column_stack([edge[:, 1], -edge[:, 0]]) / np.maximum(np.hypot(edge[:, 0], edge[:, 1]),
                                                                            1e-9)[:, None]
            facing = np.einsum("ij,ij->i", (fp + nxt) / 2 - pos[:2], normal) < 0
            lambert = 0.6 + 0.4 * np.maximum(0.0, normal @ light_dir)
            for i in np.nonzero(facing)[0]:
                quad = np.array([[*fp[i], p.z0], [*nxt[i], p.z0], [*nxt[i], p.z1], [*fp[i], p.z1]])
                faces.append((quad, p.color, float(lambert[i]), False))
            if p.z1 < pos[2]:
                faces.append((np.column_stack([fp, np.full(len(fp), p.z1)]), p.color, 1.1, False))
        faces += [(panel.points, panel.color, 1.0, panel.emissive) for panel in panels]
        if not faces:
            return
        sizes = np.array([len(f[0]) for f in faces])
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        cam = to_camera(np.concatenate([f[0] for f in faces]), pos, yaw)
        z = cam[:, 2]
        depth = np.add.reduceat(z, starts) / sizes
        zmin, zmax = np.minimum.reduceat(z, starts), np.maximum.reduceat(z, starts)
        uv = _fixed_point_pixels(spec, cam)
        colors = self._shade_many(np.array([f[1] for f in faces], dtype=float), np.array([f[2] for f in faces]),
                                  np.maximum(depth, 0.0), look)
        for k in np.argsort(-depth):
            if zmax[k] < NEAR or depth[k] > FAR or depth[k] < -1.0:
                continue
            color = faces[k][1] if faces[k][3] else tuple(int(c) for c in colors[k])
            a, n = starts[k], sizes[k]
            if zmin[k] >= NEAR:
                cv2.fillPoly(img, [uv[a:a + n]], color, lineType=cv2.LINE_8, shift=2)
            else:
                self._fill(img, spec, cam[a:a + n], color)

    def _fill(self, img, spec, cam, color):
        """Fill one camera-frame polygon, clipped at the near plane."""
        if np.min(cam[:, 2]) < NEAR:
            cam = _clip_near(cam)
            if len(cam) < 3:
                return
        uv = np.clip(project(spec, cam), -8000, 8000)
        if uv[:, 0].max() < 0 or uv[:, 0].min() > spec.width or uv[:, 1].max() < 0 or uv[:, 1].min() > spec.height:
            return
        cv2.fillPoly(img, [np.round(uv * 4).astype(np.int32)], color, lineType=cv2.LINE_8, shift=2)

    @staticmethod
    def _shade_many(colors: np.ndarray, lambert: np.ndarray, depth: np.ndarray, look: Look) -> np.ndarray:
        """`_shade` for many faces at once: colors (F, 3), lambert (F,), depth (F,) -> (F, 3)."""
        c = colors * (lambert * look.brightness)[:, None] * np.array(look.tint)
        if math.isfinite(look.fog_distance):
            f = (1 - 0.5 ** (depth / look.fog_distance))[:, None]
            c = c * (1 - f) + np.array(look.sky, dtype=float) * f
        return np.clip(c, 0, 255)

    @staticmethod
    def _shade(color, lambert: float, depth: float, look: Look) -> tuple[int, int, int]:
        """Surface colour lit by `lambert` and the daylight, fogged by `depth` (m)."""
        c = Renderer._shade_many(np.array([color], dtype=float), np.array([lambert]), np.array([depth]), look)[0]
        return tuple(int(v) for v in c)

    @staticmethod
    def _rain(img, look: Look, rng: np.random.Generator):
        h, w = img.shape[:2]
        n = int(400 * look.rain)
        x0 = rng.integers(0, w, n)
        y0 = rng.integers(0, h, n)
        length = rng.integers(8, 25, n)
        overlay = img.copy()
        for x, y, dy in zip(x0, y0, length):
            cv2.line(overlay, (int(x), int(y)), (int(x) - 2, int(y + dy)), (200, 200, 210), 1)
        cv2.addWeighted(overlay, 0.5, img, 0.5, 0, dst=img)
