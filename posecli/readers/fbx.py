"""Binary FBX skeleton animations -> :class:`~posecli.motion.skeleton.SkeletonMotion`.

The skeleton is the file's joints (Models of type LimbNode, Limb or Root): the largest tree of
them when there are several. Each Model's local transform is the FBX SDK's documented
product, column vectors:

``L = T Roff Rp Rpre R Rpost^-1 Rp^-1 Soff Sp S Sp^-1``

with ``T``, ``R``, ``S`` its ``Lcl Translation``, ``Lcl Rotation`` (degrees, in its
``RotationOrder``: ``XYZ`` means ``Rz Ry Rx``, X turned first) and ``Lcl Scaling`` as animated,
``Rpre``/``Rpost`` its ``PreRotation``/``PostRotation`` (always XYZ), ``Roff Rp Soff Sp`` its
offsets and pivots. As in the FBX SDK and Blender's importer, the rotation order and the
pre- and post-rotations count only when ``RotationActive`` is set. A joint's world transform
is its parents' (every Model above it, joints or not) times its own; where its
``InheritType`` is 2 (Rrs, Maya's segment scale compensation) ``S_parent^-1`` comes right after
its whole translation, so that its parent's own scaling moves it but does not scale it. Type 0
(RrSs) is read as 1 (RSrs), which differs only under a non-uniformly scaled parent. Geometric
transforms apply to a Model's own geometry and are not inherited, so they move no joint.

GlobalSettings bring that world into posecli's (metres, +Y up): lengths times
``UnitScaleFactor`` centimetres, the file's up axis (with its sign) onto +Y and its front axis
onto +Z, turning (never mirroring) the scene as Blender's importer does.

The rest pose is the Models' own properties, unanimated. Per frame, a joint's world rotation
relative to its rest orientation ``W_j = O_j(t) O_j(rest)^T`` (``O`` the orthonormal part of
the world transform) gives the local rotations ``W_parent^T W_j``, its world position the
root's position and, where a joint moves relative to its parent, the per-frame translations.
The frames are the played stack's span (``LocalStart`` to ``LocalStop``, else the keys' span) at
the file's frame rate.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.kernels.euler import axes_to_matrix
from posecli.motion.skeleton import SkeletonMotion
from posecli.readers.fbx_binary import parse_nodes
from posecli.readers.fbx_scene import (
    CHANNELS,
    Curve,
    Scene,
    frame_rate,
    frame_ticks,
    read_scene,
)

__all__ = ["FbxFile", "describe_fbx", "fbx_motion", "read_fbx", "read_fbx_file"]

_ORDERS = ("XYZ", "XZY", "YZX", "YXZ", "ZXY", "ZYX", "XYZ")  # RotationOrder 0..6 (6: spheric)
_STATIC = ("RotationOffset", "RotationPivot", "ScalingOffset", "ScalingPivot")


@dataclass(frozen=True, eq=False)
class FbxFile:
    """A file's skeleton and its evaluated frames, in the file's units and axes.

    names : (J,) joint names;  parents : (J,) int, -1 for the root
    rest : (J, 4, 4) world transforms at rest;  world : (F, J, 4, 4) per frame
    ticks : (F,) frame times;  fps : frames per second
    axes : (3, 3) the turn from the file's axes to posecli's;  metres : metres per file unit
    orders : each joint's rotation order;  channels : each joint's animated channels
    """

    scene: Scene
    names: tuple[str, ...]
    parents: np.ndarray
    rest: np.ndarray
    world: np.ndarray
    ticks: np.ndarray
    fps: float
    axes: np.ndarray
    metres: float
    orders: tuple[str, ...]
    channels: tuple[tuple[str, ...], ...]

    @property
    def source(self) -> str:
        return self.scene.source

    @property
    def num_frames(self) -> int:
        return len(self.ticks)


def read_fbx_file(path: str | Path) -> FbxFile:
    """Read and evaluate a binary FBX file's skeleton animation (one line on any defect)."""
    from posecli.io import read_bytes

    return parse_fbx(read_bytes(path, what="FBX file"), str(path))


def read_fbx(path: str | Path) -> SkeletonMotion:
    """Read a binary FBX file's skeleton animation in metres, +Y up."""
    return fbx_motion(read_fbx_file(path))


def parse_fbx(data: bytes, source: str) -> FbxFile:
    """Parse and evaluate the bytes of a binary FBX file (``source`` names it in messages)."""
    scene = read_scene(*parse_nodes(data, source), source)
    joints = _skeleton(scene)
    limits.check("JOINTS", len(joints), f"{source}: joints")
    fps = frame_rate(scene.settings)
    ticks = frame_ticks(scene.span, fps, source)
    index = {m: j for j, m in enumerate(joints)}
    parents = np.array([index.get(scene.parent.get(m), -1) for m in joints])
    chain = _with_ancestors(scene, joints)
    limits.check("ARRAY_BYTES", len(ticks) * len(chain) * 128, f"{source}: {len(ticks):,} "
                 f"frames of {len(chain):,} transforms")
    at = {m: k for k, m in enumerate(chain)}
    pick = [at[m] for m in joints]
    rest = _world(scene, chain, None)[0, pick]
    world = _world(scene, chain, ticks)[:, pick]
    names = _unique([scene.models[m][0] for m in joints])
    orders = tuple(_order(scene.models[m][2]) for m in joints)
    channels = tuple(tuple(c.split()[1][0] for c in CHANNELS if (m, c) in scene.animated)
                     for m in joints)
    metres, axes = _units_axes(scene.settings, source)
    return FbxFile(scene, names, parents, rest, world, ticks, fps, axes, metres, orders,
                   channels)


def _skeleton(scene: Scene) -> list[int]:
    """The joints of the largest tree of joints, parents before children."""
    joints = set(scene.joints())
    if not joints:
        raise PosecliError(f"{scene.source}: expected a skeleton (Models of type LimbNode), "
                           "found none")
    kids: dict[int, list[int]] = {}
    for m in (m for m in scene.models if m in joints):  # in file order
        kids.setdefault(scene.parent.get(m) if scene.parent.get(m) in joints else -1,
                        []).append(m)
    trees = []
    for root in kids.get(-1, ()):
        order, stack = [], [root]
        while stack:
            m = stack.pop()
            order.append(m)
            stack.extend(reversed(kids.get(m, ())))
        trees.append(order)
    return max(trees, key=len)


def _with_ancestors(scene: Scene, joints: list[int]) -> list[int]:
    """The joints and every Model above them, parents before children."""
    chain: list[int] = []
    seen: set[int] = set()
    for m in joints:
        line = []
        while m is not None and m not in seen:
            line.append(m)
            seen.add(m)
            m = scene.parent.get(m)
        chain.extend(reversed(line))
    return chain


def _unique(names: list[str]) -> tuple[str, ...]:
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}.{seen[n] - 1:03d}")
    return tuple(out)


def _vector(props: dict, name: str, default: float) -> np.ndarray:
    value = props.get(name)
    if isinstance(value, tuple) and len(value) >= 3 and all(
            isinstance(v, (int, float)) for v in value[:3]):
        return np.array(value[:3], dtype=np.float64)
    return np.full(3, default)


def _order(props: dict) -> str:
    order = props.get("RotationOrder", 0) if props.get("RotationActive", 0) else 0
    return _ORDERS[order] if isinstance(order, int) and 0 <= order < 7 else "XYZ"


def _euler(degrees: np.ndarray, order: str) -> np.ndarray:
    """(..., 3) degrees about X, Y, Z, turned in ``order`` (first letter first) -> (..., 3, 3)"""
    axes = tuple("XYZ".index(a) for a in reversed(order))
    return axes_to_matrix(np.radians(degrees[..., list(axes)]), axes)


def _channel(scene: Scene, model: int, name: str, ticks: np.ndarray | None,
             default: float) -> np.ndarray:
    """(F, 3) values of a channel (F = 1 at rest): the curves where animated, else the curve
    node's defaults, else the Model's property."""
    static = _vector(scene.models[model][2], name, default)
    frames = 1 if ticks is None else len(ticks)
    out = np.broadcast_to(static, (frames, 3)).copy()
    entries = scene.animated.get((model, name)) if ticks is not None else None
    for axis, entry in enumerate(entries or ()):
        if isinstance(entry, Curve):
            out[:, axis] = entry.at(ticks)
        elif isinstance(entry, (int, float)):
            out[:, axis] = entry
    return out


def _translation(v: np.ndarray) -> np.ndarray:
    m = np.broadcast_to(np.eye(4), v.shape[:-1] + (4, 4)).copy()
    m[..., :3, 3] = v
    return m


def _rotation(r: np.ndarray) -> np.ndarray:
    m = np.broadcast_to(np.eye(4), r.shape[:-2] + (4, 4)).copy()
    m[..., :3, :3] = r
    return m


def _scaling(s: np.ndarray) -> np.ndarray:
    m = np.zeros((len(s), 4, 4))
    m[:, [0, 1, 2, 3], [0, 1, 2, 3]] = np.concatenate([s, np.ones((len(s), 1))], axis=1)
    return m


def _local(scene: Scene, model: int, ticks: np.ndarray | None) -> np.ndarray:
    """(F, 4, 4) local transforms of one Model (F = 1 at rest)."""
    props = scene.models[model][2]
    t = _channel(scene, model, "Lcl Translation", ticks, 0.0)
    r = _channel(scene, model, "Lcl Rotation", ticks, 0.0)
    s = _channel(scene, model, "Lcl Scaling", ticks, 1.0)
    active = bool(props.get("RotationActive", 0))
    pre = _euler(_vector(props, "PreRotation", 0.0) * active, "XYZ")
    post = _euler(_vector(props, "PostRotation", 0.0) * active, "XYZ")
    r_off, r_piv, s_off, s_piv = (_vector(props, n, 0.0) for n in _STATIC)
    # T Roff Rp Rpre R Rpost^-1 Rp^-1 Soff Sp S Sp^-1
    rotate = _rotation(pre @ _euler(r, _order(props)) @ post.T)
    return (_translation(t + r_off + r_piv) @ rotate @ _translation(s_off + s_piv - r_piv)
            @ _scaling(s) @ _translation(-s_piv))


def _world(scene: Scene, chain: list[int], ticks: np.ndarray | None) -> np.ndarray:
    """(F, M, 4, 4) world transforms of the Models of ``chain`` (parents first).

    A Model whose InheritType is 2 (Rrs, Maya's segment scale compensation) does not inherit
    its parent's own scaling, but its translation does: the 3x3 part of its local transform
    is ``S_parent^-1`` times its own."""
    world: dict[int, np.ndarray] = {}
    for m in chain:
        up = scene.parent.get(m)
        local = _local(scene, m, ticks)
        if up is not None and scene.models[m][2].get("InheritType") == 2:
            s = _channel(scene, up, "Lcl Scaling", ticks, 1.0)
            local[:, :3, :3] *= np.divide(1.0, s, out=np.zeros_like(s), where=s != 0)[:, :, None]
        world[m] = local if up is None else world[up] @ local
    return np.stack([world[m] for m in chain], axis=1)


def _units_axes(settings: dict, source: str) -> tuple[float, np.ndarray]:
    """(metres per file unit, the turn from the file's axes to posecli's)."""
    unit = settings.get("UnitScaleFactor", 1.0)
    if not isinstance(unit, (int, float)) or not 0 < unit < 1e12:
        raise PosecliError(f"{source}: GlobalSettings: UnitScaleFactor: expected a positive "
                           f"number of centimetres, found {unit!r}")
    up, front = (settings.get(f"{k}Axis", d) for k, d in (("Up", 1), ("Front", 2)))
    up_sign, front_sign = (settings.get(f"{k}AxisSign", 1) for k in ("Up", "Front"))
    if up not in (0, 1, 2) or front not in (0, 1, 2) or up == front or up_sign not in (
            1, -1) or front_sign not in (1, -1):
        raise PosecliError(f"{source}: GlobalSettings: expected an UpAxis and a FrontAxis of "
                           f"0, 1 or 2, different, with signs 1 or -1, found {up}, {front} with "
                           f"{up_sign}, {front_sign}")
    y, z = np.eye(3)[up] * up_sign, np.eye(3)[front] * front_sign
    return float(unit) * 0.01, np.stack([np.cross(y, z), y, z])


def _orthonormal(m: np.ndarray) -> np.ndarray:
    """The rotation nearest each (..., 3, 3) matrix (its polar factor)."""
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def fbx_motion(fbx: FbxFile) -> SkeletonMotion:
    """The skeleton motion of an evaluated file, in metres and posecli's axes."""
    c = fbx.axes
    position = fbx.metres * np.einsum("ik,fjk->fji", c, fbx.world[..., :3, 3])
    rest_position = fbx.metres * fbx.rest[..., :3, 3] @ c.T
    # rotations of the joints' frames, seen in posecli's axes: C O C^T
    orient = c @ _orthonormal(fbx.world[..., :3, :3]) @ c.T
    rest_orient = c @ _orthonormal(fbx.rest[..., :3, :3]) @ c.T
    rotation = orient @ np.swapaxes(rest_orient, -1, -2)  # W_j = O_j(t) O_j(rest)^T
    parents = fbx.parents
    up = np.maximum(parents, 0)
    has = parents >= 0
    local = np.where(has[:, None, None], np.swapaxes(rotation[:, up], -1, -2) @ rotation,
                     rotation)
    offsets = rest_position - np.where(has[:, None], rest_position[up], 0.0)
    # W_parent^T (p_j - p_parent): each joint's translation in its parent's rest-aligned frame
    moved = np.einsum("fjki,fjk->fji", rotation[:, up], position - position[:, up])
    root = int(np.flatnonzero(~has)[0])
    moved[:, root] = offsets[root]
    scale = max(float(np.ptp(rest_position, axis=0).max()), 1e-9)
    translations = None
    if np.abs(moved - offsets).max() > 1e-9 * scale:
        translations = moved
    return SkeletonMotion(fbx.names, parents, offsets, local, position[:, root], fbx.fps,
                          translations=translations)


def _axis(settings: dict, which: str, default: int) -> str:
    """A GlobalSettings axis as ``"+y"``."""
    sign = "-" if settings.get(f"{which}AxisSign", 1) == -1 else "+"
    return f"{sign}{'xyz'[int(settings.get(f'{which}Axis', default))]}"


def describe_fbx(fbx: FbxFile) -> dict:
    """What ``posecli info FILE.fbx`` shows: counts, timing, the played stack, the rest
    skeleton's height, and the units and axes the file states."""
    rest = fbx.metres * fbx.rest[:, :3, 3] @ fbx.axes.T
    height = float(np.ptp(rest[:, 1]))
    return {
        "file": fbx.source,
        "version": fbx.scene.version,
        "creator": fbx.scene.creator,
        "joints": len(fbx.names),
        "frames": fbx.num_frames,
        "fps": round(fbx.fps, 6),
        "duration_s": round(fbx.num_frames / fbx.fps, 6),
        "stack": fbx.scene.stack,
        "stacks": list(fbx.scene.stacks),
        "height": f"{height:.3g} m (rest skeleton, joints, along +Y)",
        "units": f"{fbx.metres * 100:g} cm per unit (GlobalSettings UnitScaleFactor)",
        "up": f"{_axis(fbx.scene.settings, 'Up', 1)} up, "
              f"{_axis(fbx.scene.settings, 'Front', 2)} front (GlobalSettings; read as +y up, "
              "+z front)",
        "joint_names": list(fbx.names),
        "parents": fbx.parents.tolist(),
        "channels_per_joint": [list(c) for c in fbx.channels],
        "rotation_orders": list(fbx.orders),
    }
