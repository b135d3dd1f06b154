"""Animations (GIF, WebP, MP4, frame templates, turntables: frame counts and durations read
back), contact sheets (batch --contact-sheet, render-sheet: checked on the sheet's pixels) and
bad picture options (one line, no file)."""

from __future__ import annotations

import io
import json
import os
import re
import resource
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from posecli.cli import cli
from posecli.render.encode import frame_durations

WALK = """\
fps: 10
degrees: true
keyframes:
  - {time: 0.0, pose: {left_hip: [-25, 0, 0], right_hip: [20, 0, 0]}}
  - {time: 0.8, pose: {left_hip: [20, 0, 0], right_hip: [-25, 0, 0]}, transl: [0, 0, 0.4]}
"""
CROSS = """\
degrees: true
pose:
  left_shoulder: {euler: [0, -80, 0], order: XYZ}
  left_elbow: {euler: [0, -100, 0], order: XYZ}
"""


def rgb(path):
    with Image.open(io.BytesIO(path) if isinstance(path, bytes) else path) as img:
        return np.asarray(img.convert("RGB")).astype(int)


def ok(result):
    assert result.exit_code == 0, result.output
    return result


@pytest.fixture
def specs(tmp_path):
    out = {}
    for name, text in (("cross", CROSS), ("walk", WALK), ("down", "pose: {}\n")):
        out[name] = tmp_path / f"{name}.yaml"
        out[name].write_text(text)
    return out


def _tiles_of(path, background=(255, 255, 255)):
    """Bounding boxes of the non-background tiles of a sheet, found from its gutters."""
    img = rgb(path)
    tile = (img != background).any(axis=2)
    cols = np.flatnonzero(np.diff(np.r_[0, tile.any(axis=0).astype(int), 0]))
    rows = np.flatnonzero(np.diff(np.r_[0, tile.any(axis=1).astype(int), 0]))
    return img, len(rows) // 2, len(cols) // 2


def test_batch_contact_sheet_every_input_and_a_frame_every_n(runner, tmp_path, specs):
    long_walk = tmp_path / "long.yaml"
    long_walk.write_text(WALK.replace("fps: 10", "fps: 40"))  # 33 frames: every 8th, 5 tiles
    (tmp_path / "out").mkdir()
    sheet = tmp_path / "sheet.png"
    template = str(tmp_path / "out" / "{stem}_{frame}.obj")
    result = ok(runner.invoke(cli, ["batch", "tiny", str(specs["down"]), str(specs["walk"]),
                                    str(long_walk), "-o", template,
                                    "--contact-sheet", str(sheet), "-q"]))
    assert result.stderr == ""
    from posecli.render.sheet import PER_INPUT

    img, rows, cols = _tiles_of(sheet)
    # 1 (down) + 9 frames of walk at every 2nd -> 5, + 33 frames at every 8th -> 5 = 11 tiles
    assert PER_INPUT == 8
    assert rows * cols >= 11 > (rows - 1) * cols


def test_sheet_collector_keeps_every_nth_frame_and_few():
    from posecli.motion.sequence import Sequence
    from posecli.render.sheet import PER_INPUT, SheetCollector

    class T:
        def __init__(self, index, seq):
            self.index, self.name, self.seq, self.error = index, f"in{index}.yaml", seq, None

    def seq(n):
        return Sequence(np.arange(n) / 30.0, np.tile(np.eye(3), (n, 2, 1, 1)), np.zeros((n, 1)),
                        np.zeros((n, 3)), 30.0, True)

    collector = SheetCollector()
    tasks = [T(0, seq(256)), T(0, seq(256)), T(0, seq(100)), T(1, seq(1)), T(2, seq(9))]
    assert list(collector.watch(tasks)) == tasks
    frames = {i: [f[0] for f in k.frames] for i, k in collector.kept.items()}
    assert frames[0] == list(range(0, 612, 128))  # 612 frames: every 128th, 5 of them
    assert frames[1] == [0]
    assert frames[2] == [0, 2, 4, 6, 8]
    assert all(len(f) <= PER_INPUT for f in frames.values())


def test_render_sheet_of_meshes_on_disk(runner, tmp_path, specs):
    pytest.importorskip("trimesh")
    paths = []
    for name in ("down", "cross"):
        out = tmp_path / f"{name}.obj"
        ok(runner.invoke(cli, ["pose", "tiny", str(specs[name]), "-o", str(out)]))
        paths.append(str(out))
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["down"]), "-o", str(tmp_path / "d.glb")]))
    paths.append(str(tmp_path / "d.glb"))
    sheet = tmp_path / "sheet.png"
    ok(runner.invoke(cli, ["render-sheet", *paths, "-o", str(sheet), "--columns", "3",
                           "--size", "64x80"]))
    img, rows, cols = _tiles_of(sheet)
    assert (rows, cols) == (1, 3)
    assert img.shape[:2] == (80 + 8, 3 * (64 + 4) + 4)
    # the same body as OBJ and as GLB gives the same thumbnail (labels aside)
    a = img[4 + 20:84, 4:68]
    c = img[4 + 20:84, 4 + 2 * 68:68 + 2 * 68]
    assert np.abs(a - c).max() <= 2


def test_render_sheet_without_trimesh_is_one_line(runner, tmp_path, monkeypatch):
    (tmp_path / "x.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    monkeypatch.setitem(sys.modules, "trimesh", None)
    result = runner.invoke(cli, ["render-sheet", str(tmp_path / "x.obj"), "-o",
                                 str(tmp_path / "s.png")])
    assert result.exit_code == 1
    assert result.stderr.strip().endswith("pip install 'posecli[formats]'")
    assert not (tmp_path / "s.png").exists()


@pytest.mark.parametrize("argv,message,code", [
    (["render-sheet", "{d}/notamesh.obj", "-o", "{d}/s.png"], "notamesh.obj: expected a", 1),
    (["render-sheet", "missing.obj", "-o", "{d}/s.png"], "missing.obj: no such mesh file", 1),
    (["render-sheet", "{d}/x.obj", "-o", "{d}/s.gif"], "a contact sheet is a picture", 1),
    (["render-sheet", "{d}/x.obj", "-o", "{d}/x.obj/s.png"], "a file stands where a folder", 1),
    (["batch", "tiny", "{d}/x.yaml", "-o", "{d}/{{stem}}.obj", "--contact-sheet", "{d}/s.txt"],
     "a contact sheet is a picture", 1),
    (["batch", "tiny", "{d}/x.yaml", "-o", "{d}/{{stem}}.obj", "--contact-sheet", "{d}/s.png",
      "--skip-existing"], "cannot be combined with --skip-existing", 2),
])
def test_bad_sheet_runs(runner, tmp_path, argv, message, code):
    (tmp_path / "x.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "notamesh.obj").write_text("hello\n")
    (tmp_path / "x.yaml").write_text("pose: {}\n")
    before = set(tmp_path.rglob("*"))
    result = runner.invoke(cli, [a.format(d=tmp_path) for a in argv])
    assert result.exit_code == code, result.output
    assert message in result.stderr
    assert set(tmp_path.rglob("*")) == before


# Animations ---------------------------------------------------------------------------------

def _frames(path, keep=()):
    """Frame count, per-frame durations (ms) and the frames at indices ``keep``."""
    with Image.open(path) as img:
        durations, kept = [], []
        for k in range(img.n_frames):
            img.seek(k)
            img.load()  # WebP reports a frame's duration once it is decoded
            durations.append(img.info["duration"])
            if k in keep:
                kept.append(np.asarray(img.convert("RGB")).astype(int))
        return img.n_frames, durations, kept


@pytest.mark.parametrize("ext,unit", [("gif", 10), ("webp", 1)])
def test_animation_frame_count_and_duration(runner, tmp_path, specs, ext, unit):
    out = tmp_path / f"walk.{ext}"
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["walk"]), "-o", str(out),
                           "--size", "64x64"]))
    count, durations, _ = _frames(out)
    assert count == 9  # 0.8 s at 10 fps: frames 0..8
    assert all(abs(d - 100) <= unit for d in durations)
    assert abs(sum(durations) - 900) <= unit
    again = tmp_path / f"again.{ext}"
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["walk"]), "-o", str(again),
                           "--size", "64x64"]))
    assert out.read_bytes() == again.read_bytes()


def test_frame_durations_keep_the_mean_exact():
    steps = frame_durations(30, 30.0, 10)  # 33.3 ms as centiseconds: 30 and 40 ms mixed
    assert set(steps) == {30, 40} and sum(steps) == 1000
    assert frame_durations(4, 25.0, 1) == [40, 40, 40, 40]


def test_mp4_frame_count_and_rate(runner, tmp_path, specs):
    ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "walk.mp4"
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["walk"]), "-o", str(out),
                           "--size", "64x48"]))
    frames, seconds = ffmpeg.count_frames_and_secs(str(out))
    reader = ffmpeg.read_frames(str(out))
    meta = next(reader)
    reader.close()
    assert frames == 9
    again = tmp_path / "again.mp4"
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["walk"]), "-o", str(again),
                           "--size", "64x48"]))
    assert again.read_bytes() == out.read_bytes()
    assert meta["fps"] == pytest.approx(10.0)
    assert meta["size"] == (64, 48)
    assert seconds == pytest.approx(0.9, abs=0.01)


def test_frame_template_renders_every_frame_with_one_camera(runner, tmp_path, specs):
    (tmp_path / "frames").mkdir()
    template = str(tmp_path / "frames" / "f_{frame:04d}.png")
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["walk"]), "-o", template,
                           "--size", "64x64", "--background", "white"]))
    files = sorted((tmp_path / "frames").iterdir())
    assert [f.name for f in files] == [f"f_{k:04d}.png" for k in range(9)]
    first, last = rgb(files[0]), rgb(files[-1])
    # the body walks towards the camera while the camera stays: it grows in the picture
    assert ((last != 255).any(axis=2).sum()) > ((first != 255).any(axis=2).sum())


def test_turntable_orbits_a_single_pose(runner, tmp_path, specs):
    out = tmp_path / "turn.gif"
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["cross"]), "-o", str(out),
                           "--view", "turntable", "--size", "48x48"]))
    count, _, pics = _frames(out, keep=(0, 30))
    assert count == 60
    assert np.abs(pics[0] - pics[1]).sum() > 1000


# Bad options --------------------------------------------------------------------------------

BAD = [
    ("size 0", ["--size", "0x0"], "x.png", "--size: expected each side within 16..8192"),
    ("size huge", ["--size", "100000x100000"], "x.png", "--size: expected each side"),
    ("size text", ["--size", "big"], "x.png", "--size: expected WIDTHxHEIGHT"),
    ("unknown view", ["--view", "sideways"], "x.png", "--view: expected front, back"),
    ("pitch", ["--view", "0,120"], "x.png", "--view: expected a pitch within"),
    ("colour", ["--background", "mauve-ish"], "x.png", "--background: expected a colour"),
    ("png of a timeline", [], "walk.png", "holds one picture, and this input has 9 frames"),
    ("turntable still", ["--view", "turntable"], "one.jpg", "a turntable has 60 frames"),
    ("odd mp4", ["--size", "65x64"], "walk.mp4", "needs an even width and height"),
]


def test_up_z_with_a_picture_is_bad_usage(runner, tmp_path, specs):
    result = runner.invoke(cli, ["pose", "tiny", str(specs["down"]), "-o",
                                 str(tmp_path / "x.png"), "--up", "z"])
    assert result.exit_code == 2 and "pictures are drawn Y-up" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("extra,name,message", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_picture_options(runner, tmp_path, specs, extra, name, message):
    spec = specs["walk"] if name.startswith("walk") else specs["down"]
    before = set(tmp_path.rglob("*"))
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(tmp_path / name), *extra])
    assert result.exit_code == 1, result.output
    assert result.stderr.startswith("posecli: error: ")
    assert len(result.stderr.strip().splitlines()) == 1
    assert message in result.stderr
    assert set(tmp_path.rglob("*")) == before


def test_missing_video_extra_is_one_line(runner, tmp_path, specs, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails as if absent
    result = runner.invoke(cli, ["pose", "tiny", str(specs["walk"]), "-o",
                                 str(tmp_path / "w.mp4")])
    assert result.exit_code == 1
    assert "pip install 'posecli[video]'" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("w.mp4*"))


def test_bad_skeleton_choice_is_a_usage_error(runner, tmp_path, specs):
    result = runner.invoke(cli, ["pose", "tiny", str(specs["down"]), "-o",
                                 str(tmp_path / "x.png"), "--skeleton", "ribs"])
    assert result.exit_code == 2
    assert not (tmp_path / "x.png").exists()


# Frame times a format cannot hold, and the largest it can ---------------------------------------
def _clip(runner, tmp_path, frame_time: str, fps: int = 10) -> Path:
    """The walk (9 frames at 10 fps, or more at ``fps``) as posecli's own BVH, with its Frame
    Time line set to ``frame_time``."""
    spec = tmp_path / f"walk{fps}.yaml"
    spec.write_text(WALK.replace("fps: 10", f"fps: {fps}"))
    path = tmp_path / f"walk{fps}_{frame_time}.bvh"
    ok(runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(path)]))
    text, count = re.subn(r"Frame Time: \S+", f"Frame Time: {frame_time}", path.read_text())
    assert count == 1
    path.write_text(text)
    spec.unlink()
    return path


BAD_TIMES = [
    ("GIF frame of 100000 s", "100000", 10, "gif",
     "a .gif shows a frame for at most 655.35 s, found 100000 s per frame"),
    ("GIF frame of 1e300 s", "1e300", 10, "gif", "found 1e+300 s per frame"),
    ("GIF frame of 656 s", "656", 10, "gif", "at most 655.35 s"),
    ("WebP frame of 100000 s", "100000", 10, "webp", "a .webp shows a frame for at most 16777"),
    ("WebP lasting 30 days", "16000", 200, "webp",
     "a .webp animation lasts at most 2.14748e+06 s, found 161 frames of 16000 s"),
    ("MP4 frame of 1e300 s", "1e300", 10, "mp4", "a .mp4 shows a frame for at most 1001 s"),
    ("MP4 frame of 1002 s", "1002", 10, "mp4", "at most 1001 s, found 1002 s per frame"),
    ("GLB times of 1e300 s", "1e300", 10, "glb",
     "times: expected seconds within float32's range (up to 3.4e+38 s), found 8e+300 s"),
    ("glTF times past float32", "1e38", 10, "gltf", "found 8e+38 s"),
    ("USD times of 1e300 s", "1e300", 10, "usda", "times: expected seconds within float32's"),
]


@pytest.mark.parametrize("frame_time,fps,ext,message", [b[1:] for b in BAD_TIMES],
                         ids=[b[0] for b in BAD_TIMES])
def test_frame_times_a_format_cannot_hold(runner, tmp_path, frame_time, fps, ext, message):
    pytest.importorskip({"mp4": "imageio_ffmpeg", "usda": "pxr"}.get(ext, "PIL"))
    clip = _clip(runner, tmp_path, frame_time, fps)
    before = set(tmp_path.rglob("*"))
    out = tmp_path / f"out.{ext}"
    result = runner.invoke(cli, ["pose", "tiny", str(clip), "-o", str(out), "--size", "32x32"])
    assert result.exit_code == 1, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert result.stderr.startswith(f"posecli: error: {out}: ")
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert message in result.stderr, result.stderr
    assert set(tmp_path.rglob("*")) == before


def test_a_frame_time_too_long_for_a_gif_in_a_subprocess(runner, tmp_path):
    clip = _clip(runner, tmp_path, "100000")
    proc = subprocess.run([sys.executable, "-m", "posecli", "pose", "tiny", str(clip), "-o",
                           "out.gif"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env={**os.environ,
                                            "PYTHONPATH": str(Path(__file__).parents[1])})
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr == ("posecli: error: out.gif: a .gif shows a frame for at most 655.35 s, "
                           "found 100000 s per frame (set another rate with --fps)\n")
    assert not (tmp_path / "out.gif").exists()


def test_the_longest_frames_each_format_holds(runner, tmp_path):
    """Just within each bound the file is written, and its readers see the frame times."""
    out = tmp_path / "slow.gif"
    ok(runner.invoke(cli, ["pose", "tiny", str(_clip(runner, tmp_path, "655.3")), "-o",
                           str(out), "--size", "32x32"]))
    count, durations, _ = _frames(out)
    assert count == 9 and durations == [655300] * 9  # 65530 centiseconds each
    out = tmp_path / "slow.webp"
    ok(runner.invoke(cli, ["pose", "tiny", str(_clip(runner, tmp_path, "16000")), "-o",
                           str(out), "--size", "32x32"]))
    assert _frames(out)[:2] == (9, [16_000_000] * 9)
    out = tmp_path / "far.glb"
    ok(runner.invoke(cli, ["pose", "tiny", str(_clip(runner, tmp_path, "1e30")), "-o",
                           str(out)]))
    data = out.read_bytes()
    size = struct.unpack("<I", data[12:16])[0]
    doc = json.loads(data[20:20 + size])
    sampler = doc["animations"][0]["samplers"][0]
    assert doc["accessors"][sampler["input"]]["max"] == [pytest.approx(8e30, rel=1e-6)]


def test_the_longest_mp4_frames(runner, tmp_path):
    ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "slow.mp4"
    ok(runner.invoke(cli, ["pose", "tiny", str(_clip(runner, tmp_path, "1000")), "-o",
                           str(out), "--size", "32x32"]))
    frames, seconds = ffmpeg.count_frames_and_secs(str(out))
    assert frames == 9 and seconds == pytest.approx(9000, rel=1e-3)


GIF_8K = """
import io, sys
import numpy as np
from PIL import Image
from posecli.render.encode import encode_animation

n = 8192
first = np.full((n, n, 3), 255, np.uint8)
first[1000:7000, 3000:5000] = (200, 120, 80)
first[:, :256, 0] = np.arange(256, dtype=np.uint8)
data = encode_animation([first, first[::-1].copy()], "gif", 25.0)
with Image.open(io.BytesIO(data)) as pic:
    out = []
    for k in range(pic.n_frames):
        pic.seek(k)
        rgb = pic.convert("RGB")
        out.append([pic.size, rgb.getpixel((4000, 1500)), rgb.getpixel((4000, 7100)),
                    rgb.getpixel((100, 10))])
print(out)
"""


def _address_space_of_1_5_gib() -> None:  # runs in the child
    resource.setrlimit(resource.RLIMIT_AS, (3 << 29, 3 << 29))


def test_an_8192_square_two_frame_gif_within_1_5_gib():
    """The palette of a big animation comes from a sample of its pixels: Pillow's median cut
    over both whole frames ran out of memory ("quantization error")."""
    proc = subprocess.run([sys.executable, "-c", GIF_8K], capture_output=True, text=True,
                          timeout=600, preexec_fn=_address_space_of_1_5_gib,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1]),
                               "OPENBLAS_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    first, second = eval(proc.stdout)  # noqa: S307 - lists of numbers printed above
    assert first[0] == second[0] == (8192, 8192)
    assert np.abs(np.subtract(first[1], (200, 120, 80))).max() <= 8  # inside the rectangle
    assert np.abs(np.subtract(first[2], (255, 255, 255))).max() <= 8  # below it
    assert np.abs(np.subtract(second[2], (200, 120, 80))).max() <= 8  # flipped: inside
    assert np.abs(np.subtract(first[3], (100, 255, 255))).max() <= 24  # the red ramp


def test_an_encoder_failure_is_one_line(runner, tmp_path, specs, monkeypatch):
    """FFmpeg stopping mid-file (a full disk, a killed process): imageio-ffmpeg's message
    quotes FFmpeg's whole command over many lines; posecli says it in one."""
    ffmpeg = pytest.importorskip("imageio_ffmpeg")

    def broken(*args, **kwargs):
        yield  # primed with send(None), then fails on the first frame
        raise OSError("[Errno 32] Broken pipe\n\nFFMPEG COMMAND:\nffmpeg -y -f rawvideo\n\n"
                      "FFMPEG STDERR OUTPUT:\n")

    monkeypatch.setattr(ffmpeg, "write_frames", broken)
    out = tmp_path / "walk.mp4"
    result = runner.invoke(cli, ["pose", "tiny", str(specs["walk"]), "-o", str(out),
                                 "--size", "32x32"])
    assert result.exit_code == 1, result.output
    assert result.stderr == (f"posecli: error: {out}: FFmpeg stopped encoding ([Errno 32] "
                             "Broken pipe)\n")
    assert not out.exists() and not list(tmp_path.glob("walk.mp4*"))
