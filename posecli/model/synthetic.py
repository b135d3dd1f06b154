"""Models generated in code: random models of any size (tests, benchmarks) and ``tiny``, a small
stick-figure humanoid with SMPL's 24 joint names that ships with posecli as the fast test body.

Both return arrays in the native layout (see :mod:`posecli.readers.native`).
"""

from __future__ import annotations

import json

import numpy as np

from posecli.model.smpl_tables import SMPL_JOINT_NAMES, SMPL_PARENTS

__all__ = [ "humanoid_arrays", "random_model_arrays", "random_pose",
]


# Rest joint positions of the tiny humanoid (metres, +Y up, facing +Z, feet on y = 0), close to
# SMPL's neutral body so that specs written for SMPL look similar on it.
_TINY_JOINTS = np.array([
    [0.00, 0.93, 0.00], [0.08, 0.85, 0.00], [-0.08, 0.85, 0.00], [0.00, 1.04, -0.01],
    [0.10, 0.48, 0.01], [-0.10, 0.48, 0.01], [0.00, 1.17, 0.00], [0.10, 0.08, -0.03],
    [-0.10, 0.08, -0.03], [0.00, 1.23, 0.01], [0.11, 0.02, 0.09], [-0.11, 0.02, 0.09],
    [0.00, 1.45, -0.01], [0.07, 1.37, 0.00], [-0.07, 1.37, 0.00], [0.00, 1.54, 0.03],
    [0.17, 1.40, -0.01], [-0.17, 1.40, -0.01], [0.43, 1.39, -0.03], [-0.43, 1.39, -0.03],
    [0.68, 1.39, -0.02], [-0.68, 1.39, -0.02], [0.76, 1.39, -0.02], [-0.76, 1.39, -0.02],
])
_TINY_RADII = np.array([0.11, 0.075, 0.075, 0.11, 0.05, 0.05, 0.12, 0.04, 0.04, 0.12, 0.03,
                        0.03, 0.05, 0.05, 0.05, 0.10, 0.045, 0.045, 0.035, 0.035, 0.03, 0.03,
                        0.02, 0.02])
# Each joint's segment runs to the joint named here, or by the offset given (end of a chain).
_SEGMENT_END = {0: 3, 1: 4, 2: 5, 3: 6, 4: 7, 5: 8, 6: 9, 7: 10, 8: 11, 9: 12, 12: 15, 13: 16,
                14: 17, 16: 18, 17: 19, 18: 20, 19: 21, 20: 22, 21: 23}
_SEGMENT_TIP = {10: [0.0, 0.0, 0.07], 11: [0.0, 0.0, 0.07], 15: [0.0, 0.2, 0.0],
                22: [0.08, 0.0, 0.0], 23: [-0.08, 0.0, 0.0]}


def _segment(j: int) -> tuple[np.ndarray, float]:
    """End point and end radius of joint j's segment."""
    if j in _SEGMENT_END:
        return _TINY_JOINTS[_SEGMENT_END[j]], _TINY_RADII[_SEGMENT_END[j]]
    return _TINY_JOINTS[j] + np.asarray(_SEGMENT_TIP[j]), 0.8 * _TINY_RADII[j]


def _tube(start, end, r0, r1, rings, sides):
    """Closed tube from start to end: side vertices ring by ring, then the two cap centres.

    -> vertices (rings * sides + 2, 3), faces (F, 3) local indices, the unit axis, and each
    vertex's position along the axis in [0, 1]
    """
    axis = end - start
    d = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 0, 1.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    s = np.linspace(0, 1, rings)
    phi = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * w  # (sides, 3)
    radius = r0 + (r1 - r0) * s
    side = (start + s[:, None, None] * axis + radius[:, None, None] * ring).reshape(-1, 3)
    grid = np.arange(rings * sides).reshape(rings, sides)
    a, b = grid[:-1], grid[1:]
    an, bn = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    quads = np.stack([a, an, bn, b], axis=-1).reshape(-1, 4)
    c0, c1 = rings * sides, rings * sides + 1
    faces = np.concatenate([
        quads[:, [0, 2, 1]], quads[:, [0, 3, 2]],
        np.stack([np.full(sides, c0), grid[0], np.roll(grid[0], -1)], axis=-1),
        np.stack([np.full(sides, c1), np.roll(grid[-1], -1), grid[-1]], axis=-1),
    ])
    verts = np.concatenate([side, [start, end]])
    along = np.concatenate([np.repeat(s, sides), [0.0, 1.0]])
    return verts, faces, d, along


def humanoid_arrays(rings: int = 6, sides: int = 8) -> dict[str, np.ndarray]:
    """The ``tiny`` built-in body: one closed tube per bone, two-joint weights blended over the
    bone's first third, a regressor averaging each joint's first ring, four named shape
    parameters and pose correctives that bulge the skin where a joint bends."""
    parents = np.array(SMPL_PARENTS)
    n_joints = len(parents)
    verts, faces, weights, bone, axes, first_ring = [], [], [], [], [], {}
    count = 0
    for j in range(n_joints):
        end, r1 = _segment(j)
        v, f, d, along = _tube(_TINY_JOINTS[j], end, _TINY_RADII[j], r1, rings, sides)
        first_ring[j] = count + np.arange(sides)
        w = np.zeros((len(v), n_joints))
        p = parents[j]
        if p < 0:
            w[:, j] = 1.0
        else:  # half parent at the joint, all own from a third of the way along
            w[:, j] = 0.5 + 0.5 * np.clip(along / 0.35, 0, 1)
            w[:, p] = 1 - w[:, j]
        verts.append(v)
        faces.append(f + count)
        weights.append(w)
        bone.append(np.full(len(v), j))
        axes.append(np.broadcast_to(d, v.shape))
        count += len(v)
    v_template = np.concatenate(verts)
    f = np.concatenate(faces).astype(np.int32)
    w = np.concatenate(weights)
    bone = np.concatenate(bone)
    axis = np.concatenate(axes)
    n_verts = len(v_template)

    # Rings are centred on their joints, so the regressor reproduces _TINY_JOINTS exactly.
    regressor = np.zeros((n_joints, n_verts))
    for j in range(n_joints):
        regressor[j, first_ring[j]] = 1.0 / sides

    # Shape space: height (+10 cm at the head per unit), girth (+20 % radius per unit), arm span
    # (+10 % of the arm's length per unit), leg length (+5 cm at the hips per unit).
    radial = v_template - _TINY_JOINTS[bone]
    radial -= np.sum(radial * axis, axis=1, keepdims=True) * axis
    height = np.zeros_like(v_template)
    height[:, 1] = v_template[:, 1] / _TINY_JOINTS[15, 1] * 0.10
    arm = np.isin(bone, [16, 17, 18, 19, 20, 21, 22, 23])
    arm_span = np.zeros_like(v_template)
    arm_span[arm, 0] = np.sign(v_template[arm, 0]) * (np.abs(v_template[arm, 0]) - 0.17) * 0.1
    hip = _TINY_JOINTS[0, 1]
    leg = np.zeros_like(v_template)
    leg[:, 1] = np.minimum(v_template[:, 1], hip) / hip * 0.05
    shapedirs = np.stack([height, 0.2 * radial, arm_span, leg], axis=-1)

    # Pose correctives: bending joint j by angle t gives trace(R_j - I) = 2 (cos t - 1) < 0; push
    # the skin of the blend region outward by up to 1 cm per unit of it, a crude volume keeper.
    posedirs = np.zeros((n_verts, 3, 9 * (n_joints - 1)))
    normal = radial / np.maximum(np.linalg.norm(radial, axis=1, keepdims=True), 1e-9)
    for j in range(1, n_joints):
        region = 4 * w[:, j] * (1 - w[:, j]) * (bone == j)
        for diag in (0, 4, 8):
            posedirs[:, :, 9 * (j - 1) + diag] = -0.01 * region[:, None] * normal

    meta = {"description": "tiny synthetic humanoid with SMPL's 24 joint names, made in code",
            "units": "m", "up_axis": "y"}
    return {
        "v_template": v_template, "f": f, "weights": w, "parents": parents,
        "J_regressor": regressor, "shapedirs": shapedirs, "posedirs": posedirs,
        "joint_names": np.array(SMPL_JOINT_NAMES),
        "shape_names": np.array(["height", "girth", "arm_span", "leg_length"]),
        "metadata": np.array(json.dumps(meta)),
    }


def random_model_arrays(
    num_vertices: int = 6890, num_joints: int = 24, num_betas: int = 10, *,
    parents: np.ndarray | None = None, pose_correctives: bool = True, seed: int = 0,
    faces: int | None = None,
) -> dict[str, np.ndarray]:
    """A random model in the native layout, SMPL-sized by default (6890 vertices, 24 joints,
    10 betas, 207 correctives). Weights touch at most 4 joints per vertex, like SMPL's; the
    regressor averages a few vertices per joint; ``parents`` default to SMPL's tree when
    ``num_joints`` is 24, else a random tree in shuffled order."""
    rng = np.random.default_rng(seed)
    if parents is None:
        if num_joints == len(SMPL_PARENTS):
            parents = np.array(SMPL_PARENTS)
        else:
            parents = _random_tree(num_joints, rng)
    parents = np.asarray(parents)
    v_template = rng.normal(scale=0.3, size=(num_vertices, 3))
    k = min(4, num_joints)
    w = np.zeros((num_vertices, num_joints))
    chosen = np.argsort(rng.random((num_vertices, num_joints)), axis=1)[:, :k]
    np.put_along_axis(w, chosen, rng.random((num_vertices, k)) + 0.1, axis=1)
    w /= w.sum(axis=1, keepdims=True)
    regressor = np.zeros((num_joints, num_vertices))
    for j in range(num_joints):
        idx = rng.choice(num_vertices, size=min(8, num_vertices), replace=False)
        regressor[j, idx] = rng.random(len(idx)) + 0.1
    regressor /= regressor.sum(axis=1, keepdims=True)
    n_faces = faces if faces is not None else max(1, 2 * num_vertices - 4)
    # Every vertex in some face (readers drop unreferenced vertices), in a random order.
    corners = np.arange(3 * n_faces) % num_vertices
    f = rng.permutation(corners).reshape(n_faces, 3).astype(np.int32)
    arrays = {
        "v_template": v_template, "f": f, "weights": w, "parents": parents,
        "J_regressor": regressor,
        "shapedirs": rng.normal(scale=0.01, size=(num_vertices, 3, num_betas)),
    }
    if pose_correctives and num_joints > 1:
        arrays["posedirs"] = rng.normal(scale=0.01, size=(num_vertices, 3, 9 * (num_joints - 1)))
    return arrays


def _random_tree(num_joints: int, rng: np.random.Generator) -> np.ndarray:
    """Random tree whose parents are not sorted: joint ids are a shuffled labelling."""
    sorted_parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, num_joints)])
    perm = rng.permutation(num_joints)  # new id of each sorted joint
    parents = np.empty(num_joints, dtype=np.int64)
    parents[perm] = np.where(sorted_parents < 0, -1, perm[np.maximum(sorted_parents, 0)])
    return parents


def random_pose(num_joints: int, batch: tuple[int, ...] = (), *, scale: float = 0.5,
                seed: int = 0) -> np.ndarray:
    """Random axis-angle pose ``batch + (J, 3)``."""
    rng = np.random.default_rng(seed)
    return rng.normal(scale=scale, size=batch + (num_joints, 3))

