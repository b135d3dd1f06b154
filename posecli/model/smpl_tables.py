"""The SMPL family's published tables: joint names and trees as ``smplx`` names them, the
vertex ids of the keypoints it appends, and the SMPL-X face landmark names.
"""

from __future__ import annotations

__all__ = [
    "BODY_JOINTS", "FINGERS", "HAND_JOINTS", "KEYPOINT_NAMES", "MANO_TIP_IDS", "MANO_TIP_NAMES",
    "SMPLH_KEYPOINT_IDS", "SMPLX_KEYPOINT_IDS", "SMPLX_LANDMARK_NAMES", "SMPL_JOINT_NAMES",
    "SMPL_PARENTS", "hand_parents",
]


SMPL_JOINT_NAMES = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
)

SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

FINGERS = ("index", "middle", "pinky", "ring", "thumb")  # the order of the hand joints
HAND_JOINTS = tuple(f"{finger}{k}" for finger in FINGERS for k in (1, 2, 3))

BODY_JOINTS = SMPL_JOINT_NAMES[:22]


def hand_parents(wrist: int, first: int) -> list[int]:
    """Parents of one hand's 15 joints starting at ``first``: each finger is a chain of three
    joints hanging from the wrist."""
    out = []
    for f in range(5):
        base = first + 3 * f
        out += [wrist, base, base + 1]
    return out


# The extra keypoints smplx appends (VertexJointSelector): face, feet, then finger tips.
KEYPOINT_NAMES = ("nose", "right_eye", "left_eye", "right_ear", "left_ear", "left_big_toe",
                "left_small_toe", "left_heel", "right_big_toe", "right_small_toe", "right_heel",
                "left_thumb", "left_index", "left_middle", "left_ring", "left_pinky",
                "right_thumb", "right_index", "right_middle", "right_ring", "right_pinky")

# Vertex ids of those keypoints on the SMPL / SMPL+H mesh and on the SMPL-X mesh.
SMPLH_KEYPOINT_IDS = (332, 6260, 2800, 4071, 583, 3216, 3226, 3387, 6617, 6624, 6787,
                    2746, 2319, 2445, 2556, 2673, 6191, 5782, 5905, 6016, 6133)

SMPLX_KEYPOINT_IDS = (9120, 9929, 9448, 616, 6, 5770, 5780, 8846, 8463, 8474, 8635,
                    5361, 4933, 5058, 5169, 5286, 8079, 7669, 7794, 7905, 8022)

# MANO finger tips (thumb, index, middle, ring, pinky), smplx's vertex_ids['mano'].
MANO_TIP_NAMES = ("thumb_tip", "index_tip", "middle_tip", "ring_tip", "pinky_tip")

MANO_TIP_IDS = (744, 320, 443, 554, 671)

# Names of SMPL-X's 51 static face landmarks, in the order of lmk_faces_idx.
SMPLX_LANDMARK_NAMES = (
    *(f"right_eye_brow{k}" for k in range(1, 6)), *(f"left_eye_brow{k}" for k in range(5, 0, -1)),
    "nose1", "nose2", "nose3", "nose4", "right_nose_2", "right_nose_1", "nose_middle",
    "left_nose_1", "left_nose_2",
    *(f"right_eye{k}" for k in range(1, 7)), "left_eye4", "left_eye3", "left_eye2", "left_eye1",
    "left_eye6", "left_eye5",
    "right_mouth_1", "right_mouth_2", "right_mouth_3", "mouth_top", "left_mouth_3",
    "left_mouth_2", "left_mouth_1", "left_mouth_5", "left_mouth_4", "mouth_bottom",
    "right_mouth_4", "right_mouth_5", "right_lip_1", "right_lip_2", "lip_top", "left_lip_2",
    "left_lip_1", "left_lip_3", "lip_bottom", "right_lip_3",
)
