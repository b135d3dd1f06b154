"""The shell examples of docs/failed-runs.md run as written, and say what the page says."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "failed-runs.md"
BLOCKS = re.findall(r"```sh\n(.*?)```", PAGE.read_text(), flags=re.S)
# what each block prints (in order)
EXPECTED = [["exit status 2"], ["HIERARCHY", "ROOT pelvis"],
            ["exit status 1", "out/walk.npz is as it was"]]


def test_the_page_has_the_examples_expected():
    assert len(BLOCKS) == len(EXPECTED)


@pytest.mark.skipif(shutil.which("bash") is None, reason="no bash")
def test_examples_run(tmp_path):
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    bindir = tmp_path / "bin"
    bindir.mkdir()
    launcher = bindir / "posecli"
    launcher.write_text(f"#!/bin/sh\nexec {sys.executable} -m posecli \"$@\"\n")
    launcher.chmod(0o755)
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}",
           "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT),
                                                       os.environ.get("PYTHONPATH")]))}
    for block, expected in zip(BLOCKS, EXPECTED, strict=True):
        proc = subprocess.run(["bash", "-e", "-c", block], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        for text in expected:
            assert text in proc.stdout, (block, proc.stdout, proc.stderr)
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".")]
