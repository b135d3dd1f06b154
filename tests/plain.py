"""An obviously correct, loop-based implementation of the body-model pipeline (DESIGN.md section
2), independent of posecli's kernels: every fast path is checked against it."""

from __future__ import annotations

import numpy as np


def rodrigues(r):
    t = np.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    if t == 0:
        return np.eye(3)
    k = np.array(r) / t
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(t) * kx + (1 - np.cos(t)) * kx @ kx


def forward(arrays, pose_rotations, betas, transl):
    """arrays: native layout with 'parents'; pose_rotations (J, 3, 3); betas (S,); transl (3,).
    -> vertices (V, 3), joints (J, 3)"""
    v_t = np.asarray(arrays["v_template"], float)
    sd = np.asarray(arrays["shapedirs"], float)
    w = np.asarray(arrays["weights"], float)
    reg = np.asarray(arrays["J_regressor"], float)
    parents = list(arrays["parents"])
    n_v, n_j = w.shape
    v_shaped = v_t.copy()
    for s in range(len(betas)):
        v_shaped += sd[:, :, s] * betas[s]
    rest = reg @ v_shaped
    v_posed = v_shaped.copy()
    if "posedirs" in arrays and np.asarray(arrays["posedirs"]).shape[2]:
        pd = np.asarray(arrays["posedirs"], float)
        feature = []
        for j in range(1, n_j):
            feature.extend((pose_rotations[j] - np.eye(3)).ravel())
        for p, f in enumerate(feature):
            v_posed += pd[:, :, p] * f
    world = [None] * n_j

    def transform(j):
        if world[j] is None:
            local = np.eye(4)
            local[:3, :3] = pose_rotations[j]
            p = parents[j]
            local[:3, 3] = rest[j] - (rest[p] if p >= 0 else 0)
            world[j] = local if p < 0 else transform(p) @ local
        return world[j]

    for j in range(n_j):
        transform(j)
    verts = np.zeros((n_v, 3))
    for v in range(n_v):
        acc = np.zeros(4)
        for j in range(n_j):
            if w[v, j]:
                unbind = np.eye(4)
                unbind[:3, 3] = -rest[j]
                acc += w[v, j] * (world[j] @ unbind @ np.append(v_posed[v], 1.0))
        verts[v] = acc[:3] + transl
    joints = np.array([world[j][:3, 3] for j in range(n_j)]) + transl
    return verts, joints
