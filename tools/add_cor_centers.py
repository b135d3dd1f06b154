"""Add centres of rotation to ``posecli/data/makehuman.npz`` (the built-in body's default
``cor`` skinning), in place, reproducibly.

    python tools/add_cor_centers.py [--npz PATH] [--check]

Reads the NPZ, computes the centres from its own rest mesh, faces and weights
(:func:`posecli.kernels.cor.cor_centers`, float64, sigma 0.1, stored as float32 in the key
``cor_centers``), sets ``"skinning": "cor"`` and a ``cor_centers`` note in its metadata, and
writes it back with the same deterministic zip layout as ``tools/build_makehuman.py`` (which
calls :func:`add_centres` too, so a rebuild from the wheel gives the same file). Running it on
a file that already has centres recomputes them: the result is the same bytes. ``--check``
recomputes in memory and compares with the file (exit 1 when they differ).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from posecli.kernels.cor import SIGMA, cor_centers  # noqa: E402

NPZ = ROOT / "posecli" / "data" / "makehuman.npz"


def add_centres(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``arrays`` (native layout, with ``metadata``) with ``cor_centers`` before ``metadata``
    and the metadata's ``skinning`` set to ``cor``."""
    centres = cor_centers(arrays["v_template"].astype(np.float64), arrays["f"],
                          arrays["weights"].astype(np.float64), sigma=SIGMA)
    meta = json.loads(str(arrays["metadata"]))
    meta["skinning"] = "cor"
    meta["cor_centers"] = {
        "method": "Le and Hodgins 2016, optimised centres of rotation",
        "sigma": SIGMA, "build": "tools/add_cor_centers.py",
        "why": "cor keeps the shoulder and the twisted wrist without dual quaternions' bulges",
    }
    out = {k: v for k, v in arrays.items() if k not in ("cor_centers", "metadata")}
    out["cor_centers"] = centres.astype(np.float32)
    out["metadata"] = np.array(json.dumps(meta, sort_keys=True, ensure_ascii=True))
    return out


def main(argv: list[str] | None = None) -> int:
    from build_makehuman import write_npz

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--npz", type=Path, default=NPZ)
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args(argv)
    old = args.npz.read_bytes()
    with np.load(args.npz, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    data = write_npz(add_centres(arrays))
    if args.check:
        same = data == old
        print(f"{args.npz}: centres {'identical to' if same else 'DIFFER from'} a recomputation",
              file=sys.stderr)
        return 0 if same else 1
    args.npz.write_bytes(data)
    print(f"wrote {args.npz} ({len(data)} bytes)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
