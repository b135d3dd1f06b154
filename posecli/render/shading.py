"""Shading of the rasterised body, the floor with its contact shadow, and compositing.

Colours are computed in linear light and encoded with a gamma of 1/2.2 (``linear ** (1 / 2.2)``).
The body's coverage of a pixel counts its supersamples, while its colour is shaded once per pixel
(at the first covered sample); the body is laid over the floor and background by that coverage,
so an empty pixel keeps the background colour exactly.
"""

from __future__ import annotations

import numpy as np

from posecli.render.camera import Camera
from posecli.render.raster import Fragments, rasterise

__all__ = ["composite", "contact_shadow", "floor_layer", "shade_body"]

ALBEDO = np.array([0.62, 0.56, 0.50])  # a light clay, linear
# (direction towards the light in camera space (right, up, back), linear intensity, wrap)
LIGHTS = (
    (np.array([-0.75, 0.60, 0.45]), np.array([1.05, 1.00, 0.94]), 0.15),  # key, upper left
    (np.array([0.85, 0.10, 0.45]), np.array([0.26, 0.30, 0.36]), 0.25),  # fill, right
)
AMBIENT = np.array([0.07, 0.075, 0.085])
SKY = np.array([0.08, 0.085, 0.095])  # extra ambient on faces turned up
GAMMA = 1 / 2.2
FLOOR_TINT = 0.07  # how much darker than the background the floor is
SHADOW_STRENGTH = 0.55


def shade_body(frags: Fragments, factor: int, normals: np.ndarray, faces: np.ndarray,
               camera: Camera, *, two_sided: bool = False,
               wireframe_xy: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The body's colour and coverage per pixel of ``factor`` x ``factor`` samples.

    Coverage counts the samples; colour is shaded once per pixel, at its first covered sample
    (as multisampling does): the silhouette is antialiased at the cost of one shading per pixel.
    normals : (V, 3) unit world-space vertex normals;  camera : the camera of the fragments
    wireframe_xy : (V, 2) the screen positions the fragments were drawn from, to darken the
    triangle edges (a wireframe of the visible surface only)
    -> (h, w, 3) gamma-encoded colours in [0, 1] (0 where empty), (h, w) coverage in [0, 1]
    """
    fh, fw = frags.face.shape
    h, w = fh // factor, fw // factor
    # (h, w, factor * factor) samples of each pixel
    blocks = frags.covered.reshape(h, factor, w, factor).transpose(0, 2, 1, 3).reshape(h, w, -1)
    alpha = blocks.sum(axis=2, dtype=np.float32) * np.float32(1.0 / (factor * factor))
    pixel = alpha > 0
    first = blocks.argmax(axis=2)[pixel]
    rows, cols = np.nonzero(pixel)
    chosen = (rows * factor + first // factor, cols * factor + first % factor)
    face = frags.face[chosen]
    b12 = frags.bary12[chosen]
    bary = np.concatenate([1.0 - b12.sum(axis=1, keepdims=True), b12], axis=1)
    corner = faces[face]  # (N, 3) vertex ids of each sample's triangle
    view_normals = (normals @ camera.basis.T).astype(np.float32)
    # n[s] = sum_k bary[s, k] view_normals[corner[s, k]]
    n = (bary[:, 0:1] * view_normals[corner[:, 0]] + bary[:, 1:2] * view_normals[corner[:, 1]]
         + bary[:, 2:3] * view_normals[corner[:, 2]])
    n /= np.maximum(np.sqrt((n * n).sum(axis=1, keepdims=True)), 1e-12)
    if two_sided:
        n[n[:, 2] < 0] *= -1
    up = (n @ camera.basis[:, 1].astype(np.float32)) * 0.5 + 0.5  # world up in camera space
    light = AMBIENT.astype(np.float32) + up[:, None] * SKY.astype(np.float32)
    for direction, colour, wrap in LIGHTS:
        d = (direction / np.linalg.norm(direction)).astype(np.float32)
        lam = np.clip((n @ d + wrap) / (1 + wrap), 0.0, 1.0)
        light += lam[:, None] * colour.astype(np.float32)
    rgb = np.clip(ALBEDO.astype(np.float32) * light, 0.0, 1.0) ** np.float32(GAMMA)
    if wireframe_xy is not None:
        near = _edge_distance(wireframe_xy, face, bary, faces) < 0.4 * factor
        rgb *= np.where(near, 0.55, 1.0).astype(np.float32)[:, None]
    out = np.zeros((h, w, 3), dtype=np.float32)
    out[pixel] = rgb
    return out, alpha


def _edge_distance(xy, face, bary, faces) -> np.ndarray:
    """Distance in samples from each covered sample to the nearest edge of its triangle:
    barycentric k times twice the area over the length of the edge opposite corner k."""
    p = xy[faces[face]]  # (N, 3, 2)
    e = np.stack([p[:, 2] - p[:, 1], p[:, 0] - p[:, 2], p[:, 1] - p[:, 0]], axis=1)
    length = np.maximum(np.linalg.norm(e, axis=2), 1e-12)  # edge opposite corner k
    twice_area = np.abs(e[:, 2, 0] * e[:, 1, 1] - e[:, 2, 1] * e[:, 1, 0])
    return (bary * twice_area[:, None] / length).min(axis=1)


def contact_shadow(vertices: np.ndarray, faces: np.ndarray, ground: float,
                   centre: np.ndarray, radius: float, cells: int = 128) -> np.ndarray:
    """A soft darkening of the floor under the body, (cells, cells) in [0, 1].

    Drawn from below, the lowest body point over each floor cell gives its height above the
    ground; a contact term falls off quickly with that height, a low term slowly, an occupancy
    term gives a broad soft shadow, each blurred. Heights and blurs are fractions of the floor
    radius, so the shadow looks the same at any scale (a body in metres, a mesh in millimetres).
    Cell (i, j) covers x from centre_x - radius + j * size, z likewise with i.
    """
    size = 2 * radius / cells
    xy = np.stack([(vertices[:, 0] - centre[0] + radius) / size,
                   (vertices[:, 2] - centre[1] + radius) / size], axis=1)
    frags = rasterise(xy, vertices[:, 1], faces, cells, cells, cull=False)
    height = np.where(frags.covered, frags.depth - ground, np.inf) / radius
    height = np.maximum(height, 0)
    contact = np.exp(-height / 0.06)
    low = np.exp(-height / 0.45)
    occupied = frags.covered.astype(np.float64)
    # blurs of 2.5, 6 and 11 cells: about 4, 9 and 17 % of the radius
    shadow = 0.8 * _blur(contact, 2.5) + 0.35 * _blur(low, 6.0) + 0.2 * _blur(occupied, 11.0)
    return np.clip(shadow, 0.0, 1.0)


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur, ``sigma`` in cells, zero outside."""
    r = max(1, int(3 * sigma))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / max(sigma, 1e-6)) ** 2)
    k /= k.sum()
    padded = np.pad(a, r)
    rows = np.lib.stride_tricks.sliding_window_view(padded, 2 * r + 1, axis=1) @ k
    return np.lib.stride_tricks.sliding_window_view(rows, 2 * r + 1, axis=0) @ k


def floor_layer(camera: Camera, background: np.ndarray, ground: float, centre: np.ndarray,
                radius: float, shadow: np.ndarray | None, rows: slice, cols: slice) -> np.ndarray:
    """The floor disc and its shadow over the background in the pixels ``rows`` x ``cols``,
    (h, w, 3) float32 gamma-encoded in [0, 1]; exactly the background outside the disc and
    where the floor is not seen (from below).

    The floor is smooth, so a large one is computed on 2 x 2 pixel blocks (at their
    centres): a quarter of the work, steps far below one level of 8-bit colour."""
    bg = np.asarray(background, dtype=np.float32)
    shape = (rows.stop - rows.start, cols.stop - cols.start)
    if camera.position[1] <= ground + 1e-6 or 0 in shape:
        out = np.empty(shape + (3,), dtype=np.float32)
        out[:] = bg
        return out
    step = 2 if min(shape) >= 128 else 1
    py = np.arange(rows.start, rows.stop, step) + step / 2
    px = np.arange(cols.start, cols.stop, step) + step / 2
    out = np.empty((len(py), len(px), 3), dtype=np.float32)
    out[:] = bg
    hx, hz, hit = camera.ground_hits(ground, px, py)
    hx = (hx - centre[0]).astype(np.float32) / np.float32(radius)
    hz = (hz - centre[1]).astype(np.float32) / np.float32(radius)
    r2 = hx * hx + hz * hz
    on = hit & (r2 < 1.0)  # the disc: everything else keeps the background exactly
    hx, hz = hx[on], hz[on]
    # 1 inside 0.55 R, smoothly 0 at R: the floor fades into the background
    u = np.clip((1.0 - np.sqrt(r2[on])) / np.float32(0.45), 0.0, 1.0)
    fade = u * u * (3 - 2 * u)
    dark = np.float32(FLOOR_TINT) * fade
    if shadow is not None:
        cells = shadow.shape[0]
        gx = (hx + 1) * (cells / 2) - 0.5
        gz = (hz + 1) * (cells / 2) - 0.5
        dark += np.float32(SHADOW_STRENGTH) * fade * _sample(shadow.astype(np.float32), gz, gx)
    out[on] = bg * (1.0 - np.clip(dark, 0.0, 1.0))[:, None]
    if step > 1:
        out = out.repeat(step, axis=0).repeat(step, axis=1)[:shape[0], :shape[1]]
    return out


def _sample(grid: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``grid`` at fractional (row, column), 0 outside."""
    n = grid.shape[0]
    padded = np.pad(grid, 1)
    i = np.clip(i + 1, 0, n + 0.999)
    j = np.clip(j + 1, 0, n + 0.999)
    i0, j0 = np.floor(i).astype(np.int64), np.floor(j).astype(np.int64)
    fi, fj = i - i0, j - j0
    i1, j1 = np.minimum(i0 + 1, n + 1), np.minimum(j0 + 1, n + 1)
    top = padded[i0, j0] * (1 - fj) + padded[i0, j1] * fj
    bottom = padded[i1, j0] * (1 - fj) + padded[i1, j1] * fj
    return top * (1 - fi) + bottom * fi


def composite(rgb: np.ndarray, alpha: np.ndarray, under: np.ndarray) -> np.ndarray:
    """The body (colours ``rgb`` (h, w, 3), coverage ``alpha`` (h, w)) over ``under``."""
    return rgb * alpha[..., None] + (1.0 - alpha)[..., None] * under
