"""Progress of the slow stages of ``posecli pose``: contacts, rendering, encoding, meshes.

The stages are reported to a listener (``posecli.progress``); the command line shows them as
click progress bars on a terminal only (a pseudo-terminal here), and prints nothing elsewhere.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from posecli.cli.app import cli
from posecli.progress import counted, listening

WALK = str(Path(__file__).resolve().parents[1] / "configs" / "walk.yaml")


class Recorder:
    def __init__(self) -> None:
        self.stages: list[list] = []  # [name, total, steps]

    @contextlib.contextmanager
    def __call__(self, stage, total):
        entry = [stage, total, 0]
        self.stages.append(entry)

        def advance(steps):
            entry[2] += steps

        yield advance


@pytest.fixture(scope="module")
def walk_bvh(tmp_path_factory):
    from click.testing import CliRunner

    folder = tmp_path_factory.mktemp("progress")
    result = CliRunner().invoke(cli, ["pose", "tiny", WALK, "-o",
                                      str(folder / "walk.bvh")])
    assert result.exit_code == 0, result.output
    return folder / "walk.bvh"


def test_counted_passes_items_through_and_reports_each():
    assert list(counted(iter("abc"), "x", 3)) == ["a", "b", "c"]  # no listener
    recorder = Recorder()
    with listening(recorder):
        assert list(counted(range(4), "stage", 4)) == [0, 1, 2, 3]
    assert recorder.stages == [["stage", 4, 4]]
    assert list(counted(range(2), "after", 2)) == [0, 1]
    assert recorder.stages == [["stage", 4, 4]]  # the listener is gone after the block


def test_pose_reports_contacts_rendering_and_encoding(runner, tmp_path, walk_bvh):
    recorder = Recorder()
    with listening(recorder):
        result = runner.invoke(cli, ["pose", "makehuman", str(walk_bvh), "--contacts", "feet",
                                     "-o", str(tmp_path / "w.gif"), "--size", "64x64",
                                     "--frames", "0:12"])
    assert result.exit_code == 0, result.output
    solved = int(re.search(r"(\d+) solved", result.stderr)[1])
    assert [s[0] for s in recorder.stages] == ["contacts", "rendering", "encoding"]
    assert recorder.stages[0][1:] == [solved, solved]
    assert recorder.stages[1][1:] == [12, 12] and recorder.stages[2][1:] == [12, 12]


def test_pose_reports_meshes_by_chunk(runner, tmp_path):
    recorder = Recorder()
    with listening(recorder):
        result = runner.invoke(cli, ["pose", "tiny", WALK, "--fps", "50", "-o",
                                     str(tmp_path / "f_{frame}.obj")])
    assert result.exit_code == 0, result.output
    frames = len(list(tmp_path.iterdir()))
    chunks = -(-frames // 64)
    assert frames > 64 and recorder.stages == [["meshes", chunks, chunks]]


def test_no_bar_off_a_terminal(runner, tmp_path):
    result = runner.invoke(cli, ["pose", "tiny", WALK, "-o",
                                 str(tmp_path / "w.gif"), "--size", "32x32"])
    assert result.exit_code == 0 and result.stderr == ""


@pytest.mark.skipif(not hasattr(os, "openpty"), reason="no pseudo-terminals")
@pytest.mark.parametrize(("args", "labels"), [
    (["pose", "tiny", WALK, "-o", "{d}/w.gif", "--size", "32x32"],
     ["posecli pose: rendering", "posecli pose: encoding"]),
    (["batch", "tiny", WALK, "-o", "{d}/b_{{frame}}.obj"], ["posecli batch"]),
])
def test_bars_on_a_terminal(tmp_path, args, labels):
    """stderr a pseudo-terminal, the delay set to 0: a bar per stage, named, to 100%."""
    main, child = os.openpty()
    code = ("import posecli.cli.progress as p; p.DELAY = 0.0; from posecli.cli import main; "
            "main()")
    proc = subprocess.Popen([sys.executable, "-c", code, *[a.format(d=tmp_path) for a in args]],
                            stderr=child, stdout=subprocess.DEVNULL)
    os.close(child)
    shown = b""
    while True:
        try:
            chunk = os.read(main, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        shown += chunk
    assert proc.wait(timeout=300) == 0
    os.close(main)
    text = shown.decode("utf-8", "replace")
    assert all(label in text for label in labels), text
    assert "100%" in text
