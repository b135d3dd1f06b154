"""The cases of the smplx golden file: seeded synthetic models of each family (built by
tests/smpl_files.py from the literal tables in tests/smplx_tables.py) and seeded inputs.

``tools/make_smplx_golden.py`` runs the real smplx package on them and stores its outputs in
``tests/data/smplx_golden.npz``; ``tests/test_golden_smplx.py`` runs posecli on the same models
and inputs and compares, in every test run, without torch.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

import smpl_files as sf

GOLDEN = Path(__file__).resolve().parent / "data" / "smplx_golden.npz"
VERTEX_STEP = 7  # the golden file keeps every 7th vertex (and every joint and keypoint)
BATCH = 2

# name -> (family, shape components in the file, file writer, model seed, input seed)
CASES = {
    "smpl": ("smpl", 10, "pkl", 101, 201),
    "smplh": ("smplh", 16, "npz", 102, 202),
    "smplx": ("smplx", 20, "npz", 103, 203),  # 20 components: 10 betas + 10 expression
    "mano": ("mano", 10, "pkl", 104, 204),
}


def model_file(name: str, folder: Path) -> tuple[Path, dict]:
    family, comps, writer, seed, _ = CASES[name]
    raw = sf.family_arrays(family, num_betas=comps, seed=seed)
    filename = {"smpl": "SMPL_NEUTRAL", "smplh": "SMPLH_MALE", "smplx": "SMPLX_NEUTRAL",
                "mano": "MANO_RIGHT"}[name] + "." + writer
    write = sf.write_pkl if writer == "pkl" else sf.write_npz
    return write(folder / filename, raw), raw


def fingerprint(raw: dict) -> str:
    """SHA-256 of the model's numeric arrays as float32 / int64 bytes, so a change in how the
    synthetic model is generated is told apart from a change in posecli's results."""
    digest = hashlib.sha256()
    for key in sorted(raw):
        value = raw[key]
        if isinstance(value, np.ndarray) and value.dtype.kind in "fiu":
            cast = value.astype(np.float32 if value.dtype.kind == "f" else np.int64)
            digest.update(key.encode() + np.ascontiguousarray(cast).tobytes())
    return digest.hexdigest()


def inputs(name: str) -> dict[str, np.ndarray]:
    """The smplx-style inputs of a case (float32, batch 2)."""
    family = CASES[name][0]
    rng = np.random.default_rng(CASES[name][4])

    def draw(n, scale=0.4):
        return (scale * rng.standard_normal((BATCH, n))).astype(np.float32)

    if family == "smpl":
        return {"betas": draw(10, 1.0), "global_orient": draw(3), "body_pose": draw(69),
                "transl": draw(3)}
    if family == "smplh":
        # smplx uses 10 of the file's 16 SMPL+H shape components; posecli pads to 16
        return {"betas": draw(10, 1.0), "global_orient": draw(3), "body_pose": draw(63),
                "left_hand_pose": draw(6), "right_hand_pose": draw(6), "transl": draw(3)}
    if family == "smplx":
        return {"betas": draw(10, 1.0), "expression": draw(10, 1.0), "global_orient": draw(3),
                "body_pose": draw(63), "jaw_pose": draw(3), "leye_pose": draw(3),
                "reye_pose": draw(3), "left_hand_pose": draw(6), "right_hand_pose": draw(6),
                "transl": draw(3)}
    return {"betas": draw(10, 1.0), "global_orient": draw(3), "hand_pose": draw(45),
            "transl": draw(3)}
