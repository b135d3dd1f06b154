"""``posecli pose --help`` lists its options under headings, every option once."""

from __future__ import annotations

import re
import subprocess
import sys

from posecli.cli.app import cli

EXPECTED = {
    "Input": ["--fps", "--frames", "--motion-up", "--bvh-scale"],
    "Retarget and contacts": ["--source-model", "--map", "--contacts", "--partial", "--plant"],
    "Outputs": ["--output", "--joints", "--keypoints", "--save-spec", "--format", "--ascii",
                "--normals", "--skinned", "--correctives", "--skinning", "--up", "--fbx-units",
                "--bvh-order",
                "--save-motion"],
    "Pictures": ["--view", "--size", "--background", "--skeleton", "--wireframe", "--camera"],
    "Model": ["--dtype"],
    "Other options": ["--help"],
}


def sections(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        heading = re.fullmatch(r"([A-Z][A-Za-z ]+):", line)
        if heading:
            current = out.setdefault(heading[1], [])
            continue
        option = re.match(r"  (?:-\w, )?(--[a-z-]+)", line)
        if option and current is not None:
            current.append(option[1])
    return out


def test_pose_help_has_its_sections_in_order(runner):
    result = runner.invoke(cli, ["pose", "--help"])
    assert result.exit_code == 0
    found = sections(result.output.split("Examples:")[-1])
    assert list(found) == list(EXPECTED)
    assert found == EXPECTED


def test_every_pose_option_is_listed_once(runner):
    command = cli.commands["pose"]
    names = sorted(max(p.opts, key=len) for p in command.params if p.opts[0].startswith("-"))
    result = runner.invoke(cli, ["pose", "--help"])
    listed = sorted(o for v in sections(result.output).values() for o in v if o != "--help")
    assert listed == names


def test_pose_help_in_a_subprocess():
    proc = subprocess.run([sys.executable, "-m", "posecli", "pose", "--help"],
                          capture_output=True, timeout=120)
    assert proc.returncode == 0
    assert "\nPictures:\n" in proc.stdout.decode() and "\nRetarget and contacts:\n" in \
        proc.stdout.decode()
