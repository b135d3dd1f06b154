"""Test helpers that run the Node tools in tests/node: the Khronos glTF-Validator and a three.js
evaluator. Their npm packages are pinned in tests/node/package-lock.json; when they are not
installed the tests fail with the command that installs them (they are never skipped)."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

NODE_DIR = Path(__file__).resolve().parent / "node"
INSTALL = "npm ci --prefix tests/node"


def node_tools() -> str:
    """Path of ``node``; fails the test with the install command when the tools are missing."""
    node = shutil.which("node")
    if node is None:
        pytest.fail(f"node is not installed; install Node.js (>= 18) and run `{INSTALL}`")
    for package in ("gltf-validator", "three"):
        if not (NODE_DIR / "node_modules" / package / "package.json").exists():
            pytest.fail(f"tests/node/node_modules/{package} is missing; run `{INSTALL}`")
    return node


def _run(script: str, *args: str, timeout: float = 120) -> str:
    node = node_tools()
    proc = subprocess.run([node, str(NODE_DIR / script), *args], capture_output=True,
                          text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        pytest.fail(f"node {script} exited with {proc.returncode}:\n{proc.stderr[-4000:]}")
    return proc.stdout


def validate(*paths: str | Path) -> list[dict]:
    """Validator reports of the files, one dict each (numErrors, numWarnings, messages ...)."""
    return json.loads(_run("validate.mjs", *map(str, paths)))


def assert_valid(*paths: str | Path) -> list[dict]:
    """Validate the files and fail, listing the validator's errors, unless none has any."""
    reports = validate(*paths)
    assert len(reports) == len(paths)
    for report in reports:
        errors = [m for m in report["messages"] if m["severity"] == 0]
        assert report["numErrors"] == 0, (report["file"], errors[:10])
    return reports


def evaluate(path: str | Path, times: list[float] | np.ndarray, out: Path, *,
             manual: bool = False) -> np.ndarray:
    """Vertex positions of the GLB's skinned mesh evaluated by three.js at ``times`` seconds
    (morph targets, then skinning, on the CPU): (T, V, 3) float32. ``manual`` sums the skinning
    in the script over three's bone matrices (always done for more than four influences)."""
    times = [float(t) for t in times]
    flags = ["--manual"] if manual else []
    meta = json.loads(_run("evaluate.mjs", *flags, str(path), str(out), *map(repr, times)))
    data = np.fromfile(out, dtype="<f4")
    return data.reshape(len(times), meta["vertices"], 3)


def parse_glb(data: bytes) -> tuple[dict, bytes]:
    """JSON and BIN chunks of a GLB, checking the container layout on the way."""
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_len, json_type = struct.unpack_from("<II", data, 12)
    assert json_type == 0x4E4F534A and json_len % 4 == 0
    doc = json.loads(data[20:20 + json_len])
    rest = 20 + json_len
    if rest == len(data):
        return doc, b""
    bin_len, bin_type = struct.unpack_from("<II", data, rest)
    assert bin_type == 0x004E4942 and bin_len % 4 == 0 and rest + 8 + bin_len == len(data)
    return doc, data[rest + 8:]


def accessor_array(doc: dict, payload: bytes, index: int) -> np.ndarray:
    """Dense accessor ``index`` read independently of the writer (no sparse, no stride)."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5121: "<u1", 5123: "<u2", 5125: "<u4", 5126: "<f4"}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc["type"]]
    start = view["byteOffset"] + acc.get("byteOffset", 0)
    flat = np.frombuffer(payload, dtype=dtype, count=acc["count"] * width, offset=start)
    return flat.reshape(acc["count"], width) if width > 1 else flat
