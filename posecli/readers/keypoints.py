"""Keypoint files: 3D joint positions over time, as pose estimators, text-to-motion models and
mocap tools give them.

- ``.npy``: ``(F, K, 3)`` or ``(F, K, 4)`` (the fourth value a confidence), or one frame
  ``(K, 3|4)``; read without pickle.
- ``.npz``: the array under ``keypoints``, ``joints``, ``positions`` or ``points`` (or its only
  array), with optional ``names`` (K strings) and ``fps`` or ``mocap_framerate``.
- ``.json``: what ``posecli pose --joints`` writes (``{"units": "m", "points": {name: [x, y,
  z]}}``), a list of such mappings (or of plain ``{name: [x, y, z]}`` mappings) one per frame,
  ``{"fps": 30, "units": "cm", "frames": [...]}``, or nested lists ``(F, K, 3|4)``.
- ``.csv``: ``frame,name,x,y,z[,c]`` rows under a header (``name,x,y,z`` for one frame).
- ``.bvh``: the world positions of its joints, named as in the file.
- ``.fbx``: likewise for a binary FBX skeleton animation (in metres and Y up already, as its
  GlobalSettings state them: ``up`` must be "y").

A missing keypoint is NaN or has confidence 0. Units (m, cm, mm) and the up axis (a Z-up file
turned to posecli's Y-up) are the caller's to give, as for motions; a JSON file's ``units``
key is honoured when the caller gives none.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.io import read_bytes, read_text
from posecli.kernels.axes import Z_UP_TO_Y_UP
from posecli.textdocs import load_json, shown

__all__ = ["KEYPOINT_SUFFIXES", "Keypoints", "UNITS", "read_keypoints"]

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
KEYPOINT_SUFFIXES = (".npy", ".npz", ".json", ".csv", ".bvh", ".fbx")
_ARRAY_KEYS = ("keypoints", "joints", "positions", "points")
_MAX_VALUE = 1e6  # metres, once scaled: anything larger is a broken file


@dataclass(frozen=True)
class Keypoints:
    """F frames of K keypoints.

    positions : (F, K, 3) float64, metres, Y up; NaN where missing
    confidence : (F, K) float64 in [0, inf), 0 where missing
    names : K names, or None when the file has none (then the layout names them)
    fps : frames per second, or None when the file does not say
    """

    positions: np.ndarray
    confidence: np.ndarray
    names: tuple[str, ...] | None
    fps: float | None
    source: str

    @property
    def num_frames(self) -> int:
        return self.positions.shape[0]


def read_keypoints(path: str, *, units: str | None = None, up: str = "y") -> Keypoints:
    """Read a keypoint file (see the module docstring); one-line errors name the file."""
    suffix = Path(path).suffix.lower()
    if suffix not in KEYPOINT_SUFFIXES:
        raise PosecliError(f"{path}: expected a keypoint file ({', '.join(KEYPOINT_SUFFIXES)}), "
                           f"found '{suffix or 'no extension'}'")
    if suffix in (".bvh", ".fbx"):  # in metres already (BVH: the reader's unit guess)
        if suffix == ".fbx" and up != "y":
            raise PosecliError(f"{path}: an FBX file states its up axis in its GlobalSettings, "
                               f"which posecli applies: expected up 'y', found {up!r}")
        data, names, fps = _skeleton(path, suffix)
        scale = 1.0
    else:
        reader = {".npy": _npy, ".npz": _npz, ".json": _json, ".csv": _csv}[suffix]
        data, names, fps, file_units = reader(path)
        scale = UNITS[units or file_units or "m"]
    return _finish(path, data, names, fps, scale, up)


def _finish(path, data, names, fps, scale, up) -> Keypoints:
    arr = np.asarray(data)
    if arr.dtype.kind not in "fiu":
        raise PosecliError(f"{path}: expected numbers, found {arr.dtype.kind!r} data "
                           f"(dtype {arr.dtype})")
    arr = arr.astype(np.float64)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or arr.shape[1] == 0:
        raise PosecliError(f"{path}: expected keypoints of shape (frames, K, 3) or (frames, K, "
                           f"4), found {shown(arr.shape)}")
    limits.check("FRAMES", arr.shape[0], f"{path}: frames")
    if arr.shape[0] == 0:
        raise PosecliError(f"{path}: expected at least one frame, found none")
    if names is not None and len(names) != arr.shape[1]:
        raise PosecliError(f"{path}: {len(names)} names for {arr.shape[1]} keypoints")
    xyz = arr[..., :3] * scale
    conf = arr[..., 3] if arr.shape[2] == 4 else np.ones(arr.shape[:2])
    if np.any(np.isinf(xyz)) or np.any(~np.isfinite(conf) & ~np.isnan(conf)):
        raise PosecliError(f"{path}: expected finite numbers (NaN for a missing keypoint), "
                           "found infinity")
    big = np.nanmax(np.abs(xyz)) if not np.all(np.isnan(xyz)) else 0.0
    if big > _MAX_VALUE:
        raise PosecliError(f"{path}: expected coordinates within {_MAX_VALUE:g} m, found "
                           f"{big:.3g} (wrong --units?)")
    if np.any(conf < 0):
        raise PosecliError(f"{path}: expected confidences of 0 or more, found "
                           f"{float(np.nanmin(conf)):.3g}")
    missing = np.isnan(xyz).any(axis=2) | np.isnan(conf) | (conf == 0)
    xyz[missing] = np.nan
    conf = np.where(missing, 0.0, conf)
    if missing.all():
        raise PosecliError(f"{path}: every keypoint is missing (NaN or confidence 0)")
    if up == "z":
        # (x, y, z) Z-up -> Y-up: p' = Z_UP_TO_Y_UP p
        xyz = xyz @ Z_UP_TO_Y_UP.T
    if fps is not None and not (math.isfinite(fps) and 0 < fps <= 10_000):
        raise PosecliError(f"{path}: expected frames per second in (0, 10000], found {fps!r}")
    return Keypoints(xyz, conf, None if names is None else tuple(names), fps, str(path))


def _npy(path):
    data = read_bytes(path, what="keypoint file")
    _check_npy_header(data, path)
    try:
        arr = np.load(io.BytesIO(data), allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise PosecliError(f"{path}: expected a .npy array, found {shown(exc, 80)}") from None
    if arr.dtype.names is not None:  # one frame as `posecli pose --joints` writes it
        if set(arr.dtype.names) != {"name", "position"} or arr.ndim != 1:
            raise PosecliError(f"{path}: expected numbers or (name, position) records, found "
                               f"fields {', '.join(arr.dtype.names)}")
        return arr["position"], [str(n) for n in arr["name"]], None, None
    return arr, None, None, None


def _check_npy_header(data: bytes, path) -> None:
    """The shape a .npy header claims, against the frame bound and the bytes that follow it,
    before anything is allocated."""
    from posecli.readers.npz import read_npy_header

    stream = io.BytesIO(data)
    shape, _, dtype = read_npy_header(stream, str(path))
    if shape:
        limits.check("FRAMES", shape[0], f"{path}: frames")
    need = math.prod(shape) * dtype.itemsize
    if need > len(data) - stream.tell():
        raise PosecliError(f"{path}: the header declares shape {shown(shape)} ({need:,} bytes), "
                           f"the file holds {len(data) - stream.tell():,}")


def _npz(path):
    from posecli.readers.npz import read_npz

    arrays = read_npz(path)
    key = next((k for k in _ARRAY_KEYS if k in arrays), None)
    if key is None:
        numeric = [k for k, v in arrays.items() if v.dtype.kind in "fiu" and v.ndim >= 2]
        if len(numeric) != 1:
            raise PosecliError(f"{path}: expected an array under one of {', '.join(_ARRAY_KEYS)}"
                               f", found keys {', '.join(sorted(arrays)) or 'none'}")
        key = numeric[0]
    names = arrays.get("names")
    if names is not None:
        if names.dtype.kind not in "US" or names.ndim != 1:
            raise PosecliError(f"{path}: names: expected strings, found dtype {names.dtype}")
        names = [str(n) for n in names]
    fps = None
    for k in ("fps", "mocap_framerate"):
        if k in arrays:
            value = arrays[k]
            if value.size != 1 or value.dtype.kind not in "fiu":
                raise PosecliError(f"{path}: {k}: expected a number, found shape "
                                   f"{shown(value.shape)}")
            fps = float(value.reshape(()))
    return arrays[key], names, fps, None


def _json(path):
    text, source = read_text(path, what="keypoint file")
    doc = load_json(text, source)
    fps = units = None
    if isinstance(doc, dict) and "frames" in doc:
        fps, units = doc.get("fps"), doc.get("units")
        doc = doc["frames"]
        if isinstance(doc, list) and doc and all(isinstance(f, dict) for f in doc):
            doc = [{"points": f} for f in doc]
    elif isinstance(doc, dict):
        units = doc.get("units")
        doc = [doc]
    if units is not None and units not in UNITS:
        raise PosecliError(f"{path}: units: expected one of {', '.join(UNITS)}, found "
                           f"{shown(units)}")
    if fps is not None and (isinstance(fps, bool) or not isinstance(fps, (int, float))):
        raise PosecliError(f"{path}: fps: expected a number, found {shown(fps)}")
    if not isinstance(doc, list) or not doc:
        raise PosecliError(f"{path}: expected a list of frames, found {type(doc).__name__}")
    limits.check("FRAMES", len(doc), f"{path}: frames")
    if all(isinstance(f, dict) for f in doc):
        frames = [f.get("points", f) if "points" in f else f for f in doc]
        frames = [{k: v for k, v in f.items() if k != "units"} for f in frames]
        names = list(frames[0])
        for i, f in enumerate(frames):
            if list(f) != names:
                raise PosecliError(f"{path}: frame {i}: expected the keypoints "
                                   f"{', '.join(names[:4])} ... of frame 0, found "
                                   f"{', '.join(map(str, list(f)[:4]))} ...")
        rows = [[_point(f[n], path, i, n) for n in names] for i, f in enumerate(frames)]
        return _rows(rows, path), names, None if fps is None else float(fps), units
    rows = [[_point(p, path, i, k) for k, p in enumerate(f)] if isinstance(f, list) else
            _bad_frame(path, i, f) for i, f in enumerate(doc)]
    return _rows(rows, path), None, None if fps is None else float(fps), units


def _bad_frame(path, i, value):
    raise PosecliError(f"{path}: frame {i}: expected a list of points or a mapping, found "
                       f"{type(value).__name__}")


def _point(value: Any, path, frame, key) -> list[float]:
    if not isinstance(value, list) or len(value) not in (3, 4) or not all(
            v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
            for v in value):
        raise PosecliError(f"{path}: frame {frame}: {key}: expected [x, y, z] or [x, y, z, "
                           f"confidence] numbers, found {shown(value)}")
    return [math.nan if v is None else float(v) for v in value]


def _rows(rows, path) -> np.ndarray:
    widths = {len(p) for f in rows for p in f}
    counts = {len(f) for f in rows}
    if len(widths) > 1 or len(counts) > 1:
        raise PosecliError(f"{path}: expected the same number of keypoints and values in every "
                           f"frame, found {sorted(counts)} keypoints and {sorted(widths)} values")
    return np.array(rows, dtype=np.float64)


def _csv(path):
    text, _ = read_text(path, what="keypoint file")
    reader = csv.reader(io.StringIO(text))
    header = [h.strip().lower() for h in next(reader, [])]
    if header[:1] == ["name"]:
        header = ["frame", *header]
        rows = (["0", *r] for r in reader)
    else:
        rows = reader
    if header[:5] != ["frame", "name", "x", "y", "z"] or len(header) > 6:
        raise PosecliError(f"{path}: line 1: expected the header frame,name,x,y,z[,c], found "
                           f"{shown(','.join(header))}")
    width = len(header) - 2
    frames: dict[int, dict[str, list[float]]] = {}
    names: list[str] = []
    for line, row in enumerate(rows, start=2):
        if not row:
            continue
        if len(row) != len(header):
            raise PosecliError(f"{path}: line {line}: expected {len(header)} values, found "
                               f"{len(row)}")
        try:
            frame = int(row[0])
            values = [float(v) if v.strip() else math.nan for v in row[2:]]
        except ValueError:
            raise PosecliError(f"{path}: line {line}: expected a frame number and numbers, "
                               f"found {shown(','.join(row))}") from None
        if not 0 <= frame < limits.limit("FRAMES"):
            raise PosecliError(f"{path}: line {line}: frame {frame} out of range")
        name = row[1]
        if name not in names:
            names.append(name)
        frames.setdefault(frame, {})[name] = values
    if not frames:
        raise PosecliError(f"{path}: expected keypoint rows, found none")
    count = max(frames) + 1
    limits.check("FRAMES", count, f"{path}: frames")
    data = np.full((count, len(names), width), math.nan)
    for f, points in frames.items():
        for n, values in points.items():
            data[f, names.index(n)] = values
    return data, names, None, None


def _skeleton(path, suffix):
    if suffix == ".bvh":
        from posecli.readers.bvh import read_bvh as read
    else:
        from posecli.readers.fbx import read_fbx as read
    motion = read(path)
    return motion.world()[1], list(motion.names), motion.fps
