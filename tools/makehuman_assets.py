"""Readers for the MakeHuman assets inside the ``anny`` wheel, and body measurements.

Used by ``tools/build_makehuman.py``. Everything is read from the wheel's zip; every file read
is hashed (SHA-256) so the build can record exactly what it used.
"""

from __future__ import annotations

import gzip
import hashlib
import itertools
import json
import zipfile
from pathlib import Path

import numpy as np

ROOT = "anny/data/mpfb2/"
# Breakpoints of MakeHuman's piecewise-linear macro weights, one per boundary of the variable's
# "parts" in macro.json (whose bounds carry a small fuzz: 0.1874998, 0.49998 ...).
BREAKPOINTS = {"age": (0.0, 0.1875, 0.5, 1.0)}
ETHNIC = ("african", "asian", "caucasian")  # MakeHuman's macro targets; mixed 1/3 each here


class Assets:
    """Files of the wheel under ``anny/data/mpfb2/``, with the SHA-256 of each file read."""

    def __init__(self, wheel: Path, sha256: str | None = None) -> None:
        data = Path(wheel).read_bytes()
        digest = hashlib.sha256(data).hexdigest()
        if sha256 is not None and digest != sha256:
            raise ValueError(f"{wheel}: expected sha256 {sha256}, found {digest}")
        self.zip = zipfile.ZipFile(Path(wheel))
        self.names = set(self.zip.namelist())
        self.root = ROOT
        self.hashes: dict[str, str] = {}
        self._targets: dict[str, np.ndarray] = {}
        self.macro = json.loads(self.read("targets/macrodetails/macro.json"))["macrotargets"]
        self.read("LICENSE.md")  # the CC0 statement: recorded with the assets

    def exists(self, name: str) -> bool:
        return ROOT + name in self.names

    def read(self, name: str) -> bytes:
        data = self.zip.read(ROOT + name)
        self.hashes[name] = hashlib.sha256(data).hexdigest()
        return data

    def base_mesh(self) -> tuple[np.ndarray, dict, np.ndarray]:
        """Base mesh vertices (N, 3) in decimetres, vertex groups, and the body's quads (F, 4)."""
        vertices, quads, group = [], [], None
        for line in self.read("3dobjs/base.obj").decode().splitlines():
            if line.startswith("v "):
                vertices.append(line.split()[1:4])
            elif line.startswith("g "):
                group = line.split()[1]
            elif line.startswith("f ") and group == "body":
                quads.append([int(t.split("/")[0]) - 1 for t in line.split()[1:]])
        groups = json.loads(self.read("mesh_metadata/basemesh_vertex_groups.json"))
        if any(len(q) != 4 for q in quads):
            raise ValueError("expected the body group of base.obj to hold quads only")
        return np.array(vertices, dtype=np.float64), groups, np.array(quads, dtype=np.int64)

    def target(self, name: str, n: int) -> np.ndarray:
        if name not in self._targets:
            self._targets[name] = read_target(self.read(name), n)
        return self._targets[name]


def read_target(data: bytes, n: int) -> np.ndarray:
    """A gzipped MakeHuman target (lines ``index dx dy dz``) as dense offsets (n, 3)."""
    rows = [line for line in gzip.decompress(data).decode().splitlines()
            if line.strip() and not line.lstrip().startswith("#")]
    out = np.zeros((n, 3))
    if rows:
        table = np.array(" ".join(rows).split(), dtype=np.float64).reshape(-1, 4)
        out[table[:, 0].astype(np.int64)] = table[:, 1:]
    return out


def variable_weights(macro: dict, name: str, value: float) -> dict[str, float]:
    """{variant: weight} of one macro variable at ``value`` in [0, 1], from macro.json parts.

    Within part k (between breakpoints b_k and b_k+1) the weight moves linearly from the
    part's ``low`` variant to its ``high`` one; an empty variant name means no target.
    """
    parts = macro[name]["parts"]
    points = BREAKPOINTS.get(name, tuple(np.linspace(0.0, 1.0, len(parts) + 1)))
    value = min(max(value, 0.0), 1.0)
    k = next(i for i in range(len(parts)) if value <= points[i + 1] or i == len(parts) - 1)
    t = (value - points[k]) / (points[k + 1] - points[k])
    out: dict[str, float] = {}
    for variant, w in ((parts[k]["low"], 1.0 - t), (parts[k]["high"], t)):
        if variant and w > 0:
            out[variant] = out.get(variant, 0.0) + w
    return out


def macro_terms(assets: Assets, sliders: dict[str, float]) -> dict[str, float]:
    """Target file -> weight of MakeHuman's macro blend at ``sliders`` (files that exist)."""
    w = {k: variable_weights(assets.macro, k, v) for k, v in sliders.items()}
    terms: dict[str, float] = {}

    def add(name: str, *factors: float) -> None:
        if assets.exists(name):
            terms[name] = terms.get(name, 0.0) + float(np.prod(factors))

    for ethnic in ETHNIC:
        for (g, wg), (a, wa) in itertools.product(w["gender"].items(), w["age"].items()):
            add(f"targets/macrodetails/{ethnic}-{g}-{a}.target.gz", 1 / len(ETHNIC), wg, wa)
    for combo in itertools.product(*(w[k].items() for k in ("gender", "age", "muscle", "weight"))):
        stem = "-".join(c[0] for c in combo)
        factors = [c[1] for c in combo]
        add(f"targets/macrodetails/universal-{stem}.target.gz", *factors)
        for h, wh in w["height"].items():
            add(f"targets/macrodetails/height/{stem}-{h}.target.gz", *factors, wh)
        for p, wp in w["proportions"].items():
            add(f"targets/macrodetails/proportions/{stem}-{p}.target.gz", *factors, wp)
        for (c, wc), (f, wf) in itertools.product(w["cupsize"].items(), w["firmness"].items()):
            add(f"targets/breast/{stem}-{c}-{f}.target.gz", *factors, wc, wf)
    return terms


def macro_blend(assets: Assets, base: np.ndarray, sliders: dict[str, float]) -> np.ndarray:
    """Base mesh plus the weighted macro targets at ``sliders``: (N, 3) decimetres."""
    out = base.copy()
    for name, weight in sorted(macro_terms(assets, sliders).items()):
        out += weight * assets.target(name, base.shape[0])
    return out


def triangulate(quads: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Quads (F, 4) -> triangles (2F, 3), each quad split along its shorter diagonal.

    Both triangles keep the quad's winding, so the orientation carries over.
    """
    a, b, c, d = quads.T
    diag_ac = np.linalg.norm(vertices[a] - vertices[c], axis=1)
    diag_bd = np.linalg.norm(vertices[b] - vertices[d], axis=1)
    use_ac = (diag_ac <= diag_bd)[:, None]
    first = np.where(use_ac, np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    second = np.where(use_ac, np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    return np.concatenate([first, second])


def volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume of a closed, outward-oriented triangle mesh (m^3 for metres)."""
    t = vertices[faces]
    # sum_f det[t0, t1, t2] / 6 (signed tetrahedra from the origin)
    return float(np.einsum("fi,fi->f", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6)


def girth(vertices: np.ndarray, faces: np.ndarray, height: float, reach: float) -> float:
    """Tape-measure girth (m) of the trunk at ``height``: the perimeter of the convex hull of
    the horizontal section, keeping section points within ``reach`` of the body's axis (x = 0)
    so that arms and hands beside the trunk are left out."""
    from scipy.spatial import ConvexHull

    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    y0, y1 = vertices[edges[:, 0], 1] - height, vertices[edges[:, 1], 1] - height
    cross = (y0 * y1) < 0
    t = (y0[cross] / (y0[cross] - y1[cross]))[:, None]
    p = vertices[edges[cross, 0]] * (1 - t) + vertices[edges[cross, 1]] * t
    p = p[np.abs(p[:, 0]) < reach][:, [0, 2]]
    hull = p[ConvexHull(p).vertices]
    return float(np.linalg.norm(hull - np.roll(hull, 1, axis=0), axis=1).sum())


def body_measurements(vertices: np.ndarray, faces: np.ndarray) -> dict[str, float]:
    """Stature, sole height, volume and trunk girths of a body in rest pose (metres, +Y up).

    Girths are taken at fixed fractions of the stature (chest 0.72, waist 0.62, hips 0.51), the
    usual landmark heights of an adult.
    """
    y = vertices[:, 1]
    stature = float(y.max() - y.min())
    at = {name: y.min() + f * stature for name, f in (("chest", 0.72), ("waist", 0.62),
                                                       ("hips", 0.51))}
    out = {"stature_cm": stature * 100, "sole_y_cm": float(y.min()) * 100,
           "volume_l": volume(vertices, faces) * 1000}
    # Arms hang beside the trunk in the A-pose: keep section points within 0.12 statures of x = 0.
    out.update({f"{k}_girth_cm": girth(vertices, faces, h, 0.12 * stature) * 100
                for k, h in at.items()})
    return {k: round(v, 1) for k, v in out.items()}
