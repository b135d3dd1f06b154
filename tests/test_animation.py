import numpy as np
import pytest

import posecli
from posecli.cli.app import cli
from posecli.errors import PosecliError
from posecli.kernels.axes import Z_UP_TO_Y_UP
from posecli.kernels.rotations import matrix_to_rotvec, rotvec_to_matrix, rotvec_to_quat
from posecli.motion.sequence import frame_times, parse_frames, sample_track
from posecli.motion.spec import load_document
from posecli.motion.timeline import sequence_from_spec
from posecli.readers.amass import read_motion


@pytest.fixture(scope="module")
def tiny():
    return posecli.load_model("tiny", dtype=np.float64)


def timeline(text, model):
    return sequence_from_spec(load_document(text, "anim.yaml"), model, "anim.yaml")


def test_frame_times():
    np.testing.assert_allclose(frame_times(1.0, 4), [0, 0.25, 0.5, 0.75, 1.0])
    assert len(frame_times(0.1, 30)) == 4  # 0, 1/30, 2/30, 3/30 = 0.1 (within rounding)
    assert len(frame_times(0.0, 30)) == 1


def test_each_joint_is_its_own_track(tiny):
    seq = timeline("""
fps: 10
keyframes:
  - {time: 0.0, pose: {left_knee: [0.0, 0, 0]}}
  - {time: 0.5, pose: {right_knee: [1.0, 0, 0]}}
  - {time: 1.0, pose: {left_knee: [1.0, 0, 0]}, transl: [0, 0, 1]}
""", tiny)
    lk, rk = tiny.joint_names.index("left_knee"), tiny.joint_names.index("right_knee")
    assert seq.num_frames == 11
    angles_l = matrix_to_rotvec(seq.rotations[:, lk])[:, 0]
    np.testing.assert_allclose(angles_l, np.linspace(0, 1, 11), atol=1e-12)  # keys at 0 and 1
    angles_r = matrix_to_rotvec(seq.rotations[:, rk])[:, 0]
    np.testing.assert_allclose(angles_r, 1.0, atol=1e-12)  # one key: held everywhere
    np.testing.assert_allclose(seq.transl[:, 2], 1.0)  # one transl key: held
    head = tiny.joint_names.index("head")
    np.testing.assert_array_equal(seq.rotations[:, head], np.broadcast_to(np.eye(3), (11, 3, 3)))


def test_held_before_first_key_and_linear_translation(tiny):
    seq = timeline("""
fps: 4
keyframes:
  - {time: 0.0, transl: [0, 0, 0]}
  - {time: 0.5, pose: {neck: [0, 0.4, 0]}}
  - {time: 1.0, pose: {neck: [0, 0.8, 0]}, transl: [1, 2, 3]}
""", tiny)
    neck = tiny.joint_names.index("neck")
    got = matrix_to_rotvec(seq.rotations[:, neck])[:, 1]
    np.testing.assert_allclose(got, [0.4, 0.4, 0.4, 0.6, 0.8], atol=1e-12)
    np.testing.assert_allclose(seq.transl, np.outer([0, 0.25, 0.5, 0.75, 1], [1, 2, 3]),
                               atol=1e-12)


def test_step_interpolation(tiny):
    seq = timeline("""
fps: 4
interpolation: step
keyframes:
  - {time: 0.0, pose: {neck: [0, 0.0, 0]}, betas: [0]}
  - {time: 0.5, pose: {neck: [0, 1.0, 0]}, betas: [1]}
""", tiny)
    neck = tiny.joint_names.index("neck")
    np.testing.assert_allclose(matrix_to_rotvec(seq.rotations[:, neck])[:, 1], [0, 0, 1],
                               atol=1e-12)
    np.testing.assert_allclose(seq.betas[:, 0], [0, 0, 1])


def test_slerp_track_shortest_arc():
    q0 = rotvec_to_quat([0, 0, 3.0])
    q1 = rotvec_to_quat([0, 0, -3.0])  # 0.28 rad away across pi, not 6 rad
    out = sample_track(np.array([0.0, 1.0]), np.stack([q0, q1]), np.array([0.5]), mode="slerp")
    angle = np.linalg.norm(matrix_to_rotvec(rotvec_to_matrix([0, 0, 3.0]).T @
                                            posecli.kernels.rotations.quat_to_matrix(out[0])))
    np.testing.assert_allclose(angle, np.pi - 3.0, atol=1e-12)


BAD_TIMELINES = [
    ("decreasing", "keyframes: [{time: 1, pose: {}}, {time: 0.5, pose: {}}]",
     r"keyframes\[1\].time: expected times to increase, found 0.5 after 1"),
    ("equal times", "keyframes: [{time: 1}, {time: 1}]", "expected times to increase"),
    ("empty", "keyframes: []", "keyframes: expected a non-empty list"),
    ("no time", "keyframes: [{pose: {}}]", r"keyframes\[0\].time: missing"),
    ("nan time", "keyframes: [{time: .nan}]", r"keyframes\[0\].time: expected a finite"),
    ("nan pose", "keyframes: [{time: 0, pose: {neck: [0, .nan, 0]}}]",
     r"keyframes\[0\].pose.neck\[1\]: expected a finite number"),
    ("bad fps", "fps: 0\nkeyframes: [{time: 0}]", "fps: expected frames per second in"),
    ("bad interpolation", "interpolation: cubic\nkeyframes: [{time: 0}]",
     "interpolation: expected slerp or step"),
    ("unknown keyframe key", "keyframes: [{time: 0, poses: {}}]",
     r"keyframes\[0\].poses: unknown key; did you mean pose"),
    ("negative time", "keyframes: [{time: -1}]", "expected a time >= 0"),
    ("fps without keyframes", "fps: 30\npose: {}", "fps: goes with 'keyframes'"),
]


@pytest.mark.parametrize("text,message", [c[1:] for c in BAD_TIMELINES],
                         ids=[c[0] for c in BAD_TIMELINES])
def test_bad_timelines(tiny, text, message):
    with pytest.raises(PosecliError, match=message) as info:
        timeline(text, tiny)
    assert str(info.value).startswith("anim.yaml: ")


def write_motion(path, model, frames=5, **over):
    rng = np.random.default_rng(0)
    arrays = {"poses": rng.normal(scale=0.3, size=(frames, 3 * model.num_joints)),
              "trans": rng.normal(size=(frames, 3)), "betas": np.array([0.5, -0.2]),
              "mocap_framerate": np.array(60.0), "gender": np.array("neutral")}
    arrays.update(over)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(path, **arrays)
    return arrays


def test_motion_file_round_trip(tiny, tmp_path):
    arrays = write_motion(tmp_path / "m.npz", tiny)
    seq = read_motion(tmp_path / "m.npz", tiny)
    assert seq.num_frames == 5 and seq.fps == 60
    np.testing.assert_allclose(seq.rotations, rotvec_to_matrix(arrays["poses"].reshape(5, 24, 3)))
    np.testing.assert_allclose(seq.betas[:, :2], [[0.5, -0.2]] * 5)
    half = read_motion(tmp_path / "m.npz", tiny, fps=30)
    assert half.num_frames == 3
    np.testing.assert_allclose(half.rotations, seq.rotations[::2], atol=1e-12)
    np.testing.assert_allclose(half.transl, seq.transl[::2], atol=1e-12)
    picked = read_motion(tmp_path / "m.npz", tiny, frames=parse_frames("1:4:2"))
    np.testing.assert_allclose(picked.transl, seq.transl[1:4:2])


def test_motion_z_up_conversion_rotates_the_posed_body(tiny, tmp_path):
    write_motion(tmp_path / "m.npz", tiny)
    z = read_motion(tmp_path / "m.npz", tiny)
    y = read_motion(tmp_path / "m.npz", tiny, up="z")
    vz = tiny.forward(pose=z.rotations, betas=z.betas, transl=z.transl).vertices
    vy = tiny.forward(pose=y.rotations, betas=y.betas, transl=y.transl).vertices
    np.testing.assert_allclose(vy, vz @ Z_UP_TO_Y_UP.T, atol=1e-10)


BAD_MOTIONS = [
    ("no poses", {"poses": None}, "missing key 'poses'"),
    ("wrong layout", {"poses": np.zeros((5, 156))},
     "156 values per frame do not fit model 'tiny' with 24 joints"),
    ("mismatched trans", {"trans": np.zeros((4, 3))},
     r"key 'trans': expected shape \(5, 3\) to match 'poses', found \(4, 3\)"),
    ("too many betas", {"betas": np.zeros(16)}, "16 values, but model 'tiny' has 4"),
    ("no frame rate", {"mocap_framerate": None}, "missing key 'mocap_framerate'"),
    ("nan", {"trans": np.full((5, 3), np.nan)}, "key 'trans': expected finite values"),
]


@pytest.mark.parametrize("over,message", [c[1:] for c in BAD_MOTIONS],
                         ids=[c[0] for c in BAD_MOTIONS])
def test_bad_motion_files(tiny, tmp_path, over, message):
    write_motion(tmp_path / "m.npz", tiny, **over)
    with pytest.raises(PosecliError, match=message):
        read_motion(tmp_path / "m.npz", tiny)


@pytest.mark.parametrize("text", ["1:2:0", "a:b", "1:2:3:4"])
def test_bad_frame_ranges(text):
    with pytest.raises(PosecliError, match="--frames"):
        parse_frames(text)


def test_cli_frame_files_match_forward(runner, tmp_path):
    import trimesh

    spec = tmp_path / "walk.yaml"
    spec.write_text("fps: 4\nkeyframes:\n  - {time: 0, pose: {left_knee: [0, 0, 0]}}\n"
                    "  - {time: 0.5, pose: {left_knee: [1.2, 0, 0]}, transl: [0, 0, 0.3]}\n")
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o",
                                 str(tmp_path / "f_{frame:02d}.ply"), "--joints",
                                 str(tmp_path / "j_{frame}.json")])
    assert result.exit_code == 0, result.output
    names = sorted(p.name for p in tmp_path.glob("f_*.ply"))
    assert names == ["f_00.ply", "f_01.ply", "f_02.ply"]
    model = posecli.load_model("tiny")
    seq = timeline(spec.read_text(), model)
    expected = model.forward(pose=seq.rotations.astype(np.float32), betas=seq.betas,
                             transl=seq.transl).vertices
    for k, name in enumerate(names):
        mesh = trimesh.load(tmp_path / name, process=False)
        np.testing.assert_allclose(mesh.vertices, expected[k], atol=0)
    import json

    points = json.loads((tmp_path / "j_2.json").read_text())["points"]
    joints = model.forward(pose=seq.rotations.astype(np.float32), betas=seq.betas,
                           transl=seq.transl).joints[2]
    np.testing.assert_allclose([points[n] for n in model.joint_names], joints, atol=1e-6)


def test_cli_sequence_without_template_is_an_error(runner, tmp_path):
    spec = tmp_path / "walk.yaml"
    spec.write_text("keyframes: [{time: 0}, {time: 1}]")
    result = runner.invoke(cli, ["pose", "tiny", str(spec), "-o", str(tmp_path / "x.obj")])
    assert result.exit_code == 1 and "31 frames need '{frame}'" in result.stderr
    assert not list(tmp_path.glob("*.obj"))
