"""Speed and accuracy of ``posecli fit``: frames per second for 22 SMPL joints (HumanML3D / MDM's
layout) on an SMPL-sized model (6,890 vertices, 24 joints, 10 betas, 207 correctives; its rest
joints those of ``tiny``), without and with the temporal term, and on ``makehuman``; and the
in-betweening of a CMU walk from one keyframe in 15 and in 30 against slerp of the fitted
keyframes' rotations with a linear root (L2P: the mean joint position error on the frames left
out, metres, as LAFAN1 defines it).

    python benchmarks/fit.py [--frames 1000]

The last column is the fit's time over one forward pass (float64, the same frames) measured in
the same run, a figure the machine's load changes less than frames/s.

smplfitter (PyPI) fits dense vertex targets (joints optional), not joints alone, so it has no
row here.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import ROOT

from posecli import load_model
from posecli.fit.layouts import resolve
from posecli.fit.solve import FitOptions, fit
from posecli.kernels.rotations import matrix_to_quat, matrix_to_rotvec, quat_to_matrix, slerp
from posecli.model.smpl_tables import SMPL_JOINT_NAMES
from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays
from posecli.run.inputs import Retarget, read_input

WALK = ROOT / "tests" / "data" / "cmu_131_01_walk.bvh"


def smpl_sized():
    arrays = random_model_arrays(seed=0)
    tiny = load_model("tiny", dtype="float64")
    arrays["v_template"][:24] = tiny.J_template  # 24 vertices where tiny's joints are
    arrays["J_regressor"] = np.eye(24, arrays["v_template"].shape[0])
    arrays["joint_names"] = np.array(SMPL_JOINT_NAMES)
    return model_from_arrays(arrays, source="synthetic", dtype=np.float64)


def motion(body, frames: int):
    """The CMU walk played forward and back as often as ``frames`` needs: continuous, so the
    temporal term sees a real motion (a clip repeated with jumps would be smoothed across
    them)."""
    seq = read_input(str(WALK), body, retarget=Retarget(None, None, ())).seq
    pose, transl = matrix_to_rotvec(seq.rotations), seq.transl
    reps = -(-frames // len(pose))
    order = np.concatenate([np.arange(len(pose))[::1 if k % 2 == 0 else -1] for k in range(reps)])
    return pose[order[:frames]], transl[order[:frames]]


def rate(body, layout, frames, smooth):
    pose, transl = motion(body, frames)
    rng = np.random.default_rng(0)
    betas = rng.normal(size=body.num_betas) * 0.5
    out = body.forward(pose, np.broadcast_to(betas, (frames, body.num_betas)), transl)
    kmap = resolve(layout, body)
    y = kmap.points(out.joints, out.vertices)
    t = time.perf_counter()
    body.forward(pose, np.broadcast_to(betas, (frames, body.num_betas)), transl)
    base = time.perf_counter() - t  # the baseline of the same run: one forward pass
    t = time.perf_counter()
    res = fit(body, kmap, y, np.ones(y.shape[:2]), FitOptions(smooth=smooth))
    took = time.perf_counter() - t
    return frames / took, res.mpjpe, took / base


def inbetween(body, every: int):
    seq = read_input(str(WALK), body, retarget=Retarget(None, None, ())).seq
    pose, transl = matrix_to_rotvec(seq.rotations), seq.transl
    out = body.forward(pose, None, transl)
    kmap = resolve("smpl22", body)
    y = kmap.points(out.joints, out.vertices)
    conf = np.zeros(y.shape[:2])
    conf[::every] = 1
    conf[-1] = 1
    res = fit(body, kmap, np.where(conf[..., None] > 0, y, np.nan), conf)
    keys = np.flatnonzero(conf[:, 0] > 0)
    gap = conf[:, 0] == 0
    got = body.forward(res.pose, np.broadcast_to(res.betas, (len(pose), body.num_betas)),
                       res.transl).joints
    # slerp baseline from the fitted keyframes
    q = matrix_to_quat(body.pose_to_matrices(res.pose[keys]))
    base_rot = np.empty((len(pose), body.num_joints, 3, 3))
    base_t = np.empty((len(pose), 3))
    for a, b in zip(keys[:-1], keys[1:], strict=True):
        for t in range(a, b + 1):
            u = (t - a) / (b - a)
            k = np.searchsorted(keys, a)
            base_rot[t] = quat_to_matrix(slerp(q[k], q[k + 1], np.full(body.num_joints, u)))
            base_t[t] = (1 - u) * res.transl[a] + u * res.transl[b]
    base = body.forward(base_rot, np.broadcast_to(res.betas, (len(pose), body.num_betas)),
                        base_t).joints

    def l2p(j):
        return float(np.linalg.norm(j[gap] - out.joints[gap], axis=-1).mean())

    return l2p(got), l2p(base), int(gap.sum())


def accuracy(body):
    """The figures of tests/test_fit.py on the whole walk (exact) and its first 60 frames
    (noise, outliers), as that test sets them up: MPJPE, median PVE, MPJPE and mean
    acceleration against the truth under 2 cm noise, MPJPE with 5 % outliers 50 cm off."""
    seq = read_input(str(WALK), body, retarget=Retarget(None, None, ())).seq
    rng = np.random.default_rng(1)
    betas = rng.normal(size=body.num_betas) * 0.7
    pose = matrix_to_rotvec(seq.rotations)
    f = len(pose)
    out = body.forward(pose, np.broadcast_to(betas, (f, body.num_betas)), seq.transl)
    kmap = resolve("joints", body)

    def posed(res, frames):
        return body.forward(res.pose, np.broadcast_to(res.betas, (frames, body.num_betas)),
                            res.transl)

    def err(a, b):
        return float(np.linalg.norm(a - b, axis=-1).mean())

    def acc(j):
        return float(np.linalg.norm(j[:-2] - 2 * j[1:-1] + j[2:], axis=-1).mean())

    y = kmap.points(out.joints, out.vertices)
    got = posed(fit(body, kmap, y, np.ones(y.shape[:2])), f)
    exact = err(got.joints, out.joints)
    pve = float(np.median(np.linalg.norm(got.vertices - out.vertices, axis=-1)))
    part = slice(0, 60)
    truth, y = out.joints[part], y[part]
    rng = np.random.default_rng(7)
    noisy = y + rng.normal(scale=0.02, size=y.shape)
    got = posed(fit(body, kmap, noisy, np.ones(y.shape[:2])), 60).joints
    noise, ratio = err(got, truth), acc(got) / acc(truth)
    wrong = rng.random(y.shape[:2]) < 0.05
    away = rng.normal(size=y.shape)
    away /= np.linalg.norm(away, axis=-1, keepdims=True)
    outliers = np.where(wrong[..., None], y + 0.5 * away, y)
    got = posed(fit(body, kmap, outliers, np.ones(y.shape[:2])), 60).joints
    return exact, pve, noise, ratio, err(got, truth)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000)
    args = ap.parse_args()
    smpl = smpl_sized()
    mh = load_model("makehuman", dtype="float64")
    print(f"posecli fit, {args.frames} frames ({args.frames // 4} on makehuman) of the CMU "
          "131_01 walk (120 fps), exact keypoints, random shape")
    print(f"  {'model':12s} {'layout':8s} {'temporal':>8s} {'frames/s':>9s} {'keypoint err':>13s}"
          f" {'x forward':>10s}")
    for name, body, layout, frames in (("smpl-sized", smpl, "smpl22", args.frames),
                                       ("makehuman", mh, "smpl22", args.frames // 4)):
        for smooth in (0.0, 10.0):
            fps, err, ratio = rate(body, layout, frames, smooth)
            print(f"  {name:12s} {layout:8s} {'yes' if smooth else 'no':>8s} {fps:9,.0f} "
                  f"{1000 * err:10.2f} mm {ratio:9.0f}x")
    print("\n  accuracy (keypoints the bodies' own joints; the set-up of tests/test_fit.py)")
    print(f"  {'model':12s} {'exact':>8s} {'PVE med':>8s} {'noise':>8s} {'accel':>6s} "
          f"{'outliers':>8s}")
    for name, body in (("tiny", load_model("tiny", dtype="float64")), ("makehuman", mh)):
        exact, pve, noise, ratio, outl = accuracy(body)
        print(f"  {name:12s} {1e3 * exact:6.2f}mm {1e3 * pve:6.1f}mm {1e3 * noise:6.1f}mm "
              f"{ratio:5.2f}x {1e3 * outl:6.1f}mm")
    print("\n  in-betweening (smpl22 keypoints kept on one frame in N), L2P on the frames left out")
    print(f"  {'model':12s} {'every':>5s} {'frames out':>10s} {'fit':>9s} {'slerp':>9s}")
    for name, body in (("tiny", load_model("tiny", dtype="float64")), ("makehuman", mh)):
        for every in (15, 30):
            ours, base, count = inbetween(body, every)
            print(f"  {name:12s} {every:5d} {count:10d} {ours:8.3f}m {base:8.3f}m")


if __name__ == "__main__":
    main()
