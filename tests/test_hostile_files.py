"""Hostile binary inputs (model files, motion files, pickles) through the real CLI.

Each case builds its input here, in a few KB (zip bombs, lying headers and pickles of shared
references are made with zipfile, struct and pickle), then runs ``posecli`` in a subprocess
with its address space capped (``RLIMIT_AS``) and a timeout as the hang detector. Every case
must give exit status 1, exactly one stderr line ``posecli: error: ...``, no traceback, no
warning, and create no file. Controls show that valid inputs just under a lowered limit
(``POSECLI_MAX_<NAME>``) still work.
"""

from __future__ import annotations

import io
import json
import os
import pickle
import resource
import struct
import subprocess
import sys
import time
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_to_arrays

import smpl_files as sf

ROOT = Path(__file__).resolve().parent.parent
MEMORY_CAP = 2 << 30  # bytes of address space for each run: a normal run needs far less
TIMEOUT = 60  # seconds: a run that takes this long hangs


def _cap_memory() -> None:  # runs in the child, before posecli starts
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_CAP, MEMORY_CAP))


def run(args: list[str], cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    full_env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1",
                **(env or {})}
    return subprocess.run([sys.executable, "-m", "posecli", *args], cwd=cwd, env=full_env,
                          capture_output=True, text=True, timeout=TIMEOUT,
                          preexec_fn=_cap_memory)


# Building blocks ---------------------------------------------------------------------------------
def small_arrays(**changes) -> dict:
    arrays = random_model_arrays(20, 3, 2, seed=1)
    arrays.update(changes)
    return {k: v for k, v in arrays.items() if v is not None}


def npy(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.save(out, array, allow_pickle=False)
    return out.getvalue()


def npy_header(shape, descr="<f8", data=b"", version=(1, 0), fortran=False) -> bytes:
    """A .npy member whose header claims ``shape`` whatever data follows."""
    out = io.BytesIO()
    header = {"descr": descr, "fortran_order": fortran, "shape": shape}
    if version == (1, 0):
        np.lib.format.write_array_header_1_0(out, header)
    else:
        np.lib.format.write_array_header_2_0(out, header)
    return out.getvalue() + data


def write_zip(path: Path, members: dict[str, bytes], method=zipfile.ZIP_DEFLATED) -> Path:
    with zipfile.ZipFile(path, "w", method) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return path


def model_members(**replace: bytes) -> dict[str, bytes]:
    """The .npy members of a small valid model, some replaced by raw member bytes."""
    members = {f"{k}.npy": npy(v) for k, v in small_arrays().items()}
    members.update({f"{k}.npy": v for k, v in replace.items()})
    return members


def flip_byte(path: Path, member: str, at: int) -> Path:
    """Change one byte of a stored member's data (its CRC then fails)."""
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo(member)
    raw = bytearray(path.read_bytes())
    names, extra = struct.unpack("<HH", raw[info.header_offset + 26:info.header_offset + 30])
    raw[info.header_offset + 30 + names + extra + at] ^= 0x40
    path.write_bytes(bytes(raw))
    return path


def declare_size(path: Path, size: int) -> Path:
    """Rewrite every member's declared uncompressed size (local and central headers)."""
    data = bytearray(path.read_bytes())
    for sig, offset in ((b"PK\x03\x04", 22), (b"PK\x01\x02", 24)):
        start = 0
        while (at := data.find(sig, start)) >= 0:
            data[at + offset:at + offset + 4] = struct.pack("<I", size)
            start = at + 4
    path.write_bytes(bytes(data))
    return path


def deflated_zeros(count: int) -> bytes:
    """A raw deflate stream of ``count`` zero bytes (about count / 1000 bytes long)."""
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    chunk = bytes(1 << 20)
    parts = [comp.compress(chunk) for _ in range(count >> 20)]
    parts.append(comp.compress(bytes(count & ((1 << 20) - 1))))
    return b"".join(parts) + comp.flush()


def bomb_zip(path: Path, key: str, header: bytes, inflated: int, declared: int) -> Path:
    """One deflated member: ``header`` then zeros inflating to ``inflated`` bytes, with
    ``declared`` as its declared uncompressed size."""
    comp = zlib.compressobj(9, zlib.DEFLATED, -15)
    body = comp.compress(header) + deflated_tail(comp, inflated - len(header))
    name = f"{key}.npy".encode()
    crc = 0
    local = struct.pack("<4sHHHHHIIIHH", b"PK\x03\x04", 20, 0, 8, 0, 0, crc, len(body),
                        declared, len(name), 0) + name
    central = struct.pack("<4sHHHHHHIIIHHHHHII", b"PK\x01\x02", 20, 20, 0, 8, 0, 0, crc,
                          len(body), declared, len(name), 0, 0, 0, 0, 0, 0) + name
    end = struct.pack("<4sHHHHIIH", b"PK\x05\x06", 0, 0, 1, 1, len(central),
                      len(local) + len(body), 0)
    path.write_bytes(local + body + central + end)
    return path


def deflated_tail(comp, count: int) -> bytes:
    chunk = bytes(1 << 20)
    parts = [comp.compress(chunk) for _ in range(count >> 20)]
    parts.append(comp.compress(bytes(count & ((1 << 20) - 1))))
    return b"".join(parts) + comp.flush()


def motion(path: Path, frames: int = 3, joints: int = 24, **changes) -> Path:
    arrays = {"poses": np.zeros((frames, 3 * joints)), "trans": np.zeros((frames, 3)),
              "betas": np.zeros(4), "mocap_framerate": np.array(30.0)}
    arrays.update(changes)
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    return path


def raw_pickle(*ops: bytes) -> bytes:
    return b"\x80\x02" + b"".join(ops) + b"."


# The cases: name -> build(folder) -> (posecli arguments, extra environment) ---------------------
def info(path):
    return ["info", str(path)]


def pose(path):
    return ["pose", str(path), "spec.yaml", "-o", "out/out.obj"]


def animate(path, *extra):
    return ["pose", "tiny", str(path), "-o", "out/o_{frame}.obj", *extra]


def _fifo(tmp, name):
    os.mkfifo(tmp / name)
    return tmp / name


def _link(tmp, name, target):
    (tmp / name).symlink_to(target)
    return tmp / name


def _sparse(tmp, name, size):
    with open(tmp / name, "wb") as handle:
        handle.truncate(size)
    return tmp / name


def _nested(depth):
    return "[" * depth + "]" * depth


def _doubling(levels):
    x = [0.0, 0.0]
    for _ in range(levels):
        x = [x, x]
    return x


def _meta(text):
    return {"metadata.npy": npy(np.array(text))}


def _family_members(**meta):
    import json

    return model_members(metadata=npy(np.array(json.dumps(meta))))


CASES = {
    # declared sizes
    "npy header claims terabytes": lambda t: (info(write_zip(t / "m.npz", model_members(
        v_template=npy_header((10**12, 3), data=bytes(64))))), {}),
    "npy header claims more than the member holds": lambda t: (pose(write_zip(t / "m.npz",
        model_members(weights=npy_header((20, 3000), data=bytes(480))))), {}),
    "npy 2.0 header claims terabytes": lambda t: (info(write_zip(t / "m.npz", model_members(
        f=npy_header((10**11, 3), "<i8", bytes(72), version=(2, 0))))), {}),
    "declared member size of terabytes": lambda t: (info(declare_size(write_zip(
        t / "m.npz", {"v_template.npy": npy(np.zeros((4, 3)))}), 0xFFFFFFFF)),
        {"POSECLI_MAX_ARRAY_BYTES": str(1 << 30)}),
    "member declaring 1.2 GB holding 6 MB": lambda t: (info(bomb_zip(
        t / "m.npz", "f", npy_header((100_000_000, 3), "<i4"), 6_000_000, 1_200_000_128)),
        {}),
    "zip bomb whose sizes lie": lambda t: (info(bomb_zip(
        t / "m.npz", "v_template", npy_header((4, 3)), 40_000_000, 224)), {}),
    "pickled member whose sizes lie": lambda t: (info(bomb_zip(
        t / "m.npz", "J_regressor", npy_header((), "|O"), 40_000_000, 300)), {}),
    "zip bomb past the decompressed bound": lambda t: (info(bomb_zip(
        t / "m.npz", "v_template", npy_header((1_000_000, 3)), 24_000_128, 24_000_128)),
        {"POSECLI_MAX_DECOMPRESSED_BYTES": "1000000"}),
    "archive claims a billion members": lambda t: (info(_many_members(t / "m.npz")), {}),
    "stored member with one byte changed": lambda t: (pose(flip_byte(write_zip(
        t / "m.npz", model_members(), zipfile.ZIP_STORED), "posedirs.npy", 200)), {}),
    "deflated member with one byte changed": lambda t: (pose(flip_byte(write_zip(
        t / "m.npz", model_members()), "v_template.npy", 130)), {}),
    "100,000 joints": lambda t: (info(write_zip(t / "m.npz", model_members(
        parents=npy(np.arange(-1, 99_999)), weights=npy_header((20, 100_000), "<f4"),
        J_regressor=npy_header((100_000, 20), "<f4")))), {}),
    "6 million vertices": lambda t: (pose(write_zip(t / "m.npz", model_members(
        v_template=npy_header((6_000_000, 3), "<f4")))), {}),
    "/dev/zero as an npz model": lambda t: (info(_link(t, "zero.npz", "/dev/zero")), {}),
    "/dev/zero as a pkl model": lambda t: (pose(_link(t, "zero.pkl", "/dev/zero")), {}),
    "FIFO as an npz model": lambda t: (info(_fifo(t, "fifo.npz")), {}),
    "FIFO as a pkl model": lambda t: (pose(_fifo(t, "fifo.pkl")), {}),
    "sparse 5 GiB npz model": lambda t: (info(_sparse(t, "big.npz", 5 << 30)), {}),
    "sparse 5 GiB pkl model": lambda t: (info(_sparse(t, "big.pkl", 5 << 30)), {}),
    "folder named like a model": lambda t: (info(_folder(t, "dir.npz")), {}),
    # pickles
    "pickle of shared references": lambda t: (info(_write(t / "m.pkl", pickle.dumps(
        {"v_template": [np.zeros(1 << 17)] * 100_000}, protocol=2))), {}),
    "pickle of doubling lists": lambda t: (info(_write(t / "m.pkl", pickle.dumps(
        {"v_template": _doubling(40)}, protocol=2))), {}),
    "pickle memo index of 2**31": lambda t: (info(_write(t / "m.pkl", raw_pickle(
        b"N", b"r" + struct.pack("<I", 1 << 31)))), {}),
    "pickle declaring 2**62 bytes": lambda t: (info(_write(t / "m.pkl", raw_pickle(
        b"\x8e" + struct.pack("<Q", 1 << 62) + b"abc"))), {}),
    "pickle with too many opcodes": lambda t: (info(_write(t / "m.pkl", pickle.dumps(
        list(range(5000)), protocol=2))), {"POSECLI_MAX_PICKLE_OBJECTS": "1000"}),
    "pickled sparse matrix of 10**12 entries": lambda t: (info(_write(t / "m.pkl", sf.py2_dumps(
        {**small_arrays(), "J_regressor": _huge_csc()}))), {}),
    "pickle with a huge protocol-0 integer": lambda t: (info(_write(
        t / "m.pkl", b"(dp0\nS'a'\nL" + b"9" * 100_000 + b"L\ns.")), {}),
    "pickle nesting 10,000 deep": lambda t: (info(_write(
        t / "m.pkl", b"\x80\x02" + b"]" * 10_000 + b"a" * 9_999 + b".")), {}),
    # wrong types and values inside valid files
    "float16 model with infinity": lambda t: (info(write_zip(t / "m.npz", model_members(
        v_template=npy(np.full((20, 3), np.inf, dtype=np.float16))))), {}),
    "float64 model beyond float32": lambda t: (pose(write_zip(t / "m.npz", model_members(
        v_template=npy(np.full((20, 3), 1e300))))), {}),
    "complex model vertices": lambda t: (info(write_zip(t / "m.npz", model_members(
        v_template=npy(np.zeros((20, 3), complex))))), {}),
    "parents of -2": lambda t: (info(write_zip(t / "m.npz", model_members(
        parents=npy(np.array([-1, -2, 1]))))), {}),
    "parents of uint64 max": lambda t: (info(write_zip(t / "m.npz", model_members(
        parents=npy(np.array([2**64 - 1, 0, 1], dtype=np.uint64))))), {}),
    "parents of 4294967294": lambda t: (info(write_zip(t / "m.npz", model_members(
        parents=npy(np.array([-1, 4294967294, 1]))))), {}),
    "malformed npy header": lambda t: (info(write_zip(t / "m.npz", model_members(
        v_template=b"\x93NUMPY\x01\x00\x20\x00{'descr': <<<garbage>>>}\n      \n"))), {}),
    "npy header an unterminated dict": lambda t: (info(write_zip(t / "m.npz", model_members(
        v_template=_unterminated_header()))), {}),
    "motion npy header an unterminated dict": lambda t: (animate(write_zip(t / "m.npz", {
        "poses.npy": _unterminated_header(), "mocap_framerate.npy": npy(np.array(30.0))})),
        {}),
    "keypoint npy header an unterminated dict": lambda t: (["fit", "tiny", str(_write(
        t / "kp.npy", _unterminated_header())), "-o", "out/f.glb"], {}),
    "keypoint npz header an unterminated dict": lambda t: (["fit", "tiny", str(write_zip(
        t / "kp.npz", {"keypoints.npy": _unterminated_header()})), "-o", "out/f.glb"], {}),
    "npy header declaring 4 GB": lambda t: (info(write_zip(t / "m.npz", model_members(
        v_template=b"\x93NUMPY\x02\x00" + struct.pack("<I", 0xFFFFFFF0) + b"{"))), {}),
    "npy version 9.9": lambda t: (info(write_zip(t / "m.npz", model_members(
        v_template=b"\x93NUMPY\x09\x09" + bytes(100)))), {}),
    "member that is not npy": lambda t: (info(write_zip(t / "m.npz", {
        **model_members(), "notes.txt": b"hello"})), {}),
    "member named twice": lambda t: (info(_twice(t / "m.npz")), {}),
    "encrypted member": lambda t: (info(_encrypted(write_zip(t / "m.npz", model_members()))),
                                   {}),
    "pickled array of shape (2**40, 2**40)": lambda t: (info(_write(
        t / "m.pkl", _huge_shape_pickle())), {}),
    "bzip2 member": lambda t: (info(write_zip(t / "m.npz", model_members(),
                                              zipfile.ZIP_BZIP2)), {}),
    "damaged deflate data": lambda t: (info(_damage(write_zip(t / "m.npz", model_members()))),
                                       {}),
    "object array in a model": lambda t: (info(_object_model(t / "m.npz")), {}),
    "metadata family is a list": lambda t: (info(write_zip(t / "m.npz", _family_members(
        family=["smpl"]))), {}),
    "metadata family with escapes": lambda t: (info(write_zip(t / "m.npz", _family_members(
        family="\x1b[31m\n" + "x" * 500))), {}),
    "shape parameters empty": lambda t: (info(write_zip(t / "m.npz", _family_members(
        shape_parameters=[]))), {}),
    "shape parameters of the wrong count": lambda t: (info(write_zip(t / "m.npz",
        _family_members(shape_parameters=[{"name": "a", "range": [0, 1]}]))), {}),
    "shape parameter range not two numbers": lambda t: (info(write_zip(t / "m.npz",
        _family_members(shape_parameters=[{"name": "a", "range": {}},
                                          {"name": "b", "range": [0]}]))), {}),
    "metadata nested 100,000 deep": lambda t: (info(write_zip(t / "m.npz", model_members(
        **_meta_member(_nested(100_000))))), {}),
    "metadata with a 100,000-digit integer": lambda t: (info(write_zip(t / "m.npz",
        model_members(**_meta_member('{"a": ' + "7" * 100_000 + "}")))), {}),
    "metadata num_shape a boolean": lambda t: (info(write_zip(t / "m.npz", _family_members(
        num_shape=True, expression_start=0, num_expression=0))), {}),
    "model key names with control characters": lambda t: (info(write_zip(t / "m.npz", {
        f"\x1b[2J\n{'k' * 300}{i}.npy": npy(np.zeros(1)) for i in range(50)})), {}),
    "motion key name with control characters": lambda t: (animate(_object_key(t / "m.npz")),
                                                           {}),
    # motion files
    "motion poses as strings": lambda t: (animate(motion(t / "m.npz", poses=np.full(
        (3, 72), "abc"))), {}),
    "motion poses as numeric strings": lambda t: (animate(motion(t / "m.npz", poses=np.full(
        (3, 72), "1.5"))), {}),
    "motion poses complex": lambda t: (animate(motion(t / "m.npz", poses=np.zeros(
        (3, 72), complex))), {}),
    "motion betas as objects": lambda t: (animate(_object_motion(t / "m.npz")), {}),
    "motion trans as booleans": lambda t: (animate(motion(t / "m.npz", trans=np.zeros(
        (3, 3), bool))), {}),
    "motion poses 1e300": lambda t: (animate(motion(t / "m.npz", poses=np.full(
        (3, 72), 1e300))), {}),
    "motion fps NaN": lambda t: (animate(motion(t / "m.npz", mocap_framerate=np.array(
        np.nan))), {}),
    "motion fps inf": lambda t: (animate(motion(t / "m.npz", mocap_framerate=np.array(
        np.inf))), {}),
    "motion fps 1e-30 resampled": lambda t: (animate(motion(t / "m.npz", mocap_framerate=
        np.array(1e-30)), "--fps", "30"), {}),
    "motion fps 0": lambda t: (animate(motion(t / "m.npz", mocap_framerate=np.array(0.0))), {}),
    "motion fps negative": lambda t: (animate(motion(t / "m.npz", mocap_framerate=np.array(
        -30.0))), {}),
    "motion fps as text": lambda t: (animate(motion(t / "m.npz", mocap_framerate=np.array(
        "30"))), {}),
    "--fps 1e9": lambda t: (animate(motion(t / "m.npz"), "--fps", "1e9"), {}),
    "--fps nan": lambda t: (animate(motion(t / "m.npz"), "--fps", "nan"), {}),
    "--fps resampling into 100 million frames": lambda t: (animate(motion(
        t / "m.npz", frames=101, mocap_framerate=np.array(1.0)), "--fps", "1000000"), {}),
    "motion header claims 10**9 frames": lambda t: (animate(write_zip(t / "m.npz", {
        "poses.npy": npy_header((10**9, 72), data=bytes(72 * 8)),
        "mocap_framerate.npy": npy(np.array(30.0))})), {}),
    "/dev/zero as a motion": lambda t: (animate(_link(t, "zero.npz", "/dev/zero")), {}),
    "FIFO as a motion": lambda t: (animate(_fifo(t, "fifo.npz")), {}),
    "motion over a lowered frame bound": lambda t: (animate(motion(t / "m.npz", frames=11)),
                                                    {"POSECLI_MAX_FRAMES": "10"}),
    "model over a lowered vertex bound": lambda t: (pose(write_zip(t / "m.npz",
        model_members())), {"POSECLI_MAX_VERTICES": "19"}),
    "pickled sparse regressor of 10**8 entries": lambda t: (info(_write(t / "m.pkl",
        sf.py2_dumps({**small_arrays(), "J_regressor": _wide_csc()}))), {}),
    "timeline at --fps 1e6": lambda t: (["pose", "tiny", str(ROOT / "configs" / "walk.yaml"),
                                         "-o", "out/c.glb", "--fps", "1000000"], {}),
    "two-second motion at --fps 1e6": lambda t: (animate(motion(t / "m.npz", frames=61),
                                                         "--fps", "1000000"), {}),
    "POSECLI_MAX_FILE_BYTES of 400 digits": lambda t: (info(_npz(t / "m.npz")),
                                                       {"POSECLI_MAX_FILE_BYTES": "9" * 400}),
    "POSECLI_MAX_TEXT_BYTES of 400 digits": lambda t: (pose("tiny"),
                                                       {"POSECLI_MAX_TEXT_BYTES": "9" * 400}),
    "model over a lowered file-size bound": lambda t: (info(_npz(t / "m.npz")),
        {"POSECLI_MAX_FILE_BYTES": str(_npz(t / "m.npz").stat().st_size - 1)}),
}


def _write(path: Path, data: bytes) -> Path:
    path.write_bytes(data)
    return path


def _folder(tmp, name):
    (tmp / name).mkdir()
    return tmp / name


def _npz(path: Path) -> Path:
    np.savez(path, **small_arrays())
    return path


def _meta_member(text):
    return {"metadata": npy(np.array(text))}


def _many_members(path: Path) -> Path:
    write_zip(path, {"v_template.npy": npy(np.zeros((4, 3)))})
    data = bytearray(path.read_bytes())
    end = data.rfind(b"PK\x05\x06")
    data[end + 8:end + 12] = struct.pack("<HH", 0xFFFF, 0xFFFF)
    # a zip64 end record claiming a billion members, as zipfile would read it
    at = end
    z64 = struct.pack("<4sQHHIIQQQQ", b"PK\x06\x06", 44, 45, 45, 0, 0, 10**9, 10**9,
                      struct.unpack("<I", data[end + 12:end + 16])[0],
                      struct.unpack("<I", data[end + 16:end + 20])[0])
    loc = struct.pack("<4sIQI", b"PK\x06\x07", 0, at, 1)
    path.write_bytes(bytes(data[:at]) + z64 + loc + bytes(data[at:]))
    return path


def _huge_csc():
    return sf.NewObj(sf.Global("scipy.sparse.csc", "csc_matrix"), {
        "_shape": (10**7, 10**5), "format": "csc", "indices": np.zeros(0, np.int32),
        "indptr": np.zeros(10**5 + 1, np.int32), "data": np.zeros(0)})


def _wide_csc():
    """A csc matrix declaring 10**8 elements (10,000 x 10,000), one entry per column."""
    cols = 10_000
    return sf.NewObj(sf.Global("scipy.sparse.csc", "csc_matrix"), {
        "_shape": (10_000, cols), "format": "csc", "indices": np.arange(cols, dtype=np.int32),
        "indptr": np.arange(cols + 1, dtype=np.int32), "data": np.ones(cols)})


def _unterminated_header() -> bytes:
    """A .npy member whose header dict is never closed (numpy's parser meets the end of the
    text inside the literal)."""
    text = b"{'descr': '<f8', 'fortran_order': False, 'shape': (20, 3"
    text += b" " * (63 - (10 + len(text)) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text + bytes(480)


def _damage(path: Path) -> Path:
    data = bytearray(path.read_bytes())
    at = data.find(b"PK\x03\x04", 1000)  # inside a later member's compressed data
    data[at - 40:at - 20] = bytes(20)
    path.write_bytes(bytes(data))
    return path


def _object_model(path: Path) -> Path:
    arrays = small_arrays()
    arrays["joint_names"] = np.array([1, "a", None], dtype=object)
    np.savez(path, **arrays)
    return path


def _twice(path: Path) -> Path:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns of the duplicate name it writes
        with zipfile.ZipFile(path, "w") as archive:
            for name, data in model_members().items():
                archive.writestr(name, data)
            archive.writestr("v_template.npy", npy(np.zeros((20, 3))))
    return path


def _encrypted(path: Path) -> Path:
    data = bytearray(path.read_bytes())
    for sig, offset in ((b"PK\x03\x04", 6), (b"PK\x01\x02", 8)):
        start = 0
        while (at := data.find(sig, start)) >= 0:
            data[at + offset] |= 1  # general purpose flag bit 0: encrypted
            start = at + 4
    path.write_bytes(bytes(data))
    return path


def _huge_shape_pickle() -> bytes:
    """A pickled empty array whose state claims shape (2**40, 2**40) (its element count wraps
    to 0 in int64)."""
    data = pickle.dumps({**small_arrays(), "v_template": np.zeros((0, 7))}, protocol=3)
    big = b"\x8a\x06" + (2**40).to_bytes(6, "little")  # LONG1 2**40
    assert data.count(b"K\x00K\x07\x86") == 1
    return data.replace(b"K\x00K\x07\x86", big + big + b"\x86")


def _object_key(path: Path) -> Path:
    """A motion without poses whose other key (an object array, left unread) has a name of
    control characters: the message that lists the keys found escapes them."""
    motion(path, poses=None)
    arrays = dict(np.load(path))
    arrays["\r\x1b[2K" + "k" * 300] = np.array([None], dtype=object)
    np.savez(path, **arrays)
    return path


def _object_motion(path: Path) -> Path:
    motion(path)
    arrays = dict(np.load(path))
    arrays["betas"] = np.array([1.0, "a", None], dtype=object)
    np.savez(path, **arrays)
    return path


# Each case runs in its own process. By default a small server imports numpy and posecli once
# and forks a child per case, which caps its address space, arms an alarm as the hang detector,
# points its stdout and stderr at files and calls posecli's entry point with the case's
# arguments: the real CLI in a fresh process, without paying the interpreter and numpy start-up
# 70 times. POSECLI_TEST_SUBPROCESS=1 runs every case as `python -m posecli` instead; the cases
# in END_TO_END always run that way.
SERVER = """
import json, os, resource, signal, sys, traceback
import numpy  # noqa: F401 - imported once, shared by the forked runs
from posecli.cli import main

cap, timeout = int(sys.argv[1]), int(sys.argv[2])
for line in sys.stdin:
    case = json.loads(line)
    pid = os.fork()
    if pid == 0:
        os.chdir(case["cwd"])
        os.environ.update(case["env"])
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
        signal.alarm(timeout)
        for fd, name in ((1, "stdout"), (2, "stderr")):
            os.dup2(os.open(case[name], os.O_WRONLY | os.O_CREAT | os.O_TRUNC), fd)
        code = 0
        try:
            main(case["args"])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (exc.code is not None)
        except BaseException:
            traceback.print_exc()
            code = 99
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    print(json.dumps(os.waitstatus_to_exitcode(status)), flush=True)
"""
END_TO_END = ("/dev/zero as a pkl model", "zip bomb whose sizes lie", "pickle of shared references",
              "--fps resampling into 100 million frames", "100,000 joints")


def _prepare(tmp_path_factory, name):
    folder = tmp_path_factory.mktemp("case")
    (folder / "out").mkdir()
    (folder / "spec.yaml").write_text("pose: {}\n")
    args, env = CASES[name](folder)
    return folder, args, env, sorted(p.name for p in folder.iterdir())


def _outcome(folder, before, returncode, stdout, stderr):
    after = sorted(p.name for p in folder.iterdir() if p.name not in ("stdout", "stderr"))
    proc = subprocess.CompletedProcess([], returncode, stdout, stderr)
    return proc, before, after, sorted(os.listdir(folder / "out"))


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Every case run once (see SERVER)."""
    prepared = {name: _prepare(tmp_path_factory, name) for name in CASES}
    everything = os.environ.get("POSECLI_TEST_SUBPROCESS") == "1"
    direct = [n for n in CASES if everything or n in END_TO_END]
    forked = [n for n in CASES if n not in direct]
    out = {}

    def one(name):
        folder, args, env, before = prepared[name]
        proc = run(args, folder, env)
        return name, _outcome(folder, before, proc.returncode, proc.stdout, proc.stderr)

    out.update(one(name) for name in direct)  # one at a time: preexec_fn is not thread-safe
    lines = []
    for name in forked:
        folder, args, env, _ = prepared[name]
        lines.append(json.dumps({"cwd": str(folder), "args": args, "env": env,
                                 "stdout": str(folder / "stdout"),
                                 "stderr": str(folder / "stderr")}))
    server = subprocess.run(
        [sys.executable, "-c", SERVER, str(MEMORY_CAP), str(TIMEOUT)], input="\n".join(lines),
        capture_output=True, text=True, timeout=TIMEOUT * 4,
        env={**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1"})
    codes = [json.loads(line) for line in server.stdout.splitlines()]
    assert len(codes) == len(forked), server.stderr[-2000:]
    for name, code in zip(forked, codes, strict=True):
        folder, _, _, before = prepared[name]
        out[name] = _outcome(folder, before, code, (folder / "stdout").read_text(),
                             (folder / "stderr").read_text())
    return out


# Option values out of range are usage errors (exit 2); everything else is bad input (exit 1).
USAGE = ("--fps 1e9", "--fps nan")


@pytest.mark.parametrize("name", list(CASES))
def test_hostile_input_gives_one_line(results, name):
    proc, before, after, out = results[name]
    lines = proc.stderr.splitlines()
    assert proc.returncode == (2 if name in USAGE else 1), (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("posecli: error: "), proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr and "Warning" not in proc.stderr
    assert len(lines[0]) < 400, lines[0]
    assert after == before and out == []
    assert proc.stdout == ""


# Controls: valid inputs at the edge of a lowered limit still work ---------------------------------
def test_model_just_under_lowered_limits_works(tmp_path):
    path = _npz(tmp_path / "m.npz")
    size = path.stat().st_size
    env = {"POSECLI_MAX_VERTICES": "20", "POSECLI_MAX_JOINTS": "3",
           "POSECLI_MAX_FILE_BYTES": str(size), "POSECLI_MAX_ARRAY_BYTES": "20000",
           "POSECLI_MAX_DECOMPRESSED_BYTES": "40000"}
    (tmp_path / "spec.yaml").write_text("pose: {}\n")
    proc = run(["pose", str(path), "spec.yaml", "-o", "out.obj"], tmp_path, env)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    lines = (tmp_path / "out.obj").read_text().splitlines()
    assert sum(line.startswith("v ") for line in lines) == 20
    for name, value in (("VERTICES", 19), ("JOINTS", 2), ("FILE_BYTES", size - 1)):
        proc = run(["info", str(path)], tmp_path, {**env, f"POSECLI_MAX_{name}": str(value)})
        assert proc.returncode == 1 and f"POSECLI_MAX_{name}" in proc.stderr, proc.stderr


def test_motion_at_the_frame_limit_and_resampled_works(tmp_path):
    path = motion(tmp_path / "walk.npz", frames=10)
    proc = run(["pose", "tiny", str(path), "-o", "o_{frame}.obj", "--fps", "60"], tmp_path,
               {"POSECLI_MAX_FRAMES": "19"})
    assert proc.returncode == 0, proc.stderr
    assert len(list(tmp_path.glob("o_*.obj"))) == 19
    proc = run(["pose", "tiny", str(path), "-o", "p_{frame}.obj", "--fps", "60"], tmp_path,
               {"POSECLI_MAX_FRAMES": "18"})
    assert proc.returncode == 1 and "POSECLI_MAX_FRAMES" in proc.stderr
    assert not list(tmp_path.glob("p_*.obj"))


def test_valid_files_still_read(tmp_path):
    """A float16 model that is finite, a compressed NPZ, a Fortran-ordered array, a pickle of
    the same model and a model piped through a FIFO all read as the original."""
    from posecli import load_model

    arrays = small_arrays()
    np.savez_compressed(tmp_path / "c.npz", **arrays)
    half = {**arrays, "v_template": arrays["v_template"].astype(np.float16),
            "J_regressor": np.asfortranarray(arrays["J_regressor"])}
    np.savez(tmp_path / "h.npz", **half)
    (tmp_path / "p.pkl").write_bytes(pickle.dumps(arrays, protocol=2))
    reference = load_model(_npz(tmp_path / "m.npz"))
    for name in ("c.npz", "p.pkl"):
        model = load_model(tmp_path / name)
        np.testing.assert_array_equal(model.v_template, reference.v_template)
        np.testing.assert_array_equal(model.J_regressor, reference.J_regressor)
    model = load_model(tmp_path / "h.npz")
    np.testing.assert_array_equal(model.v_template,
                                  arrays["v_template"].astype(np.float16).astype(np.float32))
    np.testing.assert_array_equal(model.J_regressor, reference.J_regressor)
    os.mkfifo(tmp_path / "f.npz")
    writer = subprocess.Popen(["sh", "-c", f"cat '{tmp_path / 'm.npz'}' > '{tmp_path / 'f.npz'}'"])
    time.sleep(0.5)  # the writer waits in open() for a reader (a FIFO with none reads as empty)
    try:
        proc = run(["info", "--json", str(tmp_path / "f.npz")], tmp_path)
    finally:
        writer.wait(timeout=TIMEOUT)
    assert proc.returncode == 0, proc.stderr
    assert '"vertices": 20' in proc.stdout


def test_model_round_trip_through_native_arrays(tmp_path):
    """What posecli writes, it reads back within the default limits."""
    from posecli import load_model

    model = load_model("tiny")
    np.savez(tmp_path / "t.npz", **model_to_arrays(model))
    again = load_model(tmp_path / "t.npz")
    np.testing.assert_array_equal(again.posedirs, model.posedirs)
    assert again.joint_names == model.joint_names


# Little address space: reads ask for what a file holds, not for the bound ---------------------
SMALL_CAP = 1 << 30  # 1 GiB: below one buffer of the default FILE_BYTES bound (4 GiB)


def _small_address_space() -> None:  # runs in the child, before posecli starts
    resource.setrlimit(resource.RLIMIT_AS, (SMALL_CAP, SMALL_CAP))


@pytest.mark.parametrize("env", [{}, {"POSECLI_MAX_TEXT_BYTES": str(4 << 30)}],
                         ids=["default bounds", "text bound of 4 GiB"])
def test_reads_within_one_gib_of_address_space(tmp_path, env):
    """A BVH clip, a pose spec (from a file and from standard input), an NPZ and a
    pickle model all read under ``RLIMIT_AS`` of 1 GiB."""
    arrays = small_arrays()
    np.savez(tmp_path / "m.npz", **arrays)
    (tmp_path / "m.pkl").write_bytes(pickle.dumps(arrays, protocol=2))
    clip = ROOT / "tests" / "data" / "cmu_131_01_walk.bvh"
    full_env = {**os.environ, "PYTHONPATH": str(ROOT), "OPENBLAS_NUM_THREADS": "1", **env}
    runs = [(["info", str(clip)], b"frames: 120"),
            (["info", str(tmp_path / "m.npz")], b"vertices: 20"),
            (["info", str(tmp_path / "m.pkl")], b"vertices: 20"),
            (["pose", "tiny", str(ROOT / "configs" / "wave.yaml"), "-o", "a.obj"], b""),
            (["pose", str(tmp_path / "m.npz"), "-", "-o", "b.obj"], b"")]
    for args, expected in runs:
        proc = subprocess.run([sys.executable, "-m", "posecli", *args], cwd=tmp_path,
                              env=full_env, input=b"pose: {}\n", capture_output=True,
                              timeout=TIMEOUT, preexec_fn=_small_address_space)
        assert proc.returncode == 0, (args, proc.stderr.decode()[-2000:])
        assert expected in proc.stdout
    assert (tmp_path / "a.obj").stat().st_size > 0 and (tmp_path / "b.obj").stat().st_size > 0
