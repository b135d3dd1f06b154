"""Models generated in code: random models of any size (tests, benchmarks) and ``tiny``, a small
closed humanoid surface with SMPL's 24 joint names that ships with posecli as the fast test body.

Both return arrays in the native layout (see :mod:`posecli.readers.native`).
"""

from __future__ import annotations

import json

import numpy as np

from posecli.model.smpl_tables import SMPL_JOINT_NAMES, SMPL_PARENTS

__all__ = [ "humanoid_arrays", "random_model_arrays", "random_pose",
]


# Rest joint positions of the tiny humanoid (metres, +Y up, facing +Z, its left is +X, soles on
# y = 0, arms out in a T), close to SMPL's neutral body so that specs written for SMPL fit it.
_TINY_JOINTS = np.array([
    [0.00, 0.93, 0.00], [0.08, 0.85, 0.00], [-0.08, 0.85, 0.00], [0.00, 1.04, -0.01],
    [0.10, 0.48, 0.01], [-0.10, 0.48, 0.01], [0.00, 1.17, 0.00], [0.10, 0.09, -0.03],
    [-0.10, 0.09, -0.03], [0.00, 1.23, 0.01], [0.11, 0.03, 0.09], [-0.11, 0.03, 0.09],
    [0.00, 1.45, -0.01], [0.07, 1.37, 0.00], [-0.07, 1.37, 0.00], [0.00, 1.54, 0.03],
    [0.17, 1.40, -0.01], [-0.17, 1.40, -0.01], [0.43, 1.39, -0.03], [-0.43, 1.39, -0.03],
    [0.68, 1.39, -0.02], [-0.68, 1.39, -0.02], [0.76, 1.39, -0.02], [-0.76, 1.39, -0.02],
])
# The body as round cones (start, end, start radius, end radius) owned by a joint, for the left
# side and the middle; the right side is the mirror image (x -> -x, the joint's mirror).
_LEFT_PARTS = [
    (0, (-0.07, 0.90, 0.0), (0.07, 0.90, 0.0), 0.105, 0.105),     # pelvis: hips, buttocks
    (0, (0.0, 0.90, 0.0), (0.0, 1.00, -0.005), 0.10, 0.10),
    (1, (0.085, 0.85, 0.0), (0.10, 0.48, 0.01), 0.075, 0.052),    # thigh
    (4, (0.10, 0.48, 0.01), (0.10, 0.09, -0.03), 0.05, 0.037),    # shin
    (7, (0.10, 0.045, -0.05), (0.11, 0.036, 0.09), 0.045, 0.036),  # heel to ball of the foot
    (10, (0.11, 0.036, 0.09), (0.115, 0.032, 0.15), 0.036, 0.032),  # toes
    (3, (-0.05, 1.05, -0.005), (0.05, 1.05, -0.005), 0.10, 0.10),  # waist
    (3, (0.0, 1.00, -0.005), (0.0, 1.14, 0.0), 0.10, 0.10),
    (6, (0.0, 1.14, 0.0), (0.0, 1.24, 0.005), 0.105, 0.105),      # ribs
    (9, (-0.08, 1.30, 0.0), (0.08, 1.30, 0.0), 0.105, 0.105),     # chest
    (12, (0.0, 1.40, -0.01), (0.0, 1.54, 0.01), 0.048, 0.045),    # neck
    (15, (0.0, 1.61, 0.02), (0.0, 1.68, 0.01), 0.09, 0.088),      # head
    (13, (0.04, 1.37, -0.01), (0.17, 1.40, -0.01), 0.06, 0.05),   # shoulder
    (16, (0.17, 1.40, -0.01), (0.43, 1.39, -0.03), 0.046, 0.037),  # upper arm
    (18, (0.43, 1.39, -0.03), (0.68, 1.39, -0.02), 0.036, 0.031),  # forearm
    (20, (0.68, 1.39, -0.02), (0.76, 1.39, -0.02), 0.033, 0.032),  # palm
    (22, (0.76, 1.39, -0.02), (0.84, 1.39, -0.02), 0.032, 0.027),  # fingers
]
_BLEND = 0.012     # metres: smoothness of the union of the parts (log-sum-exp smooth minimum)
_SPACING = 0.028   # metres: the meshing grid


def _mirror_joint(j: int) -> int:
    name = SMPL_JOINT_NAMES[j]
    if name.startswith("left_"):
        return SMPL_JOINT_NAMES.index("right_" + name[5:])
    return j


def _parts() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """All round cones: owner joint (N,), start (N, 3), end (N, 3), radii (N,), (N,)."""
    rows = []
    for j, a, b, ra, rb in _LEFT_PARTS:
        rows.append((j, a, b, ra, rb))
        if _mirror_joint(j) != j:
            flip = np.array([-1.0, 1.0, 1.0])
            rows.append((_mirror_joint(j), np.multiply(a, flip), np.multiply(b, flip), ra, rb))
    owner, a, b, ra, rb = zip(*rows, strict=True)
    return (np.array(owner), np.array(a, dtype=np.float64), np.array(b, dtype=np.float64),
            np.array(ra), np.array(rb))


def _part_offsets(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets (N, P, 3) from each part's axis (its nearest axis point) to points (N, 3), and
    each part's radius (N, P) there: |offset| - radius is close to the signed distance."""
    _, a, b, ra, rb = _parts()
    ab = b - a
    rel = points[:, None, :] - a  # (N, P, 3)
    # t[n, p] = clip(rel[n, p] . ab[p] / |ab[p]|^2)
    t = np.clip(np.einsum("npi,pi->np", rel, ab) / np.einsum("pi,pi->p", ab, ab), 0.0, 1.0)
    return rel - t[..., None] * ab, ra + t * (rb - ra)


def _tiny_surface() -> tuple[np.ndarray, np.ndarray]:
    """The smooth union of the parts, meshed: vertices (V, 3), faces (F, 3)."""
    from posecli.kernels.isosurface import marching_cubes

    _, a, b, ra, rb = _parts()
    reach = np.maximum(ra, rb)[:, None] + 4 * _BLEND
    lo = np.minimum(a, b) - reach
    hi = np.maximum(a, b) + reach
    origin = lo.min(axis=0) - _SPACING
    shape = np.ceil((hi.max(axis=0) + _SPACING - origin) / _SPACING).astype(int) + 1
    axes = [origin[i] + _SPACING * np.arange(shape[i]) for i in range(3)]
    total = np.zeros(tuple(shape))  # sum over the parts of exp(-distance / blend)
    for k in range(len(a)):  # each part on the grid points of its bounding box
        box = tuple(slice(np.searchsorted(axes[i], lo[k, i]), np.searchsorted(axes[i], hi[k, i]))
                    for i in range(3))
        # rel = p - a separably per axis; |rel - t ab|^2 = |rel|^2 - 2 t rel.ab + t^2 |ab|^2
        rx, ry, rz = (axes[i][box[i]] - a[k, i] for i in range(3))
        rx, ry, rz = rx[:, None, None], ry[None, :, None], rz[None, None, :]
        ab = b[k] - a[k]
        length2 = ab @ ab
        dot = rx * ab[0] + ry * ab[1] + rz * ab[2]
        t = np.clip(dot / length2, 0.0, 1.0)
        dist = np.sqrt(np.maximum(rx * rx + ry * ry + rz * rz - t * (2 * dot - t * length2), 0))
        total[box] += np.exp(-(dist - ra[k] - t * (rb[k] - ra[k])) / _BLEND)
    field = -_BLEND * np.log(np.maximum(total, 1e-30))
    vertices, faces = marching_cubes(field, origin, np.full(3, _SPACING))
    return vertices, faces.astype(np.int32)


def _tiny_weights(vertices: np.ndarray, faces: np.ndarray, n_joints: int, power: float = 4.0,
                  keep: int = 4, smoothing: int = 2) -> np.ndarray:
    """Skinning weights from each vertex's distance to each joint's parts, in units of the
    part's radius there: w ~ q^-power, then moved 2/3 of the way to the mean of the mesh
    neighbours ``smoothing`` times (smooth across joints and creases), the ``keep`` largest
    per vertex, rows summing to 1."""
    owner = _parts()[0]
    offset, radius = _part_offsets(vertices)
    q_part = np.maximum(np.linalg.norm(offset, axis=-1) / radius, 0.2)
    q = np.full((len(vertices), n_joints), np.inf)
    for j in set(owner.tolist()):
        q[:, j] = q_part[:, owner == j].min(axis=1)
    w = q ** -power
    w /= w.sum(axis=1, keepdims=True)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    n, j = w.shape
    degree = np.bincount(edges[:, 0], minlength=n)[:, None]
    slot = (edges[:, 0][:, None] * j + np.arange(j)).ravel()  # (vertex, joint) of each term
    for _ in range(smoothing):  # on a closed mesh each neighbour is one directed edge
        total = np.bincount(slot, weights=w[edges[:, 1]].ravel(), minlength=n * j)
        w = (w + 2 * total.reshape(n, j) / degree) / 3
    cut = np.sort(w, axis=1)[:, -keep][:, None]
    w = np.where(w >= cut, w, 0.0)
    w /= w.sum(axis=1, keepdims=True)
    w = np.where(w < 1e-3, 0.0, w)
    return w / w.sum(axis=1, keepdims=True)


def _tiny_regressor(vertices: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(J, V) non-negative rows summing to 1: each joint from the ring of vertices around it
    (a slab across its bone, near the joint), nudged to reproduce the joint closely."""
    owner, a, b, ra, rb = _parts()
    regressor = np.zeros((len(joints), len(vertices)))
    for j, p in enumerate(joints):
        mine = np.flatnonzero(owner == j)
        d = b[mine[0]] - a[mine[0]]
        if j in (0, 3, 9, 13, 14):
            d = np.array([0.0, 1.0, 0.0])  # trunk and collars: a horizontal slice
        d /= np.linalg.norm(d)
        rel = vertices - p
        along = rel @ d
        across = np.linalg.norm(rel - along[:, None] * d, axis=1)
        radius = max(ra[mine[0]], 0.04)
        ring = np.flatnonzero((np.abs(along) < 0.6 * _SPACING + 0.01) & (across < 2.0 * radius))
        w = np.full(len(ring), 1.0 / len(ring))
        for _ in range(3):  # the smallest change that puts the mean on the joint, kept >= 0
            A = np.vstack([vertices[ring].T, np.ones(len(ring))])
            w = w + A.T @ np.linalg.solve(A @ A.T + 1e-12 * np.eye(4),
                                          np.append(p, 1.0) - A @ w)
            w = np.maximum(w, 0.0)
            w /= w.sum()
        regressor[j, ring] = w
    return regressor


def humanoid_arrays() -> dict[str, np.ndarray]:
    """The ``tiny`` built-in body: one closed, outward-wound surface (a smooth union of round
    cones along the bones, meshed by marching cubes), soles on y = 0; weights from the distance
    to each bone's parts, a regressor from the ring of vertices around each joint, four named
    shape parameters and pose correctives that bulge the skin where a joint bends."""
    from posecli.kernels.geometry import vertex_normals

    parents = np.array(SMPL_PARENTS)
    n_joints = len(parents)
    v_template, f = _tiny_surface()
    floor = v_template[:, 1].min()
    v_template[:, 1] -= floor
    joints = _TINY_JOINTS.copy()
    w = _tiny_weights(v_template + [0.0, floor, 0.0], f, n_joints)
    regressor = _tiny_regressor(v_template, joints)
    n_verts = len(v_template)
    normal = vertex_normals(v_template, f)

    # Shape space: height (+10 cm at the head per unit, soles fixed), girth (+20 % of the
    # distance from the bones per unit, soles fixed), arm span (+10 % of the arm's length per
    # unit), leg length (+5 cm at the hips per unit).
    owner = _parts()[0]
    share = w[:, owner] / np.bincount(owner)[owner]  # weighted over the joints: smooth
    radial = np.einsum("vp,vpi->vi", share, _part_offsets(v_template + [0.0, floor, 0.0])[0])
    radial[:, 1] *= np.clip(v_template[:, 1] / 0.1, 0.0, 1.0)
    height = np.zeros_like(v_template)
    height[:, 1] = v_template[:, 1] / joints[15, 1] * 0.10
    arm = w[:, [16, 17, 18, 19, 20, 21, 22, 23]].sum(axis=1) + 0.5 * w[:, [13, 14]].sum(axis=1)
    arm_span = np.zeros_like(v_template)
    arm_span[:, 0] = np.sign(v_template[:, 0]) * np.maximum(np.abs(v_template[:, 0]) - 0.17,
                                                            0.0) * 0.1 * arm
    hip = joints[0, 1]
    leg = np.zeros_like(v_template)
    leg[:, 1] = np.minimum(v_template[:, 1], hip) / hip * 0.05
    shapedirs = np.stack([height, 0.2 * radial, arm_span, leg], axis=-1)

    # Pose correctives: bending joint j by angle t gives trace(R_j - I) = 2 (cos t - 1) < 0; push
    # the skin shared by the joint and its parent outward, 1 cm at a right angle.
    posedirs = np.zeros((n_verts, 3, 9 * (n_joints - 1)), dtype=np.float32)
    for j in range(1, n_joints):
        region = 4 * w[:, j] * w[:, parents[j]]
        for diag in (0, 4, 8):
            posedirs[:, :, 9 * (j - 1) + diag] = -0.005 * region[:, None] * normal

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

