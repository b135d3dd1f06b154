"""Render a triangle mesh (OBJ) to a PNG with numpy alone: a quick visual check of posed bodies.

    python tools/render_png.py body.obj body.png --views front,side --size 480

Orthographic views of a +Y-up mesh (front: looking along -Z, side: looking along -X from the
body's left, back, top), flat Lambert shading with a z-buffer, views side by side. Only the
``v`` and ``f`` lines of the OBJ are read (polygons are fanned into triangles).
"""

from __future__ import annotations

import argparse
import struct
import sys
import zlib
from pathlib import Path

import numpy as np

# view name -> (right axis, up axis, towards-viewer axis) as rows of a rotation matrix
VIEWS = {
    "front": np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]]),
    "back": np.array([[-1.0, 0, 0], [0, 1, 0], [0, 0, -1]]),
    "side": np.array([[0, 0, -1.0], [0, 1, 0], [1, 0, 0]]),
    "top": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
}


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (F, 3) of an OBJ file."""
    verts, tris = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
            tris.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.array(verts), np.array(tris, dtype=np.int64)


def render(vertices: np.ndarray, faces: np.ndarray, view: str = "front", size: int = 480,
           bounds: tuple[np.ndarray, float] | None = None) -> np.ndarray:
    """One view as (size, size, 3) uint8; ``bounds`` = (centre (3,), half extent) fixes framing."""
    p = vertices @ VIEWS[view].T
    if bounds is None:
        lo, hi = vertices.min(0), vertices.max(0)
        bounds = ((lo + hi) / 2, float((hi - lo).max()) / 2 * 1.05)
    centre, half = bounds
    c = centre @ VIEWS[view].T
    scale = (size / 2) / half
    px = (p[:, 0] - c[0]) * scale + size / 2
    py = size / 2 - (p[:, 1] - c[1]) * scale
    tri = p[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-12
    light = np.array([0.35, 0.5, 0.8])
    shade = np.clip(normal @ (light / np.linalg.norm(light)), 0, 1) * 0.75 + 0.2
    back = normal[:, 2] <= 0  # back faces: drawn reddish to expose wrong orientation
    depth = np.full((size, size), -np.inf)
    image = np.full((size, size, 3), 255.0)
    xs, ys, zs = px[faces], py[faces], tri[:, :, 2]
    for i in np.argsort(-zs.mean(1)):
        x, y = xs[i], ys[i]
        x0, x1 = max(int(x.min()), 0), min(int(np.ceil(x.max())), size - 1)
        y0, y1 = max(int(y.min()), 0), min(int(np.ceil(y.max())), size - 1)
        if x0 > x1 or y0 > y1:
            continue
        gx, gy = np.meshgrid(np.arange(x0, x1 + 1) + 0.5, np.arange(y0, y1 + 1) + 0.5)
        d = (y[1] - y[2]) * (x[0] - x[2]) + (x[2] - x[1]) * (y[0] - y[2])
        if abs(d) < 1e-12:
            continue
        a = ((y[1] - y[2]) * (gx - x[2]) + (x[2] - x[1]) * (gy - y[2])) / d
        b = ((y[2] - y[0]) * (gx - x[2]) + (x[0] - x[2]) * (gy - y[2])) / d
        inside = (a >= -1e-6) & (b >= -1e-6) & (a + b <= 1 + 1e-6)
        z = a * zs[i, 0] + b * zs[i, 1] + (1 - a - b) * zs[i, 2]
        win = depth[y0:y1 + 1, x0:x1 + 1]
        hit = inside & (z > win)
        win[hit] = z[hit]
        colour = (np.array([200.0, 90, 80]) if back[i] else np.array([225.0, 190, 160]))
        image[y0:y1 + 1, x0:x1 + 1][hit] = colour * shade[i] if not back[i] else colour
    return image.astype(np.uint8)


def png_bytes(rgb: np.ndarray) -> bytes:
    """An RGB uint8 image (H, W, 3) as PNG bytes."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[r].tobytes() for r in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + tag + data
                + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF))

    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(raw, 6))
            + chunk(b"IEND", b""))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("meshes", nargs="+", type=Path, help="OBJ files, then the output PNG")
    parser.add_argument("--views", default="front,side")
    parser.add_argument("--size", type=int, default=480)
    args = parser.parse_args(argv)
    *inputs, output = args.meshes
    if not inputs:
        parser.error("expected at least one OBJ and an output PNG")
    meshes = [read_obj(p) for p in inputs]
    allv = np.concatenate([v for v, _ in meshes])
    lo, hi = allv.min(0), allv.max(0)
    bounds = ((lo + hi) / 2, float((hi - lo).max()) / 2 * 1.05)
    tiles = [render(v, f, view, args.size, bounds) for v, f in meshes
             for view in args.views.split(",")]
    output.write_bytes(png_bytes(np.concatenate(tiles, axis=1)))
    print(f"wrote {output} ({len(tiles)} views)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
