"""Every example in the README and the docs/ pages runs as written, and every relative link
resolves.

Shell examples (code blocks without a language, or ``sh``) run through bash in a temporary folder
of their page holding a copy of configs/, the test data and synthetic stand-ins for the files a
user brings (a model NPZ, an SMPL pickle, an SMPL-X NPZ, motion files, pose specs); YAML examples
go through the spec parser on a model with the joints they name; the Python examples of a page
run on the stand-in model, one session a page. What cannot run here is listed in SKIPPED with the
reason; pages whose examples other tests run (with checks of their own) in TESTED_ELSEWHERE.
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
ALL_PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]

# Pages whose examples are run by another test, beside checks of what they write.
TESTED_ELSEWHERE = {
    "engines.md": "tests/test_usd.py (USD section) and tests/test_fbx_out.py (FBX section)",
    "fbx-in.md": "tests/test_fbx.py",
    "bvh-position-channels.md": "tests/test_bvh.py",
    "failed-runs.md": "tests/test_docs_failed_runs.py",
}
PAGES = [p for p in ALL_PAGES if p.name not in TESTED_ELSEWHERE]
SHELL = ("", "sh")  # the languages of shell blocks

# Commands (by their start) that are not run, and why.
SKIPPED = {
    "pip install": "installs packages (the tests run on the checkout)",
    "make test": "runs this test suite",
    "dask scheduler": "starts a long-running Dask scheduler",
    "dask worker": "starts a long-running Dask worker",
    "posecli batch /shared/": "needs a Dask cluster and a shared file system "
                              "(tests/test_batch.py runs --scheduler on a local cluster)",
}

# What the Python examples of a page leave behind, checked after they ran.
PYTHON_RESULTS = {
    "python.md": lambda scope: scope["out"].vertices.shape[0] == 2,
    "pictures.md": lambda scope: scope["image"].shape == (512, 512, 3),
}


def _name(page: Path) -> str:
    return str(page.relative_to(ROOT))


def code_blocks(page: Path) -> list[tuple[str, str, int]]:
    """(language, text, line number of the opening fence) of every fenced block of a page."""
    text = page.read_text()
    return [(m.group(1), m.group(2), text[: m.start()].count("\n") + 1)
            for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M)]


def _block_commands(text: str, first: int) -> list[list]:
    """The commands of one shell block as [command, line, error]: continuation lines joined,
    comments dropped, ``a && b`` split. Comment lines right after a command that start with
    ``# posecli: error:`` are the one line it must fail with (``error``, else None)."""
    commands, pending, start, failing = [], "", 0, False
    for k, raw in enumerate(text.splitlines()):
        failing = raw.startswith("# ") and bool(commands) and (
            failing or raw.startswith("# posecli: error: "))
        if failing:
            commands[-1][2] = f"{commands[-1][2] or ''} {raw[2:]}".strip()
            continue
        if not pending:
            start = first + 1 + k
        if raw.rstrip().endswith("\\"):
            pending += raw.rstrip()[:-1] + " "
            continue
        full = re.sub(r"(^|\s+)#\s.*$", "", pending + raw).strip()
        pending = ""
        if full:
            commands += [[part.strip(), start, None] for part in full.split(" && ")]
    return commands


def shell_commands(page: Path) -> list[tuple[str, int, str | None]]:
    """(command, line, the error it must fail with or None) of every command of a page's shell
    blocks."""
    return [tuple(c) for lang, text, line in code_blocks(page) if lang in SHELL
            for c in _block_commands(text, line)]


def _all(kind, pages=PAGES) -> list[tuple]:
    """(page, *item) for every item of every page that kind (a function of a page) gives."""
    return [(page, *item) for page in pages for item in kind(page)]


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
def stand_ins(tmp_path_factory) -> Path:
    """A working folder with configs/, tests/data and stand-ins for every user file the pages
    name."""
    tmp = tmp_path_factory.mktemp("stand_ins")
    shutil.copytree(ROOT / "configs", tmp / "configs")
    (tmp / "tests").mkdir()
    (tmp / "tests" / "data").symlink_to(ROOT / "tests" / "data")  # the CMU clips, read only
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


@pytest.fixture(scope="module")
def folders(stand_ins, tmp_path_factory):
    """The working folder of a page: a copy of the stand-ins of its own, kept for the page's
    later commands (which may read what earlier ones wrote)."""
    made: dict[Path, Path] = {}

    def folder(page: Path) -> Path:
        if page not in made:
            made[page] = tmp_path_factory.mktemp(page.stem) / "work"
            shutil.copytree(stand_ins, made[page], symlinks=True)
        return made[page]
    return folder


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


def test_pages_have_examples_of_each_kind():
    readme = shell_commands(README)
    assert len(readme) >= 10 and any(c.startswith("posecli fit") for c, _, _ in readme)
    langs = [lang for page in PAGES for lang, _, _ in code_blocks(page)]
    assert langs.count("yaml") >= 4 and langs.count("python") >= 2 and "console" in langs
    assert len(_all(shell_commands)) >= 40


def test_readme_is_one_screen():
    assert len(README.read_text().splitlines()) <= 130


def test_every_skip_matches_a_command():
    """The skip lists name commands and pages that exist (stale entries go)."""
    starts = [c for _, c, _, _ in _all(shell_commands)]
    for prefix in SKIPPED:
        assert any(c.startswith(prefix) for c in starts), prefix
    assert set(TESTED_ELSEWHERE) <= {p.name for p in ALL_PAGES}
    assert set(PYTHON_RESULTS) == {p.name for p in PAGES
                                   if any(lang == "python" for lang, _, _ in code_blocks(p))}


def _id(value) -> str:
    return _name(value) if isinstance(value, Path) else str(value)


def _run(folder: Path, command: str) -> subprocess.CompletedProcess:
    script = f'posecli() {{ "{sys.executable}" -m posecli "$@"; }}\nset -e -o pipefail\n{command}\n'
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(["bash", "-c", script], cwd=folder, env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.mark.parametrize(("page", "command", "line", "error"),
                         [c for c in _all(shell_commands) if _skip_reason(c[1]) is None], ids=_id)
def test_shell_example_runs(folders, page, command, line, error):
    folder = folders(page)
    where = f"{_name(page)}:{line}"
    done = _run(folder, command)
    if error is not None:  # an example of a refusal: exactly the line the page shows
        assert done.returncode in (1, 2), f"{where}: {command}: exit {done.returncode}"
        assert " ".join(done.stderr.split()) == error, f"{where}: {command}\n{done.stderr}"
        return
    assert done.returncode == 0, f"{where}: {command}\n{done.stderr}"
    assert "posecli: error" not in done.stderr, done.stderr
    for out in re.findall(r"-o '?([^ ']+)'?", command):  # the named outputs exist
        if out != "-" and "{" not in out:
            assert (folder / out).is_file(), f"{where}: no {out}"


def _console_sessions(page: Path) -> list[tuple[str, list[str], int]]:
    """(command, the lines it prints, line) of a page's ``console`` blocks: ``$ command``, then
    its output; a last line ``...`` stands for the rest of it."""
    sessions = []
    for lang, text, line in code_blocks(page):
        if lang != "console":
            continue
        for k, raw in enumerate(text.splitlines()):
            if raw.startswith("$ "):
                sessions.append((raw[2:], [], line + 1 + k))
            else:
                sessions[-1][1].append(raw)
    return sessions


@pytest.mark.parametrize(("page", "command", "printed", "line"), _all(_console_sessions),
                         ids=lambda v: _id(v) if isinstance(v, Path | str | int) else "")
def test_console_example_prints_what_the_page_shows(folders, page, command, printed, line):
    done = _run(folders(page), command)
    assert done.returncode == 0, f"{_name(page)}:{line}: {command}\n{done.stderr}"
    got = done.stdout.splitlines()
    if printed[-1:] == ["..."]:
        printed, got = printed[:-1], got[: len(printed) - 1]
    assert got == printed, f"{_name(page)}:{line}: {command}"


def test_motion_page_retarget_report_and_map(folders):
    """The CMU walk retargets with the report docs/motion.md shows, and its map.yaml applies:
    each joint it sets to null (mapped by default) stays at rest."""
    page = ROOT / "docs" / "motion.md"
    text = " ".join(page.read_text().split())
    command = re.search(r"`(posecli [^`]+)` retargets the CMU walk", text).group(1)
    blocks = [body for lang, body, _ in code_blocks(page) if lang == "text"]
    report = next(b for b in blocks if b.startswith("retarget:")).splitlines()
    joint_map = next(b for b in blocks if b.startswith("# map.yaml"))
    folder = folders(page)
    done = _run(folder, command)
    assert done.returncode == 0 and done.stderr.splitlines() == report, done.stderr
    (folder / "map.yaml").write_text(joint_map)
    done = _run(folder, command.split(" --contacts")[0] + " --map map.yaml -o mapped.glb")
    mapped = int(re.search(r"(\d+) of 53 joints mapped", report[0]).group(1))
    nulls = sum(v is None for v in yaml.safe_load(joint_map).values())
    assert done.returncode == 0 and f" {mapped - nulls} of 53 joints mapped" in done.stderr, \
        done.stderr


def _summary(text: str) -> str:
    """fit's summary line without what moves from run to run or is left out (shape, time)."""
    return re.sub(r"shape \[[^]]*\], [\d.]+ s$", "shape [...], T s", text.strip())


def test_fitting_page_shows_what_fit_prints(folders):
    """The worked example of docs/fitting.md prints the summary the page gives, and fitted back
    onto tiny (whose joints the keypoints are) the error is 0.0 mm, as the page says."""
    page = ROOT / "docs" / "fitting.md"
    block = next(body for lang, body, _ in code_blocks(page) if "posecli fit" in body)
    *commands, said = block.strip().splitlines()
    folder = folders(page)
    done = _run(folder, "\n".join(commands))
    assert done.returncode == 0, done.stderr
    assert _summary(done.stderr.splitlines()[-1]) == _summary(said.removeprefix("# "))
    assert "fitted back\nonto `tiny`, the same file gives 0.0 mm" in page.read_text()
    fit = commands[-1].split(" -o ")[0].replace("fit makehuman", "fit tiny")
    done = _run(folder, fit + " -o back.bvh")
    assert done.returncode == 0 and "keypoint error mean 0.0 mm," in done.stderr, done.stderr


def _model_for(doc: dict):
    """The model whose joints and inputs a YAML example uses."""
    keys = set(doc) | {k for frame in doc.get("keyframes", []) for k in frame}
    if keys & {"expression", "left_hand_pca", "right_hand_pca", "pose_vector"}:
        return "smplx"
    names = set(doc.get("pose") or {}) | set((doc.get("ik") or {}).get("targets", {}))
    tiny = load_model("tiny")
    return "tiny" if names <= set(tiny.joint_names) | {"fingertip"} else "makehuman"


def _yaml_blocks(page: Path) -> list[tuple[str, int]]:
    return [(text, line) for lang, text, line in code_blocks(page) if lang == "yaml"]


@pytest.mark.parametrize(("page", "text", "line"), _all(_yaml_blocks),
                         ids=lambda v: _id(v) if isinstance(v, Path | int) else "")
def test_yaml_example_parses(stand_ins, page, text, line):
    where = f"{_name(page)}:{line}"
    doc = yaml.safe_load(text)
    which = _model_for(doc)
    if which == "smplx":  # the placeholder of the whole pose vector: zeros in SMPL-X's layout
        assert doc.get("pose_vector") == ["..."], where
        doc["pose_vector"] = [0.0] * 165
        model = load_model(str(stand_ins / "SMPLX_NEUTRAL.npz"))
    else:
        model = load_model(which)
    read = document_input(doc, model, where)
    assert read.seq.num_frames >= 1
    if "ik" in doc:  # the targets are within reach: the report says so
        assert "all targets within" in read.report[0], read.report


@pytest.mark.parametrize("page", [p for p in PAGES if p.name in PYTHON_RESULTS], ids=_id)
def test_python_examples_run(folders, monkeypatch, page):
    """A page's Python blocks run in order in one session; then what they leave is checked."""
    monkeypatch.chdir(folders(page))
    # The arrays the examples leave to the reader: a batch of 2 poses, betas, a translation.
    scope = {"aa": np.zeros((2, 24, 3)), "b": np.array([0.5, -1.0]), "t": np.zeros(3)}
    for code in [text for lang, text, _ in code_blocks(page) if lang == "python"]:
        exec(compile(code, _name(page), "exec"), scope)
    assert PYTHON_RESULTS[page.name](scope)


def _prose(page: Path) -> str:
    """A page without its fenced blocks and inline code (where brackets and ``#`` are not
    Markdown)."""
    text = re.sub(r"^```.*?^```", "", page.read_text(), flags=re.S | re.M)
    return re.sub(r"`[^`\n]*`", "", text)


def _anchors(page: Path) -> set[str]:
    """The anchors GitHub gives a page's headings: lower case, punctuation dropped, spaces as
    hyphens."""
    headings = re.findall(r"^#+ (.+)$", _prose(page), re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in headings}


def _links(page: Path) -> list[str]:
    """The targets of a page's links and images, those to other sites left out."""
    targets = re.findall(r"!?\[[^\]]*\]\(([^)\s]+)\)", _prose(page))
    return [t for t in targets if not re.match(r"[a-z]+:", t)]


def test_anchors_follow_github():
    assert _anchors(ROOT / "docs" / "motion.md") >= {
        "motion-from-other-skeletons-bvh", "retargeting", "motion-and-retargeting"}


@pytest.mark.parametrize("page", ALL_PAGES, ids=_id)
def test_relative_links_resolve(page):
    """Every relative link of a page names a file of the checkout, and a heading of it."""
    links = _links(page)
    assert page == README or "../README.md" in links
    for link in links:
        path, _, anchor = link.partition("#")
        target = (page.parent / path).resolve() if path else page
        assert target.exists(), f"{_name(page)}: {link}: no such file"
        if anchor:
            assert target.suffix == ".md" and anchor in _anchors(target), \
                f"{_name(page)}: {link}: no such heading"


@pytest.mark.parametrize("page", ALL_PAGES[1:], ids=_id)
def test_page_starts_with_a_summary_and_a_way_back(page):
    """A title, a one-line summary, then the link back to the README."""
    title, blank, summary, blank2, back = page.read_text().splitlines()[:5]
    assert title.startswith("# ") and summary
    assert not summary.startswith(("#", "[", "!", "```", "|")), "the summary is plain prose"
    assert (blank, blank2) == ("", "") and back == "[Back to the README](../README.md)"
