"""What writing a sequence holds at once, checked against the memory budget before anything is
posed or written.

Frames are posed in chunks (:data:`~posecli.motion.sequence.FRAME_CHUNK` frames), so mesh files
cost only their chunk (:func:`posing_bytes`); what grows with the frame count is what an output
keeps for the whole run: the posed joints (for ``--joints`` and the report), a glTF's animation
buffer, a BVH's text, an animation's pictures. Each term below is an upper estimate in bytes
per frame, on top of the sequence itself (:func:`~posecli.motion.sequence.sequence_bytes`);
their sum for the run is checked against ``MEMORY_BYTES`` (:func:`posecli.limits.check_memory`).
"""

from __future__ import annotations

from posecli import limits
from posecli.model.body import BodyModel
from posecli.motion.sequence import FRAME_CHUNK, Sequence, sequence_bytes
from posecli.writers.images import IMAGE_FORMATS, picture_options

__all__ = ["check_output_memory", "output_bytes", "output_cost", "output_frame_bytes",
           "posing_bytes"]

# Bytes per vertex of one posed frame while it is computed, at most: float64 shaped, posed and
# skinned vertices, per-vertex blended 4 x 4 transforms, normals (about 24 float64 values).
POSED_VERTEX = 192

# Bytes of a number written as text (a BVH channel, a joints file coordinate), with its
# separator, at most; and of a frame's file name with its checks (resolved path, dict entry).
TEXT_NUMBER = 32
FRAME_NAME = 512
# Keypoints a joints file may hold beyond the model's joints (SMPL-X appends 127 to its 55).
EXTRA_KEYPOINTS = 128


def _points(model: BodyModel, keypoints: str, joints_file: bool) -> int:
    """The posed points kept per frame (twice: gathered, then joined) and their text."""
    count = model.num_joints + (0 if keypoints == "joints" else EXTRA_KEYPOINTS)
    held = 2 * count * 3 * model.dtype.itemsize
    return held + (count * 3 * TEXT_NUMBER if joints_file else 0)


def _rig(model: BodyModel, plan, frames: int) -> int:
    """A glTF rig: float64 rotations (copied, checked, multiplied), quaternions in float64 and
    float32, the root's translation, corrective weights, the binary buffer and its copy in the
    file. Skinning other than lbs rides on one morph target per frame: its offsets (V, 3) in
    float64 and twice in float32, and one-hot weights of every frame for every target (F, F)
    in float64 and twice in float32."""
    from posecli.model.skinning import check_method

    j = model.num_joints
    p = model.num_pose_correctives if plan.correctives else 0
    buffer = j * 16 + 16 + p * 4
    total = j * 72 * 4 + j * 32 + j * 24 + p * 8 * 2 + 2 * buffer
    if check_method(plan.skinning or model.default_skinning) != "lbs":
        total += model.num_vertices * 3 * (8 + 2 * 4) + frames * (8 + 2 * 4)
    return total


def _motion(model: BodyModel) -> int:
    """A BVH: the skeleton motion's rotations, positions and Euler angles, its text and
    bytes, and the joints' world rotations and positions."""
    j = model.num_joints
    return j * 72 + j * 24 + j * 24 + 2 * (3 * j + 3) * TEXT_NUMBER + j * 96


def _pictures(plan) -> int:
    """Pictures: an animated GIF or WebP holds every frame (RGB, its palette version, the
    encoded file); stills and MP4 are encoded as they come."""
    if plan.per_frame or plan.fmt not in ("gif", "webp"):
        return 0
    render = picture_options(plan)
    return render.width * render.height * 5


def pictures_count(plan, seq: Sequence) -> int:
    """The pictures a run draws: a single pose drawn as a turntable makes several."""
    from posecli.render.options import TURNTABLE_FRAMES

    if seq.num_frames == 1 and picture_options(plan).turntable:
        return TURNTABLE_FRAMES
    return seq.num_frames


def posing_bytes(model: BodyModel, frames: int) -> int:
    """What posing holds for its chunk of frames (whatever the run's length)."""
    return min(frames, FRAME_CHUNK) * model.num_vertices * POSED_VERTEX


def output_frame_bytes(model: BodyModel, plan, frames: int, *, rig: bool,
                       joints_file: bool) -> int:
    """Bytes per frame the outputs of ``plan`` keep for the whole run of ``frames`` frames (see
    the module)."""
    total = _points(model, plan.keypoints, joints_file) + FRAME_NAME
    if rig:
        total += _rig(model, plan, frames)
    elif plan.fmt == "bvh":
        total += _motion(model)
    elif plan.fmt in IMAGE_FORMATS:
        total += _pictures(plan)
    return total


def output_bytes(model: BodyModel, plan, frames: int, *, rig: bool, joints_file: bool) -> int:
    """Bytes the outputs of ``plan`` hold for a run of ``frames`` frames: posing's chunk and
    what they keep per frame."""
    per_frame = output_frame_bytes(model, plan, frames, rig=rig, joints_file=joints_file)
    return posing_bytes(model, frames) + frames * per_frame


def output_cost(model: BodyModel, plan, joints_file: str | None):
    """``frames -> bytes`` the outputs of ``plan`` will hold, for
    :func:`posecli.motion.sequence.outputs_cost` before the input is read (a glTF output of
    several frames is a rig, as are glTF, USD and FBX files)."""
    from posecli.writers import SKINNED_FORMATS

    rig = plan.fmt in SKINNED_FORMATS and not plan.per_frame

    def cost(frames: int) -> int:
        return output_bytes(model, plan, frames, rig=rig, joints_file=bool(joints_file))

    return cost


def check_output_memory(model: BodyModel, seq: Sequence, plan, source: str, *, rig: bool,
                        joints_file: bool) -> None:
    """Refuse with one line a run whose sequence and outputs would hold more than the memory
    budget."""
    count = pictures_count(plan, seq) if plan.fmt in IMAGE_FORMATS else seq.num_frames
    need = (sequence_bytes(seq.num_frames, model.num_joints, model.num_betas)
            + output_bytes(model, plan, count, rig=rig, joints_file=joints_file))
    limits.check_memory(need, f"{source}: {count:,} frames into {plan.template}")
