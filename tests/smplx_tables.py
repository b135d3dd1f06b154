"""The SMPL family's published tables, written out literally for the tests.

Joint names and their order as the ``smplx`` package (0.1.28, ``smplx/joint_names.py``) names
them, the official kinematic trees, vertex counts, and the vertex ids smplx's
``VertexJointSelector`` appends to the joints (``smplx/vertex_ids.py``). The test fixtures are
built from these tables, never from posecli's own, so a wrong entry in posecli's tables fails.
"""

SMPL_NAMES = [
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hand", "right_hand",
]
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]

LEFT_HAND = [
    "left_index1", "left_index2", "left_index3", "left_middle1", "left_middle2", "left_middle3",
    "left_pinky1", "left_pinky2", "left_pinky3", "left_ring1", "left_ring2", "left_ring3",
    "left_thumb1", "left_thumb2", "left_thumb3",
]
RIGHT_HAND = [
    "right_index1", "right_index2", "right_index3", "right_middle1", "right_middle2",
    "right_middle3", "right_pinky1", "right_pinky2", "right_pinky3", "right_ring1",
    "right_ring2", "right_ring3", "right_thumb1", "right_thumb2", "right_thumb3",
]
SMPLH_NAMES = SMPL_NAMES[:22] + LEFT_HAND + RIGHT_HAND
SMPLH_PARENTS = SMPL_PARENTS[:22] + [
    20, 22, 23, 20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35,
    21, 37, 38, 21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50,
]
SMPLX_NAMES = SMPL_NAMES[:22] + ["jaw", "left_eye_smplhf", "right_eye_smplhf"] + LEFT_HAND \
    + RIGHT_HAND
SMPLX_PARENTS = SMPL_PARENTS[:22] + [15, 15, 15] + [
    20, 25, 26, 20, 28, 29, 20, 31, 32, 20, 34, 35, 20, 37, 38,
    21, 40, 41, 21, 43, 44, 21, 46, 47, 21, 49, 50, 21, 52, 53,
]
MANO_PARENTS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]

# The keypoints smplx appends, in its order: face (nose, right eye, left eye, right ear, left
# ear), feet (left big toe, left small toe, left heel, right ...), then finger tips (left thumb,
# index, middle, ring, pinky, then right).
EXTRA_NAMES = [
    "nose", "right_eye", "left_eye", "right_ear", "left_ear", "left_big_toe", "left_small_toe",
    "left_heel", "right_big_toe", "right_small_toe", "right_heel", "left_thumb", "left_index",
    "left_middle", "left_ring", "left_pinky", "right_thumb", "right_index", "right_middle",
    "right_ring", "right_pinky",
]
SMPLH_EXTRA_IDS = [332, 6260, 2800, 4071, 583, 3216, 3226, 3387, 6617, 6624, 6787,
                   2746, 2319, 2445, 2556, 2673, 6191, 5782, 5905, 6016, 6133]
SMPLX_EXTRA_IDS = [9120, 9929, 9448, 616, 6, 5770, 5780, 8846, 8463, 8474, 8635,
                   5361, 4933, 5058, 5169, 5286, 8079, 7669, 7794, 7905, 8022]
MANO_TIP_IDS = [744, 320, 443, 554, 671]  # thumb, index, middle, ring, pinky

FAMILY = {
    # name: (vertices, faces, joint names or None, parents, hand suffixes)
    "smpl": (6890, 13776, SMPL_NAMES, SMPL_PARENTS, ()),
    "smplh": (6890, 13776, SMPLH_NAMES, SMPLH_PARENTS, ("l", "r")),
    "smplx": (10475, 20908, SMPLX_NAMES, SMPLX_PARENTS, ("l", "r")),
    "mano": (778, 1538, None, MANO_PARENTS, ("",)),
}
