"""Every example in the README runs as written.

Shell examples (code blocks without a language) run through bash in a temporary folder holding a
copy of configs/ and synthetic stand-ins for the files a user brings (a model NPZ, an SMPL pickle,
an SMPL-X NPZ, motion files, pose specs); YAML examples go through the spec parser on a model
with the joints they name; the Python example runs on the stand-in model. What cannot run here
is listed in SKIPPED with the reason.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from posecli.model.synthetic import humanoid_arrays
from posecli.readers import load_model
from posecli.run.inputs import document_input

from smpl_files import family_arrays, write_npz, write_pkl

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"

# Commands (by their start) that are not run, and why.
SKIPPED = {
    "pip install": "installs packages (the tests run on the checkout)",
    "make test": "runs this test suite",
    "dask scheduler": "starts a long-running Dask scheduler",
    "dask worker": "starts a long-running Dask worker",
    "posecli batch /shared/": "needs a Dask cluster and a shared file system "
                              "(tests/test_batch.py runs --scheduler on a local cluster)",
    "posecli: error:": "an example of an error message, not a command",
}


def code_blocks() -> list[tuple[str, str, int]]:
    """(language, text, line number of the opening fence) of every fenced block."""
    text = README.read_text()
    return [(m.group(1), m.group(2), text[: m.start()].count("\n") + 1)
            for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M)]


def shell_commands() -> list[tuple[str, int]]:
    """Every command of the shell blocks with its README line: continuation lines joined,
    trailing comments dropped, ``a && b`` split."""
    commands = []
    for lang, text, line in code_blocks():
        if lang:
            continue
        pending, start = "", 0
        for k, raw in enumerate(text.splitlines()):
            if not pending:
                start = line + 1 + k
            if raw.rstrip().endswith("\\"):
                pending += raw.rstrip()[:-1] + " "
                continue
            full = re.sub(r"\s+#\s.*$", "", pending + raw).strip()
            pending = ""
            if full:
                commands += [(part.strip(), start) for part in full.split(" && ")]
    return commands


def _skip_reason(command: str) -> str | None:
    return next((why for start, why in SKIPPED.items() if command.startswith(start)), None)


def _motion(path: Path, frames: int, fps: float, seed: int) -> None:
    """An AMASS-style motion for a 24-joint body: smooth random rotations, a Z-up walk."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    poses = 0.2 * np.sin(t[:, None] * rng.uniform(1, 3, 72) + rng.uniform(0, 6, 72))
    trans = np.stack([0.3 * t, np.zeros(frames), 0.93 + 0.01 * np.sin(4 * t)], axis=1)
    np.savez(path, poses=poses, trans=trans, betas=np.array([0.3, -0.2]),
             mocap_framerate=np.array(fps), gender=np.array("neutral"))


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """A working folder with configs/ and stand-ins for every user file the README names."""
    tmp = tmp_path_factory.mktemp("readme")
    shutil.copytree(ROOT / "configs", tmp / "configs")
    np.savez(tmp / "model.npz", **humanoid_arrays())  # a native model file: tiny's arrays
    shutil.copy(ROOT / "configs" / "wave.yaml", tmp / "pose.yaml")
    _motion(tmp / "motion.npz", 600, 60.0, seed=1)  # 10 s at 60 fps: --frames 0:300 at 30
    # The families' exact layouts, without pose correctives (optional, and most of the bytes).
    smpl = family_arrays("smpl", num_betas=10)
    del smpl["posedirs"]
    _stand_upright(smpl)
    write_pkl(tmp / "SMPL_NEUTRAL.pkl", smpl)
    write_npz(tmp / "SMPLX_NEUTRAL.npz", family_arrays("smplx", num_betas=20), drop=("posedirs",))
    (tmp / "poses").mkdir()
    for name in ("wave", "sit", "rest"):
        shutil.copy(ROOT / "configs" / f"{name}.yaml", tmp / "poses" / f"{name}.yaml")
    (tmp / "mocap").mkdir()
    for k in range(2):
        _motion(tmp / "mocap" / f"take{k}.npz", 4, 30.0, seed=10 + k)
    docs = [{"pose": {"left_elbow": [0, -0.5, 0]}}, {"pose": {"neck": [0.2, 0, 0]}}]
    (tmp / "poses.jsonl").write_text("".join(json.dumps(d) + "\n" for d in docs))
    return tmp


def _stand_upright(raw: dict) -> None:
    """Give a random SMPL-layout model a body's skeleton (tiny's rest joints), so that motion
    made for it retargets as a real SMPL file's would: each joint's regressor vertices are
    put around that joint."""
    joints = humanoid_arrays()["J_regressor"] @ humanoid_arrays()["v_template"]
    rng = np.random.default_rng(3)
    v = raw["v_template"] * 0.02
    for j, row in enumerate(raw["J_regressor"]):
        support = np.flatnonzero(row)
        v[support] = joints[j] + 0.005 * rng.standard_normal((support.size, 3))
    raw["v_template"] = v
    raw["J"] = raw["J_regressor"] @ v


def test_readme_has_examples_of_each_kind():
    langs = [lang for lang, _, _ in code_blocks()]
    assert langs.count("yaml") >= 4 and "python" in langs
    assert len(shell_commands()) >= 15


def test_every_skip_matches_a_command():
    """The skip list names commands that are in the README (stale entries go)."""
    starts = [c for c, _ in shell_commands()]
    for prefix in SKIPPED:
        assert any(c.startswith(prefix) for c in starts), prefix


@pytest.mark.parametrize(("command", "line"),
                         [c for c in shell_commands() if _skip_reason(c[0]) is None],
                         ids=lambda c: c if isinstance(c, str) else "")
def test_shell_example_runs(folder, command, line):
    script = f'posecli() {{ "{sys.executable}" -m posecli "$@"; }}\nset -e -o pipefail\n{command}\n'
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(["bash", "-c", script], cwd=folder, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, f"README.md:{line}: {command}\n{done.stderr}"
    assert "posecli: error" not in done.stderr, done.stderr
    for out in re.findall(r"-o '?([^ ']+)'?", command):  # the named outputs exist
        if out != "-" and "{" not in out:
            assert (folder / out).is_file(), f"README.md:{line}: no {out}"


def _model_for(doc: dict):
    """The model whose joints and inputs a YAML example uses."""
    keys = set(doc) | {k for frame in doc.get("keyframes", []) for k in frame}
    if keys & {"expression", "left_hand_pca", "right_hand_pca", "pose_vector"}:
        return "smplx"
    names = set(doc.get("pose") or {}) | set((doc.get("ik") or {}).get("targets", {}))
    tiny = load_model("tiny")
    return "tiny" if names <= set(tiny.joint_names) | {"fingertip"} else "makehuman"


@pytest.mark.parametrize(("text", "line"),
                         [(t, n) for lang, t, n in code_blocks() if lang == "yaml"],
                         ids=lambda v: f"line {v}" if isinstance(v, int) else "")
def test_yaml_example_parses(folder, text, line):
    doc = yaml.safe_load(text)
    which = _model_for(doc)
    if which == "smplx":  # the placeholder of the whole pose vector: zeros in SMPL-X's layout
        assert doc.get("pose_vector") == ["..."], f"README.md:{line}"
        doc["pose_vector"] = [0.0] * 165
        model = load_model(str(folder / "SMPLX_NEUTRAL.npz"))
    else:
        model = load_model(which)
    read = document_input(doc, model, f"README.md:{line}")
    assert read.seq.num_frames >= 1
    if "ik" in doc:  # the targets are within reach: the report says so
        assert "all targets within" in read.report[0], read.report


def test_python_example_runs(folder, monkeypatch):
    first, *more = [t for lang, t, _ in code_blocks() if lang == "python"]
    monkeypatch.chdir(folder)
    # The arrays the example leaves to the reader: a batch of 2 poses, betas, a translation.
    scope = {"aa": np.zeros((2, 24, 3)), "b": np.array([0.5, -1.0]), "t": np.zeros(3)}
    exec(compile(first, "README.md", "exec"), scope)
    assert scope["out"].vertices.shape[0] == 2
    for code in more:  # later examples go on with the same session
        exec(compile(code, "README.md", "exec"), scope)
    assert scope["image"].shape == (512, 512, 3)
