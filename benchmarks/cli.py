"""End-to-end wall time of `posecli pose` beside the same job done with smplx + trimesh
(benchmarks/smplx_baseline.py), both as fresh processes in the same run: one SMPL-sized pose
written as OBJ and as PLY, and 1,000 frames written as PLY files.

    python benchmarks/cli.py            # needs torch, smplx and trimesh for the baseline
    python benchmarks/cli.py --quick    # fewer repeats
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np
from _common import ROOT, motion_file, posecli_cmd, smpl_sized_model, wall


def smplx_layout(native: Path, out: Path) -> Path:
    """The same model as the pickle smplx.SMPL reads (the official files' layout: a dict of
    arrays with kintree_table). The benchmark writes it itself; posecli never unpickles."""
    import pickle

    arrays = dict(np.load(native))
    parents = arrays.pop("parents")
    arrays["kintree_table"] = np.stack([parents, np.arange(len(parents))]).astype(np.int64)
    for key in ("joint_names", "shape_names", "metadata", "format_version"):
        arrays.pop(key, None)
    with open(out, "wb") as handle:
        pickle.dump(arrays, handle, protocol=2)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    repeat = 3 if args.quick else 7
    try:
        import smplx  # noqa: F401
        import torch  # noqa: F401
        import trimesh  # noqa: F401
        have_baseline = True
    except ImportError:
        have_baseline = False
        print("smplx/torch/trimesh not installed: posecli only "
              "(pip install -r benchmarks/requirements.txt)")
    work = Path(tempfile.mkdtemp(prefix="posecli-cli-bench-"))
    try:
        model = smpl_sized_model(work / "model.npz")
        ref = smplx_layout(model, work / "SMPL_NEUTRAL.pkl")
        rng = np.random.default_rng(0)
        pose = rng.normal(scale=0.3, size=(1, 72))
        np.save(work / "pose.npy", pose)
        spec = work / "pose.yaml"
        names = np.load(model)["joint_names"]
        spec.write_text("pose:\n" + "".join(
            f"  {names[j]}: {[float(x) for x in pose[0, 3 * j:3 * j + 3]]}\n"
            for j in range(24)))
        frames = 1000
        motion = motion_file(work / "motion.npz", frames)
        np.save(work / "poses.npy", np.load(motion)["poses"])
        (work / "a").mkdir()
        (work / "b").mkdir()
        baseline = [sys.executable, str(ROOT / "benchmarks" / "smplx_baseline.py"), str(ref)]
        print(f"SMPL-sized model (6890 vertices, 24 joints); median of {repeat} runs; "
              "each a fresh process")
        print(f"{'job':34} {'posecli':>9} {'smplx+trimesh':>14} {'speed-up':>9}")
        jobs = [
            ("one pose -> OBJ", posecli_cmd("pose", str(model), str(spec), "-o",
                                            str(work / "p.obj")),
             baseline + [str(work / "pose.npy"), str(work / "s.obj")], repeat),
            ("one pose -> PLY", posecli_cmd("pose", str(model), str(spec), "-o",
                                            str(work / "p.ply")),
             baseline + [str(work / "pose.npy"), str(work / "s.ply")], repeat),
            (f"{frames} frames -> PLY files",
             posecli_cmd("pose", str(model), str(motion), "-o",
                         str(work / "a" / "f_{frame:04d}.ply")),
             baseline + [str(work / "poses.npy"), str(work / "b" / "f_{frame:04d}.ply")],
             max(1, repeat // 3)),
        ]
        for label, ours, theirs, n in jobs:
            mine = wall(ours, n)
            if have_baseline:
                other = wall(theirs, n)
                print(f"{label:34} {mine:8.3f}s {other:13.3f}s {other / mine:8.1f}x")
            else:
                print(f"{label:34} {mine:8.3f}s")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
