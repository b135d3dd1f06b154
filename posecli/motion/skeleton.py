"""Skeletal motion without a mesh: what BVH files hold, what retargeting reads and writes.

A :class:`SkeletonMotion` is a joint tree with rest offsets and per-frame local rotations, the
common currency between motion readers (BVH, AMASS on its body, posecli timelines) and
motion writers (BVH, a body model's frames). Conventions, as everywhere in posecli: metres,
+Y up, right-handed, column vectors, rotation matrices ``(3, 3)``.

A joint's local transform is ``T(offset_j) R_j`` in its parent's frame, so at rest (all
``R_j = I``) joint ``j`` sits at the sum of the offsets from the root down to ``j``; the root
is placed by ``root_positions`` instead of its offset in every frame. World transforms follow
``G_root = [R_root | p_root]``, ``G_j = G_parent(j) [R_j | offset_j]``: the same forward
kinematics as a body model whose rest joints are the summed offsets (``J_j - J_parent(j) =
offset_j``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from posecli.errors import PosecliError
from posecli.kernels.kinematics import forward_kinematics, tree_levels

__all__ = ["SkeletonMotion", "from_body_frames"]


@dataclass(frozen=True, eq=False)
class SkeletonMotion:
    """F frames of a J-joint skeleton.

    names : (J,) str, unique;  parents : (J,) int, -1 for the one root (any order)
    offsets : (J, 3) float, metres: rest position of each joint relative to its parent, in the
        parent's frame (the root's: its rest position in the world)
    rotations : (F, J, 3, 3) float, each joint's rotation relative to its parent (I at rest)
    root_positions : (F, 3) float, metres: world position of the root joint in each frame
    fps : frames per second
    translations : (F, J, 3) float, metres, or None: per-frame local translations of joints
        that move relative to their parent (a BVH file's position channels on non-root
        joints), used instead of ``offsets`` by :meth:`world`; None when no joint does
    units : metres per unit of the BVH file it was read from, or None
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    rotations: np.ndarray
    root_positions: np.ndarray
    fps: float
    translations: np.ndarray | None = None
    units: float | None = None

    def __post_init__(self) -> None:
        j = len(self.names)
        f = self.rotations.shape[0] if self.rotations.ndim == 4 else -1
        if (self.parents.shape != (j,) or self.offsets.shape != (j, 3)
                or self.rotations.shape != (f, j, 3, 3) or self.root_positions.shape != (f, 3)):
            raise PosecliError(
                f"skeleton motion: inconsistent shapes: {j} names, parents "
                f"{self.parents.shape}, offsets {self.offsets.shape}, rotations "
                f"{self.rotations.shape}, root positions {self.root_positions.shape}")
        if self.translations is not None and self.translations.shape != (f, j, 3):
            raise PosecliError(f"skeleton motion: translations: expected shape {(f, j, 3)}, "
                               f"found {self.translations.shape}")
        if len(set(self.names)) != j:
            raise PosecliError("skeleton motion: joint names must be unique")
        tree_levels(self.parents)  # one root, no cycle

    @property
    def num_frames(self) -> int:
        return self.rotations.shape[0]

    @property
    def num_joints(self) -> int:
        return len(self.names)

    @property
    def root(self) -> int:
        return int(np.flatnonzero(self.parents < 0)[0])

    def rest_joints(self) -> np.ndarray:
        """(J, 3) world positions of the joints at rest: offsets summed down the tree."""
        return _summed(self.offsets, self.parents)

    def world(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (F, J, 3, 3) and positions (F, J, 3) of every joint in every frame."""
        rest = (np.broadcast_to(self.rest_joints(), (self.num_frames, self.num_joints, 3))
                if self.translations is None else _summed(self.translations, self.parents))
        rot, pos = forward_kinematics(self.rotations, rest, self.parents,
                                      tree_levels(self.parents))
        # forward_kinematics places the root at its rest position; move it where the frame says
        return rot, pos + (self.root_positions - rest[:, self.root])[:, None, :]

    def select(self, index) -> SkeletonMotion:
        """The frames ``index`` (a slice or an index array) of this motion."""
        return SkeletonMotion(self.names, self.parents, self.offsets, self.rotations[index],
                              self.root_positions[index], self.fps,
                              None if self.translations is None else self.translations[index],
                              self.units)


def _summed(offsets: np.ndarray, parents: np.ndarray) -> np.ndarray:
    """(..., J, 3) offsets summed from the root down the tree."""
    rest = np.zeros_like(offsets)
    for level in tree_levels(parents):
        parent = parents[level]
        rest[..., level, :] = offsets[..., level, :] + np.where(
            (parent >= 0)[:, None], rest[..., np.maximum(parent, 0), :], 0.0)
    return rest


def from_body_frames(names, parents, rest_joints: np.ndarray, rotations: np.ndarray,
                     transl: np.ndarray, fps: float) -> SkeletonMotion:
    """A body model's frames as a skeleton motion.

    rest_joints : (J, 3) shaped rest joints;  rotations : (F, J, 3, 3);  transl : (F, 3) metres
    (the model's ``transl``: the root joint lands at ``J_root + transl``).
    """
    parents = np.asarray(parents)
    rest = np.asarray(rest_joints, dtype=np.float64)
    offsets = rest - np.where((parents >= 0)[:, None], rest[np.maximum(parents, 0)], 0.0)
    root = int(np.flatnonzero(parents < 0)[0])
    return SkeletonMotion(tuple(names), parents, offsets,
                          np.asarray(rotations, dtype=np.float64),
                          rest[root] + np.asarray(transl, dtype=np.float64), float(fps))
