"""BVH serializer: a :class:`~posecli.motion.skeleton.SkeletonMotion` -> the bytes of a BVH file.

What is written, so that every reader (Blender's importer, bvhio, pybvh, posecli) finds the same
joint positions:

- joints in depth-first order from the root, named as in the motion (names must be single
  words: no whitespace, no braces);
- the root with ``OFFSET 0 0 0`` and 6 channels, ``Xposition Yposition Zposition`` (its world
  position, so readers that add the offset and readers that replace it agree) then the
  rotations; every other joint ``OFFSET`` = its rest offset and 3 rotation channels (6 when the
  motion moves it relative to its parent: its position channels then hold its translation, which
  replaces the offset as Blender's importer and bvhio read it);
- rotations as Euler angles in degrees in one of the six Tait-Bryan orders (``ZXY`` by default:
  ``Zrotation Xrotation Yrotation``, ``R = Rz Rx Ry``), extracted so that they rebuild the same
  matrix at gimbal lock too;
- lengths times ``scale`` (metres per file unit is ``1 / scale``: 100 writes centimetres);
- an End Site under every leaf joint: the offset given, else half the joint's own bone again;
- values with 9 significant digits (``%.9g``), enough to give back float32 exactly.
"""

from __future__ import annotations

import math

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.euler import TAIT_BRYAN, matrix_to_euler
from posecli.motion.skeleton import SkeletonMotion

__all__ = ["SEQUENCE_EXPORTERS", "export_bvh", "leaf_end_sites"]

_FALLBACK_END = np.array([0.0, 0.05, 0.0])  # metres, for a leaf whose own bone has no length


def _check(motion: SkeletonMotion, order: str, scale: float, up: str) -> str:
    key = str(order).upper()
    if key not in TAIT_BRYAN:
        raise PosecliError(f"order: expected one of {', '.join(TAIT_BRYAN)}, found "
                           f"{order!r}")
    if not (isinstance(scale, (int, float)) and 0 < scale < math.inf):
        raise PosecliError(f"scale: expected a positive number (file units per metre), found "
                           f"{scale!r}")
    if up not in ("y", "z"):
        raise PosecliError(f"up: expected 'y' or 'z', found {up!r}")
    for name in motion.names:
        if not name or any(c.isspace() for c in name) or "{" in name or "}" in name:
            raise PosecliError(f"joint name {name!r}: a BVH joint name must be one word "
                               "without braces")
    return key


def _depth_first(parents: np.ndarray) -> list[tuple[int, int]]:
    """(joint, depth) in depth-first order from the root, children in index order."""
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        children.setdefault(int(p), []).append(j)
    out: list[tuple[int, int]] = []
    stack = [(j, 0) for j in reversed(children.get(-1, []))]
    while stack:
        j, depth = stack.pop()
        out.append((j, depth))
        stack.extend((c, depth + 1) for c in reversed(children.get(j, [])))
    return out


def _vec(v: np.ndarray) -> str:
    return " ".join("%.9g" % (x + 0.0) for x in v)  # + 0.0 writes -0 as 0


def leaf_end_sites(rest_joints: np.ndarray, parents: np.ndarray, vertices: np.ndarray | None
                   = None, weights: np.ndarray | None = None) -> dict[int, np.ndarray]:
    """End Site offsets (metres, in the joint's rest frame) for the leaf joints of a body.

    Each leaf's End Site continues its bone (the direction from its parent to it) as far as the
    vertices it mostly moves reach along that direction; without vertices, or where none lie
    ahead, half the bone again.

    rest_joints : (J, 3);  parents : (J,);  vertices : (V, 3) rest mesh;  weights : (V, J)
    """
    parents = np.asarray(parents)
    leaves = sorted(set(range(len(parents))) - set(parents.tolist()))
    owner = None if vertices is None or weights is None else np.argmax(weights, axis=1)
    out = {}
    for j in leaves:
        p = parents[j]
        bone = rest_joints[j] - rest_joints[p] if p >= 0 else np.zeros(3)
        length = float(np.linalg.norm(bone))
        if length == 0.0:
            out[j] = _FALLBACK_END.copy()
            continue
        direction = bone / length
        reach = 0.0
        if owner is not None:
            ahead = (vertices[owner == j] - rest_joints[j]) @ direction
            reach = float(ahead.max()) if ahead.size else 0.0
        out[j] = direction * (reach if reach > 0 else 0.5 * length)
    return out


def export_bvh(motion: SkeletonMotion, *, order: str = "ZXY", scale: float = 1.0,
               end_sites: dict[int, np.ndarray] | None = None, up: str = "y") -> bytes:
    """The BVH file of ``motion``.

    order : rotation order of every joint's channels (one of the six Tait-Bryan orders)
    scale : file units per metre (1 writes metres, 100 centimetres)
    end_sites : leaf joint -> End Site offset (3,), metres in the joint's rest frame (default:
        half the joint's bone again)
    up : "y" (posecli's frame) or "z": the whole file expressed in a Z-up frame,
        ``(x, y, z) -> (x, -z, y)``, rest skeleton included
    """
    order = _check(motion, order, scale, up)
    if end_sites is None:
        end_sites = leaf_end_sites(motion.rest_joints(), motion.parents)
    rotations = motion.rotations
    offsets = motion.offsets
    root_positions = motion.root_positions
    translations = motion.translations
    ends = dict(end_sites)
    if up == "z":
        from posecli.kernels.axes import up_axis_rotation

        c = up_axis_rotation("z")
        # the same motion seen in the Z-up frame: x' = C x, so R' = C R C^T for every joint
        rotations = c @ rotations @ c.T
        offsets = offsets @ c.T
        root_positions = root_positions @ c.T
        translations = None if translations is None else translations @ c.T
        ends = {j: c @ np.asarray(e) for j, e in ends.items()}
    moving = set()
    if translations is not None:
        moving = {j for j in range(motion.num_joints) if j != motion.root
                  and not np.all(translations[:, j] == offsets[j])}
    degrees = np.degrees(matrix_to_euler(rotations, order))  # (F, J, 3)
    rot_names = " ".join(f"{axis}rotation" for axis in order)
    lines = ["HIERARCHY"]
    columns = []
    parents_of_some = {int(p) for p in motion.parents if p >= 0}
    walk = _depth_first(motion.parents)
    for k, (j, depth) in enumerate(walk):
        pad = "\t" * depth
        lines.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {motion.names[j]}")
        lines.append(f"{pad}{{")
        offset = np.zeros(3) if depth == 0 else offsets[j] * scale
        lines.append(f"{pad}\tOFFSET {_vec(offset)}")
        if depth == 0 or j in moving:
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {rot_names}")
            position = root_positions if depth == 0 else translations[:, j]
            columns.append(position * scale)
        else:
            lines.append(f"{pad}\tCHANNELS 3 {rot_names}")
        columns.append(degrees[:, j])
        if j not in parents_of_some:
            end = np.asarray(ends.get(j, _FALLBACK_END), dtype=np.float64) * scale
            lines += [f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {_vec(end)}",
                      f"{pad}\t}}"]
        next_depth = walk[k + 1][1] if k + 1 < len(walk) else 0
        lines += [f"{pad[:len(pad) - d]}}}" for d in range(depth - next_depth + 1)]
    values = np.concatenate(columns, axis=1) + 0.0  # (F, C); + 0.0 writes -0 as 0
    frames, width = values.shape
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: %.9g" % (1.0 / motion.fps)]
    row = " ".join(["%.9g"] * width) + "\n"
    body = (row * frames) % tuple(values.ravel().tolist())
    return ("\n".join(lines) + "\n" + body).encode("ascii")


# format name -> exporter of a whole motion (not a mesh): see posecli.run.outputs
SEQUENCE_EXPORTERS = {"bvh": export_bvh}
