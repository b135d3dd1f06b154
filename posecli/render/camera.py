"""Cameras: where the viewer stands, and how world points land on the image.

The bodies face +Z with +Y up and their left towards +X. A view is a (yaw, pitch) pair in
degrees: yaw turns the camera about +Y starting in front of the body (yaw 90 looks at the body's
left side), pitch raises it (90 looks straight down, with the body's front at the bottom of the
picture). Image coordinates are pixels from the top-left corner, x right and y down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["VIEWS", "Camera", "frame_camera", "view_basis"]

# name -> (yaw, pitch) degrees
VIEWS: dict[str, tuple[float, float]] = {
    "front": (0.0, 0.0), "back": (180.0, 0.0), "left": (90.0, 0.0), "right": (-90.0, 0.0),
    "top": (0.0, 90.0), "three-quarter": (32.0, 12.0),
}
FOV_DEGREES = 28.0  # vertical field of view of the default perspective camera
MARGIN = 0.08  # fraction of the image left free on each side of the framed box


def view_basis(yaw: float, pitch: float) -> np.ndarray:
    """(3, 3) rows: right, up, and the direction from the target towards the camera."""
    y, p = np.radians(yaw), np.radians(pitch)
    back = np.array([np.cos(p) * np.sin(y), np.sin(p), np.cos(p) * np.cos(y)])
    right = np.array([np.cos(y), 0.0, -np.sin(y)])
    up = np.cross(back, right)
    return np.stack([right, up, back])


@dataclass(frozen=True)
class Camera:
    """A camera looking at ``target`` along ``-basis[2]`` from ``distance`` away.

    basis : (3, 3) rows right, up, back (unit, orthogonal);  target : (3,) metres
    focal : pixels per metre at the target (orthographic) or per unit of tangent (perspective)
    """

    basis: np.ndarray
    target: np.ndarray
    distance: float
    focal: float
    width: int
    height: int
    perspective: bool = True

    @property
    def position(self) -> np.ndarray:
        return self.target + self.distance * self.basis[2]

    def scaled(self, factor: int) -> Camera:
        """The same view on an image ``factor`` times larger each way (supersampling)."""
        return Camera(self.basis, self.target, self.distance, self.focal * factor,
                      self.width * factor, self.height * factor, self.perspective)

    def view_space(self, points: np.ndarray) -> np.ndarray:
        """points : (..., 3) world -> (..., 3) (right, up, depth in front of the camera)."""
        rel = (np.asarray(points, dtype=np.float64) - self.target) @ self.basis.T
        rel[..., 2] = self.distance - rel[..., 2]
        return rel

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """points : (..., 3) world -> (..., 2) pixel positions and (...,) depth in metres."""
        v = self.view_space(points)
        scale = self.focal / v[..., 2] if self.perspective else self.focal
        x = self.width / 2 + v[..., 0] * scale
        y = self.height / 2 - v[..., 1] * scale
        return np.stack([x, y], axis=-1), v[..., 2]

    def depth_key(self, depth: np.ndarray) -> np.ndarray:
        """A depth key linear in screen space (what the rasteriser interpolates)."""
        return -1.0 / depth if self.perspective else depth

    def ground_hits(self, ground: float, px: np.ndarray, py: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Where the rays through the image points ``py`` (h,) x ``px`` (w,) (pixels, a
        pixel's centre at +0.5) meet the plane y = ``ground``: x and z (h, w) and whether the
        ray meets it in front of the camera.

        The camera's right axis is horizontal, so each is ``a[row] + b[row] * x[col]``."""
        xs = (np.asarray(px, dtype=np.float64) - self.width / 2) / self.focal
        ys = (self.height / 2 - np.asarray(py, dtype=np.float64)) / self.focal
        right, up, back = self.basis
        pos = self.position
        if self.perspective:  # ray pos + s (x right + y up - back)
            dy = ys * up[1] - back[1]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(dy < -1e-12, (ground - pos[1]) / dy, -1.0)
            ax, az = pos[0] + t * (ys * up[0] - back[0]), pos[2] + t * (ys * up[2] - back[2])
            bx, bz = t * right[0], t * right[2]
        else:  # ray pos + x right + y up - s back
            if back[1] < 1e-12:
                t = np.full(ys.shape, -1.0)
            else:
                t = (pos[1] + ys * up[1] - ground) / back[1]
            ax, az = pos[0] + ys * up[0] - t * back[0], pos[2] + ys * up[2] - t * back[2]
            bx, bz = np.full(ys.shape, right[0]), np.full(ys.shape, right[2])
        hx = ax[:, None] + bx[:, None] * xs[None, :]
        hz = az[:, None] + bz[:, None] * xs[None, :]
        return hx, hz, np.broadcast_to((t > 0)[:, None], hx.shape)


def frame_camera(points: np.ndarray, views: list[tuple[float, float]], width: int, height: int,
                 *, perspective: bool = True) -> list[Camera]:
    """One camera per view, all with the same target and zoom, fitted so that every point
    (e.g. the corners of the bounding box of a whole animation) shows in every view.

    points : (N, 3) world, metres;  views : (yaw, pitch) pairs in degrees
    """
    points = np.asarray(points, dtype=np.float64)
    lo, hi = points.min(axis=0), points.max(axis=0)
    target = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-6)
    distance = radius / np.tan(np.radians(FOV_DEGREES) / 2) + radius
    half_w, half_h = width / 2 * (1 - 2 * MARGIN), height / 2 * (1 - 2 * MARGIN)
    fit = np.inf
    for yaw, pitch in views:
        cam = Camera(view_basis(yaw, pitch), target, distance, 1.0, width, height, perspective)
        v = cam.view_space(points)
        if perspective:
            x, y = v[:, 0] / v[:, 2], v[:, 1] / v[:, 2]
        else:
            x, y = v[:, 0], v[:, 1]
        ex = max(float(np.abs(x).max()), 1e-9)
        ey = max(float(np.abs(y).max()), 1e-9)
        fit = min(fit, half_w / ex, half_h / ey)
    return [Camera(view_basis(yaw, pitch), target, distance, fit, width, height, perspective)
            for yaw, pitch in views]
