import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import posecli
from posecli.cli.app import cli

SPECS = {
    "wave": "pose: {left_shoulder: [0, 0, 1.2], left_elbow: [0, 0, 0.8]}\n",
    "sit": "transl: [0, -0.4, 0]\npose: {left_hip: [-1.5, 0, 0], right_hip: [-1.5, 0, 0]}\n",
    "walk": "fps: 10\nkeyframes:\n  - {time: 0, pose: {left_knee: [0, 0, 0]}}\n"
            "  - {time: 0.3, pose: {left_knee: [1, 0, 0]}, transl: [0, 0, 0.2]}\n",
}


@pytest.fixture
def specs(tmp_path):
    folder = tmp_path / "in"
    folder.mkdir()
    paths = []
    for name, text in SPECS.items():
        (folder / f"{name}.yaml").write_text(text)
        paths.append(str(folder / f"{name}.yaml"))
    (tmp_path / "out").mkdir()
    return paths


def pose_bytes(runner, tmp_path, spec, ext="ply", frame=None):
    """What `posecli pose` writes for one spec (frame files when it is a timeline)."""
    target = tmp_path / "single"
    target.mkdir(exist_ok=True)
    template = str(target / ("m_{frame}." + ext if frame is not None else "m." + ext))
    result = runner.invoke(cli, ["pose", "tiny", spec, "-o", template])
    assert result.exit_code == 0, result.output
    path = template.format(frame=frame) if frame is not None else template
    return Path(path).read_bytes()


def test_outputs_equal_pose_command(runner, tmp_path, specs):
    result = runner.invoke(cli, ["batch", "tiny", *specs, "-o",
                                 str(tmp_path / "out" / "{stem}_{frame}.ply")])
    assert result.exit_code == 0, result.output
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["wave_0.ply", "sit_0.ply"] + [f"walk_{k}.ply" for k in range(4)])
    assert (out / "wave_0.ply").read_bytes() == pose_bytes(runner, tmp_path, specs[0])
    assert (out / "walk_2.ply").read_bytes() == pose_bytes(runner, tmp_path, specs[2], frame=2)
    assert "3 inputs, 6 frames, 6 files" in result.stderr


def test_from_list_file_and_stdin(runner, tmp_path, specs):
    listing = tmp_path / "list.txt"
    listing.write_text("# poses\n" + "\n".join(specs[:2]) + "\n\n")
    r1 = runner.invoke(cli, ["batch", "tiny", "--from-list", str(listing), "-o",
                             str(tmp_path / "out" / "a_{stem}.obj"), "-q"])
    assert r1.exit_code == 0, r1.output
    r2 = runner.invoke(cli, ["batch", "tiny", "--from-list", "-", "-o",
                             str(tmp_path / "out" / "b_{stem}.obj"), "-q"],
                       input="\n".join(specs[:2]))
    assert r2.exit_code == 0, r2.output
    assert r1.stderr == "" and r2.stderr == ""
    for stem in ("wave", "sit"):
        a = (tmp_path / "out" / f"a_{stem}.obj").read_bytes()
        assert a == (tmp_path / "out" / f"b_{stem}.obj").read_bytes()


@pytest.mark.parametrize("stream", [
    SPECS["wave"] + "---\n" + SPECS["sit"],
    json.dumps({"pose": {"left_shoulder": [0, 0, 1.2], "left_elbow": [0, 0, 0.8]}}) + "\n"
    + json.dumps({"transl": [0, -0.4, 0], "pose": {"left_hip": [-1.5, 0, 0],
                                                   "right_hip": [-1.5, 0, 0]}}) + "\n",
], ids=["yaml-documents", "json-lines"])
def test_stream_of_documents(runner, tmp_path, specs, stream):
    result = runner.invoke(cli, ["batch", "tiny", "-", "-o",
                                 str(tmp_path / "out" / "{index:03d}.ply")], input=stream)
    assert result.exit_code == 0, result.output
    assert (tmp_path / "out" / "000.ply").read_bytes() == pose_bytes(runner, tmp_path, specs[0])
    assert (tmp_path / "out" / "001.ply").read_bytes() == pose_bytes(runner, tmp_path, specs[1])


def test_stream_syntax_error_names_line(runner, tmp_path):
    result = runner.invoke(cli, ["batch", "tiny", "-", "-o", str(tmp_path / "{index}.ply")],
                           input='{"pose": {}}\n{"pose": \n')
    assert result.exit_code == 1 and "<stdin>: line 2" in result.stderr


@pytest.mark.parametrize("template_of", [
    lambda d: str(d / "out" / ".." / "{stem}.ply"),
    lambda d: str(d / "out" / "{stem}" / "mesh.ply"),
], ids=["dotdot-in-template", "dotdot-from-input-name"])
def test_path_escape_refused(runner, tmp_path, template_of):
    spec = tmp_path / "in"
    spec.mkdir()
    sneaky = spec / "...yaml"  # its stem is '..'
    sneaky.write_text(SPECS["wave"])
    (tmp_path / "out").mkdir()
    before = set(tmp_path.rglob("*"))
    result = runner.invoke(cli, ["batch", "tiny", str(sneaky), "-o", template_of(tmp_path)])
    assert result.exit_code == 1
    assert "refused" in result.stderr
    assert set(tmp_path.rglob("*")) == before


def test_jobs_2_same_bytes_as_jobs_1(runner, tmp_path, specs):
    for jobs in ("1", "2"):
        (tmp_path / f"o{jobs}").mkdir()
        result = runner.invoke(cli, ["batch", "tiny", *specs, "-j", jobs, "-q", "-o",
                                     str(tmp_path / f"o{jobs}" / "{stem}_{frame}.glb")])
        assert result.exit_code == 0, result.output
    one = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (tmp_path / "o1").iterdir()}
    two = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (tmp_path / "o2").iterdir()}
    assert one == two and len(one) == 6


def test_first_bad_input_stops(runner, tmp_path, specs):
    bad = tmp_path / "in" / "bad.yaml"
    bad.write_text("pose: {left_elbo: [0, 0, 0]}")
    result = runner.invoke(cli, ["batch", "tiny", specs[0], str(bad), specs[1], "-o",
                                 str(tmp_path / "out" / "{stem}.ply")])
    assert result.exit_code == 1
    assert result.stderr.startswith("posecli: error: ") and "did you mean left_elbow" in \
        result.stderr
    # every input is read before the first write: the bad one stops the run with nothing written
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_keep_going_lists_failures(runner, tmp_path, specs):
    bad = tmp_path / "in" / "bad.yaml"
    bad.write_text("betas: [1, 2, 3, 4, 5, 6]")
    report = tmp_path / "report.json"
    result = runner.invoke(cli, ["batch", "tiny", specs[0], str(bad), str(tmp_path / "nope.yaml"),
                                 specs[1], "--keep-going", "--json-report", str(report), "-o",
                                 str(tmp_path / "out" / "{stem}.ply")])
    assert result.exit_code == 1
    failed = [ln for ln in result.stderr.splitlines() if ln.startswith("posecli: failed:")]
    assert len(failed) == 2 and "bad.yaml" in failed[0] and "nope.yaml" in failed[1]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["sit.ply", "wave.ply"]
    facts = json.loads(report.read_text())
    assert facts["inputs"] == 4 and facts["frames"] == 2 and facts["files"] == 2
    assert len(facts["failures"]) == 2


def test_template_checks(runner, tmp_path, specs):
    r = runner.invoke(cli, ["batch", "tiny", *specs, "-o", str(tmp_path / "out" / "x.ply")])
    assert r.exit_code == 1 and "need {stem} or {index}" in r.stderr
    r = runner.invoke(cli, ["batch", "tiny", *specs, "-o", str(tmp_path / "out" / "{nme}.ply")])
    assert r.exit_code == 2 and "unknown template field {nme}" in r.stderr
    r = runner.invoke(cli, ["batch", "tiny", *specs, "-o", str(tmp_path / "out" / "{stem}.{ext}")])
    assert r.exit_code == 2 and "--format is required" in r.stderr
    r = runner.invoke(cli, ["batch", "tiny", *specs, "-f", "obj", "-o",
                            str(tmp_path / "out" / "{stem}_{frame}.{ext}")])
    assert r.exit_code == 0, r.output
    wave = next(s for s in specs if s.endswith("wave.yaml"))
    r = runner.invoke(cli, ["pose", "tiny", wave, "-o", str(tmp_path / "pose.obj")])
    assert (tmp_path / "out" / "wave_0.obj").read_bytes() == (tmp_path / "pose.obj").read_bytes()
    r = runner.invoke(cli, ["batch", "tiny", "-o", str(tmp_path / "out" / "{stem}.ply")])
    assert r.exit_code == 2


def _motion(path, frames):
    rng = np.random.default_rng(0)
    np.savez(path, poses=rng.normal(scale=0.2, size=(frames, 72)),
             trans=np.zeros((frames, 3)), mocap_framerate=np.array(30.0))


def _env():
    return {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}


def test_interrupted_run_resumed_with_skip_existing(tmp_path):
    _motion(tmp_path / "m.npz", 3000)
    out = tmp_path / "out"
    out.mkdir()
    argv = [sys.executable, "-m", "posecli", "batch", "tiny", str(tmp_path / "m.npz"), "-q",
            "-o", str(out / "f_{frame:05d}.ply")]
    proc = subprocess.Popen(argv, env=_env(), stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while len(list(out.glob("f_*.ply"))) < 50 and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = sorted(out.glob("f_*.ply"))
    assert 50 <= len(partial) < 3000
    size = partial[0].stat().st_size
    assert all(p.stat().st_size == size for p in partial)  # no file left truncated
    done = subprocess.run(argv + ["--skip-existing"], env=_env(), capture_output=True)
    assert done.returncode == 0, done.stderr
    files = sorted(out.iterdir())
    assert [p.name for p in files] == [f"f_{k:05d}.ply" for k in range(3000)]  # no .part left
    assert all(p.stat().st_size == size for p in files)
    model = posecli.load_model("tiny")
    from posecli.readers.amass import read_motion

    seq = read_motion(tmp_path / "m.npz", model)
    expected = model.forward(pose=seq.rotations[2999].astype(np.float32)).vertices
    import trimesh

    # posed in a chunk of frames, not alone: the GEMM may round the last bit differently
    np.testing.assert_allclose(trimesh.load(files[-1], process=False).vertices, expected,
                               rtol=0, atol=1e-6)


def test_dask_cluster_matches_jobs_1(tmp_path, specs):
    distributed = pytest.importorskip("distributed")
    _motion(tmp_path / "m.npz", 40)
    inputs = [*specs, str(tmp_path / "m.npz")]
    for name in ("local", "dask"):
        (tmp_path / name).mkdir()
    base = [sys.executable, "-m", "posecli", "batch", "tiny", *inputs, "-q"]
    local = subprocess.run(base + ["-o", str(tmp_path / "local" / "{stem}_{frame}.ply")],
                           env=_env(), capture_output=True)
    assert local.returncode == 0, local.stderr
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        remote = subprocess.run(base + ["--scheduler", cluster.scheduler_address, "-o",
                                        str(tmp_path / "dask" / "{stem}_{frame}.ply")],
                                env=_env(), capture_output=True, timeout=300)
    assert remote.returncode == 0, remote.stderr
    one = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
           for p in (tmp_path / "local").iterdir()}
    two = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
           for p in (tmp_path / "dask").iterdir()}
    assert one == two and len(one) == 2 + 4 + 40


def test_unreachable_scheduler(runner, tmp_path, specs):
    result = runner.invoke(cli, ["batch", "tiny", specs[0], "-o", str(tmp_path / "{stem}.ply"),
                                 "--scheduler", "tcp://127.0.0.1:9"])
    assert result.exit_code == 1 and "cannot reach the scheduler" in result.stderr
