"""Wall time of picture outputs beside the same job written as a mesh, as fresh processes in
the same run (start-up included): a 1024 x 1024 still of the built-in `makehuman` body, and a
60-frame 512 x 512 animation of it (GIF, WebP, MP4 when imageio-ffmpeg is installed, PNG frames).

    python benchmarks/render.py            # median of 5
    python benchmarks/render.py --quick    # median of 3
"""

from __future__ import annotations

import argparse
import resource
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from _common import ROOT, env, posecli_cmd

TIMELINE = """\
fps: 30
degrees: true
shape: {gender: 0.3}
keyframes:
  - {time: 0.0, pose: {upperarm_l: [-12, -10, 75], lowerarm_l: [-53, 49, 12],
                       thigh_l: [-20, 0, 0], thigh_r: [15, 0, 0]}}
  - {time: 1.0, pose: {upperarm_l: [-12, -10, 40], lowerarm_l: [-30, 20, 12],
                       thigh_l: [15, 0, 0], thigh_r: [-20, 0, 0]}}
  - {time: 2.0, pose: {upperarm_l: [-12, -10, 75], lowerarm_l: [-53, 49, 12],
                       thigh_l: [-20, 0, 0], thigh_r: [15, 0, 0]}}
"""


def wall(cmd: list[str], repeat: int) -> tuple[float, float]:
    """Median wall time and median CPU time (user + system) of a command, seconds. The CPU
    time moves less than the wall time on a machine shared with other work."""
    walls, cpus = [], []
    for _ in range(repeat):
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        subprocess.run(cmd, check=True, env=env(), stdout=subprocess.DEVNULL)
        walls.append(time.perf_counter() - start)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(walls), statistics.median(cpus)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    repeat = 3 if args.quick else 5
    work = Path(tempfile.mkdtemp(prefix="posecli-render-bench-"))
    try:
        spec = str(ROOT / "configs" / "makehuman_wave.yaml")
        timeline = work / "timeline.yaml"
        timeline.write_text(TIMELINE)
        (work / "frames").mkdir()
        base = wall(posecli_cmd("pose", "makehuman", spec, "-o", str(work / "x.obj")), repeat)
        rows = [("one pose -> OBJ (baseline)", base, "")]
        still = wall(posecli_cmd("pose", "makehuman", spec, "-o", str(work / "x.png")), repeat)
        rows.append(("one pose -> 1024x1024 PNG", still, "target < 0.5 s"))
        anim = ["--frames", "0:60", "--size", "512x512"]
        mesh60 = wall(posecli_cmd("pose", "makehuman", str(timeline), "-o",
                                  str(work / "frames" / "m_{frame:03d}.obj"), "--frames", "0:60"),
                      repeat)
        rows.append(("60 frames -> OBJ files (baseline)", mesh60, ""))
        outputs = [("gif", "walk.gif"), ("webp", "walk.webp"),
                   ("png frames", "frames/f_{frame:03d}.png")]
        try:
            import imageio_ffmpeg  # noqa: F401

            outputs.insert(2, ("mp4", "walk.mp4"))
        except ImportError:
            print("imageio-ffmpeg not installed: no MP4 (pip install 'posecli[video]')")
        for name, out in outputs:
            seconds = wall(posecli_cmd("pose", "makehuman", str(timeline), "-o", str(work / out),
                                       *anim), max(1, repeat - 2))
            rows.append((f"60 frames 512x512 -> {name}", seconds, "target < 10 s"))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"{'job (fresh process, median)':<38} {'wall s':>7} {'x base':>7} {'CPU s':>7} "
          f"{'x base':>7}")
    for name, (seconds, cpu), note in rows:
        ref = mesh60 if name.startswith("60") else base
        print(f"{name:<38} {seconds:7.2f} {seconds / ref[0]:6.1f}x {cpu:7.2f} "
              f"{cpu / ref[1]:6.1f}x  {note}")


if __name__ == "__main__":
    main()
