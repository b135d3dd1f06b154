"""Write tests/data/smplx_golden.npz: the real smplx package's outputs on the seeded synthetic
models and inputs of tests/golden_cases.py, so every test run compares posecli with smplx
without torch.

Needs torch and smplx (not posecli's dependencies):
    pip install torch==2.13.0 && pip install --no-deps smplx==0.1.28
    python tools/make_smplx_golden.py          # rewrites the file
    python tools/make_smplx_golden.py --check  # compares with the committed file
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
from importlib.metadata import version
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

import golden_cases as gc  # noqa: E402


def run_smplx(name: str, path: Path, raw: dict, x: dict) -> tuple[np.ndarray, np.ndarray]:
    import smplx
    import torch
    from smplx.utils import Struct

    family = gc.CASES[name][0]
    t = {k: torch.tensor(v) for k, v in x.items()}
    # The pickles hold chumpy objects smplx cannot read without chumpy: hand it the raw arrays
    # the file was written from (dense, as smplx converts them anyway).
    struct = Struct(**raw)
    if family == "smpl":
        body = smplx.SMPL(model_path=str(path), data_struct=struct, num_betas=10)
    elif family == "smplh":
        body = smplx.SMPLH(model_path=str(path), ext="npz", num_betas=16, use_pca=True,
                           num_pca_comps=6, flat_hand_mean=False)
    elif family == "smplx":
        body = smplx.SMPLX(model_path=str(path), ext="npz", num_betas=10,
                           num_expression_coeffs=10, use_pca=True, num_pca_comps=6,
                           flat_hand_mean=False)
    else:
        body = smplx.MANO(model_path=str(path), data_struct=struct, num_betas=10,
                          use_pca=False, flat_hand_mean=False)
    with torch.no_grad():
        res = body(**t)
    return res.vertices.numpy(), res.joints.numpy()


def build() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {"smplx_version": np.array(version("smplx")),
                                  "torch_version": np.array(version("torch"))}
    with tempfile.TemporaryDirectory() as tmp:
        for name in gc.CASES:
            path, raw = gc.model_file(name, Path(tmp))
            x = gc.inputs(name)
            vertices, joints = run_smplx(name, path, raw, x)
            out[f"{name}/fingerprint"] = np.array(gc.fingerprint(raw))
            out[f"{name}/vertices"] = vertices[:, ::gc.VERTEX_STEP].astype(np.float32)
            out[f"{name}/joints"] = joints.astype(np.float32)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args()
    arrays = build()
    if args.check:
        with np.load(gc.GOLDEN) as old:
            worst = max(float(np.abs(old[k] - arrays[k]).max()) for k in arrays
                        if arrays[k].dtype.kind == "f")
            same = all(str(old[k]) == str(arrays[k]) for k in arrays if "fingerprint" in k)
        print(f"max difference {worst:.3g}, fingerprints {'equal' if same else 'DIFFER'}")
        sys.exit(0 if same and worst < 1e-6 else 1)
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    gc.GOLDEN.write_bytes(buf.getvalue())
    print(f"wrote {gc.GOLDEN} ({len(buf.getvalue()):,} bytes)")


if __name__ == "__main__":
    main()
