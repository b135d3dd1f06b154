"""Expected values worked out by hand, not taken from the code under test: sources of half and
double size, contact detection and release with literal numbers, BVH End Sites on reading and
writing."""

from __future__ import annotations

import re

import numpy as np
import pytest
from test_retarget import MB_JOINTS

from posecli.cli import cli
from posecli.ik.contacts import detect_contacts, hold_goals
from posecli.motion.skeleton import SkeletonMotion
from posecli.readers import load_model
from posecli.readers.bvh import read_bvh, read_bvh_file
from posecli.run.inputs import Retarget, retarget_onto
from posecli.writers.bvh import export_bvh


@pytest.fixture(scope="module")
def makehuman():
    return load_model("makehuman", dtype=np.float64)


def leg_length(rest, names, chains):
    """Summed bone lengths of the legs' chains (thigh, knee, ankle), by name."""
    return sum(np.linalg.norm(rest[names.index(b)] - rest[names.index(a)])
               for chain in chains for a, b in zip(chain, chain[1:], strict=False))


MB_LEGS = [[f"{s}UpLeg", f"{s}Leg", f"{s}Foot"] for s in ("Left", "Right")]
MH_LEGS = [[f"thigh_{s}", f"calf_{s}", f"foot_{s}"] for s in "lr"]


def glide_and_jump(size: float, frames=20, travel=1.0, jump=0.2, sink=0.02) -> SkeletonMotion:
    """MB_JOINTS scaled by ``size`` (its floor at y = 0 scaled too), at rest throughout:
    standing still over the first half while sinking slowly by ``sink * size`` (a capture's
    floor is seldom flat; the last frames before the jump at that depth), then up
    ``jump * size`` from there and forward ``travel * size`` along +Z over the second half."""
    names = [n for n, _, _ in MB_JOINTS]
    world = np.array([w for _, _, w in MB_JOINTS], dtype=float) * size
    parents = np.array([-1 if p is None else names.index(p) for _, p, _ in MB_JOINTS])
    offsets = world - np.where((parents >= 0)[:, None], world[np.maximum(parents, 0)], 0)
    root = np.repeat(world[:1], frames, axis=0)
    root[frames // 2:, 2] += np.linspace(0, travel * size, frames - frames // 2)
    root[:frames // 2, 1] -= np.minimum(np.linspace(0, 1.25, frames // 2), 1) * sink * size
    root[frames // 2:, 1] += jump * size - sink * size
    return SkeletonMotion(tuple(names), parents, offsets,
                          np.broadcast_to(np.eye(3), (frames, len(names), 3, 3)).copy(), root,
                          30.0)


def without_toes(source: SkeletonMotion) -> SkeletonMotion:
    keep = [j for j, n in enumerate(source.names) if "Toe" not in n]
    index = {j: k for k, j in enumerate(keep)}
    parents = np.array([index[source.parents[j]] if source.parents[j] >= 0 else -1
                        for j in keep])
    return SkeletonMotion(tuple(source.names[j] for j in keep), parents, source.offsets[keep],
                          source.rotations[:, keep], source.root_positions, source.fps)


@pytest.mark.parametrize("toes", [True, False], ids=["toes", "feet ending at the ankle"])
@pytest.mark.parametrize("size", [0.5, 2.0])
def test_sources_of_half_and_double_size(size, toes, makehuman):
    source = glide_and_jump(size) if toes else without_toes(glide_and_jump(size))
    names_s = list(source.names)
    _, t_rest = makehuman.shape()
    # k by hand: the target's legs over the source's (MB_JOINTS' legs are 2 x (0.4 + 0.42)
    # at size 1: thigh 0.9 -> 0.5 (and 0.01 forward), shin 0.5 -> 0.08)
    legs_s = 2 * (np.hypot(0.4, 0.01) + np.hypot(0.42, 0.03)) * size
    assert np.isclose(leg_length(source.rest_joints(), names_s, MB_LEGS), legs_s)
    k = leg_length(t_rest, list(makehuman.joint_names), MH_LEGS) / legs_s
    seq, report = retarget_onto(source, makehuman, Retarget(), "scaled")
    assert f"scale {k:.3f}" in report[0]
    out = makehuman.forward(pose=seq.rotations, betas=seq.betas, transl=seq.transl)
    pelvis = out.joints[:, makehuman.joint_names.index("pelvis")]
    # the root travels k times the source's 1.0 * size forward, and rises k * 0.2 * size
    np.testing.assert_allclose(pelvis[-1, 2] - pelvis[0, 2], k * 1.0 * size, atol=1e-9)
    low = out.vertices[..., 1].min(axis=1)
    half = len(low) // 2
    np.testing.assert_allclose(pelvis[half:, 1] - pelvis[:half, 1], pelvis[half, 1]
                               - pelvis[0, 1], atol=1e-9)  # one rise, held
    # standing, the body is on the floor y = 0 however the source's floor sinks (not floating,
    # not through it), and in the air k * 0.2 * size above where it last stood
    assert np.all(np.abs(low[:half]) <= 1e-9), low[:half]
    np.testing.assert_allclose(low[half:], k * 0.2 * size, atol=1e-9)


def test_contact_detection_counts_a_foot_s_own_height_as_on_the_floor():
    # an ankle whose rest height over the floor is 0.08: at 0.09 it is on the floor; a hand
    # (lift 0) at 0.09 is not; both still
    fps = 10.0
    pos = np.zeros((5, 2, 3))
    pos[:, 0, 1] = 0.09
    pos[:, 1, 1] = 0.09
    flags = detect_contacts(pos, np.array([0.08, 0.0]), 0.0, 1.0, fps, height=0.05, speed=0.3)
    np.testing.assert_array_equal(flags, [[1, 0]] * 5)
    # and a floor at 0.5 counts from there
    flags = detect_contacts(pos + [0, 0.5, 0], np.array([0.08, 0.0]), 0.5, 1.0, fps,
                            height=0.05, speed=0.3)
    np.testing.assert_array_equal(flags, [[1, 0]] * 5)


def test_release_eases_from_the_held_position_to_the_free_one():
    # held at x = 0 over frames 0..1, free afterwards at x = 1: with a blend of 3 frames the
    # goal after the release is 1/4, 2/4, 3/4 of the way from the held to the free position
    contacts = np.array([1, 1, 0, 0, 0, 0, 0], dtype=bool)[:, None]
    pos = np.zeros((7, 1, 3))
    pos[2:, 0, 0] = 1.0
    goals, active = hold_goals(contacts, pos, blend=3)
    np.testing.assert_allclose(goals[:, 0, 0], [0, 0, 0.25, 0.5, 0.75, 1.0, 1.0])
    np.testing.assert_array_equal(active[:, 0], [1, 1, 1, 1, 1, 0, 0])


END_SITE_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 100 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Bip01 L Thigh
  {
    OFFSET 10 -10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT Bip01 L Calf
    {
      OFFSET 0 -40 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 0 -45 0
      }
    }
  }
  JOINT Bip01 Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 60 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.0333333
0 100 0 0 0 0 0 0 0 0 0 0 0 0 0
"""


def test_end_sites_are_offsets_and_names_keep_their_spaces(tmp_path, runner):
    path = tmp_path / "ends.bvh"
    path.write_text(END_SITE_BVH)
    bvh = read_bvh_file(str(path))
    assert bvh.names == ("Hips", "Bip01 L Thigh", "Bip01 L Calf", "Bip01 Spine")
    # by hand: the calf's End Site at y = 100 - 10 - 40 - 45 = 5, the spine's at 170; the
    # skeleton (joints and End Sites) 165 units tall
    result = runner.invoke(cli, ["info", str(path)])
    assert result.exit_code == 0, result.output
    assert re.search(r"height\W+165 file units", result.output), result.output


def test_end_sites_written_in_the_file_s_units_and_up_axis(tmp_path):
    names = ("Hips", "Spine")
    motion = SkeletonMotion(names, np.array([-1, 0]), np.array([[0, 1.0, 0], [0, 0.1, 0]]),
                            np.broadcast_to(np.eye(3), (1, 2, 3, 3)).copy(),
                            np.array([[0, 1.0, 0]]), 30.0)
    end = {1: np.array([0.0, 0.2, 0.05])}  # 20 cm up, 5 cm forward, metres
    cm = export_bvh(motion, scale=100.0, end_sites=end).decode()
    assert re.search(r"End Site\s*\{\s*OFFSET 0 20 5\s", cm), cm
    assert "JOINT Spine" in cm
    # Z up: up is +Z, forward (+Z in Y up) is -Y
    z_up = export_bvh(motion, scale=100.0, end_sites=end, up="z").decode()
    assert re.search(r"End Site\s*\{\s*OFFSET 0 -5 20\s", z_up), z_up
    # and read back (centimetres, Z up) the End Site's place comes back in metres, Y up
    path = tmp_path / "z.bvh"
    path.write_text(z_up)
    back = read_bvh_file(str(path))
    assert back.names == names
    np.testing.assert_allclose(back.end_sites[0][1], [0, -5, 20], atol=1e-9)
    again = read_bvh(str(path), scale=0.01, up="z")  # (the root's OFFSET is written as 0)
    np.testing.assert_allclose(again.rest_joints()[1], [0, 0.1, 0], atol=1e-9)
    np.testing.assert_allclose(again.root_positions[0], [0, 1.0, 0], atol=1e-9)


def test_without_a_mesh_the_foot_joints_stand_at_their_height(makehuman):
    # no sole given: the target's lowest foot joint stands as high over y = 0 as it does over
    # the floor under its rest mesh (makehuman's balls: their rest height over its lowest
    # vertex), and k * 0.2 * size higher in the air
    from posecli.motion.joint_maps import build_map
    from posecli.motion.retarget import plan_retarget, retarget_arrays

    source = glide_and_jump(0.5, sink=0.0)  # (and no standing frames given: a flat floor)
    v_rest, t_rest = makehuman.shape()
    t_names, s_names = list(makehuman.joint_names), list(source.names)
    t_feet = [t_names.index(n) for n in ("foot_l", "ball_l", "foot_r", "ball_r")]
    s_feet = [s_names.index(n) for n in ("LeftFoot", "LeftToeBase", "RightFoot",
                                         "RightToeBase")]
    mapping = build_map(t_names, makehuman.parents, s_names, source.parents)
    plan = plan_retarget(source.parents, source.rest_joints(), makehuman.parents, t_rest,
                         mapping, target_feet=t_feet, source_feet=s_feet,
                         target_floor=float(v_rest[:, 1].min()),
                         legs=[[t_names.index(f"{p}_{s}") for p in ("thigh", "calf", "foot")]
                               for s in "lr"])
    local, root = retarget_arrays(plan, *source.world())
    moved = SkeletonMotion(tuple(t_names), makehuman.parents, t_rest - np.where(
        (makehuman.parents >= 0)[:, None], t_rest[np.maximum(makehuman.parents, 0)], 0),
        local, root, 30.0)
    lowest = moved.world()[1][:, t_feet, 1].min(axis=1)
    stand = t_rest[t_feet, 1].min() - v_rest[:, 1].min()
    assert stand > 0.005
    k = leg_length(t_rest, t_names, MH_LEGS) / leg_length(source.rest_joints(), s_names, MB_LEGS)
    np.testing.assert_allclose(lowest[:10], stand, atol=1e-9)
    np.testing.assert_allclose(lowest[10:], stand + k * 0.2 * 0.5, atol=1e-9)
