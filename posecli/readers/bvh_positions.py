"""How a BVH file's position channels combine with its OFFSETs.

Two conventions are in the wild, told apart by the numbers (see :mod:`posecli.readers.bvh`):

- **replace** (Blender's importer, bvhio, MotionBuilder): an axis with a position channel takes
  that channel's value; the OFFSET is the rest pose only. A root whose OFFSET repeats its first
  frame's position reads right this way, and so does every file with position channels on the
  root alone.
- **add** (MakeHuman 1.x): six channels on every joint, the position channels amounts added to
  the OFFSET. Read as *replace*, every joint lands on its parent and the skeleton collapses
  onto its root. A file is read this way when the position channels of its non-root joints
  stay near zero (within :data:`NEAR_ZERO` of each joint's OFFSET length over every frame)
  while those OFFSETs do not; then every joint's channels are added, the root's too.
"""

from __future__ import annotations

import numpy as np

from posecli.readers.bvh_hierarchy import BvhFile

__all__ = ["NEAR_ZERO", "added_positions", "local_positions", "offset_note"]

# Position channels at most this fraction of their joint's OFFSET length are "near zero": an
# amount added to the OFFSET, not a position replacing it (which would put the joint within 1 %
# of a bone's length of its parent)
NEAR_ZERO = 0.01


def _position_columns(bvh: BvhFile) -> tuple[np.ndarray, np.ndarray]:
    """The columns of ``bvh.values`` that are position channels, and the joint of each."""
    owner = np.repeat(np.arange(len(bvh.names)), [len(c) for c in bvh.channels])
    is_position = np.array([c.endswith("position") for listed in bvh.channels for c in listed],
                           dtype=bool)
    columns = np.flatnonzero(is_position)
    return columns, owner[columns]


def added_positions(bvh: BvhFile) -> tuple[int, ...]:
    """The non-root joints that show the file's position channels are added to the OFFSETs
    (channels near zero, OFFSET not), or ``()`` when the file does not follow that convention
    (some non-root joint with an OFFSET has channels that move away from zero, or no non-root
    joint has both)."""
    columns, owner = _position_columns(bvh)
    keep = bvh.parents[owner] >= 0
    columns, owner = columns[keep], owner[keep]
    if not columns.size:
        return ()
    peak = np.zeros(len(bvh.names))
    np.maximum.at(peak, owner, np.abs(bvh.values[:, columns]).max(axis=0))
    length = np.linalg.norm(bvh.offsets, axis=1)
    evidence = np.zeros(len(bvh.names), dtype=bool)
    evidence[owner] = True
    evidence &= length > 0
    if not evidence.any() or np.any(peak[evidence] > NEAR_ZERO * length[evidence]):
        return ()
    return tuple(np.flatnonzero(evidence).tolist())


def local_positions(bvh: BvhFile, offsets: np.ndarray, scale: float, *, added: bool
                    ) -> dict[int, np.ndarray]:
    """joint -> (F, 3) its position in its parent's frame (metres: ``offsets`` already scaled,
    channels times ``scale``) for every joint with position channels; ``added``: the channels
    add to the OFFSET, else they replace its axes."""
    columns, owner = _position_columns(bvh)
    names = [c for listed in bvh.channels for c in listed]
    out: dict[int, np.ndarray] = {}
    for column, j in zip(columns.tolist(), owner.tolist(), strict=True):
        local = out.get(j)
        if local is None:
            local = out[j] = np.broadcast_to(offsets[j], (bvh.num_frames, 3)).copy()
        axis = "XYZ".index(names[column][0])
        amount = bvh.values[:, column] * scale
        local[:, axis] = local[:, axis] + amount if added else amount
    return out


def _listed(names: list[str]) -> str:
    return f"{len(names)} joint(s) ({', '.join(names[:3])}{' ...' if len(names) > 3 else ''})"


def offset_note(bvh: BvhFile) -> dict:
    """``{"note": ...}`` for joints that have both an OFFSET and position channels, the one
    case where BVH readers differ, saying how posecli reads them; ``{}`` when none has."""
    added = added_positions(bvh)
    if added:
        return {"note": f"{_listed([bvh.names[j] for j in added])} have position channels "
                        "that stay near zero while their OFFSETs do not (MakeHuman 1.x's "
                        "convention): posecli adds every joint's position channels to its "
                        "OFFSET, as the exporter meant (Blender's importer and bvhio put the "
                        "joints at the channels, collapsing the skeleton onto its root)"}
    columns, owner = _position_columns(bvh)
    has = np.zeros(len(bvh.names), dtype=bool)
    has[owner] = True
    both = [bvh.names[j] for j in np.flatnonzero(has & np.any(bvh.offsets != 0, axis=1))]
    if not both:
        return {}
    return {"note": f"{_listed(both)} have both an OFFSET and position channels: posecli "
                    "places them at the position channels, as Blender's importer and bvhio do "
                    "(the OFFSET is the rest pose only)"}
