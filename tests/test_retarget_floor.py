"""The retargeted body stands on the floor y = 0: no vertex of the skinned mesh below it by
more than 5 mm in any frame, with every skinning method, and touching it (within 5 mm) where
the source's feet are lowest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from posecli.motion.skeleton import SkeletonMotion
from posecli.readers import load_model
from posecli.readers.bvh import read_bvh
from posecli.run.inputs import Retarget, read_input, retarget_onto

DATA = Path(__file__).resolve().parent / "data"
CLIPS = [DATA / "cmu_131_01_walk.bvh", DATA / "cmu_131_03_hop.bvh"]
MM5 = 0.005


@pytest.fixture(scope="module")
def makehuman():
    return load_model("makehuman", dtype=np.float64)


def lowest_vertex(model, seq, method):
    """(F,) the lowest vertex of the skinned mesh in each frame, metres."""
    out = model.forward(pose=seq.rotations, betas=seq.betas, transl=seq.transl,
                        skinning=method)
    return out.vertices[..., 1].min(axis=1)


def without_toes(source: SkeletonMotion) -> SkeletonMotion:
    """The same motion, its feet ending at the ankle (the toe joints dropped)."""
    keep = [j for j, n in enumerate(source.names) if "toe" not in n.lower()]
    index = {j: k for k, j in enumerate(keep)}
    parents = np.array([index[source.parents[j]] if source.parents[j] >= 0 else -1
                        for j in keep])
    return SkeletonMotion(tuple(source.names[j] for j in keep), parents, source.offsets[keep],
                          source.rotations[:, keep], source.root_positions, source.fps)


@pytest.mark.parametrize("method", ["lbs", "dqs", "cor"])
@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.stem)
def test_no_vertex_below_the_floor_and_the_feet_on_it(clip, method, makehuman):
    seq = read_input(str(clip), makehuman).seq
    low = lowest_vertex(makehuman, seq, method)
    assert low.min() >= -MM5, low.min()
    if method == "lbs":  # a linear blend lies above the lowest rigid image of its vertex
        assert low.min() >= -1e-9, low.min()
    # one foot or the other is on the ground throughout these clips: the body touches y = 0
    # in every frame, not floating above it
    assert np.all(low <= MM5), low.max()


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.stem)
def test_feet_ending_at_the_ankle_land_the_sole_on_the_floor(clip, makehuman):
    source = without_toes(read_bvh(str(clip)))
    assert not any("toe" in n.lower() for n in source.names)
    seq, _ = retarget_onto(source, makehuman, Retarget(), clip.name)
    low = lowest_vertex(makehuman, seq, "lbs")
    assert low.min() >= -MM5
    # where the source's ankles are lowest, the target's sole (not its ankle or ball joint)
    # is on the floor
    ankles = [source.names.index(n) for n in ("LeftAnkle", "RightAnkle")]
    frame = int(np.argmin(source.world()[1][:, ankles, 1].min(axis=1)))
    assert abs(low[frame]) <= MM5, low[frame]
