"""BVH (Biovision hierarchy) motion files -> :class:`~posecli.motion.skeleton.SkeletonMotion`.

The grammar as public files use it: ``HIERARCHY``, one ``ROOT``, nested ``JOINT`` and
``End Site`` blocks in braces, ``OFFSET x y z``, ``CHANNELS n name...`` with any subset of
``Xposition Yposition Zposition Xrotation Yrotation Zrotation`` in any order (rotations before
positions, different orders on different joints, position channels on any joint), then
``MOTION``, ``Frames: F``, ``Frame Time: dt`` and F rows of numbers. Keywords and channel names
are case-insensitive; tabs, spaces and CRLF line ends are all fine.

Convention, that of Blender's importer (the reference reader) and bvhio: a joint's local
transform is ``T(p) R`` in its parent's frame, where ``R`` is the product of its rotation
channels in the order listed (``Zrotation Xrotation Yrotation`` means ``R = Rz(a) Rx(b)
Ry(c)``, column vectors, degrees) and ``p`` is its OFFSET with each axis that has a position
channel replaced by that channel's value. The root's world position is therefore its position
channels: MotionBuilder-style files that repeat the first frame's root position in its OFFSET
are read as Blender reads them. The rest skeleton is the OFFSETs. One exception: files in
MakeHuman 1.x's convention (position channels on every joint, near zero on the non-root ones
while their OFFSETs are not) mean the channels as amounts added to the OFFSET, and are read so
(:mod:`posecli.readers.bvh_positions`; ``posecli info`` says so in a note).

The hierarchy is parsed line by line (:mod:`posecli.readers.bvh_hierarchy`); the frame rows go
through one ``np.fromstring`` call and are only looked at line by line when that call finds
something wrong, to name the line.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.kernels.axes import Z_UP_TO_Y_UP
from posecli.kernels.euler import axes_to_matrix
from posecli.motion.skeleton import SkeletonMotion
from posecli.readers.bvh_hierarchy import (
    CHANNELS,
    COUNT,
    NUMBER,
    BvhFile,
    fail,
    parse_hierarchy,
)
from posecli.readers.bvh_positions import added_positions, local_positions, offset_note

__all__ = [
    "CHANNELS", "UNITS", "BvhFile", "bvh_motion", "describe_bvh", "guess_up", "guess_units",
    "parse_bvh",
    "read_bvh", "read_bvh_file", "skeleton_height",
]

# Units a BVH file's lengths come in, with their size in metres. "CMU" is the length unit of the
# CMU motion capture database's ASF skeletons (1/0.45 inch), which its BVH conversions keep.
UNITS = (("metres", 1.0), ("decimetres", 0.1), ("centimetres", 0.01), ("millimetres", 0.001),
         ("inches", 0.0254), ("feet", 0.3048), ("CMU units (1/0.45 inch)", 0.0254 / 0.45))
# Rest-skeleton extent along the up axis (joints and End Sites) of an adult, metres: a guessed
# unit makes the skeleton's height closest to this, in ratio.
TYPICAL_HEIGHT = 1.6

_MOTION = re.compile(rb"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE | re.IGNORECASE)


def read_bvh_file(path: str | Path) -> BvhFile:
    """Read and check a BVH file (one line naming the file and line on any defect)."""
    from posecli.io import read_bytes

    return parse_bvh(read_bytes(path, what="BVH file"), str(path))


def read_bvh(path: str | Path, *, scale: float | None = None, up: str = "y") -> SkeletonMotion:
    """Read a BVH file as a skeleton motion in metres, +Y up.

    scale : metres per file unit (None: guessed from the skeleton's height, see
    :func:`guess_units`);  up : the capture's up axis, "y" or "z" ("z" expresses the whole
    skeleton, rest offsets included, in posecli's Y-up world: ``(x, y, z) -> (x, z, -y)``)
    """
    return bvh_motion(read_bvh_file(path), scale=scale, up=up)


# Motion ---------------------------------------------------------------------------------------
def _header_value(data: bytes, pos: int, line: int, pattern: str, source: str, what: str
                  ) -> tuple[str, int, int]:
    """The value of the next non-blank line, which must match ``pattern`` -> (value, position
    after that line, its line number)."""
    while True:
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end
        text = data[pos:end].decode("latin-1").strip()
        if text or end >= len(data):
            break
        pos, line = end + 1, line + 1
    match = re.fullmatch(pattern, text, re.IGNORECASE)
    if match is None:
        raise fail(source, line, f"expected '{what}', found {text[:40]!r}" if text else
                    f"expected '{what}', found the end of the file")
    return match.group(1), end + 1, line


def _frame_rate(text: str, source: str, line: int) -> tuple[float, float]:
    if not NUMBER.match(text) or not 0 < float(text) < math.inf:
        raise fail(source, line, f"Frame Time: expected a positive number of seconds, found "
                    f"{text[:40]!r}")
    dt = float(text)
    fps = 1.0 / dt
    decimals = len(text.split(".", 1)[1]) if "." in text and "e" not in text.lower() else None
    whole = round(fps)
    if whole > 0 and decimals is not None and abs(round(1.0 / whole, decimals) - dt) < 1e-15:
        fps = float(whole)  # 0.0333333 is 1/30 as far as 7 decimals can tell
    return dt, fps


def _diagnose(text: str, first_line: int, width: int, declared: int, frames_line: int,
              source: str) -> int:
    """Name the first bad frame row; returns the number of rows when there is none."""
    rows = 0
    for offset, row in enumerate(text.split("\n")):
        parts = row.split()
        if not parts:
            continue
        line = first_line + offset
        for token in parts:
            number = NUMBER.match(token) is not None
            if not number or not math.isfinite(float(token)):  # 1e999 overflows to inf
                lowered = token.lower().lstrip("+-")
                finite = number or lowered in ("nan", "inf", "infinity")
                kind = "a finite number" if finite else "a number"
                raise fail(source, line, f"frame {rows}: expected {kind}, found {token[:40]!r}")
        if len(parts) != width:
            raise fail(source, line, f"frame {rows}: expected {width} values (the channels "
                        f"of the hierarchy), found {len(parts)}")
        rows += 1
    if rows != declared:
        raise fail(source, frames_line, f"Frames: {declared}, but the file has {rows} frame "
                    "rows")
    return rows


def parse_bvh(data: bytes, source: str) -> BvhFile:
    """Parse the bytes of a BVH file (``source`` names it in messages)."""
    if data.startswith(b"\xef\xbb\xbf"):  # a UTF-8 byte order mark
        data = data[3:]
    if b"\n" not in data:  # old Mac line ends: CR alone
        data = data.replace(b"\r", b"\n")
    motion = _MOTION.search(data)
    header = data[:motion.start()] if motion else data
    try:
        header_text = header.decode("utf-8")
    except UnicodeDecodeError:
        header_text = header.decode("latin-1")
    motion_line = header.count(b"\n") + 1
    if motion is None:
        parse_hierarchy(header_text, source, motion_line)  # names a defect there first
        raise fail(source, motion_line, "expected a MOTION section, found the end of the file")
    tree = parse_hierarchy(header_text, source, motion_line)
    channels = tree.channels
    count_text, pos, frames_line = _header_value(data, motion.end() + 1, motion_line + 1,
                                                 r"frames\s*:\s*(\S+)", source, "Frames: F")
    if not COUNT.match(count_text):
        raise fail(source, frames_line, f"Frames: expected a whole number, found "
                    f"{count_text[:40]!r}")
    declared = int(count_text[:40])
    limits.check("FRAMES", declared, f"{source}: line {frames_line}: Frames")
    if declared == 0:
        raise fail(source, frames_line, "Frames: expected at least one frame, found 0")
    time_text, pos, time_line = _header_value(data, pos, frames_line + 1,
                                              r"frame\s+time\s*:\s*(\S+)", source,
                                              "Frame Time: seconds")
    frame_time, fps = _frame_rate(time_text, source, time_line)
    width = sum(len(c) for c in channels)
    limits.check("ARRAY_BYTES", declared * max(width, 1) * 8, f"{source}: line {frames_line}: "
                 f"{declared} frames of {width} channels")
    # the frame rows as text twice (decoded, stripped), their values, and the motion they make
    # (a rotation and a translation of every joint per frame)
    limits.check_memory(2 * len(data) + declared * (width * 8 + len(tree.names) * 96),
                        f"{source}: line {frames_line}: {declared:,} frames of {width} channels")
    body = data[pos:].decode("latin-1")
    stripped = body.strip()
    first_line = time_line + 1 + body[:len(body) - len(body.lstrip())].count("\n")
    if not stripped:
        raise fail(source, frames_line, f"Frames: {declared}, but the file has no frame rows")
    try:
        with warnings.catch_warnings():  # numpy < 2 warns (and stops) where numpy 2 raises
            warnings.simplefilter("ignore", DeprecationWarning)
            values = np.fromstring(stripped, sep=" ")
    except ValueError:
        values = None
    rows = stripped.count("\n") + 1
    if (values is None or rows != declared or values.size != rows * width
            or not np.isfinite(values).all()):
        rows = _diagnose(stripped, first_line, width, declared, frames_line, source)
        if values is None or values.size != rows * width:  # pragma: no cover - numpy disagrees
            raise fail(source, first_line, "expected numbers in the frame rows")
    if width == 0:
        values = np.zeros((declared, 0))
    return BvhFile(source, tree.names, tree.parents, tree.offsets, channels, tree.end_sites,
                   tree.lines, frame_time, fps, values.reshape(declared, width))


# Units, up axis, motion -------------------------------------------------------------------------
def guess_up(bvh: BvhFile) -> tuple[str, str]:
    """The rest skeleton's up axis as ``("+y", why)``: the axis the root-to-head (else neck,
    else spine) direction points along, or the longest extent of the skeleton."""
    rest, ends = bvh.rest_points()
    lowered = [n.lower() for n in bvh.names]
    root = int(np.flatnonzero(bvh.parents < 0)[0])
    for word in ("head", "neck", "spine", "chest"):
        hits = [j for j, n in enumerate(lowered) if word in n]
        if hits:
            j = hits[0]
            direction = rest[j] - rest[root]
            if np.abs(direction).max() > 0:
                axis = int(np.argmax(np.abs(direction)))
                sign = "+" if direction[axis] > 0 else "-"
                return f"{sign}{'xyz'[axis]}", f"root to {bvh.names[j]}"
    points = np.concatenate([rest, ends])
    axis = int(np.argmax(np.ptp(points, axis=0)))
    return f"+{'xyz'[axis]}", "longest extent of the rest skeleton"


def skeleton_height(bvh: BvhFile) -> float:
    """Extent of the rest skeleton (joints and End Sites) along its up axis, file units."""
    rest, ends = bvh.rest_points()
    axis = "xyz".index(guess_up(bvh)[0][1])
    return float(np.ptp(np.concatenate([rest, ends])[:, axis]))


def guess_units(bvh: BvhFile) -> tuple[str, float]:
    """The unit among :data:`UNITS` that makes the skeleton about :data:`TYPICAL_HEIGHT` tall
    -> (name, metres per file unit); metres for a skeleton of zero height."""
    height = skeleton_height(bvh)
    if not height > 0:
        return UNITS[0]
    return min(UNITS, key=lambda unit: abs(math.log(height * unit[1] / TYPICAL_HEIGHT)))


def describe_bvh(bvh: BvhFile, *, scale: float | None = None) -> dict:
    """What ``posecli info FILE.bvh`` shows: counts, timing, the rest skeleton's height, the
    guessed (or given) units and the guessed up axis."""
    height = skeleton_height(bvh)
    unit, metres = guess_units(bvh) if scale is None else ("given by --bvh-scale", scale)
    up, why = guess_up(bvh)
    hint = ("; pose and batch turn it Y-up (--motion-up auto)" if up == "+z" else
            "" if up[1] == "y" else "; neither Y nor +Z: check the capture")
    return {
        "file": bvh.source,
        "joints": len(bvh.names),
        "end_sites": len(bvh.end_sites),
        "channels": bvh.num_channels,
        "frames": bvh.num_frames,
        "fps": round(bvh.fps, 6),
        "frame_time": bvh.frame_time,
        "duration_s": round(bvh.num_frames / bvh.fps, 6),
        "height": f"{height:.6g} file units (rest skeleton, joints and End Sites, along {up})",
        "units": (f"{unit}, {metres:.6g} m per unit: height {height * metres:.3g} m"
                  + (" (a guess; --bvh-scale sets it)" if scale is None else "")),
        "up": f"{up} (a guess: {why}){hint}",
        **offset_note(bvh),
        "joint_names": list(bvh.names),
        "parents": bvh.parents.tolist(),
        "channels_per_joint": [list(c) for c in bvh.channels],
    }


def bvh_motion(bvh: BvhFile, *, scale: float | None = None, up: str = "y") -> SkeletonMotion:
    """The skeleton motion of a parsed file, in metres (``scale`` metres per file unit, None
    to guess it) and Y-up (``up="z"`` for a Z-up capture)."""
    if up not in ("y", "z"):
        raise PosecliError(f"up: expected 'y' or 'z', found {up!r}")
    if scale is None:
        scale = guess_units(bvh)[1]
    if not 0 < scale < math.inf:
        raise PosecliError(f"scale: expected a positive number (metres per file unit), found "
                           f"{scale!r}")
    frames, count = bvh.num_frames, len(bvh.names)
    values, columns = bvh.values, bvh.columns()
    offsets = bvh.offsets * scale
    rotations = np.broadcast_to(np.eye(3), (frames, count, 3, 3)).copy()
    groups: dict[tuple[int, ...], list[int]] = {}
    for j, listed in enumerate(bvh.channels):
        axes = tuple("XYZ".index(c[0]) for c in listed if c.endswith("rotation"))
        if axes:
            groups.setdefault(axes, []).append(j)
    moved = local_positions(bvh, offsets, scale, added=bool(added_positions(bvh)))
    for axes, joints in groups.items():
        # the rotation columns of these joints, in the order listed: (F, n, len(axes))
        cols = [[columns[j] + k for k, c in enumerate(bvh.channels[j]) if c.endswith("rotation")]
                for j in joints]
        rotations[:, joints] = axes_to_matrix(np.radians(values[:, np.array(cols)]), axes)
    root = int(np.flatnonzero(bvh.parents < 0)[0])
    root_positions = moved.pop(root, np.broadcast_to(offsets[root], (frames, 3)).copy())
    translations = None
    for j, local in list(moved.items()):
        if np.all(local == local[0]):  # constant position channels: part of the offset
            offsets[j] = local[0]
            del moved[j]
    if moved:
        translations = np.broadcast_to(offsets, (frames, count, 3)).copy()
        for j, local in moved.items():
            translations[:, j] = local
    if up == "z":
        # the whole skeleton seen in the Y-up world, x' = C x: offsets C o, rotations C R C^T.
        # World positions are those of turning the root alone (C R_root, C p_root), and the
        # rest skeleton stands upright too, so it matches a Y-up body's.
        c = Z_UP_TO_Y_UP
        rotations = c @ rotations @ c.T
        offsets = offsets @ c.T
        root_positions = root_positions @ c.T
        translations = None if translations is None else translations @ c.T
    return SkeletonMotion(bvh.names, bvh.parents, offsets, rotations, root_positions, bvh.fps,
                          translations=translations, units=float(scale))
