"""The memory budget and the bounds' environment variables, measured from outside.

Each run is a real ``python -m posecli`` in a subprocess whose peak resident memory is its own
high-water mark (``VmHWM``), and whose address space is capped with ``RLIMIT_AS``, so a run
that would allocate gigabytes fails instead of taking the machine's memory. The expected
figures come from the operating system, not from posecli's own estimates: a refused run stays
near the interpreter's size; a run that the budget lets through grows by no more than the
budget it was given.
"""

from __future__ import annotations

import os
import re
import resource
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from test_hostile_files import model_members, motion, npy_header, small_arrays

from posecli import limits
from posecli.cli import cli
from posecli.errors import PosecliError

import smpl_files as sf

ROOT = Path(__file__).resolve().parent.parent
WALK = ROOT / "configs" / "walk.yaml"
BVH_WALK = ROOT / "tests" / "data" / "cmu_131_01_walk.bvh"
CAP = 4 << 30  # address space of each run: far more than a refused run needs
MB = 1 << 20
# A refused run holds the interpreter, numpy and posecli (about 40 to 80 MB here); anything
# that allocated the input's gigabytes would be far above this.
REFUSED_PEAK = 300 * MB
# The peak is the process's own high-water mark (VmHWM, of its address space since exec):
# getrusage's ru_maxrss carries the forking parent's over an exec on Linux, so a test process
# grown large would be measured instead of posecli.
RUNNER = """
import sys
from posecli.cli import main
try:
    main(sys.argv[1:])
    code = 0
except SystemExit as exc:
    code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
with open("/proc/self/status") as status:
    hwm = next(int(line.split()[1]) for line in status if line.startswith("VmHWM:"))
sys.stderr.write("peak-rss %d\\n" % hwm)
sys.exit(code)
"""


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (CAP, CAP))


def run(args, cwd: Path, env: dict | None = None) -> tuple[int, str, int]:
    """``posecli args`` in a fresh interpreter -> (exit status, stderr without the peak line,
    peak resident memory in bytes)."""
    full = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", **(env or {})}
    proc = subprocess.run([sys.executable, "-c", RUNNER, *map(str, args)], cwd=cwd, env=full,
                          capture_output=True, text=True, timeout=300, preexec_fn=_cap)
    lines = proc.stderr.splitlines()
    peaks = [int(line.split()[1]) * 1024 for line in lines if line.startswith("peak-rss ")]
    assert peaks, proc.stderr[-2000:]
    rest = "\n".join(line for line in lines if not line.startswith("peak-rss "))
    return proc.returncode, rest, peaks[0]


def one_error(code: int, err: str, *needles: str) -> None:
    lines = err.splitlines()
    assert code == 1, err[-2000:]
    assert len(lines) == 1 and lines[0].startswith("posecli: error: "), err[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]


# Inputs that inflate --------------------------------------------------------------------------
def _zip_member(name: str, crc: int, body: bytes, size: int, offset: int) -> tuple[bytes, bytes]:
    raw = name.encode()
    local = struct.pack("<4sHHHHHIIIHH", b"PK\x03\x04", 20, 0, 8, 0, 0, crc, len(body), size,
                        len(raw), 0) + raw
    central = struct.pack("<4sHHHHHHIIIHHHHHII", b"PK\x01\x02", 20, 20, 0, 8, 0, 0, crc,
                          len(body), size, len(raw), 0, 0, 0, 0, 0, offset) + raw
    return local + body, central


def _deflated(data: bytes) -> bytes:
    comp = zlib.compressobj(6, zlib.DEFLATED, -15)
    return comp.compress(data) + comp.flush()


def junk_npz(path: Path, members: dict[str, bytes], inflated: int) -> Path:
    """A valid NPZ of ``members`` plus ``junk.npy``, a float64 array of zeros that inflates to
    ``inflated`` bytes (a multiple of 16 MiB) from a few MB: one deflate block of zeros after a
    full flush is the same bytes every time, so it is made once and repeated."""
    chunk = 1 << 24
    head = npy_header(((inflated - 128) // 8,), "<f8")
    assert len(head) == 128 and inflated % chunk == 0
    comp = zlib.compressobj(6, zlib.DEFLATED, -15)
    first = comp.compress(head + bytes(chunk - len(head))) + comp.flush(zlib.Z_FULL_FLUSH)
    zeros = comp.compress(bytes(chunk)) + comp.flush(zlib.Z_FULL_FLUSH)
    body = first + zeros * (inflated // chunk - 1) + comp.flush(zlib.Z_FINISH)
    crc = zlib.crc32(head + bytes(chunk - len(head)))
    for _ in range(inflated // chunk - 1):
        crc = zlib.crc32(bytes(chunk), crc)
    parts, centrals, offset = [], [], 0
    entries = [(n, zlib.crc32(d), _deflated(d), len(d)) for n, d in members.items()]
    for name, c, data, size in [*entries, ("junk.npy", crc, body, inflated)]:
        local, central = _zip_member(name, c, data, size, offset)
        parts.append(local)
        centrals.append(central)
        offset += len(local)
    directory = b"".join(centrals)
    end = struct.pack("<4sHHHHIIH", b"PK\x05\x06", 0, 0, len(centrals), len(centrals),
                      len(directory), offset, 0)
    path.write_bytes(b"".join(parts) + directory + end)
    return path


JUNK = 143 << 24  # 2.4 GB


def test_junk_member_npz_is_valid(tmp_path):
    """The builder makes a real archive: numpy reads the junk member's header and a slice of
    its data (a control for the tests below)."""
    import zipfile

    path = junk_npz(tmp_path / "m.npz", model_members(), 2 << 24)
    with zipfile.ZipFile(path) as archive:
        assert archive.testzip() is None
    loaded = np.load(path)
    assert loaded["junk"].shape == (((2 << 24) - 128) // 8,)
    np.testing.assert_array_equal(loaded["v_template"], small_arrays()["v_template"])


def test_unused_junk_member_of_a_model_is_not_inflated(tmp_path):
    path = junk_npz(tmp_path / "m.npz", model_members(), JUNK)
    (tmp_path / "spec.yaml").write_text("pose: {}\n")
    code, err, peak = run(["pose", path, "spec.yaml", "-o", "out.obj"], tmp_path)
    assert code == 0, err
    assert sum(line.startswith("v ") for line in (tmp_path / "out.obj").read_text()
               .splitlines()) == 20
    assert peak < REFUSED_PEAK, peak
    code, out_err, peak = run(["info", "--json", path], tmp_path)
    assert code == 0 and peak < REFUSED_PEAK, (out_err, peak)


def test_unused_junk_member_of_a_motion_is_not_inflated(tmp_path):
    arrays = {"poses": np.zeros((3, 72)), "trans": np.zeros((3, 3)),
              "mocap_framerate": np.array(30.0)}
    members = {f"{k}.npy": _npy(v) for k, v in arrays.items()}
    path = junk_npz(tmp_path / "walk.npz", members, JUNK)
    code, err, peak = run(["pose", "tiny", path, "-o", "o_{frame}.obj"], tmp_path)
    assert code == 0, err
    assert len(list(tmp_path.glob("o_*.obj"))) == 3
    assert peak < REFUSED_PEAK, peak


def _npy(array: np.ndarray) -> bytes:
    import io

    out = io.BytesIO()
    np.save(out, array, allow_pickle=False)
    return out.getvalue()


def _page_touching_csc(rows: int, cols: int) -> sf.NewObj:
    """A pickled csc matrix of ``rows x cols`` with one entry every 4 KB of its dense form, so
    that making it dense touches every page (100 million elements: 800 MB)."""
    step = 500
    flat = np.arange(rows * cols // step, dtype=np.int64) * step
    r, c = flat // cols, flat % cols
    order = np.lexsort((r, c))
    r, c = r[order], c[order]
    return sf.NewObj(sf.Global("scipy.sparse.csc", "csc_matrix"), {
        "_shape": (rows, cols), "format": "csc", "indices": r.astype(np.int32),
        "indptr": np.searchsorted(c, np.arange(cols + 1)).astype(np.int32),
        "data": np.ones(len(flat))})


def test_sparse_matrix_of_a_pickle_is_refused_before_it_is_dense(tmp_path):
    path = tmp_path / "m.pkl"
    path.write_bytes(sf.py2_dumps({**small_arrays(), "J_regressor": _page_touching_csc(
        10_000, 10_000)}))
    code, err, peak = run(["info", path], tmp_path)
    one_error(code, err, "J_regressor", "(10000, 10000)", "(3, 20)")
    assert peak < 200 * MB, peak  # the dense matrix alone would be 800 MB


def test_sparse_regressor_of_the_right_shape_reads_as_dense(tmp_path):
    """Control: a pickled sparse J_regressor of the model's (J, V) gives the same model as the
    dense one (repeated entries add up, as in scipy)."""
    from posecli import load_model

    arrays = small_arrays()
    dense = arrays["J_regressor"]
    (tmp_path / "d.pkl").write_bytes(sf.py2_dumps(arrays))
    (tmp_path / "s.pkl").write_bytes(sf.py2_dumps({**arrays,
                                                   "J_regressor": sf.csc_matrix(dense)}))
    np.testing.assert_array_equal(load_model(tmp_path / "s.pkl").J_regressor,
                                  load_model(tmp_path / "d.pkl").J_regressor)


# The budget refuses runs before they allocate ----------------------------------------------------
BUDGET = "POSECLI_MAX_MEMORY_BYTES"
REFUSED = {
    "timeline at --fps 1e6 into a glb": lambda t: ["pose", "tiny", WALK, "-o", "c.glb",
                                                   "--fps", "1e6"],
    "timeline at --fps 1e6 into frames": lambda t: ["pose", "tiny", WALK, "-o", "f_{frame}.obj",
                                                    "--fps", "1e6"],
    "dqs rig at --fps 10000 (a morph target per frame)": lambda t: [
        "pose", "tiny", WALK, "-o", "c.glb", "--fps", "10000", "--skinning", "dqs"],
    "two-second motion at --fps 1e6": lambda t: ["pose", "tiny", motion(
        t / "m.npz", frames=61, mocap_framerate=np.array(30.0)), "-o", "c.glb", "--fps", "1e6"],
    "BVH resampled at --fps 1e6": lambda t: ["pose", "tiny", BVH_WALK, "-o", "c.glb", "--fps",
                                             "1e6"],
    "model's own BVH resampled at --fps 1e6": lambda t: ["pose", "tiny", _tiny_bvh(t), "-o",
                                                         "c.bvh", "--fps", "1e6"],
}


def _tiny_bvh(folder: Path) -> Path:
    code, err, _ = run(["pose", "tiny", WALK, "-o", "walk.bvh"], folder)
    assert code == 0, err
    return folder / "walk.bvh"


@pytest.mark.parametrize("name", list(REFUSED))
def test_run_beyond_the_budget_is_refused_in_one_line(tmp_path, name):
    args = REFUSED[name](tmp_path)
    code, err, peak = run(args, tmp_path)
    one_error(code, err, BUDGET, "GiB", "the run needs")
    assert peak < REFUSED_PEAK, peak
    assert not [p for p in tmp_path.iterdir() if p.suffix in (".glb", ".obj", ".ply")
                or p.name == "c.bvh"]


def _needed(err: str) -> int:
    found = re.search(r"the run needs [0-9.,]+ GiB \(([0-9,]+) bytes\)", err)
    assert found, err
    return int(found[1].replace(",", ""))


GRANTED = {
    "glTF rig": ["-o", "a.glb", "--fps", "3000"],
    "BVH": ["-o", "a.bvh", "--fps", "3000"],
    "mesh per frame with joints": ["-o", "f_{frame}.ply", "--fps", "300", "--joints", "j.json"],
    "animated GIF": ["-o", "a.gif", "--fps", "60", "--size", "192x192"],
}


@pytest.mark.parametrize("name", list(GRANTED))
def test_run_within_its_budget_grows_by_no_more_than_the_budget(tmp_path, name):
    """A budget of 1 byte is refused with what the run needs; granting that (each stage asks in
    turn: the frames, then the outputs) lets it through, and its peak memory grows by no more
    than the budget over the same run of three frames. One byte less is refused."""
    args = ["pose", "tiny", WALK, *GRANTED[name]]
    small = list(args)
    small[small.index("--fps") + 1] = "1"
    code, err, base = run(small, tmp_path)
    assert code == 0, err
    budget = 1
    for _ in range(4):
        code, err, peak = run(args, tmp_path, {BUDGET: str(budget)})
        if code == 0:
            break
        one_error(code, err, BUDGET)
        budget = max(budget, _needed(err))
    assert code == 0, err
    assert peak - base <= budget, (peak - base, budget)
    code, err, _ = run(args, tmp_path, {BUDGET: str(budget - 1)})
    one_error(code, err, BUDGET)


def test_fit_beyond_the_budget_is_refused_before_solving(tmp_path):
    points = np.zeros((20_000, 24, 3))
    points[:, :, 1] = np.linspace(0, 1.6, 24)
    np.save(tmp_path / "kp.npy", points)
    code, err, peak = run(["fit", "tiny", "kp.npy", "--layout", "joints", "-o", "f.glb"],
                          tmp_path, env={BUDGET: str(256 * MB)})
    one_error(code, err, BUDGET, "kp.npy: fitting 20,000 frames of 24 keypoints")
    assert peak < REFUSED_PEAK, peak
    assert not (tmp_path / "f.glb").exists()


def test_budget_message_in_process():
    """Through click's runner: the same line, exit 1, no traceback."""
    result = CliRunner().invoke(cli, ["pose", "tiny", str(WALK), "-o", "x.glb", "--fps",
                                      "20000"], env={BUDGET: str(10 * MB)})
    assert result.exit_code == 1, result.output
    assert "POSECLI_MAX_MEMORY_BYTES" in result.output and "Traceback" not in result.output


# The environment variables --------------------------------------------------------------------
HUGE = "9" * 400
BAD_VALUES = {"400 digits": (HUGE, "at most"), "2**62 + 1": (str((1 << 62) + 1), "at most"),
              "5000 digits": ("1" + "0" * 4999, "at most"), "zero": ("0", "positive"),
              "negative": ("-5", "positive"), "text": ("lots", "positive"),
              "empty": ("", "positive"), "float": ("1e9", "positive"),
              "superscript digits": ("\u00b2\u00b3", "positive")}


@pytest.mark.parametrize("name", list(limits.DEFAULTS))
@pytest.mark.parametrize("value", list(BAD_VALUES))
def test_every_bound_refuses_bad_values_in_one_line(monkeypatch, name, value):
    raw, expected = BAD_VALUES[value]
    monkeypatch.setenv(f"POSECLI_MAX_{name}", raw)
    with pytest.raises(PosecliError) as info:
        limits.limit(name)
    message = str(info.value)
    assert message.startswith(f"POSECLI_MAX_{name}: expected a positive integer")
    assert expected in message and "\n" not in message and len(message) < 200


@pytest.mark.parametrize("name", list(limits.DEFAULTS))
def test_every_bound_takes_values_up_to_the_ceiling(monkeypatch, name):
    for raw, value in (("1", 1), ("1_000", 1000), (" 42 ", 42), (str(1 << 62), 1 << 62),
                       ("0" * 30 + "7", 7)):
        monkeypatch.setenv(f"POSECLI_MAX_{name}", raw)
        assert limits.limit(name) == value
    monkeypatch.delenv(f"POSECLI_MAX_{name}")
    assert limits.limit(name) == limits.DEFAULTS[name][0]


HUGE_RUNS = {"FILE_BYTES": ["info", BVH_WALK], "FRAMES": ["info", BVH_WALK],
             "TEXT_BYTES": ["pose", "tiny", "spec.yaml", "-o", "out.obj"],
             "MEMORY_BYTES": ["pose", "tiny", "spec.yaml", "-o", "out.obj"]}


@pytest.mark.parametrize("name", list(HUGE_RUNS))
def test_huge_bound_through_the_cli(tmp_path, name):
    """400 digits: one line naming the variable; at the ceiling itself, the run reads its
    files by size (no buffer of the bound is asked for) under a 4 GiB address space."""
    (tmp_path / "spec.yaml").write_text("pose: {}\n")
    args = HUGE_RUNS[name]
    code, err, _ = run(args, tmp_path, {f"POSECLI_MAX_{name}": HUGE})
    one_error(code, err, f"POSECLI_MAX_{name}", "at most")
    assert not (tmp_path / "out.obj").exists()
    code, err, peak = run(args, tmp_path, {f"POSECLI_MAX_{name}": str(1 << 62)})
    assert code == 0 and err == "", err
    assert peak < REFUSED_PEAK, peak


def test_timeline_need_is_its_frames_in_float64_twice():
    """The figure for a timeline alone, worked by hand: 2 s at 1e6 fps is 2,000,001 frames;
    each holds a time, 24 rotation matrices, tiny's 4 shape values and a translation in
    float64 (8 x (1 + 216 + 4 + 3) = 1,792 bytes), twice while sampling: 7,168,003,584."""
    import yaml

    from posecli import load_model
    from posecli.motion.timeline import sequence_from_spec

    doc = yaml.safe_load(WALK.read_text())
    with pytest.raises(PosecliError) as info:
        sequence_from_spec({**doc, "fps": 1e6}, load_model("tiny"), "walk.yaml")
    assert "2,000,001 frames of 24 joints" in str(info.value)
    assert "(7,168,003,584 bytes)" in str(info.value)
    assert "POSECLI_MAX_MEMORY_BYTES" in str(info.value)
