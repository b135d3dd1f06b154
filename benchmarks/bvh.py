"""Reading a long BVH file: posecli's parser against a plain token-by-token Python parser, in
this process on the same file.

The file is the shipped CMU walk (31 joints, 96 channels) with its frame rows repeated up to
``--frames`` rows (100,000 by default, about 70 MB: 14 minutes at 120 fps). posecli reads the
hierarchy line by line and the frame rows with one ``np.fromstring`` call; the baseline walks the
tokens of the MOTION block one at a time with ``float()``, the way a simple reader does. Both are
timed from the bytes on disk to a (frames, channels) array; posecli's time to the skeleton
motion (rotation matrices of every joint in every frame) is shown as well.

    python benchmarks/bvh.py [--frames 100000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from _common import ROOT

from posecli.readers.bvh import bvh_motion, read_bvh_file

CLIP = ROOT / "tests" / "data" / "cmu_131_01_walk.bvh"


def long_file(path: Path, frames: int) -> Path:
    lines = CLIP.read_bytes().split(b"\n")
    motion = next(i for i, line in enumerate(lines) if line.strip() == b"MOTION")
    rows = [line for line in lines[motion + 3:] if line.strip()]
    body = [rows[k % len(rows)] for k in range(frames)]
    head = lines[:motion + 1] + [b"Frames: %d" % frames, lines[motion + 2]]
    path.write_bytes(b"\n".join(head + body) + b"\n")
    return path


def naive(path: Path) -> np.ndarray:
    """Token by token: the baseline."""
    tokens = path.read_text().split()
    k = tokens.index("MOTION")
    frames = int(tokens[k + 2])
    width = 0
    for i in range(k):
        if tokens[i] == "CHANNELS":
            width += int(tokens[i + 1])
    values = []
    for token in tokens[k + 6:]:
        values.append(float(token))
    return np.array(values).reshape(frames, width)


def best(func, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = func()
        times.append(time.perf_counter() - start)
    return min(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        path = long_file(Path(folder) / "long.bvh", args.frames)
        size = path.stat().st_size
        parse_s, bvh = best(lambda: read_bvh_file(path), args.repeat)
        motion_s, _ = best(lambda: bvh_motion(bvh, scale=1.0), args.repeat)
        naive_s, baseline = best(lambda: naive(path), args.repeat)
    assert np.array_equal(baseline, bvh.values), "the two parsers disagree"
    frames = bvh.num_frames
    print(f"file: {frames:,} frames x {bvh.num_channels} channels, {size / 1e6:.1f} MB "
          f"(best of {args.repeat})")
    print(f"  token-by-token Python (baseline): {naive_s:7.3f} s  {frames / naive_s:12,.0f} "
          "frames/s")
    print(f"  posecli parse_bvh (np.fromstring): {parse_s:7.3f} s  {frames / parse_s:12,.0f} "
          f"frames/s  {naive_s / parse_s:5.1f}x the baseline")
    print(f"  posecli to SkeletonMotion:         {parse_s + motion_s:7.3f} s  "
          f"{frames / (parse_s + motion_s):12,.0f} frames/s  (+{motion_s:.3f} s for "
          f"{frames * len(bvh.names):,} rotation matrices)")


if __name__ == "__main__":
    main()
