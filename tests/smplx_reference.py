"""An independent numpy transcription of the reference formulation of the ``smplx`` package
(its ``lbs()`` and the SMPL / SMPL+H / SMPL-X / MANO forward passes), in float32 like smplx.

Written step by step with loops over joints, for the tests to compare posecli against; it shares
no code with posecli. Model arrays are the raw dict of a family file (``family_arrays`` in
``smpl_files``), read the way smplx reads them: every array rounded to float32, parents from
``kintree_table[0]`` with the root set to -1, posedirs reshaped to (P, V * 3).
"""

from __future__ import annotations

import numpy as np

F32 = np.float32
HAND_MEANS = {"smplh": ("hands_meanl", "hands_meanr"), "smplx": ("hands_meanl", "hands_meanr"),
              "mano": ("hands_mean",)}


def rodrigues(rot_vecs: np.ndarray) -> np.ndarray:
    """smplx's batch_rodrigues: (N, 3) -> (N, 3, 3), with its 1e-8 added before the norm."""
    rot_vecs = rot_vecs.astype(F32)
    angle = np.linalg.norm(rot_vecs + F32(1e-8), axis=1, keepdims=True)
    rot_dir = rot_vecs / angle
    cos = np.cos(angle)[:, :, None]
    sin = np.sin(angle)[:, :, None]
    rx, ry, rz = rot_dir[:, 0], rot_dir[:, 1], rot_dir[:, 2]
    zeros = np.zeros_like(rx)
    k = np.stack([zeros, -rz, ry, rz, zeros, -rx, -ry, rx, zeros], axis=1).reshape(-1, 3, 3)
    ident = np.eye(3, dtype=F32)[None]
    return ident + sin * k + (1 - cos) * (k @ k)


def lbs(betas, pose, v_template, shapedirs, posedirs, j_regressor, parents, weights):
    """smplx's lbs(): betas (B, S), pose (B, J * 3) -> vertices (B, V, 3), joints (B, J, 3)."""
    batch = max(betas.shape[0], pose.shape[0])
    # blend_shapes: einsum('bl,mkl->bmk')
    v_shaped = v_template + np.einsum("bl,mkl->bmk", betas, shapedirs)
    # vertices2joints: einsum('bik,ji->bjk')
    joints = np.einsum("bik,ji->bjk", v_shaped, j_regressor)
    rot = rodrigues(pose.reshape(-1, 3)).reshape(batch, -1, 3, 3)
    ident = np.eye(3, dtype=F32)
    pose_feature = (rot[:, 1:] - ident).reshape(batch, -1)
    v_posed = v_shaped + (pose_feature @ posedirs).reshape(batch, -1, 3)

    # batch_rigid_transform, one joint at a time in index order
    n = len(parents)
    rel = joints.copy()
    rel[:, 1:] -= joints[:, parents[1:]]
    local = np.zeros((batch, n, 4, 4), dtype=F32)
    local[:, :, :3, :3] = rot
    local[:, :, :3, 3] = rel
    local[:, :, 3, 3] = 1
    chain = [local[:, 0]]
    for i in range(1, n):
        chain.append(chain[parents[i]] @ local[:, i])
    transforms = np.stack(chain, axis=1)
    posed_joints = transforms[:, :, :3, 3]
    joints_h = np.concatenate([joints, np.zeros((batch, n, 1), F32)], axis=-1)[..., None]
    moved = (transforms @ joints_h)[..., 0]  # (B, J, 4)
    rel_transforms = transforms.copy()
    rel_transforms[:, :, :, 3] -= moved

    t = (weights[None] @ rel_transforms.reshape(batch, n, 16)).reshape(batch, -1, 4, 4)
    v_h = np.concatenate([v_posed, np.ones(v_posed.shape[:2] + (1,), F32)], axis=-1)
    verts = (t @ v_h[..., None])[:, :, :3, 0]
    return verts, posed_joints


def _model(raw: dict) -> dict:
    """The arrays as smplx holds them."""
    parents = raw["kintree_table"][0].astype(np.int64)
    parents[0] = -1
    p = raw["posedirs"].shape[-1]
    return {"v_template": raw["v_template"].astype(F32),
            "posedirs": raw["posedirs"].reshape(-1, p).T.astype(F32),
            "J_regressor": np.asarray(raw["J_regressor"]).astype(F32),
            "weights": raw["weights"].astype(F32), "parents": parents}


def _pad(values, size, batch):
    out = np.zeros((batch, size), F32)
    if values is not None:
        values = np.atleast_2d(np.asarray(values, F32))
        out[:, :values.shape[1]] = values
    return out


def forward(family: str, raw: dict, *, betas=None, expression=None, global_orient=None,
            body_pose=None, jaw_pose=None, leye_pose=None, reye_pose=None,
            left_hand_pose=None, right_hand_pose=None, hand_pose=None, transl=None,
            use_pca=False, flat_hand_mean=False, batch=1, num_betas=None):
    """One family's smplx forward: (vertices (B, V, 3), joints (B, J, 3)) before the extra
    keypoints. Pose parts are (B, n) axis-angle (or PCA coefficients with ``use_pca``)."""
    m = _model(raw)
    s = raw["shapedirs"].shape[-1]
    if family == "smplx":
        if s >= 400:
            n_betas, start, n_expr = 300, 300, 100
        else:
            n_betas, start, n_expr = 10, 10, 10
        shapedirs = np.concatenate([raw["shapedirs"][:, :, :n_betas],
                                    raw["shapedirs"][:, :, start:start + n_expr]], axis=-1)
        coeffs = np.concatenate([_pad(betas, n_betas, batch),
                                 _pad(expression, n_expr, batch)], axis=1)
    else:
        n_betas = num_betas or s
        shapedirs = raw["shapedirs"][:, :, :n_betas]
        coeffs = _pad(betas, n_betas, batch)
    shapedirs = shapedirs.astype(F32)

    def part(value, size):
        return _pad(value, size, batch)

    hands = {"smpl": (), "smplh": ("l", "r"), "smplx": ("l", "r"), "mano": ("",)}[family]
    given = {"l": left_hand_pose, "r": right_hand_pose, "": hand_pose}
    hand_poses = []
    for suffix in hands:
        value = given[suffix]
        if use_pca:
            comps = raw[f"hands_components{suffix}"].astype(F32)
            c = _pad(value, 45, batch)  # coefficients beyond those given are zero
            # einsum('bi,ij->bj') over the components in use
            value = np.einsum("bi,ij->bj", c, comps)
        hand_poses.append(part(value, 45))
    body = {"smpl": 69, "mano": 0}.get(family, 63)
    parts = [part(global_orient, 3)] + ([part(body_pose, body)] if body else [])
    if family == "smplx":
        parts += [part(jaw_pose, 3), part(leye_pose, 3), part(reye_pose, 3)]
    full_pose = np.concatenate(parts + hand_poses, axis=1)
    if hands:
        means = [np.zeros(45, F32) if flat_hand_mean else raw[f"hands_mean{s_}"].astype(F32)
                 for s_ in hands]
        pose_mean = np.concatenate([np.zeros(full_pose.shape[1] - 45 * len(hands), F32)]
                                   + means)
        full_pose = full_pose + pose_mean
    verts, joints = lbs(coeffs, full_pose, m["v_template"], shapedirs, m["posedirs"],
                        m["J_regressor"], m["parents"], m["weights"])
    if transl is not None:
        t = np.asarray(transl, F32).reshape(-1, 1, 3)
        verts, joints = verts + t, joints + t
    return verts, joints


def landmarks(raw: dict, vertices: np.ndarray) -> np.ndarray:
    """smplx's vertices2landmarks with the static landmarks: (B, V, 3) -> (B, 51, 3)."""
    faces = raw["f"].astype(np.int64)
    tri = faces[raw["lmk_faces_idx"].astype(np.int64)]  # (L, 3)
    corners = vertices[:, tri]  # (B, L, 3, 3)
    bary = raw["lmk_bary_coords"].astype(F32)
    # einsum('blfi,blf->bli')
    return np.einsum("blfi,lf->bli", corners, bary)
