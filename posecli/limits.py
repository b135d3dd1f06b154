"""Limits on what one input may make posecli read or allocate, checked before allocating.

Every hostile input class (a header that claims terabytes, a zip bomb, a YAML alias bomb, a
timeline whose fps implies billions of frames, ``/dev/zero`` as a spec) meets one of these
bounds and gets a one-line error instead of a hang or an out-of-memory kill. The defaults are
far above real data (AMASS clips have up to ~100,000 frames; SMPL-X has 10,475 vertices and 55
joints); raise one for a big job with the environment variable ``POSECLI_MAX_<NAME>`` (for
example ``POSECLI_MAX_FRAMES=50000000``).
"""

from __future__ import annotations

import os

from posecli.errors import PosecliError

__all__ = ["CEILING", "DEFAULTS", "check", "check_memory", "limit"]

GIB = 1 << 30
MIB = 1 << 20

# name -> (default, what it bounds)
DEFAULTS: dict[str, tuple[int, str]] = {
    "FILE_BYTES": (4 * GIB, "bytes of one model or motion file"),
    "TEXT_BYTES": (64 * MIB, "bytes of one pose spec, document stream or file list"),
    "ARRAY_BYTES": (4 * GIB, "bytes of one array once read (declared shape times item size)"),
    "DECOMPRESSED_BYTES": (8 * GIB, "bytes a compressed NPZ may inflate to, in all"),
    "FRAMES": (10_000_000, "frames of one timeline or motion"),
    "VERTICES": (5_000_000, "vertices of one model"),
    "JOINTS": (10_000, "joints of one model or skeleton"),
    "NESTING": (100, "depth of nested lists and mappings in a document"),
    "YAML_NODES": (1_000_000, "nodes of one YAML or JSON document, aliases expanded"),
    "INTEGER_DIGITS": (50, "digits of an integer in a document"),
    "ARCHIVE_MEMBERS": (100_000, "members of one NPZ archive"),
    "PICKLE_OBJECTS": (1_000_000, "opcodes and memo references of one pickle"),
    "PICKLE_BYTES": (8 * GIB, "bytes of the arrays one pickle rebuilds, each reference counted"),
    "IK_ITERATIONS": (100_000, "iterations of one inverse-kinematics solve"),
    "IK_TARGETS": (10_000, "targets of one inverse-kinematics problem"),
    "INPUTS": (1_000_000, "inputs of one batch run (file list entries, stream documents)"),
    "ANIMATION_BYTES": (4 * GIB, "bytes of the frames of a GIF or WebP animation, held in "
                        "memory to encode it (frames x width x height x 3)"),
    "SHEET_THUMBNAILS": (4096, "thumbnails of one contact sheet"),
    "FBX_NODES": (20_000_000, "node records of one FBX file"),
    "FBX_KEYS": (100_000_000, "keys of the animation curves of one FBX file, in all"),
    "COR_WORK": (2_000_000_000, "vertex-triangle terms of a model's centres of rotation"),
    "MEMORY_BYTES": (2 * GIB, "bytes a run may hold at once beyond its model (the memory "
                     "budget: frames, posed meshes and joints, file and picture buffers)"),
}


# The largest value a POSECLI_MAX_* variable may take: beyond any machine's memory or disk, and
# small enough that a bound plus a little still fits the 64-bit sizes the OS and numpy take.
CEILING = 1 << 62


def limit(name: str) -> int:
    """The bound ``name`` (a key of :data:`DEFAULTS`), from ``POSECLI_MAX_<NAME>`` if set: a
    positive integer of at most :data:`CEILING`, anything else refused with one line."""
    default, _ = DEFAULTS[name]
    raw = os.environ.get(f"POSECLI_MAX_{name}")
    if raw is None:
        return default
    text = raw.strip().replace("_", "")
    digits = text.lstrip("+")
    if digits.isascii() and digits.isdigit() and len(digits.lstrip("0")) > len(str(CEILING)):
        value = CEILING + 1  # more digits than int() need be asked to convert
    else:
        try:
            value = int(text)
        except ValueError:
            value = 0
    found = repr(raw[:40]) + (f"... ({len(raw):,} characters)" if len(raw) > 40 else "")
    if value <= 0:
        raise PosecliError(f"POSECLI_MAX_{name}: expected a positive integer, found {found}")
    if value > CEILING:
        raise PosecliError(f"POSECLI_MAX_{name}: expected a positive integer of at most "
                           f"{CEILING:,} (2**62), found {found}")
    return value


def check(name: str, value: int, what: str) -> None:
    """Raise one line if ``value`` exceeds the bound ``name``; ``what`` starts the message
    (``"model.npz: key 'weights'"``)."""
    bound = limit(name)
    if value > bound:
        _, meaning = DEFAULTS[name]
        raise PosecliError(f"{what}: {value:,} exceeds the limit of {bound:,} {meaning} (set "
                           f"POSECLI_MAX_{name} to raise it)")


def check_memory(nbytes: int, what: str) -> None:
    """Raise one line if a run would hold ``nbytes`` beyond its model, more than the memory
    budget ``MEMORY_BYTES``; checked before allocating. ``what`` starts the message (the input
    and what makes the run big: ``"walk.yaml: 2,000,001 frames of 24 joints"``)."""
    bound = limit("MEMORY_BYTES")
    if nbytes > bound:
        raise PosecliError(f"{what}: the run needs {nbytes / GIB:,.2f} GiB ({nbytes:,} bytes), "
                           f"more than its memory budget of {bound / GIB:,.2f} GiB (set "
                           "POSECLI_MAX_MEMORY_BYTES to raise it)")
