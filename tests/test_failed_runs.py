"""A run that fails leaves every file that existed before it as it was.

Each failing run of the table starts from a folder of files it names as outputs (-o, --save-motion,
--save-spec, --joints, --json-report) holding known bytes; after the failure the folder holds the
same names with the same bytes: no file replaced, none deleted, no temporary file or kept copy
left. Failures come at every stage: usage checks, checks once the input is read, the encoder,
a write to a full device after other outputs were already replaced, a regular file that cannot
be written (ENOSPC).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from posecli.cli.app import cli

WALK = ("fps: 10\nkeyframes:\n  - {time: 0, pose: {left_knee: [0, 0, 0]}}\n"
        "  - {time: 0.4, pose: {left_knee: [1, 0, 0]}}\n")  # 5 frames
WAVE = "degrees: true\npose: {left_elbow: [0, 0, 45]}\n"
OLD = {"old.npz": b"old motion", "old.yaml": b"old spec", "old.bvh": b"old bvh",
       "x.png": b"old png", "x.obj": b"old obj", "x.mp4": b"old mp4", "x.glb": b"old glb",
       "f_0.obj": b"old frame 0", "f_3.obj": b"old frame 3", "j.json": b"old joints",
       "r.json": b"old report", "a.obj": b"old a", "b.obj": b"old b"}
HAS_FULL = os.path.exists("/dev/full")


def tree(folder) -> dict:
    """Every file under ``folder`` (hidden ones too) -> its bytes; links -> their targets."""
    out = {}
    for top, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(top, name)
            key = os.path.relpath(path, folder)
            out[key] = ("link", os.readlink(path)) if os.path.islink(path) else \
                open(path, "rb").read()
    return out


@pytest.fixture
def out(tmp_path):
    folder = tmp_path / "out"
    folder.mkdir()
    for name, data in OLD.items():
        (folder / name).write_bytes(data)
    if HAS_FULL:
        os.symlink("/dev/full", folder / "full.npz")
        os.symlink("/dev/full", folder / "full.json")
    (tmp_path / "walk.yaml").write_text(WALK)
    (tmp_path / "wave.yaml").write_text(WAVE)
    (tmp_path / "bad.yaml").write_text("pose: {no_such_joint: [0, 0, 0]}\n")
    return folder


SAVES = ["--save-motion", "@/old.npz", "--save-spec", "@/old.yaml"]

# (name, arguments with '@' for the output folder and '^' for the inputs' folder, exit status,
# text of the message)
POSE_FAILURES = [
    ("a png of a timeline", ["pose", "tiny", "^/walk.yaml", "-o", "@/x.png", *SAVES], 1,
     "holds one picture"),
    ("an odd mp4 size", ["pose", "tiny", "^/walk.yaml", "-o", "@/x.mp4", "--size", "101x101",
                         *SAVES], 1, "even width and height"),
    ("up z with a picture", ["pose", "tiny", "^/wave.yaml", "-o", "@/x.png", "--up", "z",
                             *SAVES], 2, "pictures are drawn Y-up"),
    ("up z with glTF", ["pose", "tiny", "^/walk.yaml", "-o", "@/x.glb", "--up", "z", *SAVES],
     2, "glTF is Y-up"),
    ("save-motion of an unknown kind", ["pose", "tiny", "^/wave.yaml", "-o", "@/x.obj",
                                        "--save-motion", "@/old.yaml"], 2, "a motion file"),
    ("a spec for a motion file", ["pose", "tiny", "@/old.npz", "-o", "@/x.obj",
                                  "--save-spec", "@/old.yaml"], 1, "old.npz"),
    ("an unknown joints field", ["pose", "tiny", "^/walk.yaml", "-o", "@/f_{frame}.obj",
                                 "--joints", "@/j_{x}.json", *SAVES], 2,
     "unknown template field {x}"),
    ("a bad input", ["pose", "tiny", "^/bad.yaml", "-o", "@/x.obj", *SAVES], 1,
     "no_such_joint"),
]
if HAS_FULL:
    POSE_FAILURES += [
        # the -o files and the spec are replaced before the motion meets the full device
        ("a full device after the outputs", ["pose", "tiny", "^/walk.yaml", "-o",
                                             "@/f_{frame}.obj", "--save-spec", "@/old.yaml",
                                             "--save-motion", "@/full.npz"], 1,
         "No space left on device"),
        ("a full device for the joints", ["pose", "tiny", "^/wave.yaml", "-o", "@/x.obj",
                                          "--joints", "@/full.json", *SAVES], 1,
         "No space left on device"),
    ]
BATCH_FAILURES = [
    ("batch: a bad input", ["batch", "tiny", "^/wave.yaml", "^/bad.yaml", "-o", "@/{stem}.obj"],
     1, "no_such_joint"),
    ("batch: up z with glTF", ["batch", "tiny", "^/wave.yaml", "-o", "@/{stem}.glb", "--up", "z"],
     2, "glTF is Y-up"),
    ("batch: a sheet of too many thumbnails", ["batch", "tiny", "^/wave.yaml", "^/walk.yaml",
                                               "-o", "@/{stem}.obj", "--contact-sheet",
                                               "@/sheet.png", "--env", "SHEET_THUMBNAILS=1"], 1,
     "SHEET_THUMBNAILS"),
    ("batch: a sheet of too many frames", ["batch", "tiny", "^/wave.yaml", "^/walk.yaml",
                                           "-o", "@/{stem}_{frame}.obj", "--contact-sheet",
                                           "@/sheet.png", "--env", "SHEET_THUMBNAILS=4"], 1,
     "6 exceeds the limit of 4"),
]
if HAS_FULL:
    BATCH_FAILURES += [
        # every input's outputs are written (a.obj replaced) before the report fails
        ("batch: a full device for the report", ["batch", "tiny", "^/a.yaml", "^/b.yaml", "-o",
                                                 "@/{stem}.obj", "--json-report",
                                                 "@/full.json"], 1, "No space left"),
        ("batch -j 2: a full device for the report", ["batch", "tiny", "^/a.yaml", "^/b.yaml",
                                                      "-o", "@/{stem}.obj", "-j", "2",
                                                      "--json-report", "@/full.json"], 1,
         "No space left"),
    ]


def _args(args, out):
    filled = [a.replace("@", str(out)).replace("^", str(out.parent)) for a in args]
    env = {}
    if "--env" in filled:
        k = filled.index("--env")
        name, _, value = filled[k + 1].partition("=")
        env[f"POSECLI_MAX_{name}"] = value
        del filled[k:k + 2]
    return filled, env


@pytest.mark.parametrize(("name", "args", "code", "text"), POSE_FAILURES + BATCH_FAILURES,
                         ids=[c[0] for c in POSE_FAILURES + BATCH_FAILURES])
def test_a_failed_run_keeps_every_file(runner, out, monkeypatch, name, args, code, text):
    for stem in ("a", "b"):
        (out.parent / f"{stem}.yaml").write_text(WAVE)
    argv, env = _args(args, out)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    before = tree(out)
    result = runner.invoke(cli, argv)
    assert result.exit_code == code, result.output
    assert text in result.stderr and "Traceback" not in result.output
    assert len(result.stderr.strip().splitlines()) == 1
    assert tree(out) == before


def test_a_regular_file_that_cannot_be_written(runner, out, monkeypatch):
    """ENOSPC on the last file (the motion): the frames and the spec already replaced come
    back, the new frames go."""
    import posecli.io.write as w

    real = w._write_all

    def full(fd, data, text):
        if text.endswith("old.npz"):
            raise w.PosecliError(f"{text}: cannot write (No space left on device)")
        real(fd, data, text)

    monkeypatch.setattr(w, "_write_all", full)
    before = tree(out)
    argv, _ = _args(["pose", "tiny", "^/walk.yaml", "-o", "@/f_{frame}.obj", *SAVES], out)
    result = runner.invoke(cli, argv)
    assert result.exit_code == 1 and "No space left on device" in result.stderr
    assert tree(out) == before


def test_a_successful_run_replaces_and_keeps_no_copy(runner, out):
    argv, _ = _args(["pose", "tiny", "^/walk.yaml", "-o", "@/f_{frame}.obj", *SAVES], out)
    result = runner.invoke(cli, argv)
    assert result.exit_code == 0, result.output
    after = tree(out)
    assert not [n for n in after if n.startswith(".")]  # no .part, no .keep
    assert after["old.yaml"].startswith(b"# solved by posecli")
    assert after["old.npz"][:2] == b"PK" and after["f_3.obj"] != OLD["f_3.obj"]


def test_keep_going_keeps_the_finished_inputs(runner, out):
    """--keep-going: the finished input's file stays replaced, the failed one's go."""
    (out.parent / "a.yaml").write_text(WAVE)
    before = tree(out)
    argv, _ = _args(["batch", "tiny", "^/a.yaml", "^/bad.yaml", "-o", "@/{stem}.obj",
                     "--keep-going"], out)
    result = runner.invoke(cli, argv)
    assert result.exit_code == 1 and "no_such_joint" in result.stderr
    after = tree(out)
    assert after.pop("a.obj").startswith(b"#") and before.pop("a.obj") == OLD["a.obj"]
    assert after == before


@pytest.mark.skipif(not HAS_FULL, reason="no /dev/full")
def test_a_failed_run_keeps_every_file_in_a_subprocess(out):
    before = tree(out)
    argv, _ = _args(["pose", "tiny", "^/walk.yaml", "-o", "@/f_{frame}.obj", "--save-spec",
                     "@/old.yaml", "--save-motion", "@/full.npz"], out)
    proc = subprocess.run([sys.executable, "-m", "posecli", *argv], capture_output=True,
                          timeout=300)
    assert proc.returncode == 1
    assert proc.stderr.decode().startswith("posecli: error: ")
    assert len(proc.stderr.decode().strip().splitlines()) == 1
    assert tree(out) == before


def test_save_files_take_their_format_from_the_extension(runner, tmp_path):
    """--save-motion .bvh is a BVH of the model's skeleton (read back by posecli: the same
    frames), .npz an AMASS-style archive; --save-spec .json is JSON."""
    import json

    import numpy as np

    (tmp_path / "walk.yaml").write_text(WALK)
    args = ["pose", "tiny", str(tmp_path / "walk.yaml"), "-o", str(tmp_path / "w.glb"),
            "--save-motion", str(tmp_path / "m.bvh"), "--save-spec", str(tmp_path / "s.json")]
    result = runner.invoke(cli, args)
    assert result.exit_code == 0, result.output
    text = (tmp_path / "m.bvh").read_text()
    assert text.startswith("HIERARCHY\nROOT ") and "Frames: 5\n" in text
    spec = json.loads((tmp_path / "s.json").read_text())
    assert spec["fps"] == 10
    result = runner.invoke(cli, ["pose", "tiny", str(tmp_path / "walk.yaml"), "-o",
                                 str(tmp_path / "a_{frame}.obj"), "--save-motion",
                                 str(tmp_path / "m.npz")])
    assert result.exit_code == 0, result.output
    assert np.load(tmp_path / "m.npz")["poses"].shape[0] == 5
    # the BVH poses the same joints as the spec it came from
    for source, stem in ((tmp_path / "m.bvh", "b"), (tmp_path / "walk.yaml", "s")):
        result = runner.invoke(cli, ["pose", "tiny", str(source), "-o",
                                     str(tmp_path / f"{stem}_{{frame}}.obj"), "--joints",
                                     str(tmp_path / f"{stem}.npy")])
        assert result.exit_code == 0, result.output
    np.testing.assert_allclose(np.load(tmp_path / "b.npy"), np.load(tmp_path / "s.npy"),
                               atol=1e-4)


@pytest.mark.parametrize(("option", "name"), [("--save-motion", "m.txt"),
                                              ("--save-motion", "m"),
                                              ("--save-motion", "m_{frame}.npz"),
                                              ("--save-spec", "s.npz"),
                                              ("--save-spec", "s.bvh")])
def test_save_files_of_an_unknown_kind_are_refused(runner, tmp_path, option, name):
    (tmp_path / "walk.yaml").write_text(WALK)
    result = runner.invoke(cli, ["pose", "tiny", str(tmp_path / "walk.yaml"), "-o",
                                 str(tmp_path / "w.glb"), option, str(tmp_path / name)])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith(f"posecli: error: {option}: ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.yaml"]


def test_fit_failed_run_keeps_every_file(runner, out):
    """fit: the motion and the report are written after the outputs; a .png of several
    frames fails after the fit, and the files named stay as they were."""
    keypoints = out.parent / "kp.npy"
    done = runner.invoke(cli, ["pose", "tiny", str(out.parent / "walk.yaml"), "-o",
                               str(out.parent / "m_{frame}.obj"), "--joints", str(keypoints),
                               "--keypoints", "h36m17"])
    assert done.exit_code == 0, done.output
    before = tree(out)
    for target, extra in (("x.png", ["--up", "z"]), ("f_{x}.obj", [])):
        result = runner.invoke(cli, ["fit", "tiny", str(keypoints), "--layout", "h36m17",
                                     "--iterations", "2", "-o", str(out / target),
                                     "--save-motion", str(out / "old.npz"), "--json-report",
                                     str(out / "r.json"), *extra])
        assert result.exit_code == 2, result.output
    result = runner.invoke(cli, ["fit", "tiny", str(keypoints), "--layout", "h36m17",
                                 "--iterations", "2", "-o", str(out / "x.png"),
                                 "--save-motion", str(out / "old.npz"), "--json-report",
                                 str(out / "r.json")])
    assert result.exit_code == 1 and "holds one picture" in result.stderr
    assert tree(out) == before


def bvh_named(name: str) -> str:
    return ("HIERARCHY\nROOT " + name + "\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition "
            "Zposition Zrotation Xrotation Yrotation\n JOINT b\x00c\n {\n  OFFSET 0 1 0\n"
            "  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 1 0\n"
            "  }\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.033\n0 0 0 0 0 0 0 0 0\n")


def test_info_escapes_control_characters(runner, tmp_path):
    path = tmp_path / "c\x07.bvh"
    path.write_text(bvh_named("hip\x1b[31m\x07"))
    result = runner.invoke(cli, ["info", str(path)])
    assert result.exit_code == 0, result.output
    assert "hip\\x1b[31m\\x07" in result.output and "b\\x00c" in result.output
    assert "c\\x07.bvh" in result.output
    assert not any(ord(c) < 32 and c != "\n" for c in result.output)


@pytest.mark.parametrize("scale", ["nan", "inf", "-inf", "0", "-1", "1e999", "-0"])
@pytest.mark.parametrize("command", ["info", "pose"])
def test_bvh_scale_must_be_finite_and_positive(runner, tmp_path, scale, command):
    path = tmp_path / "c.bvh"
    path.write_text(bvh_named("hip"))
    args = ["info", str(path)] if command == "info" else \
        ["pose", "tiny", str(path), "-o", str(tmp_path / "o.obj")]
    result = runner.invoke(cli, [*args, f"--bvh-scale={scale}"])
    assert result.exit_code == 2, result.output
    assert "--bvh-scale" in result.stderr and "expected a finite number above 0" in \
        result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.bvh"]


def test_contact_sheet_creates_its_folder(runner, tmp_path):
    (tmp_path / "a.yaml").write_text(WAVE)
    sheet = tmp_path / "new" / "deeper" / "sheet.png"
    result = runner.invoke(cli, ["batch", "tiny", str(tmp_path / "a.yaml"), "-o",
                                 str(tmp_path / "o" / "{stem}.obj"), "--contact-sheet",
                                 str(sheet), "-q"])
    assert result.exit_code == 0, result.output
    assert sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    again = tmp_path / "other" / "sheet.png"
    result = runner.invoke(cli, ["render-sheet", str(tmp_path / "o" / "a.obj"), "-o",
                                 str(again), "--size", "32x32"])
    assert result.exit_code == 0, result.output
    assert again.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_contact_sheet_bound_is_checked_before_reading(runner, tmp_path, monkeypatch):
    """More inputs than thumbnails: refused before any input is read (the inputs here do not
    even exist) and before any output."""
    monkeypatch.setenv("POSECLI_MAX_SHEET_THUMBNAILS", "3")
    names = [str(tmp_path / f"missing{k}.yaml") for k in range(4)]
    result = runner.invoke(cli, ["batch", "tiny", *names, "-o", str(tmp_path / "{stem}.obj"),
                                 "--contact-sheet", str(tmp_path / "s.png")])
    assert result.exit_code == 1
    assert "--contact-sheet: 4 exceeds the limit of 3" in result.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("command", ["pose", "batch"])
@pytest.mark.parametrize(("output", "extra", "text"), [
    ("o.glb", ["--up", "z"], "glTF is Y-up"),
    ("o.obj", ["--skinned"], "--skinned writes rigs"),
    ("o_{x}.obj", [], "unknown template field {x}"),
])
def test_usage_is_checked_before_the_model_is_read(runner, tmp_path, command, output, extra,
                                                   text):
    """The same checks, worded once, for pose and batch, before MODEL is even looked for."""
    (tmp_path / "a.yaml").write_text(WAVE)
    target = output.replace("o", "{stem}", 1) if command == "batch" else output
    result = runner.invoke(cli, [command, str(tmp_path / "no_such_model.npz"),
                                 str(tmp_path / "a.yaml"), "-o", str(tmp_path / target),
                                 *extra])
    assert result.exit_code == 2, result.output
    assert text in result.stderr and "no_such_model" not in result.stderr


# posecli.io.keep_replaced itself -------------------------------------------------------------

@pytest.mark.parametrize("links", [True, False], ids=["hard link", "copy"])
def test_keep_replaced_puts_back_on_error_and_drops_on_success(tmp_path, monkeypatch, links):
    from posecli.io import atomic_write, keep_replaced, remove_outputs

    if not links:
        def no_links(*args, **kwargs):
            raise OSError(1, "Operation not permitted")

        monkeypatch.setattr("posecli.io.write.os.link", no_links)
    old, new = tmp_path / "old.txt", tmp_path / "new.txt"
    old.write_bytes(b"before")
    with pytest.raises(RuntimeError), keep_replaced():
        atomic_write(old, b"after")
        atomic_write(new, b"new")
        assert old.read_bytes() == b"after"
        assert len(list(tmp_path.glob(".old.txt.*.keep"))) == 1
        raise RuntimeError("a later failure")
    assert old.read_bytes() == b"before" and new.read_bytes() == b"new"  # new: the caller's
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.txt", "old.txt"]
    with keep_replaced():
        with keep_replaced():  # nested: the outermost block decides
            atomic_write(old, b"after")
        remove_outputs([old, new])  # old is put back, new (not kept) removed
        assert old.read_bytes() == b"before" and not new.exists()
        remove_outputs([old])  # put back already: left alone
        assert old.read_bytes() == b"before"
        atomic_write(old, b"third")
    assert old.read_bytes() == b"third"
    assert [p.name for p in tmp_path.iterdir()] == ["old.txt"]


def test_keep_files_holds_what_other_processes_replace(tmp_path):
    from posecli.io import keep_files, keep_replaced

    target = tmp_path / "a.obj"
    target.write_bytes(b"before")
    keep_files([target])  # outside a block: nothing kept
    assert list(tmp_path.iterdir()) == [target]
    with pytest.raises(KeyError), keep_replaced():
        keep_files([target, tmp_path / "missing.obj", "-"])
        tmp = tmp_path / "t"
        tmp.write_bytes(b"from a worker")
        os.replace(tmp, target)  # as another process would
        raise KeyError("stop")
    assert target.read_bytes() == b"before" and list(tmp_path.iterdir()) == [target]


def test_fit_saves_a_bvh_motion(runner, tmp_path):
    (tmp_path / "walk.yaml").write_text(WALK)
    keypoints = tmp_path / "kp.npy"
    done = runner.invoke(cli, ["pose", "tiny", str(tmp_path / "walk.yaml"), "-o",
                               str(tmp_path / "m_{frame}.obj"), "--joints", str(keypoints)])
    assert done.exit_code == 0, done.output
    done = runner.invoke(cli, ["fit", "tiny", str(keypoints), "--layout", "joints",
                               "--iterations", "3", "--save-motion", str(tmp_path / "f.bvh")])
    assert done.exit_code == 0, done.output
    text = (tmp_path / "f.bvh").read_text()
    assert text.startswith("HIERARCHY\nROOT pelvis") and "Frames: 5\n" in text
    done = runner.invoke(cli, ["fit", "tiny", str(keypoints), "--save-motion",
                               str(tmp_path / "f.txt")])
    assert done.exit_code == 2 and "--save-motion" in done.stderr
    assert not (tmp_path / "f.txt").exists()


def test_saved_bvh_is_the_bvh_output(runner, tmp_path):
    """--save-motion m.bvh holds the bytes `-o m.bvh` writes (the output Blender reads in
    tests/test_bvh.py), with the same order, units and up axis."""
    (tmp_path / "walk.yaml").write_text(WALK)
    options = ["--bvh-order", "ZYX", "--bvh-scale", "0.01", "--up", "z"]
    saved = runner.invoke(cli, ["pose", "tiny", str(tmp_path / "walk.yaml"), "-o",
                                str(tmp_path / "f_{frame}.obj"), "--save-motion",
                                str(tmp_path / "saved.bvh"), *options])
    assert saved.exit_code == 0, saved.output
    direct = runner.invoke(cli, ["pose", "tiny", str(tmp_path / "walk.yaml"), "-o",
                                 str(tmp_path / "direct.bvh"), *options])
    assert direct.exit_code == 0, direct.output
    assert (tmp_path / "saved.bvh").read_bytes() == (tmp_path / "direct.bvh").read_bytes()
    assert "CHANNELS 3 Zrotation Yrotation Xrotation" in (tmp_path / "saved.bvh").read_text()
