"""The ways to make the forward pass give the same bits everywhere, measured side by side in one
run on one SMPL-sized float32 model (6,890 vertices, 24 joints, 10 betas, 207 correctives):

- BLAS as most body-model code uses it (one GEMM for the blend shapes, one for skinning, NumPy's
  BLAS on 2 threads): the baseline; whether its bits change with the thread count is checked;
- the same products with BLAS pinned to one thread (threadpoolctl);
- posecli's fixed-order arithmetic in NumPy (``POSECLI_KERNELS=numpy``, a child process);
- posecli's fixed-order compiled kernels (the default);
- numba, if installed: only its import time (the CLI's start-up budget).

    python benchmarks/determinism.py [--quick]

Figures are medians over alternating rounds; "x BLAS" is against the baseline in the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np
from _common import ROOT  # noqa: F401  (puts the project on the path)

from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays

BATCHES = (1, 1024)


def inputs(batch: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(scale=0.4, size=(batch, 24, 3)).astype(np.float32),
            rng.normal(size=(batch, 10)).astype(np.float32),
            rng.normal(scale=0.1, size=(batch, 3)).astype(np.float32))


class BlasForward:
    """The textbook vectorised pass: ``[feature, 1, betas] @ basis`` and ``A^T @ weights`` as
    GEMMs, rotations and kinematics by NumPy matmul (what smplx does with torch)."""

    def __init__(self, model) -> None:
        v, s = model.num_vertices, model.num_betas
        self.model = model
        self.basis = np.concatenate([model.posedirs.reshape(3 * v, -1).T,
                                     model.v_template.reshape(1, -1),
                                     model.shapedirs.reshape(3 * v, s).T]).astype(np.float32)
        self.jt = model.J_template
        self.jd = model.J_shapedirs
        self.weights_t = np.ascontiguousarray(model.weights.T)
        self.parents = model.parents
        self.levels = model.levels

    def __call__(self, pose, betas, transl):
        from posecli.kernels.rotations import rotvec_to_matrix

        m = self.model
        n, j = pose.shape[:2]
        rot = rotvec_to_matrix(pose)
        coeffs = np.concatenate([(rot[:, 1:] - np.eye(3, dtype=np.float32)).reshape(n, -1),
                                 np.ones((n, 1), np.float32), betas], axis=1)
        posed = (coeffs @ self.basis).reshape(n, m.num_vertices, 3)
        rest = self.jt + np.einsum("jcs,bs->bjc", self.jd, betas)
        world = np.zeros((n, j, 4, 4), np.float32)
        world[..., 3, 3] = 1
        world[..., :3, :3] = rot
        off = rest.copy()
        off[:, 1:] -= rest[:, self.parents[1:]]
        world[..., :3, 3] = off
        for level in self.levels[1:]:
            world[:, level] = world[:, self.parents[level]] @ world[:, level]
        world[..., :3, 3] -= np.einsum("bjcd,bjd->bjc", world[..., :3, :3], rest)
        blended = (world[..., :3, :].reshape(n, j, 12).transpose(0, 2, 1) @ self.weights_t)
        t = blended.reshape(n, 3, 4, -1)
        out = np.einsum("bcdv,bvd->bvc", t[:, :, :3], posed) + t[:, :, 3].transpose(0, 2, 1)
        return out + transl[:, None]


def rate(fn, batch: int, rounds: int, calls: int) -> list[float]:
    fn()
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append(batch * calls / (time.perf_counter() - t))
    return out


def child(quick: bool) -> dict:
    model = model_from_arrays(random_model_arrays(), source="synthetic", dtype=np.float32)
    res = {}
    for b in BATCHES:
        args = inputs(b)
        rounds, calls = (3, 200 if b == 1 else 1) if quick else (7, 400 if b == 1 else 2)
        res[b] = statistics.median(rate(lambda a=args: model.forward(*a), b, rounds, calls))
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.quick)))
        return 0
    from threadpoolctl import threadpool_limits

    from posecli.kernels.ordered import kernels_in_use

    model = model_from_arrays(random_model_arrays(), source="synthetic", dtype=np.float32)
    blas = BlasForward(model)
    table: dict[str, dict] = {}
    same = {}
    for b in BATCHES:
        a = inputs(b)
        rounds, calls = (3, 200 if b == 1 else 1) if args.quick else (7, 400 if b == 1 else 2)
        rows: dict[str, list[float]] = {"blas2": [], "blas1": [], "ordered": []}
        for _ in range(rounds):
            rows["blas2"] += rate(lambda a=a: blas(*a), b, 1, calls)
            with threadpool_limits(limits=1):
                rows["blas1"] += rate(lambda a=a: blas(*a), b, 1, calls)
            rows["ordered"] += rate(lambda a=a: model.forward(*a), b, 1, calls)
        for k, v in rows.items():
            table.setdefault(k, {})[b] = statistics.median(v)
        two = blas(*a)
        with threadpool_limits(limits=1):
            one = blas(*a)
        same[b] = bool(np.array_equal(one, two))
    env = {**os.environ, "POSECLI_KERNELS": "numpy"}
    done = subprocess.run([sys.executable, __file__, "--child"] + (["--quick"] * args.quick),
                          env=env, capture_output=True, text=True, check=True)
    table["numpy"] = {int(k): v for k, v in json.loads(done.stdout).items()}
    numba = None
    code = "import time; t = time.perf_counter(); import numba; print(time.perf_counter() - t)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if done.returncode == 0:
        numba = float(done.stdout)
    names = {
        "blas2": "BLAS GEMMs, 2 threads (baseline)",
        "blas1": "BLAS GEMMs pinned to 1 thread",
        "numpy": "fixed order, NumPy (POSECLI_KERNELS=numpy)",
        "ordered": f"fixed order, {kernels_in_use()}, posecli's threads",
    }
    print(f"forward pass, SMPL-sized float32; {os.cpu_count()} cores")
    print(f"  BLAS 1 vs 2 threads, same bits on this machine: batch 1 {same[1]}, "
          f"batch 1024 {same[1024]} (on another CPU or OpenBLAS release: no guarantee)")
    print(f"  {'way':60s} {'b=1 /s':>9s} {'x BLAS':>7s} {'b=1024 /s':>10s} {'x BLAS':>7s}")
    for key, label in names.items():
        r = table[key]
        print(f"  {label:60s} {r[1]:9,.0f} {r[1] / table['blas2'][1]:6.2f}x "
              f"{r[1024]:10,.0f} {r[1024] / table['blas2'][1024]:6.2f}x")
    print("  numba: " + (f"import {numba:.2f} s (against a 0.05 s start-up budget)" if numba
                         else "not installed"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
