"""Retargeting public BVH files: every ``.bvh`` in FOLDER onto ``makehuman`` and onto ``tiny``
(SMPL's 24 joints and an SMPL-sized body, 1.78 m, a closed surface with soles), as
``posecli pose`` reads them (:func:`posecli.run.inputs.read_input` with ``Retarget()``), with
``--motion-up`` the up axis ``posecli info`` reports for the file (``+y`` or ``+z``; y for any
other).

One row per file and target:

- ``mapped``: target joints given a source joint, and how the source's parts were found (the
  naming scheme, or ``inferred`` from its rest pose);
- ``main``: ``yes`` when every main part (thighs, shins, upper arms, forearms, spine, head)
  is mapped, else the one-line error ``posecli pose`` stops with;
- ``limbs``: the angle between each mapped limb bone of the target (upper arms, forearms,
  thighs, shins: from the joint to the next one down the limb) and the source's bone between
  the joints they are mapped to, world positions of the source from posecli's BVH reader and
  of the target from ``body.forward``; median and largest over bones and frames, degrees;
- ``lowest``: the lowest vertex of the skinned mesh over all frames, mm (at least -5 by the
  retarget's rule);
- ``feet``: in the frames where a source foot is planted (near its floor and still, as
  contacts are detected), the lowest vertex of the target's foot on that side: median and
  largest, mm; ``-`` when the source has no feet or never plants one;
- ``flat``: the same over the planted frames where the source's own foot, scaled by the
  legs' ratio k, is within 5 mm of its floor (the others are frames of a foot landing or
  lifting, whose height the target carries over).

    python benchmarks/retarget_public.py FOLDER
    CONTACTS=feet python benchmarks/retarget_public.py FOLDER    # with --contacts feet
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from posecli import load_model
from posecli.errors import PosecliError
from posecli.ik.contacts import detect_contacts
from posecli.motion.floor import feet_clearance, moved_by
from posecli.motion.joint_maps import build_map, skeleton_parts
from posecli.readers.bvh import guess_up, read_bvh_file
from posecli.run.inputs import Retarget, read_input, read_skeleton_motion

LIMBS = [(f"{s}_{a}", f"{s}_{b}") for s in "lr"
         for a, b in (("upperarm", "forearm"), ("forearm", "hand"), ("thigh", "shin"),
                      ("shin", "foot"))]
CONTACTS = tuple(os.environ.get("CONTACTS", "").split(",")) if os.environ.get("CONTACTS") else ()
CHUNK = 256  # frames posed at a time: the vertices of a long clip at once would not fit


def limb_pairs(model, mapping, t_parts) -> list[tuple[int, int, int, int]]:
    """(target joint, target child, source joint, source child) of each mapped limb bone."""
    pairs = []
    for top, end in LIMBS:
        if top in t_parts and end in t_parts:
            a, b = t_parts[top], t_parts[end]
            if mapping[a] >= 0 and mapping[b] >= 0:
                pairs.append((a, b, int(mapping[a]), int(mapping[b])))
    return pairs


def angles(pairs, t_joints: np.ndarray, s_joints: np.ndarray) -> np.ndarray:
    """(F, bones) degrees between the target's and the source's bone directions."""
    pairs = np.array(pairs)
    d_t = t_joints[:, pairs[:, 1]] - t_joints[:, pairs[:, 0]]
    d_s = s_joints[:, pairs[:, 3]] - s_joints[:, pairs[:, 2]]
    d_t /= np.linalg.norm(d_t, axis=-1, keepdims=True)
    d_s /= np.linalg.norm(d_s, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(d_t * d_s, axis=-1), -1.0, 1.0)))


def planted(motion, s_parts) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Side -> (F,) frames where the source's foot on that side is planted, and side -> (F,)
    how high over its floor that foot is (its lowest joint less its standing height), metres."""
    s_rest = motion.rest_joints()
    sides = {s: [s_parts[p] for p in (f"{s}_foot", f"{s}_toe") if p in s_parts] for s in "lr"}
    feet = np.array([j for s in "lr" for j in sides[s]], dtype=np.int64)
    if not feet.size:
        return {}, {}
    _, pos = motion.world()
    lift = feet_clearance(s_rest, feet)
    floor = float((pos[:, feet, 1] - lift).min())
    legs = [s_parts[p] for p in ("l_thigh", "r_thigh") if p in s_parts] or [motion.root]
    size = max(float(s_rest[legs, 1].mean() - s_rest[feet, 1].min()), 1e-6)
    contact = detect_contacts(pos[:, feet], lift, floor, size, motion.fps)
    out, over, k = {}, {}, 0
    for s in "lr":
        out[s] = contact[:, k:k + len(sides[s])].any(axis=1)
        over[s] = (pos[:, sides[s], 1] - lift[k:k + len(sides[s])]).min(axis=1) - floor
        k += len(sides[s])
    return out, over


def leg_ratio(t_rest, s_rest, t_parts, s_parts) -> float:
    """The target's legs over the source's (thigh to shin to foot, both sides): the scale the
    motion is carried over by."""
    def legs(rest, parts):
        chains = [[parts.get(f"{s}_{p}") for p in ("thigh", "shin", "foot")] for s in "lr"]
        return sum(np.linalg.norm(np.diff(rest[c], axis=0), axis=1).sum() for c in chains
                   if None not in c)
    return float(legs(t_rest, t_parts) / max(legs(s_rest, s_parts), 1e-9))


def foot_vertices(model, t_parts, side: str) -> np.ndarray:
    """Vertices the target's foot on ``side`` (or a joint below it) moves."""
    if f"{side}_foot" not in t_parts:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(moved_by(model.weights, model.parents, [t_parts[f"{side}_foot"]]))


def pose_target(model, seq, feet: dict[str, np.ndarray]):
    """Joints (F, J, 3), the lowest vertex per frame (F,) and each side's lowest foot vertex
    per frame {side: (F,)} of the retargeted sequence, posed ``CHUNK`` frames at a time."""
    joints, lowest, sole = [], [], {s: [] for s in feet}
    for start in range(0, seq.num_frames, CHUNK):
        part = slice(start, start + CHUNK)
        out = model.forward(seq.rotations[part], seq.betas[part], seq.transl[part])
        joints.append(np.asarray(out.joints, dtype=np.float64))
        y = np.asarray(out.vertices[..., 1], dtype=np.float64)
        lowest.append(y.min(axis=1))
        for s, idx in feet.items():
            sole[s].append(y[:, idx].min(axis=1))
    return (np.concatenate(joints), np.concatenate(lowest),
            {s: np.concatenate(v) for s, v in sole.items()})


def up_axis(path: Path) -> str:
    """The ``--motion-up`` ``posecli info``'s guess of the file's up axis asks for."""
    up = guess_up(read_bvh_file(path))[0]
    return up[1] if up in ("+y", "+z") else "y"


def measure(path: Path, model) -> dict:
    """One row: see the module's docstring."""
    up = up_axis(path)
    motion = read_skeleton_motion(str(path), motion_up=up)
    s_rest = motion.rest_joints()
    s_parts, how = skeleton_parts(list(motion.names), motion.parents, s_rest)
    _, t_rest = (np.asarray(a, dtype=np.float64) for a in model.shape())
    mapping = build_map(list(model.joint_names), model.parents, list(motion.names),
                        motion.parents, source=str(path), target_rest=t_rest, source_rest=s_rest)
    row = {"mapped": f"{int(np.sum(mapping >= 0))}/{model.num_joints} {how or 'named'}",
           "frames": motion.num_frames, "up": up}
    try:
        seq = read_input(str(path), model, motion_up=up, retarget=Retarget(contacts=CONTACTS)).seq
    except PosecliError as err:
        return {**row, "main": str(err)}
    t_parts, _ = skeleton_parts(list(model.joint_names), model.parents, t_rest)
    contact, over = planted(motion, s_parts)
    k = leg_ratio(t_rest, s_rest, t_parts, s_parts)
    feet = {s: foot_vertices(model, t_parts, s) for s in contact}
    t_joints, lowest, sole = pose_target(model, seq, {s: v for s, v in feet.items() if v.size})
    pairs = limb_pairs(model, mapping, t_parts)
    deg = angles(pairs, t_joints, motion.world()[1]) if pairs else np.zeros((1, 0))
    on = np.concatenate([sole[s][contact[s]] for s in sole]) if sole else np.zeros(0)
    # the frames where the source's own foot, scaled by k, is within 5 mm of its floor
    flat = [sole[s][contact[s] & (k * over[s] <= 0.005)] for s in sole]
    flat = np.concatenate(flat) if flat else np.zeros(0)
    return {**row, "main": "yes", "bones": deg.shape[1],
            "limbs": (float(np.median(deg)), float(deg.max())) if deg.size else None,
            "lowest": float(lowest.min()) * 1000,
            "feet": (float(np.median(on)) * 1000, float(on.max()) * 1000) if on.size else None,
            "flat": (float(np.median(flat)) * 1000, float(flat.max()) * 1000) if flat.size
            else None}


def show(name: str, target: str, row: dict) -> str:
    head = (f"{name:<28} {target:<10} {row['up']:>2} {row['frames']:>6} "
            f"{row['mapped']:<24}")
    if row["main"] != "yes":
        return f"{head} error: {row['main']}"
    limbs = ("{:6.2f} {:6.2f}".format(*row["limbs"]) if row["limbs"] else f"{'-':>13}")
    feet = ("{:6.1f} {:6.1f}".format(*row["feet"]) if row["feet"] else f"{'-':>13}")
    flat = ("{:6.1f} {:6.1f}".format(*row["flat"]) if row["flat"] else f"{'-':>13}")
    return f"{head} yes  {row['bones']:>2} {limbs} {row['lowest']:8.1f}  {feet}  {flat}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    args = parser.parse_args()
    files = sorted(args.folder.glob("*.bvh"))
    if not files:
        parser.error(f"{args.folder}: no .bvh files")
    targets = {"makehuman": load_model("makehuman", dtype=np.float64),
               "tiny": load_model("tiny", dtype=np.float64)}
    print(f"{'file':<28} {'target':<10} up {'frames':>6} {'mapped (of target)':<24} main "
          f"bones limbs: med   max   lowest mm  feet mm: med max  flat: med max")
    start = time.perf_counter()
    for path in files:
        for target, model in targets.items():
            try:
                row = measure(path, model)
            except PosecliError as err:  # the file itself could not be read
                row = {"frames": 0, "up": "-", "mapped": "-", "main": str(err)}
            print(show(path.name, target, row), flush=True)
    print(f"{len(files)} files in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
