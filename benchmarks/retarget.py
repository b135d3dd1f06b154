"""Retargeting speed: a long walk onto ``makehuman`` (53 joints).

The source is the real CMU walk in tests/data (``cmu_131_01_walk.bvh``, 31 joints, its feet
planted about 80% of the time) repeated to F frames, each repetition further on by the clip's
own displacement; ``--source tiny`` takes configs/walk.yaml on ``tiny`` (SMPL's skeleton)
instead. Figures:

- the vectorised retarget (:func:`posecli.run.inputs.retarget_onto`: source forward
  kinematics, the joint map, the plan, every frame at once, the floor lift), frames per second;
- the baseline in the same run: the same convention as a plain per-frame Python loop over the
  joints (the frame-by-frame way of writing it), frames per second, and the ratio;
- with ``--contacts feet``: the vectorised retarget plus contact detection and one LM solve per
  frame in contact, warm-started, frames per second (and its ratio to the loop baseline).

    python benchmarks/retarget.py [--frames 5000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from _common import ROOT

from posecli.kernels.kinematics import tree_levels
from posecli.motion.joint_maps import build_map
from posecli.motion.retarget import plan_retarget
from posecli.motion.skeleton import SkeletonMotion, from_body_frames
from posecli.readers import load_model
from posecli.run.inputs import Retarget, read_input, retarget_onto


def long_walk(name: str, frames: int) -> SkeletonMotion:
    if name == "tiny":
        tiny = load_model("tiny", dtype=np.float64)
        seq = read_input(str(ROOT / "configs" / "walk.yaml"), tiny).seq
        _, rest = tiny.shape()
        clip = from_body_frames(tiny.joint_names, tiny.parents, rest, seq.rotations[:-1],
                                seq.transl[:-1], seq.fps)  # the last frame starts a new cycle
        step = seq.transl[-1] - seq.transl[0]
    else:
        from posecli.readers.bvh import read_bvh

        clip = read_bvh(ROOT / "tests" / "data" / "cmu_131_01_walk.bvh")
        step = clip.root_positions[-1] - clip.root_positions[0]
        step[1] = 0.0
    cycle = clip.num_frames
    reps = -(-frames // cycle)
    rot = np.concatenate([clip.rotations] * reps)[:frames]
    shift = np.repeat(np.arange(reps), cycle)[:frames, None] * step
    root = np.concatenate([clip.root_positions] * reps)[:frames] + shift
    return SkeletonMotion(clip.names, clip.parents, clip.offsets, rot, root, clip.fps)


def loop_retarget(source: SkeletonMotion, model) -> tuple[np.ndarray, np.ndarray]:
    """The baseline: the convention frame by frame, joint by joint."""
    _, t_rest = model.shape()
    t_rest = t_rest.astype(np.float64)
    mapping = build_map(model.joint_names, model.parents, source.names, source.parents)
    plan = plan_retarget(source.parents, source.rest_joints(), model.parents, t_rest, mapping)
    order = np.concatenate(plan.levels)
    s_order = np.concatenate(tree_levels(source.parents))
    s_rest = source.rest_joints()
    frames = source.num_frames
    local = np.zeros((frames, len(order), 3, 3))
    root = np.zeros((frames, 3))
    for f in range(frames):
        w_s, p_s = {}, {}
        for j in s_order:  # source forward kinematics
            p = source.parents[j]
            if p < 0:
                w_s[j], p_s[j] = source.rotations[f, j], source.root_positions[f]
            else:
                w_s[j] = w_s[p] @ source.rotations[f, j]
                p_s[j] = p_s[p] + w_s[p] @ (s_rest[j] - s_rest[p])
        w_t = {}
        for j in order:
            p = plan.parents[j]
            if plan.mapping[j] >= 0:
                w_t[j] = w_s[plan.mapping[j]] @ plan.align[j]
            else:
                w_t[j] = np.eye(3) if p < 0 else w_t[p]
            local[f, j] = w_t[j] if p < 0 else w_t[p].T @ w_t[j]
        h = plan.mapping[plan.hips]
        root[f] = plan.rest[order[0]] + plan.scale * (p_s[h] - plan.source_rest[h])
        root[f, 1] = (plan.source_floor + plan.scale * (p_s[h][1] - plan.source_floor)
                      + plan.rest[order[0], 1] - plan.rest[plan.hips, 1])
    return local, root


def best(func, repeat: int) -> tuple[float, float]:
    """(wall, CPU) seconds of the fastest of ``repeat`` runs."""
    runs = []
    for _ in range(repeat):
        wall, cpu = time.perf_counter(), time.process_time()
        func()
        runs.append((time.perf_counter() - wall, time.process_time() - cpu))
    return min(runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--source", choices=["cmu", "tiny"], default="cmu")
    args = parser.parse_args()
    makehuman = load_model("makehuman", dtype=np.float64)
    source = long_walk(args.source, args.frames)
    frames = source.num_frames

    fast = best(lambda: retarget_onto(source, makehuman, Retarget(), "walk"), args.repeat)
    loop_frames = min(frames, 500)  # the loop is slow; its rate does not depend on F
    loop = best(lambda: loop_retarget(source.select(slice(0, loop_frames)), makehuman), 1)
    held = best(lambda: retarget_onto(source, makehuman, Retarget(contacts=("feet",)), "walk"),
                1)
    print(f"retarget {args.source} walk -> makehuman, {frames} frames; 2 shared cores, load "
          f"average {os.getloadavg()[0]:.1f}; frames/s by wall clock (by this process's CPU "
          "time)")

    def rate(name, count, times):
        print(f"  {name:<30} {count / times[0]:8.0f} frames/s ({count / times[1]:.0f} by CPU)")

    rate("vectorised retarget", frames, fast)
    rate("baseline: per-frame loop", loop_frames, loop)
    print(f"  {'speed-up':<30} {frames / fast[1] / (loop_frames / loop[1]):8.1f} x (CPU)")
    rate("with --contacts feet", frames, held)
    print(f"  {'contacts against the loop':<30} {frames / held[1] / (loop_frames / loop[1]):8.2f}"
          " x (CPU)")


if __name__ == "__main__":
    main()
