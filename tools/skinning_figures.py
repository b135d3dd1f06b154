"""Measure and picture the skinning methods on the built-in ``makehuman`` body.

    python tools/skinning_figures.py                 # the figures, one line per pose and method
    python tools/skinning_figures.py --obj out/      # also OBJ files out/<pose>_<method>.obj

Poses (:func:`poses`): the left forearm twisted 90 and 150 degrees about its own axis, the left
arm raised to 170 degrees of abduction, a deep squat, and sitting (``configs/makehuman_sit.yaml``
without its shape). Measures:

* wrist ring area: the vertices of the forearm within a 6 mm slab perpendicular to the forearm
  axis, 2.5 cm before the hand_l joint (picked at rest), projected onto the plane perpendicular
  to the posed axis; the area of their 2D convex hull;
* shoulder ball volume (``--ball``): the body inside an 11 cm ball about the upperarm_l joint
  (the pivot, so a rigidly turned arm would keep it), by winding numbers on an 8 mm grid;
* shoulder volume: the faces whose three vertices have more than half their weight on
  upperarm_l and clavicle_l, closed by a fan from the region's boundary to the boundary's
  centroid (the fan adds no volume with that apex), volume by the divergence theorem.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

METHODS = ("lbs", "dqs", "cor")


def joint(model, name: str) -> int:
    return model.joint_names.index(name)


def twist_pose(model, degrees: float) -> np.ndarray:
    """(J, 3): lowerarm_l turned about the direction from lowerarm_l to hand_l (at rest, where
    the local and world frames agree)."""
    _, rest = model.shape()
    axis = rest[joint(model, "hand_l")] - rest[joint(model, "lowerarm_l")]
    pose = np.zeros((model.num_joints, 3))
    pose[joint(model, "lowerarm_l")] = np.radians(degrees) * axis / np.linalg.norm(axis)
    return pose


def raise_pose(model, degrees: float = 170.0) -> np.ndarray:
    """(J, 3): upperarm_l turned about +Z (the forward axis) until the upper arm's direction is
    ``degrees`` from hanging straight down, in the frontal plane."""
    _, rest = model.shape()
    bone = rest[joint(model, "lowerarm_l")] - rest[joint(model, "upperarm_l")]
    now = np.degrees(np.arctan2(bone[0], -bone[1]))  # abduction at rest
    pose = np.zeros((model.num_joints, 3))
    pose[joint(model, "upperarm_l")] = [0, 0, np.radians(degrees - now)]
    return pose


def squat_pose(model) -> np.ndarray:
    """(J, 3): a deep squat: thighs 110 degrees forward, knees 140 degrees, feet flat."""
    pose = np.zeros((model.num_joints, 3))
    for side, s in (("l", 1), ("r", -1)):
        pose[joint(model, f"thigh_{side}")] = np.radians([-110, -8 * s, 10 * s])
        pose[joint(model, f"calf_{side}")] = np.radians([140, 0, 0])
        pose[joint(model, f"foot_{side}")] = np.radians([-30, 0, 0])
    pose[joint(model, "spine_01")] = np.radians([25, 0, 0])
    return pose


def sit_pose(model) -> np.ndarray:
    """(J, 3): the pose of configs/makehuman_sit.yaml."""
    values = {"thigh_l": [-81, -8, 6], "thigh_r": [-81, 8, -6], "calf_l": [76, 10, -9],
              "calf_r": [76, -10, 9], "upperarm_l": [-15, -13, -33], "upperarm_r": [-15, 13, 33],
              "lowerarm_l": [6, -18, 20], "lowerarm_r": [6, 18, -20]}
    pose = np.zeros((model.num_joints, 3))
    for name, value in values.items():
        pose[joint(model, name)] = np.radians(value)
    return pose


def poses(model) -> dict[str, np.ndarray]:
    return {"twist150": twist_pose(model, 150), "handtwist150": hand_twist_pose(model, 150),
            "overhead": raise_pose(model), "squat": squat_pose(model), "sit": sit_pose(model)}


def hand_twist_pose(model, degrees: float) -> np.ndarray:
    """(J, 3): hand_l turned about the forearm's axis (the wrist's candy-wrapper case)."""
    pose = twist_pose(model, degrees)
    pose[joint(model, "hand_l")] = pose[joint(model, "lowerarm_l")]
    pose[joint(model, "lowerarm_l")] = 0
    return pose


def forearm_ring(model, at: float, half: float = 0.004) -> np.ndarray:
    """Indices of the arm's vertices in the slab ``at`` metres along the forearm axis from
    lowerarm_l (picked at rest; negative ``at`` is the elbow side)."""
    _, rest = model.shape()
    a, b = rest[joint(model, "lowerarm_l")], rest[joint(model, "hand_l")]
    axis = (b - a) / np.linalg.norm(b - a)
    along = (model.v_template - a) @ axis
    radial = np.linalg.norm((model.v_template - a) - along[:, None] * axis, axis=1)
    arm = model.weights[:, [joint(model, n) for n in ("upperarm_l", "lowerarm_l", "hand_l")]]
    return np.flatnonzero((arm.sum(1) > 0.5) & (np.abs(along - at) < half) & (radial < 0.08))


def rings(model) -> dict[str, np.ndarray]:
    """The elbow ring (where upperarm_l and lowerarm_l share the weight) and the wrist ring
    (just before hand_l, where lowerarm_l and hand_l share it)."""
    _, rest = model.shape()
    length = float(np.linalg.norm(rest[joint(model, "hand_l")] - rest[joint(model, "lowerarm_l")]))
    return {"elbow": forearm_ring(model, 0.0), "wrist": forearm_ring(model, length - 0.004)}


def ring_area(vertices: np.ndarray, joints: np.ndarray, model, ring: np.ndarray) -> float:
    """Area (m^2) of the convex hull of the ring projected perpendicular to the posed forearm."""
    from scipy.spatial import ConvexHull

    a, b = joints[joint(model, "lowerarm_l")], joints[joint(model, "hand_l")]
    axis = (b - a) / np.linalg.norm(b - a)
    helper = np.eye(3)[np.argmin(np.abs(axis))]
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    points = vertices[ring] - b
    return float(ConvexHull(np.stack([points @ u, points @ w], axis=1)).volume)


def shoulder_faces(model) -> np.ndarray:
    """Faces whose three vertices are mostly weighted to upperarm_l and clavicle_l."""
    share = model.weights[:, [joint(model, "upperarm_l"), joint(model, "clavicle_l")]].sum(1)
    return model.faces[np.all(share[model.faces] > 0.5, axis=1)]


def region_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Volume (m^3) enclosed by ``faces`` with each boundary loop closed by a fan to the loop's
    centroid (divergence theorem over the faces and the fans)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    rim = edges[counts[inverse.ravel()] == 1]  # oriented as in their faces
    n = len(vertices)
    graph = coo_matrix((np.ones(len(rim)), (rim[:, 0], rim[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    origin = vertices[faces].reshape(-1, 3).mean(axis=0)
    tris = [vertices[faces] - origin]
    for loop in np.unique(label[rim[:, 0]]):
        edge = rim[label[rim[:, 0]] == loop]
        apex = vertices[np.unique(edge)].mean(axis=0) - origin
        fan = np.stack([vertices[edge[:, 1]] - origin, vertices[edge[:, 0]] - origin,
                        np.broadcast_to(apex, (len(edge), 3))], axis=1)
        tris.append(fan)
    tri = np.concatenate(tris)
    return float(np.einsum("fi,fi->f", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6)


def sphere_volume(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray,
                  radius: float = 0.11, spacing: float = 0.008) -> float:
    """Volume (m^3) of the body inside a ball about ``centre``: grid points in the ball whose
    winding number about the closed mesh exceeds 1/2 (solid angles by Van Oosterom and
    Strackee), times the cell volume. About a pivot joint, a rigid limb keeps this volume."""
    axis = np.arange(-radius, radius + 1e-12, spacing)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    points = centre + grid[np.linalg.norm(grid, axis=1) <= radius]
    tri = vertices[faces]
    inside = 0
    for p0 in range(0, len(points), 256):
        p = points[p0:p0 + 256]
        a, b, c = (tri[None, :, k] - p[:, None] for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc
               + np.einsum("pfi,pfi->pf", a, c) * lb + np.einsum("pfi,pfi->pf", b, c) * la)
        winding = np.arctan2(det, den).sum(axis=1) / (2 * np.pi)
        inside += int(np.count_nonzero(winding > 0.5))
    return inside * spacing ** 3


def figures(model) -> dict[str, dict[str, float]]:
    """Per measured pose and method, the measure relative to rest (1.0 = unchanged): the elbow
    and wrist rings under both twists, the shoulder volume with the arm overhead."""
    ring, faces = rings(model), shoulder_faces(model)
    rest = model.forward()
    ring0 = {k: ring_area(rest.vertices, rest.joints, model, r) for k, r in ring.items()}
    vol0 = region_volume(rest.vertices, faces)
    measured = {"twist90": twist_pose(model, 90), "twist150": twist_pose(model, 150),
                "handtwist90": hand_twist_pose(model, 90),
                "handtwist150": hand_twist_pose(model, 150), "overhead": raise_pose(model)}
    out: dict[str, dict[str, float]] = {}
    for name, pose in measured.items():
        for method in METHODS:
            posed = model.forward(pose, skinning=method)
            if name == "overhead":
                out.setdefault("overhead shoulder volume", {})[method] = (
                    region_volume(posed.vertices, faces) / vol0)
                continue
            for where, r in ring.items():
                area = ring_area(posed.vertices, posed.joints, model, r) / ring0[where]
                out.setdefault(f"{name} {where} ring area", {})[method] = area
    return out


def ball_figures(model) -> dict[str, float]:
    """The shoulder's volume inside an 11 cm ball about upperarm_l, arm overhead, against rest."""
    rest = model.forward()
    centre = rest.joints[joint(model, "upperarm_l")]
    before = sphere_volume(rest.vertices, model.faces, centre)
    pose = raise_pose(model)
    return {m: sphere_volume(model.forward(pose, skinning=m).vertices, model.faces, centre)
            / before for m in METHODS}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obj", type=Path, help="folder for OBJ files of every pose and method")
    parser.add_argument("--ball", action="store_true", help="also the shoulder's volume in a "
                        "ball about upperarm_l (slow: about a minute)")
    args = parser.parse_args(argv)
    from posecli.readers import load_model

    model = load_model("makehuman", dtype=np.float64)
    for name, values in figures(model).items():
        text = ", ".join(f"{m} {100 * (v - 1):+.1f} %" for m, v in values.items())
        print(f"{name:<32} {text}")
    if args.ball:
        text = ", ".join(f"{m} {100 * (v - 1):+.1f} %" for m, v in ball_figures(model).items())
        print(f"{'overhead shoulder ball volume':<32} {text}")
    if args.obj:
        from posecli.writers import Mesh, serialize

        args.obj.mkdir(parents=True, exist_ok=True)
        for name, pose in poses(model).items():
            for method in METHODS:
                posed = model.forward(pose, skinning=method)
                target = args.obj / f"{name}_{method}.obj"
                files = serialize(Mesh(posed.vertices, model.faces), "obj", target.name)
                target.write_bytes(next(iter(files.values())))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

