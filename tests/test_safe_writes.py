"""Writing never destroys what it does not own: devices, FIFOs and links are never replaced,
collisions and bad inputs are refused before the first write, failed inputs leave no files,
temporary files of live runs are never cleaned away.

Every refused run is checked the same way: its exit status, exactly one stderr line, no
traceback, and the folder tree (lstat types and contents) unchanged.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import stat
import subprocess
import sys
import threading

import numpy as np
import pytest

from posecli.cli.app import cli

WAVE = "degrees: true\nbetas: [0.5]\ntransl: [0.1, 0, 0]\npose: {left_elbow: [0, 0, 45]}\n"
SIT = "pose: {left_knee: [1.4, 0, 0], right_knee: [1.4, 0, 0]}\n"
# 0.4 s at 10 fps: 5 frames
WALK = ("fps: 10\nkeyframes:\n  - {time: 0, pose: {left_knee: [0, 0, 0]}}\n"
        "  - {time: 0.4, pose: {left_knee: [1, 0, 0]}}\n")
# 3 s at 100 fps: 301 frames, two batch tasks (256 + 45)
LONG = ("fps: 100\nkeyframes:\n  - {time: 0, pose: {left_knee: [0, 0, 0]}}\n"
        "  - {time: 3, pose: {left_knee: [1, 0, 0]}}\n")
ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
needs_root = pytest.mark.skipif(not ROOT, reason="mknod of a character device needs root")


def snapshot(folder) -> dict:
    """Every node under ``folder``: its type and its content (bytes, link target, device)."""
    tree = {}
    for top, dirs, files in os.walk(folder):
        for name in dirs + files:
            path = os.path.join(top, name)
            st = os.lstat(path)
            key = os.path.relpath(path, folder)
            if stat.S_ISLNK(st.st_mode):
                tree[key] = ("link", os.readlink(path))
            elif stat.S_ISREG(st.st_mode):
                with open(path, "rb") as handle:
                    tree[key] = ("file", handle.read())
            elif stat.S_ISDIR(st.st_mode):
                tree[key] = ("dir", None)
            else:
                tree[key] = (stat.S_IFMT(st.st_mode), st.st_rdev)
    return tree


def refused(result, message: str, code: int = 1) -> None:
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("posecli: error: ") and message in lines[0], lines[0]


def run_refused(runner, tmp_path, argv, message, code=1):
    before = snapshot(tmp_path)
    result = runner.invoke(cli, argv)
    refused(result, message, code)
    assert snapshot(tmp_path) == before
    return result


@pytest.fixture
def specs(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    out = {}
    for name, text in {"wave": WAVE, "sit": SIT, "walk": WALK, "long": LONG}.items():
        (folder / f"{name}.yaml").write_text(text)
        out[name] = str(folder / f"{name}.yaml")
    return out


def _plain(runner, tmp_path, argv_of, name):
    """The bytes a run writes to a regular file ``name``: ``argv_of(path)`` -> argv."""
    target = tmp_path / "plain" / name
    result = runner.invoke(cli, argv_of(str(target)))
    assert result.exit_code == 0, result.output
    data = target.read_bytes()
    target.unlink()
    (tmp_path / "plain").rmdir()
    return data


# The writers of the program, each given a node as its target: (name of the node, argv).
def _writers(specs, tmp_path):
    out = str(tmp_path / "o.obj")
    return {
        "mesh": ("node", lambda t: ["pose", "tiny", specs["wave"], "-o", t, "-f", "obj"]),
        "glb": ("node", lambda t: ["pose", "tiny", specs["walk"], "-o", t, "-f", "glb"]),
        "joints": ("node.json", lambda t: ["pose", "tiny", specs["wave"], "-o", out,
                                           "--joints", t]),
        "save-spec": ("node.yaml", lambda t: ["pose", "tiny", specs["wave"], "-o", out,
                                              "--save-spec", t]),
        "json-report": ("node.json", lambda t: ["batch", "tiny", specs["wave"], "-q", "-o",
                                                str(tmp_path / "b" / "{stem}.obj"),
                                                "--json-report", t]),
        "convert": ("node.npz", lambda t: ["convert", "tiny", t]),
        "convert-no-extension": ("node", lambda t: ["convert", "tiny", t]),
    }


WRITERS = ["mesh", "glb", "joints", "save-spec", "json-report", "convert",
           "convert-no-extension"]


@needs_root
@pytest.mark.parametrize("writer", WRITERS)
def test_character_device_stays_a_device(runner, tmp_path, specs, writer):
    name, argv_of = _writers(specs, tmp_path)[writer]
    node = tmp_path / name
    os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # the null device, in tmp_path
    result = runner.invoke(cli, argv_of(str(node)))
    assert result.exit_code == 0, result.output
    st = os.lstat(node)
    assert stat.S_ISCHR(st.st_mode) and st.st_rdev == os.makedev(1, 3)
    assert not [p for p in tmp_path.rglob("*.part")]


@pytest.mark.parametrize("writer", WRITERS)
def test_fifo_stays_a_fifo_and_gets_the_bytes(runner, tmp_path, specs, writer):
    name, argv_of = _writers(specs, tmp_path)[writer]
    plain = "node.npz" if writer == "convert-no-extension" else name
    expected = _plain(runner, tmp_path, argv_of, plain) if writer != "json-report" else None
    node = tmp_path / name
    os.mkfifo(node)
    received = []

    def read():
        with open(node, "rb") as handle:
            received.append(handle.read())

    reader = threading.Thread(target=read)
    reader.start()
    result = runner.invoke(cli, argv_of(str(node)))
    reader.join(timeout=60)
    assert result.exit_code == 0, result.output
    assert stat.S_ISFIFO(os.lstat(node).st_mode)
    assert received and received[0]
    if expected is not None:
        assert received[0] == expected
    else:
        assert json.loads(received[0])["inputs"] == 1
    assert not [p for p in tmp_path.rglob("*.part")]


@needs_root
@pytest.mark.parametrize("writer", WRITERS)
def test_full_device_is_one_line(runner, tmp_path, specs, writer):
    name, argv_of = _writers(specs, tmp_path)[writer]
    node = tmp_path / name
    os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 7))  # like /dev/full
    if writer == "json-report":  # written at the end: the batch's finished files stay
        refused(runner.invoke(cli, argv_of(str(node))), "No space left on device")
    else:  # with --joints and --save-spec the mesh written before is removed again
        run_refused(runner, tmp_path, argv_of(str(node)), "No space left on device")
    assert stat.S_ISCHR(os.lstat(node).st_mode)


@needs_root
def test_block_device_refused(runner, tmp_path, specs):
    node = tmp_path / "disk.obj"
    os.mknod(node, stat.S_IFBLK | 0o600, os.makedev(7, 200))
    run_refused(runner, tmp_path, ["pose", "tiny", specs["wave"], "-o", str(node)],
                "the output is a block device")


def test_folder_as_output_refused(runner, tmp_path, specs):
    for name in ("d.obj", "d.npz", "d.json"):
        (tmp_path / name).mkdir()
    run_refused(runner, tmp_path, ["pose", "tiny", specs["wave"], "-o", str(tmp_path / "d.obj")],
                "found a folder")
    run_refused(runner, tmp_path, ["pose", "tiny", specs["wave"], "-o", str(tmp_path / "o.obj"),
                                   "--joints", str(tmp_path / "d.json")], "found a folder")
    run_refused(runner, tmp_path, ["convert", "tiny", str(tmp_path / "d.npz")], "found a folder")


# Symbolic links ----------------------------------------------------------------------------

def test_link_written_through(runner, tmp_path, specs):
    expected = _plain(runner, tmp_path, lambda t: ["pose", "tiny", specs["wave"], "-o", t],
                      "target.obj")
    real = tmp_path / "real" / "target.obj"
    real.parent.mkdir()
    real.write_bytes(b"old")
    os.chmod(real, 0o640)
    (tmp_path / "first.obj").symlink_to(real)
    (tmp_path / "link.obj").symlink_to("first.obj")  # a chain of two links
    result = runner.invoke(cli, ["pose", "tiny", specs["wave"], "-o", str(tmp_path / "link.obj")])
    assert result.exit_code == 0, result.output
    assert os.readlink(tmp_path / "link.obj") == "first.obj"
    assert os.path.islink(tmp_path / "first.obj")
    assert real.read_bytes() == expected
    assert stat.S_IMODE(real.stat().st_mode) == 0o640  # the file it replaced kept its mode
    assert not [p for p in tmp_path.rglob("*.part")]


def test_dangling_link(runner, tmp_path, specs):
    (tmp_path / "new.obj").symlink_to(tmp_path / "made.obj")
    result = runner.invoke(cli, ["pose", "tiny", specs["wave"], "-o", str(tmp_path / "new.obj")])
    assert result.exit_code == 0, result.output
    assert os.path.islink(tmp_path / "new.obj") and (tmp_path / "made.obj").is_file()
    (tmp_path / "lost.obj").symlink_to(tmp_path / "nowhere" / "x.obj")
    run_refused(runner, tmp_path, ["pose", "tiny", specs["wave"], "-o",
                                   str(tmp_path / "lost.obj")], "dangling symbolic link")
    (tmp_path / "loop.obj").symlink_to("loop.obj")
    run_refused(runner, tmp_path, ["pose", "tiny", specs["wave"], "-o",
                                   str(tmp_path / "loop.obj")], "symbolic link loop")


def test_batch_link_out_of_folder_refused(runner, tmp_path, specs):
    outside = tmp_path / "outside.obj"
    outside.write_bytes(b"precious")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "wave.obj").symlink_to(outside)
    run_refused(runner, tmp_path, ["batch", "tiny", specs["wave"], specs["sit"], "-o",
                                   str(tmp_path / "out" / "{stem}.obj")],
                "a symbolic link leads the output outside")
    (tmp_path / "out" / "wave.obj").unlink()
    (tmp_path / "out" / "sub").symlink_to(tmp_path)  # a linked folder inside the output folder
    (tmp_path / "in" / "sub.yaml").write_text(WAVE)
    run_refused(runner, tmp_path, ["batch", "tiny", str(tmp_path / "in" / "sub.yaml"), "-o",
                                   str(tmp_path / "out" / "{stem}" / "m.obj")],
                "a symbolic link leads the output outside")


# Collisions and checks before the first write ----------------------------------------------

def test_batch_collision_between_inputs(runner, tmp_path, specs):
    other = tmp_path / "in2"
    other.mkdir()
    (other / "wave.yaml").write_text(SIT)
    result = run_refused(runner, tmp_path, ["batch", "tiny", specs["sit"], specs["wave"],
                                            str(other / "wave.yaml"), "-o",
                                            str(tmp_path / "out" / "{stem}.obj")],
                         "refused before writing anything")
    assert specs["wave"] in result.stderr and str(other / "wave.yaml") in result.stderr
    assert not (tmp_path / "out").exists()


def test_batch_collision_through_a_link(runner, tmp_path, specs):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "sit.obj").symlink_to("wave.obj")
    result = run_refused(runner, tmp_path, ["batch", "tiny", specs["wave"], specs["sit"], "-o",
                                            str(tmp_path / "out" / "{stem}.obj")],
                         "is also the output of")
    assert specs["wave"] in result.stderr and specs["sit"] in result.stderr


def test_batch_collision_between_frames(runner, tmp_path, specs):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "walk_3.obj").symlink_to("walk_1.obj")
    result = run_refused(runner, tmp_path, ["batch", "tiny", specs["walk"], "-o",
                                            str(tmp_path / "out" / "{stem}_{frame}.obj")],
                         "frames 1 and 3 would both be written")
    assert specs["walk"] in result.stderr


def test_pose_collision_between_frames(runner, tmp_path, specs):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "f_2.obj").symlink_to("f_0.obj")
    run_refused(runner, tmp_path, ["pose", "tiny", specs["walk"], "-o",
                                   str(tmp_path / "out" / "f_{frame}.obj")],
                "frames 0 and 2 would both be written")


def test_joints_without_frame_is_one_file_of_every_frame(runner, tmp_path, specs):
    from posecli.readers.keypoints import read_keypoints

    for suffix in ("json", "npy", "csv"):
        joints = tmp_path / "out" / f"joints.{suffix}"
        result = runner.invoke(cli, ["pose", "tiny", specs["walk"], "-o",
                                     str(tmp_path / "out" / "f_{frame}.obj"), "--joints",
                                     str(joints)])
        assert result.exit_code == 0, result.output
        kp = read_keypoints(str(joints))
        assert kp.positions.shape == (5, 24, 3)
        if suffix != "npy":
            assert kp.names[:2] == ("pelvis", "left_hip")


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_bad_input_stops_batch_before_any_write(runner, tmp_path, specs, jobs):
    bad = tmp_path / "in" / "bad.yaml"
    bad.write_text("transl: [1.0e+39, 0, 0]\n")
    run_refused(runner, tmp_path, ["batch", "tiny", specs["wave"], specs["walk"], str(bad),
                                   specs["sit"], "-j", jobs, "-o",
                                   str(tmp_path / "out" / "{stem}_{frame}.obj")],
                "bad.yaml: transl[0]: expected a number of magnitude at most 1e+09")


def test_keep_going_bad_input_leaves_none_of_its_files(runner, tmp_path, specs):
    bad = tmp_path / "in" / "bad.yaml"
    bad.write_text("betas: [1.0e+300]\n")
    result = runner.invoke(cli, ["batch", "tiny", specs["wave"], str(bad), specs["sit"], "-q",
                                 "--keep-going", "-j", "2", "-o",
                                 str(tmp_path / "out" / "{stem}.obj")])
    assert result.exit_code == 1
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["sit.obj", "wave.obj"]
    assert "bad.yaml: betas[0]: expected a number of magnitude at most 1e+09" in result.stderr


def test_keep_going_input_failing_while_written(runner, tmp_path, specs, monkeypatch):
    """An input that fails in its second task (frames 256..300) after its first task wrote
    256 files: none of its files stay, except those that existed before and were skipped."""
    import posecli.run.outputs as outputs

    check = outputs._check_posed

    def failing(source, start, vertices, points, *rest):
        if source.endswith("long.yaml") and len(vertices) in (44, 45):  # the second task
            raise outputs.PosecliError(f"{source}: frame {start}: disk on fire")
        check(source, start, vertices, points, *rest)

    monkeypatch.setattr(outputs, "_check_posed", failing)
    out = tmp_path / "out"
    out.mkdir()
    (out / "long_7.obj").write_bytes(b"from an earlier run")
    report = tmp_path / "report" / "r.json"
    result = runner.invoke(cli, ["batch", "tiny", specs["long"], specs["wave"], "-q",
                                 "--keep-going", "--skip-existing", "--json-report",
                                 str(report), "-o", str(out / "{stem}_{frame}.obj")])
    assert result.exit_code == 1
    assert "disk on fire" in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["long_7.obj", "wave_0.obj"]
    assert (out / "long_7.obj").read_bytes() == b"from an earlier run"
    facts = json.loads(report.read_text())  # the report's folder was created
    assert facts["files"] == 1 and facts["skipped_existing"] == 1 and facts["inputs"] == 2


def test_first_failure_while_written_stops_and_cleans(runner, tmp_path, specs, monkeypatch):
    import posecli.run.outputs as outputs

    check = outputs._check_posed

    def failing(source, start, vertices, points, *rest):
        if source.endswith("long.yaml") and len(vertices) in (44, 45):  # the second task
            raise outputs.PosecliError(f"{source}: frame {start}: disk on fire")
        check(source, start, vertices, points, *rest)

    monkeypatch.setattr(outputs, "_check_posed", failing)
    result = runner.invoke(cli, ["batch", "tiny", specs["wave"], specs["long"], specs["sit"],
                                 "-o", str(tmp_path / "out" / "{stem}_{frame}.obj")])
    refused(result, "disk on fire")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["wave_0.obj"]


# Non-finite numbers ------------------------------------------------------------------------

@pytest.mark.parametrize("text,key", [
    ("transl: [1.0e+39, 0, 0]\n", "transl[0]"),
    ("betas: [1.0e+300]\n", "betas[0]"),
    ("betas: [0, -1.0e+39]\n", "betas[1]"),
    ("transl: [0, 0, 1.0e+30]\n", "transl[2]"),
])
@pytest.mark.parametrize("ext", ["obj", "ply", "glb", "gltf"])
def test_non_finite_inputs_refused(runner, tmp_path, text, key, ext):
    spec = tmp_path / "big.yaml"
    spec.write_text(text)
    run_refused(runner, tmp_path, ["pose", "tiny", str(spec), "-o",
                                   str(tmp_path / "out" / f"x.{ext}")],
                f"{spec}: {key}: expected a number of magnitude at most 1e+09")
    run_refused(runner, tmp_path, ["pose", "tiny", str(spec), "--skinned", "-o",
                                   str(tmp_path / "out" / "x.glb")],
                f"{spec}: {key}: expected a number of magnitude at most 1e+09")
    run_refused(runner, tmp_path, ["batch", "tiny", str(spec), "-o",
                                   str(tmp_path / "out" / f"{{stem}}.{ext}")],
                f"{spec}: {key}: expected a number of magnitude at most 1e+09")


@pytest.mark.parametrize("args", [["-o", "x.obj"], ["-o", "x.glb"], ["-o", "x.glb", "--skinned"],
                                  ["-o", "x.ply", "--dtype", "float64"]])
def test_posed_overflow_refused(runner, tmp_path, args, huge_model):
    """Accepted inputs whose posed mesh is out of range (a model with huge shape directions)."""
    spec = tmp_path / "big.yaml"
    spec.write_text("betas: [1.0e+9, 1.0e+9, 1.0e+9, 1.0e+9]\n")
    args = [str(tmp_path / a) if a.startswith("x.") else a for a in args]
    result = run_refused(runner, tmp_path, ["pose", huge_model, str(spec), *args],
                         "within +-1e+18 m, found")
    assert result.stderr.startswith(f"posecli: error: {spec}: ")


def test_large_finite_numbers_written_finite(runner, tmp_path):
    spec = tmp_path / "far.yaml"
    spec.write_text("transl: [1.0e+9, 0, -1.0e+9]\n")  # the largest a spec takes
    for name in ("x.obj", "x.gltf"):
        result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(tmp_path / name)])
        assert result.exit_code == 0, result.output
    for path in tmp_path.glob("x.*"):
        text = path.read_bytes().decode("latin-1").lower()
        assert "inf" not in text and "nan" not in text


# Folders -----------------------------------------------------------------------------------

def test_parent_folders_created(runner, tmp_path, specs):
    result = runner.invoke(cli, ["pose", "tiny", specs["walk"], "-o",
                                 str(tmp_path / "walk" / "f_{frame:04d}.obj"), "--joints",
                                 str(tmp_path / "j" / "k" / "j_{frame}.json")])
    assert result.exit_code == 0, result.output
    assert len(list((tmp_path / "walk").iterdir())) == 5
    assert len(list((tmp_path / "j" / "k").iterdir())) == 5
    result = runner.invoke(cli, ["pose", "tiny", specs["wave"], "-o", str(tmp_path / "a" / "b.obj"),
                                 "--save-spec", str(tmp_path / "s" / "s.yaml")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "a" / "b.obj").is_file() and (tmp_path / "s" / "s.yaml").is_file()
    result = runner.invoke(cli, ["batch", "tiny", specs["wave"], specs["sit"], "-q", "-o",
                                 str(tmp_path / "b" / "{stem}" / "m.ply"), "--json-report",
                                 str(tmp_path / "r" / "r.json")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "b" / "sit" / "m.ply").is_file() and (tmp_path / "r" / "r.json").is_file()
    result = runner.invoke(cli, ["convert", "tiny", str(tmp_path / "c" / "tiny.npz")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "c" / "tiny.npz").is_file()


def test_refused_run_creates_no_folder(runner, tmp_path, specs):
    bad = tmp_path / "in" / "bad.yaml"
    bad.write_text("pose: {left_elbo: [0, 0, 0]}\n")
    run_refused(runner, tmp_path, ["pose", "tiny", str(bad), "-o", str(tmp_path / "n" / "x.obj"),
                                   "--joints", str(tmp_path / "m" / "j.json")], "left_elbo")
    run_refused(runner, tmp_path, ["batch", "tiny", specs["wave"], str(bad), "--json-report",
                                   str(tmp_path / "r" / "r.json"), "-o",
                                   str(tmp_path / "n" / "{stem}.obj")], "left_elbo")
    run_refused(runner, tmp_path, ["pose", "tiny", specs["wave"], "-o",
                                   str(tmp_path / "in" / "wave.yaml" / "x.obj")],
                "a file stands where a folder is expected")
    run_refused(runner, tmp_path, ["batch", "tiny", specs["wave"], "-o",
                                   str(tmp_path / "n" / "{stem}.obj"), "--json-report",
                                   str(tmp_path / "in")], "found a folder")


# Temporary files of other runs -------------------------------------------------------------

def _env():
    return {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}


def _motion(path, frames):
    rng = np.random.default_rng(1)
    np.savez(path, poses=rng.normal(scale=0.2, size=(frames, 72)),
             trans=np.zeros((frames, 3)), mocap_framerate=np.array(30.0))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_concurrent_skip_existing_runs(tmp_path):
    """The second run starts while the first is writing (its temporary files are there to be
    seen): both finish, and the folder is what one run writes."""
    import time

    frames = 1000
    _motion(tmp_path / "m.npz", frames)

    def argv(folder):
        return [sys.executable, "-m", "posecli", "batch", "tiny", str(tmp_path / "m.npz"), "-q",
                "--skip-existing", "-o", str(tmp_path / folder / "f_{frame:05d}.ply")]

    out = tmp_path / "out"
    first = subprocess.Popen(argv("out"), env=_env(), stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while first.poll() is None and time.monotonic() < deadline and (
            not out.is_dir() or len(os.listdir(out)) < 20):
        time.sleep(0.01)
    second = subprocess.Popen(argv("out"), env=_env(), stderr=subprocess.PIPE)
    errors = [proc.communicate(timeout=300)[1] for proc in (first, second)]
    assert [first.returncode, second.returncode] == [0, 0], errors
    single = subprocess.run(argv("single"), env=_env(), capture_output=True, timeout=300)
    assert single.returncode == 0, single.stderr
    assert snapshot(out) == snapshot(tmp_path / "single")
    assert len(snapshot(out)) == frames


def test_only_abandoned_parts_removed(runner, tmp_path, specs):
    from posecli.io.write import _host_tag

    out = tmp_path / "out"
    out.mkdir()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        tag = _host_tag()
        dead = out / f".walk_1.obj.{tag}-{_dead_pid()}-0badc0de.part"
        alive = out / f".walk_2.obj.{tag}-{live.pid}-0badc0de.part"
        mine = out / f".walk_3.obj.{tag}-{os.getpid()}-0badc0de.part"
        remote = out / ".walk_4.obj.otherhost-0123abcd-1-0badc0de.part"
        older = out / ".walk_0.obj.0badc0de.part"  # no writer recorded: not provably abandoned
        unrelated = out / f".notes.txt.{tag}-{_dead_pid()}-0badc0de.part"
        for path in (dead, alive, mine, remote, older, unrelated):
            path.write_bytes(b"half a mesh")
        result = runner.invoke(cli, ["batch", "tiny", specs["walk"], "-q", "--skip-existing",
                                     "-o", str(out / "{stem}_{frame}.obj")])
        assert result.exit_code == 0, result.output
        assert not dead.exists()
        assert all(p.exists() for p in (alive, mine, remote, older, unrelated))
        assert sorted(p.name for p in out.glob("walk_*.obj")) == [f"walk_{k}.obj"
                                                                  for k in range(5)]
    finally:
        live.kill()
        live.wait()


def test_locked_part_is_live(tmp_path):
    """A temporary file whose lock is held is live, whatever its name says."""
    import fcntl

    from posecli.io.write import _host_tag, remove_abandoned_parts

    part = tmp_path / f".x.obj.{_host_tag()}-{_dead_pid()}-0badc0de.part"
    part.write_bytes(b"")
    with open(part, "rb") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        # flock locks belong to the open file: a second open in this process must wait too
        assert remove_abandoned_parts(tmp_path, ["x.obj"]) == 0
        assert part.exists()
    assert remove_abandoned_parts(tmp_path, ["x.obj"]) == 1
    assert not part.exists()


def test_temporary_file_is_locked_while_written(tmp_path, monkeypatch):
    import fcntl

    import posecli.io.write as pio

    seen = []
    write_all = pio._write_all

    def spy(fd, data, text):
        parts = [p for p in tmp_path.iterdir() if p.name.endswith(".part")]
        with open(parts[0], "rb") as other:
            try:
                fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
                seen.append("free")
            except OSError:
                seen.append("locked")
        assert parts[0].name.startswith(f".y.obj.{pio._host_tag()}-{os.getpid()}-")
        write_all(fd, data, text)

    monkeypatch.setattr(pio, "_write_all", spy)
    pio.atomic_write(tmp_path / "y.obj", b"data")
    assert seen == ["locked"] and (tmp_path / "y.obj").read_bytes() == b"data"


# Real processes: a failure found while writing, with --jobs 2 ------------------------------

# 301 frames whose shape grows past any finite mesh from frame 261 on: the first task (frames
# 0..255) writes its files, the second fails while posing.
LATE_OVERFLOW = ("fps: 100\nkeyframes:\n  - {time: 0, betas: [0, 0, 0, 0]}\n"
                 "  - {time: 2.6, betas: [0, 0, 0, 0]}\n"
                 "  - {time: 3, betas: [1.0e+9, 1.0e+9, 1.0e+9, 1.0e+9]}\n")


@pytest.fixture
def huge_model(tmp_path_factory):
    """``tiny`` with shape directions of 1e12 m per unit: betas within the spec's bounds pose
    it far outside the range posecli writes."""
    from posecli.readers import load_model
    from posecli.readers.native import model_to_arrays

    arrays = model_to_arrays(load_model("tiny"))
    arrays["shapedirs"] = arrays["shapedirs"] * 1e12
    path = tmp_path_factory.mktemp("huge") / "huge.npz"
    np.savez(path, **arrays)
    return str(path)


def _posecli(*args):
    return subprocess.run([sys.executable, "-m", "posecli", *args], env=_env(),
                          capture_output=True, timeout=300)


@pytest.mark.parametrize("keep_going", [True, False])
def test_jobs_failure_while_written_leaves_no_partial_set(tmp_path, specs, keep_going,
                                                          huge_model):
    late = tmp_path / "in" / "late.yaml"
    late.write_text(LATE_OVERFLOW)
    out = tmp_path / "out"
    proc = _posecli("batch", huge_model, specs["wave"], str(late), specs["sit"], "-q", "-j", "2",
                    *(["--keep-going"] if keep_going else []), "-o",
                    str(out / "{stem}_{frame}.ply"))
    assert proc.returncode == 1
    lines = proc.stderr.decode().strip().splitlines()
    assert len(lines) == 1 and "late.yaml" in lines[0] and "within +-1e+18 m" in lines[0]
    assert b"Traceback" not in proc.stderr
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.startswith("late_") or n.endswith(".part")]
    assert "wave_0.ply" in names
    if keep_going:
        assert names == ["sit_0.ply", "wave_0.ply"]


@needs_root
def test_devices_in_a_real_process(tmp_path, specs):
    full, null = tmp_path / "full", tmp_path / "null"
    os.mknod(full, stat.S_IFCHR | 0o666, os.makedev(1, 7))
    os.mknod(null, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    before = snapshot(tmp_path)
    proc = _posecli("pose", "tiny", specs["walk"], "-o", str(full), "-f", "glb")
    assert proc.returncode == 1
    assert proc.stderr.decode().splitlines() == [
        f"posecli: error: {full}: cannot write (No space left on device)"]
    proc = _posecli("pose", "tiny", specs["walk"], "-o", str(null), "-f", "glb")
    assert proc.returncode == 0 and proc.stderr == b""
    assert snapshot(tmp_path) == before


@pytest.mark.skipif(not hasattr(signal, "pthread_kill"), reason="POSIX threads")
def test_a_signal_another_thread_takes_waits_for_the_write():
    """The kernel may hand Ctrl-C to any thread (BLAS's, posecli's); its Python handler then runs
    in the main thread whatever the main thread's mask: the write still finishes first."""
    from posecli.io import write as w

    steps = []

    def other():
        signal.pthread_kill(threading.get_ident(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        with w._signals_deferred():
            thread = threading.Thread(target=other)
            thread.start()
            thread.join()
            for _ in range(1000):  # bytecodes: where the main thread runs pending handlers
                pass
            steps.append("written")
    assert steps == ["written"]


# Failures while a regular file is written: the temporary file and its descriptor go -------------

def open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


def fail_after(first_bytes, err):
    """An ``os.write`` that writes ``first_bytes`` bytes at most on its first call, then fails
    with ``err`` (a full disk, an I/O error)."""
    real, calls = os.write, []

    def write(fd, data):
        calls.append(len(data))
        if len(calls) == 1 and first_bytes:
            return real(fd, bytes(data[:first_bytes]))
        raise OSError(err, os.strerror(err))
    return write


WRITE_FAILURES = [(code, first, message)
                  for code, message in ((errno.ENOSPC, "No space left on device"),
                                        (errno.EIO, "Input/output error"))
                  for first in (0, 3)]


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc/self/fd")
@pytest.mark.parametrize("err, first, message", WRITE_FAILURES)
def test_failed_write_of_a_regular_file_leaves_no_part_and_no_descriptor(tmp_path, monkeypatch,
                                                                         err, first, message):
    import posecli.io.write as pio
    from posecli.errors import PosecliError

    old = tmp_path / "x.obj"
    old.write_bytes(b"what was there")
    before = open_fds()
    monkeypatch.setattr(pio.os, "write", fail_after(first, err))
    with pytest.raises(PosecliError) as caught:
        pio.atomic_write(old, b"v 0 0 0\n" * 1000)
    monkeypatch.undo()
    assert str(caught.value) == f"{old}: cannot write ({message})"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.obj"]
    assert old.read_bytes() == b"what was there"
    assert open_fds() == before


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc/self/fd")
def test_failed_rename_leaves_no_part_and_no_descriptor(tmp_path, monkeypatch):
    import posecli.io.write as pio

    old = tmp_path / "x.obj"
    old.write_bytes(b"what was there")
    before = open_fds()

    def replace(src, dst):
        raise OSError(errno.EIO, "Input/output error")
    monkeypatch.setattr(pio.os, "replace", replace)
    with pytest.raises(OSError):
        pio.atomic_write(old, b"new")
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.obj"]
    assert old.read_bytes() == b"what was there"
    assert open_fds() == before


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc/self/fd")
def test_write_files_failing_on_one_file_writes_none(tmp_path, monkeypatch):
    """The second file written (the first named is written last) hits a full disk: no file of
    the set appears, no temporary file or descriptor stays."""
    import posecli.io.write as pio
    from posecli.errors import PosecliError

    before = open_fds()
    real, calls = os.write, []

    def write(fd, data):
        calls.append(fd)
        if len(calls) > 1:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)
    monkeypatch.setattr(pio.os, "write", write)
    with pytest.raises(PosecliError, match=r"a\.bin: cannot write \(No space left on device\)"):
        pio.write_files(tmp_path, {"m.gltf": b"{}", "b.bin": b"bytes", "a.bin": b"more"})
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []
    assert open_fds() == before


def test_a_replaced_file_keeps_its_mode(tmp_path):
    import posecli.io.write as pio

    old = tmp_path / "x.obj"
    old.write_bytes(b"old")
    os.chmod(old, 0o640)
    pio.atomic_write(old, b"new")
    assert stat.S_IMODE(os.stat(old).st_mode) == 0o640 and old.read_bytes() == b"new"


def test_write_files_renames_the_main_file_last(tmp_path, monkeypatch):
    """The first file named (a .gltf) appears only after the files it refers to."""
    import posecli.io.write as pio

    renamed, real = [], os.replace

    def replace(src, dst):
        renamed.append(os.path.basename(dst))
        real(src, dst)
    monkeypatch.setattr(pio.os, "replace", replace)
    pio.write_files(tmp_path, {"m.gltf": b"{}", "a.bin": b"a", "b.bin": b"b"})
    assert renamed == ["a.bin", "b.bin", "m.gltf"]


def test_write_files_failing_at_a_rename_keeps_the_files_that_were_there(tmp_path, monkeypatch):
    """The third rename fails: the new file renamed before it is removed again, the file that
    existed before (replaced by then) is left, never deleted."""
    import posecli.io.write as pio

    (tmp_path / "b.bin").write_bytes(b"b before")
    calls, real = [], os.replace

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError(errno.EIO, "Input/output error")
        real(src, dst)
    monkeypatch.setattr(pio.os, "replace", replace)
    with pytest.raises(OSError):
        pio.write_files(tmp_path, {"m.gltf": b"{}", "a.bin": b"a", "b.bin": b"b"})
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.bin"]
