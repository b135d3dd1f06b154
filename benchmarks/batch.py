"""Batch throughput: frames/s of `posecli batch` for a motion file to PLY files and to one GLB,
with --jobs 1 and --jobs 2, beside a loop of single `posecli pose` calls measured in the same run.

    python benchmarks/batch.py            # 10,000 frames
    python benchmarks/batch.py --quick    # 1,000 frames
"""

from __future__ import annotations

import argparse
import shutil
import subprocess  # noqa: E402  (after _common puts the project on the path)
import tempfile
import time
from pathlib import Path

from _common import env, motion_file, posecli_cmd, smpl_sized_model, wall


def timed(cmd: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env=env())
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--quick", action="store_true", help="1,000 frames")
    args = parser.parse_args()
    frames = 1_000 if args.quick else args.frames
    work = Path(tempfile.mkdtemp(prefix="posecli-bench-"))
    try:
        model = smpl_sized_model(work / "model.npz")
        motion = motion_file(work / "motion.npz", frames)
        spec = work / "one.yaml"
        spec.write_text("pose: {left_elbow: [0, 0, 1.0], right_knee: [0.5, 0, 0]}\n")
        single = wall(posecli_cmd("pose", str(model), str(spec), "-o", str(work / "one.ply")))
        print(f"SMPL-sized model, {frames} frames, machine: {_machine()}")
        print(f"baseline: one `posecli pose` call per frame: {single * 1e3:.0f} ms "
              f"-> {1 / single:.1f} frames/s")
        for target, label in (("ply/f_{frame:05d}.ply", "PLY files"), ("all.glb", "one GLB")):
            for jobs in (1, 2):
                out = work / f"out{jobs}"
                shutil.rmtree(out, ignore_errors=True)
                (out / "ply").mkdir(parents=True)
                seconds = timed(posecli_cmd("batch", str(model), str(motion), "-q", "-j",
                                            str(jobs), "-o", str(out / target)))
                rate = frames / seconds
                print(f"batch --jobs {jobs} -> {label:9}: {seconds:6.2f} s, {rate:8.0f} "
                      f"frames/s = {rate * single:6.0f}x the single-pose loop")
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _machine() -> str:
    import os
    import platform

    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


if __name__ == "__main__":
    main()
