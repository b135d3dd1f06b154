"""A picture of a posed body: the stage (cameras, floor) planned once for a whole sequence,
then one frame at a time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli.kernels.geometry import vertex_normals
from posecli.render.camera import VIEWS, Camera, frame_camera
from posecli.render.options import TURNTABLE_FRAMES, RenderOptions
from posecli.render.raster import rasterise
from posecli.render.shading import composite, contact_shadow, floor_layer, shade_body

__all__ = ["Stage", "bounds_of", "plan_stage", "render_frame"]

BAND_SAMPLES = 1 << 23  # samples rasterised at once (about 130 MB of buffers at most)


@dataclass(frozen=True)
class Stage:
    """Everything fixed over a sequence: one camera per frame (the same one unless orbiting),
    the ground height and the floor disc (centre (x, z) and radius, metres)."""

    cameras: tuple[Camera, ...]
    ground: float
    centre: np.ndarray
    radius: float

    def camera(self, frame: int) -> Camera:
        return self.cameras[frame % len(self.cameras)]


def bounds_of(vertices: np.ndarray) -> np.ndarray:
    """vertices : (..., V, 3) -> (2, 3) lowest and highest coordinates over all of them."""
    flat = np.asarray(vertices).reshape(-1, 3)
    return np.stack([flat.min(axis=0), flat.max(axis=0)]).astype(np.float64)


def plan_stage(bounds: np.ndarray, options: RenderOptions, frames: int = 1) -> Stage:
    """Cameras framed once on the box ``bounds`` (2, 3) of the whole sequence; a turntable
    orbits once over ``frames`` frames (or over its own frame count for a single pose)."""
    lo, hi = bounds
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    if options.turntable:
        count = frames if frames > 1 else TURNTABLE_FRAMES
        yaw0, pitch = VIEWS["three-quarter"]
        views = [(yaw0 + 360.0 * k / count, pitch) for k in range(count)]
    else:
        views = [options.view]
    cameras = frame_camera(corners, views, options.width, options.height,
                           perspective=options.perspective)
    extent = hi - lo
    radius = max(0.5 * float(np.hypot(extent[0], extent[2])) + 0.25 * float(extent[1]),
                 0.3 * float(extent[1]), 1e-3)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[2] + hi[2]) / 2])
    return Stage(tuple(cameras), float(lo[1]), centre, radius)


def render_frame(vertices: np.ndarray, faces: np.ndarray, stage: Stage, options: RenderOptions,
                 frame: int = 0, *, joints: np.ndarray | None = None,
                 parents: np.ndarray | None = None, names: tuple[str, ...] | None = None,
                 two_sided: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One picture -> (H, W, 3) uint8 sRGB and (H, W) coverage of the body in [0, 1].

    vertices : (V, 3) metres;  faces : (F, 3) counter-clockwise from outside;  joints : (J, 3)
    and parents : (J,) for the skeleton overlay;  two_sided : draw back faces too (meshes of
    unknown winding)

    Only the window of the image the body covers is rasterised and shaded, and only the one
    the floor disc covers is lit; the rest is the background as it is.
    """
    camera = stage.camera(frame)
    h, w = camera.height, camera.width
    image = np.empty((h, w, 3), dtype=np.uint8)
    image[:] = options.background
    alpha = np.zeros((h, w), dtype=np.float32)
    factor = options.samples
    fine = camera.scaled(factor)
    xy, depth = fine.project(vertices)
    body = _window(xy / factor, w, h)
    floor = _window(_disc_outline(camera, stage), w, h) if options.floor else None
    if floor is not None:
        shadow = contact_shadow(vertices, faces, stage.ground, stage.centre, stage.radius)
        background = np.asarray(options.background, dtype=np.float32) / 255
        image[floor] = _to_bytes(floor_layer(camera, background, stage.ground, stage.centre,
                                             stage.radius, shadow, *floor))
    if body is not None:
        normals = vertex_normals(np.asarray(vertices, dtype=np.float64), faces)
        key = fine.depth_key(depth)
        rows, cols = body
        # bands of rows bound the sample buffers for any picture size
        band = max(1, BAND_SAMPLES // ((cols.stop - cols.start) * factor * factor))
        for top in range(rows.start, rows.stop, band):
            part = (slice(top, min(top + band, rows.stop)), cols)
            shift = np.array([cols.start, top]) * factor
            frags = rasterise(xy - shift, key, faces, (cols.stop - cols.start) * factor,
                              (part[0].stop - top) * factor, cull=not two_sided)
            rgb, alpha[part] = shade_body(frags, factor, normals, faces, fine,
                                          two_sided=two_sided,
                                          wireframe_xy=xy - shift if options.wireframe else None)
            under = image[part].astype(np.float32) * np.float32(1 / 255)
            image[part] = _to_bytes(composite(rgb, alpha[part], under))
    if options.skeleton != "none" and joints is not None and parents is not None:
        from posecli.render.overlay import draw_skeleton

        image = draw_skeleton(image, camera, joints, parents,
                              names if options.skeleton == "labels" else None)
    return image, alpha


def _to_bytes(rgb: np.ndarray) -> np.ndarray:
    """Colours in [0, 1] -> uint8, rounded to nearest."""
    return np.clip(rgb * np.float32(255) + np.float32(0.5), 0, 255).astype(np.uint8)


def _window(xy: np.ndarray, width: int, height: int) -> tuple[slice, slice] | None:
    """The rows and columns of the pixels touched by points ``xy`` (N, 2), clipped."""
    xy = xy[np.isfinite(xy).all(axis=1)]
    if xy.size == 0:
        return None
    lo = np.maximum(np.floor(xy.min(axis=0)).astype(np.int64) - 1, 0)
    hi = np.minimum(np.ceil(xy.max(axis=0)).astype(np.int64) + 1, [width, height])
    if (hi <= lo).any():
        return None
    return slice(int(lo[1]), int(hi[1])), slice(int(lo[0]), int(hi[0]))


def _disc_outline(camera: Camera, stage: Stage) -> np.ndarray:
    """Screen positions of the rim of the floor disc (the whole image if any of it is
    behind the camera)."""
    angle = np.linspace(0, 2 * np.pi, 65)
    rim = np.stack([stage.centre[0] + stage.radius * np.cos(angle),
                    np.full(angle.shape, stage.ground),
                    stage.centre[1] + stage.radius * np.sin(angle)], axis=1)
    xy, depth = camera.project(rim)
    if camera.perspective and (depth <= 1e-6).any():
        return np.array([[0.0, 0.0], [camera.width, camera.height]])
    return xy
