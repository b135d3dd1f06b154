"""Hand-made mutation pass over posecli's kernels, parsers and writers.

Each mutant is ``(name, file, snippet, replacement, description, tests)``: the snippet must occur
exactly once in the file. For every mutant the file is rewritten, the chosen test files run
(``python -m pytest -q -x -p no:cacheprovider ...``; a failure or a timeout kills the mutant),
and the file is restored, always (also on Ctrl-C); the end of the run checks every touched
file's hash against the one it had before.

    python tools/mutants.py             # run every mutant, print the table and "N of M killed"
    python tools/mutants.py --list      # list the mutants (and any stale ones)
    python tools/mutants.py --only NAME [--only NAME ...]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT = 120  # seconds per mutant; a timeout counts as killed

CORE = ("tests/test_rotations.py", "tests/test_spec.py", "tests/test_model.py",
        "tests/test_forward_speedpaths.py", "tests/test_animation.py")
ROT = ("tests/test_rotations.py", "tests/test_spec.py", "tests/test_model.py")
FWD = ("tests/test_model.py", "tests/test_forward_speedpaths.py", "tests/test_smpl_family.py")
SKIN = ("tests/test_skinning.py",)
BVH = ("tests/test_bvh.py",)
RETARGET = ("tests/test_retarget.py",)
TIMELINE = ("tests/test_animation.py", "tests/test_spec.py")
IK = ("tests/test_ik.py", "tests/test_ik_human.py")
FORMATS = ("tests/test_formats.py", "tests/test_gltf.py")
# forward_kinematics serves IK, contacts and SkeletonMotion (BVH, retargeting); pose_feature
# serves IK's correctives and the skinned glTF's corrective morphs
KIN = FWD + ("tests/test_ik.py", "tests/test_bvh.py", "tests/test_retarget.py")
PFEAT = FWD + ("tests/test_ik.py", "tests/test_gltf_skinned.py")
GAPS = ("tests/test_mutant_gaps.py",)  # tests written for survivors: added to every mutant
# the modules of 0.2 and 0.3: each mutant's own fast tests first (-x stops at the first failure)
ORDERED = ("tests/test_ordered.py", "tests/test_kernel_gaps.py")
PARALLEL = ("tests/test_kernel_gaps.py", "tests/test_ordered.py", "tests/test_determinism.py")
FIT = ("tests/test_fit_gaps.py", "tests/test_fit.py")
WRITES = ("tests/test_safe_writes.py",)
IKH = ("tests/test_ik.py", "tests/test_ik_human.py", "tests/test_retarget.py")
RENDER = ("tests/test_render.py", "tests/test_render_gaps.py", "tests/test_render_outputs.py")

K = "posecli/kernels/"
M = "posecli/motion/"
F = "posecli/fit/"
R = "posecli/render/"

# (name, file, snippet, replacement, description, tests)
MUTANTS: list[tuple[str, str, str, str, str, tuple[str, ...]]] = [
    # --- kernels/rotations.py
    ("rodrigues_inverse", K + "rotations.py",
     "vx, vy, vz = x * ratio, y * ratio, z * ratio",
     "vx, vy, vz = -x * ratio, -y * ratio, -z * ratio",
     "Rodrigues with the axis negated (R^T)", ROT),
    ("rodrigues_series", K + "rotations.py",
     "ratio = np.where(small, (0.5 - t2 / 48.0)", "ratio = np.where(small, (1.0 - t2 / 48.0)",
     "small-angle series of sin(t/2)/t starts at 1 (sinc's) instead of 1/2", ROT),
    ("sinc_cosc_series", K + "rotations.py",
     "b = np.where(small, 0.5 - t2 / 24.0", "b = np.where(small, 1.0 - t2 / 24.0",
     "series of (1 - cos t)/t^2 starts at 1 instead of 1/2", ROT + IK),
    ("quat_to_rotvec_series", K + "rotations.py",
     "ratio = np.where(small, 2.0 / w *", "ratio = np.where(small, 1.0 / w *",
     "small-angle log map misses the factor 2", ROT),
    ("quat_scalar_first_order", K + "rotations.py",
     "w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]",
     "x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]",
     "quat_to_matrix(scalar_first=True) reads (x, y, z, w)", ROT),
    ("shepperd_w_sign", K + "rotations.py",
     "c[..., 3] = m[..., k, j] - m[..., j, k]", "c[..., 3] = m[..., j, k] - m[..., k, j]",
     "Shepperd x/y/z-largest branch: w with the wrong sign", ROT),
    ("shepperd_branch", K + "rotations.py",
     "index = np.where(choice == 3, 0, choice + 1)", "index = np.where(choice == 3, 0, choice)",
     "Shepperd picks the candidate of the wrong largest component", ROT),
    ("matrix_to_quat_no_hemisphere", K + "rotations.py",
     "q = np.where(q[..., 3:4] < 0, -q, q) + 0.0", "q = q + 0.0",
     "matrix_to_quat does not make w >= 0", ROT),
    ("quat_to_rotvec_no_hemisphere", K + "rotations.py",
     "q = np.where(q[..., 3:4] < 0, -q, q)\n    v, w =", "v, w =",
     "quat_to_rotvec does not flip q with w < 0 (angle beyond pi)", ROT),
    ("quat_multiply_cross_order", K + "rotations.py",
     "np.cross(pv, qv)", "np.cross(qv, pv)",
     "Hamilton product with the cross product reversed (q * p)", ROT),
    ("slerp_long_arc", K + "rotations.py",
     "q1 = np.where(dot < 0, -q1, q1)", "q1 = q1",
     "slerp takes the long arc when q0 . q1 < 0", ROT + TIMELINE),
    ("slerp_linear_weight", K + "rotations.py",
     "w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * omega) / safe)",
     "w0 = np.where(near, 1.0 - t, 1.0 - t)",
     "slerp's first weight linear (1 - t)", ROT + TIMELINE),
    ("euler_intrinsic_as_extrinsic", K + "rotations.py",
     "return mats[0] @ mats[1] @ mats[2]", "return mats[2] @ mats[1] @ mats[0]",
     "upper-case (intrinsic) Euler composed in extrinsic order", ROT),
    ("axis_rotation_y_sign", K + "rotations.py",
     "1: [[c, zero, s], [zero, one, zero], [-s, zero, c]]",
     "1: [[c, zero, -s], [zero, one, zero], [s, zero, c]]",
     "rotation about Y with the sine's sign flipped", ROT),
    # --- kernels/kinematics.py and forward.py
    ("fk_absolute_offset", K + "kinematics.py",
     "offset = joints[..., idx, :] - joints[..., par, :]", "offset = joints[..., idx, :]",
     "forward_kinematics offsets J_j instead of J_j - J_parent", KIN),
    ("fk_child_before_parent", K + "kinematics.py",
     "world_r[..., idx, :, :] = matmul3(pr, rotations[..., idx, :, :])",
     "world_r[..., idx, :, :] = matmul3(rotations[..., idx, :, :], pr)",
     "forward_kinematics composes R_j G_parent", KIN),
    ("fk_offset_own_rotation", K + "kinematics.py",
     "world_t[..., idx, :] = apply3(pr, offset) + world_t[..., par, :]",
     "world_t[..., idx, :] = apply3(world_r[..., idx, :, :], offset) + world_t[..., par, :]",
     "forward_kinematics turns the offset by the joint's own world rotation", KIN),
    ("chains_reversed", K + "kinematics.py",
     "np.matmul(above, local[:, joints], out=local[:, joints])",
     "np.matmul(local[:, joints].copy(), above, out=local[:, joints])",
     "compose_chains multiplies G_j G_ancestor", FWD),
    ("plan_offsets_added", K + "forward.py",
     "offsets[:, has_parent] -= joints[:, sorted_parents[has_parent]]",
     "offsets[:, has_parent] += joints[:, sorted_parents[has_parent]]",
     "fast forward pass: offsets J_j + J_parent", FWD),
    ("forward_pose_feature_R", K + "forward.py",
     "np.subtract(rot[:, 1:].reshape(n, p), plan.eye_tile, out=feature)",
     "feature[...] = rot[:, 1:].reshape(n, p)",
     "fast forward pass: pose feature vec(R) instead of vec(R - I)", FWD),
    ("forward_pose_feature_root", K + "forward.py",
     "np.subtract(rot[:, 1:].reshape(n, p), plan.eye_tile, out=feature)",
     "np.subtract(rot[:, :-1].reshape(n, p), plan.eye_tile, out=feature)",
     "fast forward pass: pose feature includes the root, drops the last joint", FWD),
    ("forward_pose_feature_colmajor", K + "forward.py",
     "np.subtract(rot[:, 1:].reshape(n, p), plan.eye_tile, out=feature)",
     "np.subtract(np.swapaxes(rot[:, 1:], -1, -2).reshape(n, p), plan.eye_tile, out=feature)",
     "fast forward pass: pose feature column-major", FWD),
    ("forward_no_unbind", K + "forward.py",
     "np.negative(rest, out=unbind[:, :, :3, 3])", "unbind[:, :, :3, 3] = 0",
     "skinning transforms G_j without [I | -J_j]", FWD),
    ("forward_unbind_sign", K + "forward.py",
     "np.negative(rest, out=unbind[:, :, :3, 3])", "unbind[:, :, :3, 3] = rest",
     "skinning transforms G_j [I | +J_j]", FWD),
    ("forward_transl_sign", K + "forward.py",
     "rows[:, :, 3, n_j] = transl", "rows[:, :, 3, n_j] = -transl",
     "vertices moved by -transl", FWD + ("tests/test_cli.py",)),
    ("forward_joints_not_translated", K + "forward.py",
     "world[:, :, :3, 3] += transl[:, None, :]", "pass",
     "joints and transforms not translated", FWD + ("tests/test_cli.py",)),
    ("forward_weights_unordered", K + "forward.py",
     "weights_t[:n_j, :n_v] = weights.T[order]", "weights_t[:n_j, :n_v] = weights.T",
     "skinning weights not permuted to the depth order of the joints", FWD),
    ("apply_blended_transposed", K + "skinning.py",
     '"bcdv,bdv->bcv"', '"bdcv,bdv->bcv"',
     "each vertex moved by the transpose of its blended rotation", FWD),
    # --- kernels/blendshapes.py
    ("pose_feature_R", K + "blendshapes.py",
     "rel = rotations[..., 1:, :, :] - eye", "rel = rotations[..., 1:, :, :] + 0 * eye",
     "pose_feature vec(R) instead of vec(R - I)", PFEAT),
    ("pose_feature_root", K + "blendshapes.py",
     "rel = rotations[..., 1:, :, :] - eye", "rel = rotations[..., :-1, :, :] - eye",
     "pose_feature includes the root", PFEAT),
    ("pose_feature_colmajor", K + "blendshapes.py",
     "rel = rotations[..., 1:, :, :] - eye",
     "rel = np.swapaxes(rotations[..., 1:, :, :], -1, -2) - eye",
     "pose_feature column-major", PFEAT),
    ("blend_coordinate_major", K + "blendshapes.py",
     "flat = coeffs @ dirs.reshape(n * c, k).T",
     "flat = coeffs @ dirs.transpose(1, 0, 2).reshape(n * c, k).T",
     "blend reads the directions coordinate-major", FWD),
    # --- kernels/dqs.py and cor.py
    ("dq_dual_cross", K + "dqs.py",
     "out[..., 5] = 0.5 * (w * tx + (ty * vz - tz * vy))",
     "out[..., 5] = 0.5 * (w * tx - (ty * vz - tz * vy))",
     "dual part (0, t) q / 2 built as q (0, t) / 2 (its x component)", SKIN),
    ("dq_dual_scalar_sign", K + "dqs.py",
     "out[..., 4] = -0.5 * ((tx * vx + ty * vy) + tz * vz)",
     "out[..., 4] = 0.5 * ((tx * vx + ty * vy) + tz * vz)",
     "dual part's scalar with the wrong sign", SKIN),
    ("dq_no_hemisphere", K + "dqs.py",
     "weight = np.where(dot < 0, -infl.weights[pos], infl.weights[pos])",
     "weight = infl.weights[pos]",
     "blend_rows does not flip influences into the main one's hemisphere (NumPy code)", SKIN),
    ("dq_dual_part_not_flipped", K + "dqs.py",
     "term = weight[..., None] * d\n",
     "term = np.concatenate([weight[..., None] * d[..., :4],\n"
     "                               infl.weights[pos][..., None] * d[..., 4:]], axis=-1)\n",
     "blend_rows flips only the real part into the main influence's hemisphere (NumPy code)",
     SKIN),
    ("dq_not_normalised", K + "dqs.py",
     "scale = 2.0 / norm2", "scale = 2.0 + 0.0 * norm2",
     "blended dual quaternions not normalised (NumPy code)", SKIN),
    ("dq_translation_cross_sign", K + "dqs.py",
     "out[..., c] += ((w * dv[c] - dw * v[c]) + cross[c]) * scale",
     "out[..., c] += ((w * dv[c] - dw * v[c]) - cross[c]) * scale",
     "translation of a dual quaternion with v x d_v negated (NumPy code)", SKIN),
    ("cor_similarity_gap", K + "cor.py",
     "gap = pj * tk - pk * tj", "gap = pj * tj - pk * tk",
     "CoR similarity compares w_pj w_tj - w_pk w_tk", SKIN),
    ("cor_not_normalised", K + "cor.py",
     "centres[full] = num[full] / den[full, None]", "centres[full] = num[full]",
     "CoR centres not divided by the total similarity", SKIN),
    ("cor_quat_order", K + "cor.py",
     "matrix_to_quat(skin[..., :3], scalar_first=True)",
     "matrix_to_quat(skin[..., :3], scalar_first=False)",
     "CoR blends scalar-last quaternions as scalar-first", SKIN),
    # --- kernels/axes.py
    ("z_up_matrix_inverse", K + "axes.py",
     "_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])",
     "_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])",
     "up_axis_rotation('z') is the inverse rotation", CORE + ("tests/test_cli_more.py",)),
    ("z_up_points_inverse", K + "axes.py",
     "return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)",
     "return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)",
     "up_axis_convert('z') applies the inverse", CORE + ("tests/test_cli_more.py",)),
    ("z_up_to_y_up_identity", K + "axes.py",
     "Z_UP_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])",
     "Z_UP_TO_Y_UP = np.eye(3)",
     "Z-up input is not converted", CORE + BVH + ("tests/test_smpl_family.py",)),
    # --- kernels/euler.py
    ("euler_parity_sign", K + "euler.py",
     "s = 1.0 if (j - i) % 3 == 1 else -1.0", "s = 1.0",
     "matrix_to_euler ignores the parity of the order", BVH + RETARGET),
    ("euler_extrinsic_not_reversed", K + "euler.py",
     "return matrix_to_euler(matrix, order[::-1].upper())[..., ::-1]",
     "return matrix_to_euler(matrix, order.upper())",
     "matrix_to_euler treats lower-case orders as intrinsic", BVH + RETARGET),
    ("axis_matrix_sign", K + "euler.py",
     "out[..., q, p], out[..., p, q] = s, -s", "out[..., q, p], out[..., p, q] = -s, s",
     "axis_matrix turns the other way", BVH + RETARGET),
    ("axes_to_matrix_sign", K + "euler.py",
     "row[p] = _plus(_times(a, cos), _times(b, sin))\n"
     "            row[q] = _plus(_times(b, cos), _times(a, -sin))",
     "row[p] = _plus(_times(a, cos), _times(b, -sin))\n"
     "            row[q] = _plus(_times(b, cos), _times(a, sin))",
     "axes_to_matrix turns each axis the other way", BVH + RETARGET),
    # --- motion/spec.py
    ("spec_rotvec_degrees_ignored", M + "spec.py",
     "return rotvec_to_matrix(np.radians(r) if degrees else _radians(r, ctx, True))",
     "return rotvec_to_matrix(r if degrees else _radians(r, ctx, True))",
     "bare axis-angle list in degrees not converted", TIMELINE),
    ("spec_euler_degrees_ignored", M + "spec.py",
     "euler_to_matrix(np.radians(a) if degrees else", "euler_to_matrix(a if degrees else",
     "euler angles in degrees not converted", TIMELINE),
    ("spec_quat_order", M + "spec.py",
     'scalar_first=(kind == "quat_wxyz")', 'scalar_first=(kind == "quat_xyzw")',
     "quat_xyzw and quat_wxyz swapped", TIMELINE),
    ("spec_matrix_transposed", M + "spec.py",
     "return u @ vt", "return (u @ vt).T",
     "matrix rotations read transposed", TIMELINE),
    ("spec_matrix_identity", M + "spec.py",
     "return u @ vt", "return np.eye(3)",
     "matrix rotations read as the identity", TIMELINE),
    ("spec_euler_order_case", M + "spec.py",
     'f"{kind_of(value)}")\n    return value', 'f"{kind_of(value)}")\n    return value.swapcase()',
     "euler order: intrinsic read as extrinsic and back", TIMELINE),
    # --- motion/timeline.py and sequence.py
    ("timeline_step_rotations", M + "timeline.py",
     'rot_mode = "slerp" if mode == "slerp" else "step"', 'rot_mode = "step"',
     "rotations never interpolated", TIMELINE),
    ("frame_times_drop_last", M + "sequence.py",
     "count = int(np.floor(end * fps + 1e-9)) + 1", "count = int(np.floor(end * fps + 1e-9))",
     "frame times stop before the last keyframe", TIMELINE),
    ("sample_no_hold", M + "sequence.py",
     "t = np.clip(times, key_times[0], key_times[-1])", "t = times",
     "tracks extrapolate before the first and after the last key", TIMELINE),
    ("sample_weights_reversed", M + "sequence.py",
     "u = (t - key_times[lo]) / (key_times[hi] - key_times[lo])",
     "u = (key_times[hi] - t) / (key_times[hi] - key_times[lo])",
     "interpolation weight measured from the later key", TIMELINE),
    ("sample_step_side", M + "sequence.py",
     'key_values[np.searchsorted(key_times, t, side="right") - 1]',
     'key_values[np.searchsorted(key_times, t, side="left") - 1]',
     "step mode holds the previous key at a key's own time", TIMELINE),
    ("parse_frames_last", M + "sequence.py",
     "return slice(start, None if start == -1 else start + 1)",
     "return slice(start, start + 1)",
     "--frames -1 selects nothing", TIMELINE + ("tests/test_cli.py", "tests/test_cli_more.py")),
    ("resample_transl_step", M + "sequence.py",
     'sample_track(seq.times, seq.transl, times, mode="linear")',
     'sample_track(seq.times, seq.transl, times, mode="step")',
     "resampling holds translations instead of interpolating", TIMELINE + RETARGET),
    ("sequence_z_up_transl", M + "sequence.py",
     "transl = (j_root + seq.transl) @ Z_UP_TO_Y_UP.T - j_root",
     "transl = seq.transl @ Z_UP_TO_Y_UP.T",
     "Z-up motion: translation turned about the origin, not about the root joint",
     TIMELINE + ("tests/test_batch.py", "tests/test_pinned.py")),
    # --- motion/retarget.py
    ("retarget_local_align_left", M + "retarget.py",
     "world_m = np.concatenate([source_rotations[:, plan.mapping[mapped]] @ plan.align[mapped],\n"
     "                              eye]",
     "world_m = np.concatenate([plan.align[mapped] @ source_rotations[:, plan.mapping[mapped]],\n"
     "                              eye]",
     "retargeted local rotations from A Q_s instead of Q_s A", RETARGET),
    ("retarget_align_direction", M + "retarget.py",
     "align[j] = smallest_rotation(d_t, d_s) @ a_p", "align[j] = smallest_rotation(d_s, d_t) @ a_p",
     "alignment rotation turns the source bone onto the target (inverse)", RETARGET),
    ("retarget_local_no_transpose", M + "retarget.py",
     "local[:, mapped] = np.swapaxes(world_m[:, above], -1, -2) @ world_m[:, :len(mapped)]",
     "local[:, mapped] = world_m[:, above] @ world_m[:, :len(mapped)]",
     "local rotation Q_parent Q instead of Q_parent^T Q", RETARGET),
    # --- readers/bvh.py, writers/bvh.py
    ("bvh_channels_reversed", "posecli/readers/bvh.py",
     "axes_to_matrix(np.radians(values[:, np.array(cols)]), axes)",
     "axes_to_matrix(np.radians(values[:, np.array(cols)[:, ::-1]]), axes[::-1])",
     "BVH rotation channels composed in reverse (extrinsic) order", BVH + RETARGET),
    ("bvh_degrees_ignored", "posecli/readers/bvh.py",
     "axes_to_matrix(np.radians(values[:, np.array(cols)]), axes)",
     "axes_to_matrix(values[:, np.array(cols)], axes)",
     "BVH angles read as radians", BVH + RETARGET),
    ("bvh_position_adds_to_offset", "posecli/readers/bvh.py",
     'local[:, "XYZ".index(c[0])] = values[:, column] * scale',
     'local[:, "XYZ".index(c[0])] += values[:, column] * scale',
     "BVH position channels add to the offset instead of replacing it (as Blender reads them)",
     BVH + RETARGET),
    ("bvh_z_up_rotation_half", "posecli/readers/bvh.py",
     "rotations = c @ rotations @ c.T", "rotations = c @ rotations",
     "Z-up BVH rotations turned on one side only", BVH + RETARGET),
    ("bvh_write_radians", "posecli/writers/bvh.py",
     "degrees = np.degrees(matrix_to_euler(rotations, order))",
     "degrees = matrix_to_euler(rotations, order)",
     "BVH writer writes radians", BVH + RETARGET),
    ("bvh_write_order_names", "posecli/writers/bvh.py",
     'rot_names = " ".join(f"{axis}rotation" for axis in order)',
     'rot_names = " ".join(f"{axis}rotation" for axis in order[::-1])',
     "BVH writer lists the rotation channels reversed", BVH + RETARGET),
    ("bvh_write_root_offset", "posecli/writers/bvh.py",
     "offset = np.zeros(3) if depth == 0 else offsets[j] * scale", "offset = offsets[j] * scale",
     "BVH writer writes the root offset on top of its position channels", BVH + RETARGET),
    ("bvh_write_translation_relative", "posecli/writers/bvh.py",
     "else translations[:, j]", "else translations[:, j] - offsets[j]",
     "BVH writer's position channels leave the offset out (readers take them in its place)",
     BVH + RETARGET),
    # --- readers/native.py
    ("native_root_marker", "posecli/readers/native.py",
     "_ROOT_UINT32 = 4294967295", "_ROOT_UINT32 = 2147483647",
     "kintree root stored as uint32 -1 not recognised", ("tests/test_native.py",) + FWD),
    ("native_weight_sum_one_sided", "posecli/readers/native.py",
     "off = np.abs(sums - 1) > _WEIGHT_SUM_TOLERANCE", "off = sums - 1 > _WEIGHT_SUM_TOLERANCE",
     "weights summing to less than 1 accepted", ("tests/test_native.py",)),
    ("native_negative_weights", "posecli/readers/native.py",
     "if np.any(weights < 0):", "if np.any(weights < -1):",
     "negative weights accepted", ("tests/test_native.py", "tests/test_hostile_files.py")),
    # --- model/families.py, smpl_tables.py
    ("hand_mean_inverted", "posecli/model/families.py",
     "if not flat_hand_mean and mean is not None:", "if flat_hand_mean and mean is not None:",
     "hand mean added only with flat_hand_mean", ("tests/test_smpl_family.py",
                                                  "tests/test_golden_smplx.py")),
    ("hand_pca_last_components", "posecli/model/families.py",
     "return arr @ np.asarray(comps[:arr.shape[-1]], dtype=np.float64)",
     "return arr @ np.asarray(comps[comps.shape[0] - arr.shape[-1]:], dtype=np.float64)",
     "hand PCA uses the last n components", ("tests/test_smpl_family.py",
                                             "tests/test_golden_smplx.py")),
    ("mano_tip_ids_swapped", "posecli/model/smpl_tables.py",
     "MANO_TIP_IDS = (744, 320, 443, 554, 671)", "MANO_TIP_IDS = (320, 744, 443, 554, 671)",
     "thumb and index fingertip keypoints swapped", ("tests/test_smpl_family.py",
                                                      "tests/test_golden_smplx.py")),
    # --- writers
    ("obj_zero_based", "posecli/writers/obj.py",
     '_rows("f", "%d", np.asarray(faces, dtype=np.int64) + 1)',
     '_rows("f", "%d", np.asarray(faces, dtype=np.int64))',
     "OBJ faces 0-based", FORMATS),
    ("obj_normals_zero_based", "posecli/writers/obj.py",
     "np.repeat(np.asarray(faces, dtype=np.int64) + 1, 2, axis=1)",
     "np.repeat(np.asarray(faces, dtype=np.int64), 2, axis=1)",
     "OBJ faces with normals 0-based", FORMATS),
    ("ply_big_endian_vertices", "posecli/writers/ply.py",
     'verts.astype("<f4").tobytes()', 'verts.astype(">f4").tobytes()',
     "PLY vertices big-endian under a little-endian header", FORMATS),
    ("ply_big_endian_faces", "posecli/writers/ply.py",
     '("i", "<i4", (3,))', '("i", ">i4", (3,))',
     "PLY face indices big-endian under a little-endian header", FORMATS),
    ("gltf_min_first_row", "posecli/writers/gltf.py",
     'accessor["min"] = [v.item() for v in flat.min(axis=0)]',
     'accessor["min"] = [v.item() for v in flat[:1].min(axis=0)]',
     "glTF accessor min of the first element only", FORMATS),
    ("gltf_morph_bounds_no_zero", "posecli/writers/gltf.py",
     'accessor["max"] = [max(v.item(), 0.0) for v in array[rows].max(axis=0)]',
     'accessor["max"] = [v.item() for v in array[rows].max(axis=0)]',
     "glTF sparse accessor max ignores the implicit zeros",
     FORMATS + ("tests/test_gltf_skinned.py",)),
    # --- ik
    ("ik_lever_sign", "posecli/ik/core.py",
     'lever = share[:, :, None] * wt[..., None, :, :] - np.einsum("tkj,...tka->...tja", moved, x)',
     'lever = np.einsum("tkj,...tka->...tja", moved, x) - share[:, :, None] * wt[..., None, :, :]',
     "IK Jacobian with the lever arm's sign flipped", IK),
    ("ik_right_jacobian", "posecli/ik/core.py",
     "return rot, eye + b[..., None, None] * k + c[..., None, None] * kk",
     "return rot, eye - b[..., None, None] * k + c[..., None, None] * kk",
     "IK uses the right Jacobian of SO(3) instead of the left one", IK),
    ("ik_knee_range_sign", "posecli/ik/limits_smpl.py",
     '"left_knee": ((0, 150)', '"left_knee": ((-150, 0)',
     "SMPL left knee bends the wrong way", IK),
    # --- kernels/ordered.py (0.3)
    ("ordered_sincos_quadrant", K + "ordered.py",
     "sin = np.choose(quadrant, (s, c, -s, -c))", "sin = np.choose(quadrant, (s, -c, -s, c))",
     "sincos: sine of the odd quadrants with the wrong sign", ORDERED),
    ("ordered_sincos_pio2_tail", K + "ordered.py",
     "    r = r - k * _PIO2[2]\n", "",
     "sincos: the reduction by pi/2 drops its third part", ORDERED),
    ("ordered_exp_remainder_sign", K + "ordered.py",
     "c = r - z * p", "c = r + z * p",
     "exp: the remainder's polynomial term added instead of subtracted", ORDERED),
    ("ordered_compose_no_translation", K + "ordered.py",
     "first[..., 3] += a[..., 3]", "pass",
     "compose: [Ra | ta] [Rb | tb] loses ta", ORDERED),
    ("ordered_tree_sum_drops_odd", K + "ordered.py",
     "x = np.concatenate([x, np.zeros_like(x[:1])])", "x = x[:-1]",
     "tree_sum drops the last term of an odd level", ORDERED),
    ("ordered_regress_first_vertex", K + "ordered.py",
     "nz = np.flatnonzero(reg[j])", "nz = np.flatnonzero(reg[j])[:1]",
     "regress keeps each joint's first vertex only", ORDERED),
    ("ordered_pack_tail_zero", K + "ordered.py",
     "packed[full, row:row + k, :n - full * width] = block[full * width:].T",
     "packed[full, row:row + k, :n - full * width] = 0",
     "pack_panels leaves the last, partial panel empty", ORDERED),
    ("ordered_blend_no_base", K + "ordered.py",
     "view += panels.base.reshape(-1, width)[p0:p1]", "pass",
     "blend (NumPy) forgets the base row (the template)", ORDERED),
    ("ordered_lbs_no_translation", K + "ordered.py",
     "        moved += t[..., 12:15]\n", "",
     "lbs (NumPy) forgets the blended transforms' translation", ORDERED),
    # --- kernels/parallel.py (0.3)
    ("parallel_env_ignored", K + "parallel.py",
     "if text.isascii() and text.isdigit() and 0 < len(text) <= 3 and int(text) > 0:",
     "if False:",
     "POSECLI_THREADS ignored", PARALLEL),
    ("parallel_no_cap", K + "parallel.py",
     "return max(1, min(cpus, _MAX_DEFAULT))", "return max(1, cpus)",
     "default thread count not capped at 8", PARALLEL),
    ("parallel_error_lost", K + "parallel.py",
     "error = error or box[1]", "error = error",
     "run drops an exception raised in a worker thread", PARALLEL),
    ("parallel_first_task_skipped", K + "parallel.py",
     "        tasks[0]()\n    except BaseException as exc:",
     "        pass\n    except BaseException as exc:",
     "run never runs the caller's share (the first task)", PARALLEL),
    ("parallel_zero_threads", K + "parallel.py",
     '_state["count"] = max(1, int(count))', '_state["count"] = int(count)',
     "set_threads(0) is taken as 0 threads", PARALLEL),
    # --- fit/solve.py and fit/layouts.py (0.3)
    ("fit_robust_weight_not_squared", F + "solve.py",
     "return d2 * s2 / (s2 + d2), (s2 / (s2 + d2)) ** 2",
     "return d2 * s2 / (s2 + d2), s2 / (s2 + d2)",
     "Geman-McClure IRLS weight not squared", FIT),
    ("fit_kabsch_reflection", F + "solve.py",
     "fix[:, 2, 2] = np.where(d == 0, 1.0, d)", "fix[:, 2, 2] = 1.0",
     "Kabsch may return a reflection", FIT),
    ("fit_kabsch_shift", F + "solve.py",
     'return rot, cq - np.einsum("fij,fj->fi", rot, cp)', "return rot, cq - cp",
     "Kabsch shift without the rotation of the centroid", FIT),
    ("fit_noise_no_median_factor", F + "solve.py",
     "return float(np.sqrt(share / (20.0 * 0.789)))", "return float(np.sqrt(share / 20.0))",
     "noise estimate without the median-over-mean factor", FIT),
    ("fit_smooth_off2_sign", F + "solve.py",
     "off2 = lam * np.matmul(pt[:-2], p[2:])", "off2 = -lam * np.matmul(pt[:-2], p[2:])",
     "smoothness: the block two frames apart with the wrong sign", FIT),
    ("fit_banded_back_substitution", F + "solve.py",
     "v -= l2[t + 2].T @ x[t + 2]", "v += l2[t + 2].T @ x[t + 2]",
     "banded solve: back substitution adds the second band", FIT),
    ("fit_turns_half_k2", F + "solve.py",
     "return np.eye(3) + k + (k @ k) * scale[:, None, None]",
     "return np.eye(3) + k + 0.5 * (k @ k) * scale[:, None, None]",
     "one bone's turn: the [k]x^2 term halved (not a rotation)", FIT),
    ("layouts_joint_of_any_weight", F + "layouts.py",
     "if len(row) == 1 and self.matrix[k, row[0]] == 1 and",
     "if len(row) == 1 and",
     "a keypoint weighting one joint by less than 1 taken as that joint", FIT),
    ("layouts_subtree_root_only", F + "layouts.py",
     "return ancestor_matrix(np.asarray(parents))[:, root]",
     "return np.arange(len(parents)) == root",
     "a joint's region is the joint alone, not its subtree", FIT),
    # --- readers/keypoints.py (0.3)
    ("keypoints_z_up_inverse", "posecli/readers/keypoints.py",
     "xyz = xyz @ Z_UP_TO_Y_UP.T", "xyz = xyz @ Z_UP_TO_Y_UP",
     "Z-up keypoints turned the other way", FIT),
    ("keypoints_file_units_win", "posecli/readers/keypoints.py",
     'scale = UNITS[units or file_units or "m"]', 'scale = UNITS[file_units or units or "m"]',
     "the file's units override the caller's --units", FIT),
    ("keypoints_zero_confidence_kept", "posecli/readers/keypoints.py",
     "missing = np.isnan(xyz).any(axis=2) | np.isnan(conf) | (conf == 0)",
     "missing = np.isnan(xyz).any(axis=2) | np.isnan(conf)",
     "confidence 0 not taken as missing", FIT),
    ("keypoints_csv_frames_counted", "posecli/readers/keypoints.py",
     "count = max(frames) + 1", "count = len(frames)",
     "CSV frames counted instead of numbered (a gap shortens the clip)", FIT),
    # --- io/write.py (0.2)
    ("write_prepare_no_cleanup", "posecli/io/write.py",
     "        _write_all(fd, data, text)\n    except BaseException:\n        _abort(pending)\n",
     "        _write_all(fd, data, text)\n    except BaseException:\n",
     "a failed write leaves its .part and descriptor", WRITES),
    ("write_commit_no_cleanup", "posecli/io/write.py",
     "        pending.tmp = None\n    except BaseException:\n        _abort(pending)\n",
     "        pending.tmp = None\n    except BaseException:\n",
     "a failed rename leaves its .part and descriptor", WRITES),
    ("write_mode_not_kept", "posecli/io/write.py",
     "os.fchmod(fd, stat.S_IMODE(st.st_mode) & 0o777)", "pass",
     "a replaced file loses its mode", WRITES),
    ("write_files_main_first", "posecli/io/write.py",
     "order = names[1:] + names[:1]", "order = names",
     "write_files renames the main file first (before the files it refers to)", WRITES),
    ("write_undo_removes_old_files", "posecli/io/write.py",
     "if not done.existed and done.tmp is None:", "if done.tmp is None:",
     "a failed set removes files that existed before it", WRITES),
    ("write_live_parts_removed", "posecli/io/write.py",
     "if host != mine or not pid.isdigit() or _alive(int(pid)):",
     "if host != mine or not pid.isdigit():",
     "a live run's temporary files cleaned away", WRITES),
    # --- ik (0.2)
    ("ik_plain_ignores_stiffness", "posecli/ik/core.py",
     "plain = not np.any(skeleton.framed[free]) and bool(np.all(scale == 1.0))",
     "plain = not np.any(skeleton.framed[free])",
     "identity limit frames taken as plain coordinates whatever the stiffness", IK),
    ("ik_clip_frame_untransposed", "posecli/ik/core.py",
     'c = np.einsum("fba,fb->fa", self.frames[f], pose[f])',
     'c = np.einsum("fab,fb->fa", self.frames[f], pose[f])',
     "clip reads the components with B instead of B^T", IK),
    ("ik_stiffness_not_square_root", "posecli/ik/core.py",
     "scale = np.sqrt(skeleton.stiffness[free])", "scale = skeleton.stiffness[free]",
     "LM coordinates scaled by s instead of sqrt(s)", IK),
    ("ik_lm_step_unclipped", "posecli/ik/solvers.py",
     "x_new = np.clip(x + step, lo, hi)", "x_new = x + step",
     "LM steps leave the limits' box", IK),
    ("ik_ccd_clip_frame", "posecli/ik/solvers.py",
     "r_new = frame @ np.clip(frame.T @ matrix_to_rotvec(local),",
     "r_new = frame.T @ np.clip(frame @ matrix_to_rotvec(local),",
     "CCD clips in the transposed limit frame", IK),
    ("ik_contacts_no_lift", "posecli/ik/contacts.py",
     "low = positions[..., UP] - floor - lift < height * size",
     "low = positions[..., UP] - floor < height * size",
     "contacts: an ankle's rest height not counted as on the floor", IKH),
    # --- render (0.2)
    ("render_gamma_inverted", R + "shading.py",
     "GAMMA = 1 / 2.2", "GAMMA = 2.2",
     "colours encoded with gamma 2.2 instead of 1/2.2", RENDER),
    ("render_composite_premultiplied", R + "shading.py",
     "return rgb * alpha[..., None] + (1.0 - alpha)[..., None] * under",
     "return rgb + (1.0 - alpha)[..., None] * under",
     "the body's colour not weighted by its coverage", RENDER),
    ("render_coverage_any_sample", R + "shading.py",
     "alpha = blocks.sum(axis=2, dtype=np.float32) * np.float32(1.0 / (factor * factor))",
     "alpha = blocks.any(axis=2).astype(np.float32)",
     "coverage 1 for any covered sample (no antialiasing)", RENDER),
    ("render_two_sided_wrong_side", R + "shading.py",
     "n[n[:, 2] < 0] *= -1", "n[n[:, 2] > 0] *= -1",
     "two-sided shading flips the normals that face the camera", RENDER),
    ("render_bytes_truncated", R + "scene.py",
     "np.clip(rgb * np.float32(255) + np.float32(0.5), 0, 255)",
     "np.clip(rgb * np.float32(255), 0, 255)",
     "8-bit colours truncated instead of rounded", RENDER),
    ("render_depth_farthest", R + "raster.py",
     "win = z <= zbuf[pix]", "win = z >= zbuf[pix]",
     "the farthest fragment's face and barycentrics kept", RENDER),
]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _status(mutant) -> str:
    _, file, snippet, *_ = mutant
    if not (ROOT / file).is_file():
        return "stale"
    count = (ROOT / file).read_text().count(snippet)
    return "ok" if count == 1 else ("stale" if count == 0 else f"ambiguous ({count} matches)")


def _run_tests(tests: tuple[str, ...], timeout: float = TIMEOUT) -> tuple[bool, str]:
    """(killed, the first failing test or 'timeout')."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONDONTWRITEBYTECODE="1")
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests]
    try:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        return True, "timeout"
    if proc.returncode == 0:
        return False, ""
    failed = [ln.split(" ", 1)[1].split(" - ")[0] for ln in proc.stdout.splitlines()
              if ln.startswith(("FAILED ", "ERROR "))]
    return True, failed[0] if failed else f"exit {proc.returncode}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--only", action="append", default=[], metavar="NAME",
                        help="run only this mutant (repeatable)")
    parser.add_argument("--jobs", type=int, default=1, choices=[1], help="only 1 is supported")
    parser.add_argument("--timeout", type=float, default=TIMEOUT, metavar="SECONDS",
                        help=f"seconds per mutant, a timeout counting as killed ({TIMEOUT})")
    parser.add_argument("--without-gaps", action="store_true",
                        help=f"do not add {GAPS[0]} to every mutant's tests (the 'before' run)")
    args = parser.parse_args(argv)
    # A run started in the background inherits SIGINT ignored, and so would every test run:
    # the tests of Ctrl-C would fail for that alone. Ctrl-C raises KeyboardInterrupt again.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    names = [m[0] for m in MUTANTS]
    if len(set(names)) != len(names):
        raise SystemExit("duplicate mutant names")
    unknown = sorted(set(args.only) - set(names))
    if unknown:
        raise SystemExit(f"unknown mutant(s): {', '.join(unknown)}")
    chosen = [m for m in MUTANTS if not args.only or m[0] in args.only]
    if args.list:
        for m in chosen:
            print(f"{m[0]:34} {_status(m):10} {m[1]}: {m[4]}")
        return 0
    files = {ROOT / m[1] for m in chosen}
    before = {f: _digest(f) for f in files}
    rows = []
    start = time.monotonic()
    try:
        for m in chosen:
            name, file, snippet, replacement, description, tests = m
            status = _status(m)
            if status != "ok":
                rows.append((name, status, "", description))
                print(f"{name:34} {status}", flush=True)
                continue
            path = ROOT / file
            original = path.read_bytes()
            t0 = time.monotonic()
            try:
                path.write_bytes(original.replace(snippet.encode(), replacement.encode(), 1))
                extra = GAPS if (ROOT / GAPS[0]).exists() and not args.without_gaps else ()
                killed, by = _run_tests(tuple(tests) + extra, args.timeout)
            finally:
                path.write_bytes(original)
            verdict = "killed" if killed else "SURVIVED"
            rows.append((name, verdict, by, description))
            print(f"{name:34} {verdict:8} {time.monotonic() - t0:5.1f}s  {by}", flush=True)
    finally:
        changed = [str(f.relative_to(ROOT)) for f in files if _digest(f) != before[f]]
        if changed:
            print(f"ERROR: not restored: {', '.join(changed)}", file=sys.stderr)
    print()
    print(f"{'mutant':34} {'result':10} {'killed by':60} description")
    for name, verdict, by, description in rows:
        print(f"{name:34} {verdict:10} {by[:60]:60} {description}")
    run = [r for r in rows if r[1] in ("killed", "SURVIVED")]
    killed = sum(r[1] == "killed" for r in run)
    stale = len(rows) - len(run)
    print(f"\n{killed} of {len(run)} killed" + (f" ({stale} stale)" if stale else "")
          + f" in {time.monotonic() - start:.0f}s; all files restored: {not changed}")
    return 1 if changed or stale else 0


if __name__ == "__main__":
    sys.exit(main())
