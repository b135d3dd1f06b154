"""Throughput of posecli's forward pass beside smplx (PyTorch, CPU) and beside what the machine
itself can do (its measured GEMM rate and memory bandwidth), all in one run, on one synthetic
SMPL-sized model (6890 vertices, 24 joints, 10 betas, 207 pose correctives).

    python benchmarks/forward.py            # full run, about 6 minutes
    python benchmarks/forward.py --quick    # fewer rounds, about 90 s

smplx and torch are optional (benchmarks/requirements.txt); without them the smplx columns are
left empty. posecli and smplx are timed in alternating rounds (with a pause between them, see
``settled``), so a load that comes and goes on the machine hits both alike; figures are medians
over rounds, "x smplx" the median of the per-round ratios, and the machine's rates the best of
their rounds. When OPENBLAS_CORETYPE or OPENBLAS_L2_SIZE are set, the posecli figures are
measured a second time in a child process with both unset.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import os
import platform
import subprocess
import sys
import time
import tracemalloc

import numpy as np
from _common import ROOT  # noqa: F401  (puts the project on the path)

from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays

BATCHES = (1, 16, 256, 1024, 10_000)
OPENBLAS_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")
THREADS = 2
PAUSE = 0.4  # seconds between the two libraries' rounds


def seconds_per_call(fn, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - start) / calls


def best_rate(fn, work: float, rounds: int, calls: int = 1) -> float:
    """Best over rounds of ``work / seconds`` (FLOP/s, bytes/s): what the machine can do, which
    a passing load elsewhere only lowers."""
    fn()
    return max(work / seconds_per_call(fn, calls) for _ in range(rounds))


# The machine ---------------------------------------------------------------------------------
def matmul_rate(a: np.ndarray, b: np.ndarray, work: float, rounds: int, calls: int = 1) -> float:
    out = np.empty((a.shape[0], b.shape[1]), a.dtype)
    return best_rate(lambda: np.matmul(a, b, out=out), work, rounds, calls)


def machine_rates(quick: bool) -> dict:
    """Measured float32 and float64 GEMM rates, copy bandwidth, and the streaming rate of the
    batch-1 pose-corrective product itself (its own matrix, read once per call)."""
    rng = np.random.default_rng(0)
    rounds = 5 if quick else 9
    n = 2048 if quick else 4096
    out = {}
    for dt in (np.float32, np.float64):
        name = np.dtype(dt).name
        posedirs = rng.normal(size=(207, 20670)).astype(dt)
        feature = rng.normal(size=(1024, 207)).astype(dt)
        out[f"gemm_smpl_{name}"] = matmul_rate(feature, posedirs, 2 * 1024 * 207 * 20670, rounds)
        x = rng.normal(size=(n, n)).astype(dt)
        out[f"gemm_large_{name}"] = matmul_rate(x, x, 2 * n ** 3, rounds)
        out[f"gemv_posedirs_{name}"] = matmul_rate(feature[:1], posedirs, posedirs.nbytes,
                                                   rounds, calls=50)
    src = np.ones(32 << 20)  # 256 MB, well past the caches
    dst = np.empty_like(src)
    out["copy_bandwidth"] = best_rate(lambda: np.copyto(dst, src), 2 * src.nbytes, rounds)
    return out


def blas_description() -> str:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return "threadpoolctl not installed (pip install threadpoolctl to name the kernel)"
    return "; ".join(f"{i.get('internal_api')} {i.get('version')} {i.get('architecture')}, "
                     f"{i.get('num_threads')} threads" for i in threadpool_info()
                     if i.get("user_api") == "blas") or "no BLAS found"


def pressure() -> str:
    load = " ".join(open("/proc/loadavg").read().split()[:3]) if os.path.exists(
        "/proc/loadavg") else "?"
    psi = "?"
    if os.path.exists("/proc/pressure/cpu"):
        psi = open("/proc/pressure/cpu").readline().split()[1]  # avg10=...
    return f"loadavg {load}, cpu pressure {psi}"


def cpu_name() -> str:
    with contextlib.suppress(OSError):
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


# The two implementations ----------------------------------------------------------------------
def make_inputs(batch: int, dtype, seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(scale=0.4, size=(batch, 24, 3)).astype(dtype),
            rng.normal(size=(batch, 10)).astype(dtype),
            rng.normal(scale=0.1, size=(batch, 3)).astype(dtype))


def make_smplx(model):
    """smplx.SMPL on the very arrays of ``model`` (given as its ``data_struct``, the object its
    constructor otherwise unpickles from a model file), or None without smplx."""
    try:
        import smplx
        import torch
        from smplx.utils import Struct
    except ImportError:
        return None
    torch.set_num_threads(THREADS)
    kintree = np.stack([model.parents, np.arange(model.num_joints)]).astype(np.int64)
    kintree[0, kintree[0] < 0] = 4294967295
    data = Struct(v_template=model.v_template, f=model.faces, weights=model.weights,
                  kintree_table=kintree, J_regressor=model.J_regressor,
                  shapedirs=model.shapedirs, posedirs=model.posedirs)
    dtype = torch.float64 if model.dtype == np.float64 else torch.float32
    with contextlib.redirect_stdout(io.StringIO()):  # it prints a note on 10-beta models
        body = smplx.SMPL(model_path="", data_struct=data, num_betas=model.num_betas,
                          dtype=dtype)
    return body, torch


def smplx_call(smpl, pose, betas, transl, chunk: int = 1024):
    """A callable posing the batch with smplx (in chunks of ``chunk`` frames, into one output)."""
    body, torch = smpl
    p, b, t = (torch.from_numpy(np.ascontiguousarray(a)) for a in (pose, betas, transl))
    n = p.shape[0]
    out = torch.empty((n, body.get_num_verts(), 3), dtype=p.dtype)

    def run():
        with torch.no_grad():
            for i in range(0, n, chunk):
                res = body(betas=b[i:i + chunk], global_orient=p[i:i + chunk, 0],
                           body_pose=p[i:i + chunk, 1:].reshape(-1, 69),
                           transl=t[i:i + chunk])
                out[i:i + chunk] = res.vertices
        return out

    return run


def settled(fn, calls: int, warm: bool = True) -> float:
    """Seconds per call after a pause and one untimed call: the other library's idle worker
    threads spin for a while after its last call (OpenBLAS's and torch's alike) and would
    otherwise slow whichever runs next."""
    time.sleep(PAUSE)
    if warm:
        fn()
    return seconds_per_call(fn, calls)


def rounds_for(batch: int, quick: bool) -> tuple[int, int]:
    """(rounds, calls per round) for a batch size."""
    if batch == 1:
        return (5, 50) if quick else (15, 100)
    if batch <= 256:
        return (3, 3) if quick else (9, 5)
    if batch <= 1024:
        return (3, 1) if quick else (9, 1)
    return (1, 1) if quick else (3, 1)


def compare(model, smpl, batch: int, quick: bool) -> dict:
    pose, betas, transl = make_inputs(batch, model.dtype)
    ours = lambda: model.forward(pose, betas, transl)  # noqa: E731
    theirs = smplx_call(smpl, pose, betas, transl) if smpl else None
    rounds, calls = rounds_for(batch, quick)
    ours()
    mine, other = [], []
    for _ in range(rounds):
        mine.append(settled(ours, calls, warm=batch <= 1024))
        if theirs:
            other.append(settled(theirs, calls, warm=batch <= 1024))
    row = {"batch": batch, "posecli": batch / float(np.median(mine)),
           "posecli_best": batch / min(mine)}
    if theirs:
        row["smplx"] = batch / float(np.median(other))
        row["x_smplx"] = float(np.median(np.array(other) / np.array(mine)))
        if batch == 16:
            got = ours().vertices
            row["max_diff_vs_smplx"] = float(np.abs(got - theirs().numpy()).max())
    return row


def peak_memory(model) -> dict:
    pose, betas, transl = make_inputs(10_000, model.dtype, seed=1)
    model.forward(pose[:1], betas[:1], transl[:1])
    tracemalloc.start()
    try:
        out = model.forward(pose, betas, transl)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    size = out.vertices.nbytes
    return {"peak_mb": peak / 1e6, "vertices_mb": size / 1e6, "ratio": peak / size}


# Work per pose --------------------------------------------------------------------------------
def flop_per_pose(v=6890, j=24, s=10, p=207) -> int:
    """Dense textbook work of one pose: pose correctives and shape (GEMMs over 3V), the joint
    regression (J x V x 3), dense skinning (V x J x 12) and the per-vertex 3x4 transform."""
    return 2 * 3 * v * (p + s) + 2 * j * v * 3 + 2 * v * j * 12 + 21 * v


# Report ---------------------------------------------------------------------------------------
def run(quick: bool, with_smplx: bool) -> dict:
    arrays = random_model_arrays()  # SMPL-sized, SMPL's tree, 4 influences per vertex
    results = {"rates": machine_rates(quick), "rows": {}, "memory": {},
               "blas": blas_description()}
    for dt in (np.float32, np.float64):
        name = np.dtype(dt).name
        model = model_from_arrays(arrays, source="synthetic", dtype=dt)
        smpl = make_smplx(model) if with_smplx else None
        results["smplx"] = smpl is not None
        results["rows"][name] = [compare(model, smpl, b, quick) for b in BATCHES]
        results["memory"][name] = peak_memory(model)
    return results


def report(res: dict, title: str) -> None:
    rates = res["rates"]
    work = flop_per_pose()
    print(f"\n{title}\n  BLAS: {res['blas']}")
    print(f"  machine: float32 GEMM (1024x207)@(207x20670) {rates['gemm_smpl_float32'] / 1e9:.0f}"
          f" GFLOP/s, large {rates['gemm_large_float32'] / 1e9:.0f};  float64 "
          f"{rates['gemm_smpl_float64'] / 1e9:.0f} / {rates['gemm_large_float64'] / 1e9:.0f}")
    print(f"  memory: copy {rates['copy_bandwidth'] / 1e9:.1f} GB/s (read + write, 256 MB); "
          f"posedirs GEMV streams {rates['gemv_posedirs_float32'] / 1e9:.1f} GB/s (float32), "
          f"{rates['gemv_posedirs_float64'] / 1e9:.1f} GB/s (float64)")
    print(f"  work per pose (dense, textbook): {work / 1e6:.2f} MFLOP")
    for name, rows in res["rows"].items():
        gemm = rates[f"gemm_smpl_{name}"]
        posedirs_bytes = 207 * 20670 * np.dtype(name).itemsize
        floor = rates[f"gemv_posedirs_{name}"] / posedirs_bytes  # poses/s, batch 1
        roof = gemm / work
        print(f"\n  {name}: roofline {roof:,.0f} poses/s (GEMM rate / work); batch-1 floor "
              f"{floor:,.0f} poses/s (one pass over {posedirs_bytes / 1e6:.1f} MB of posedirs)")
        print("    batch   posecli poses/s (best)      smplx   x smplx   of roofline / floor")
        for r in rows:
            bound = floor if r["batch"] == 1 else roof
            smplx = f"{r['smplx']:10,.0f}  {r['x_smplx']:7.2f}x" if "smplx" in r else " " * 20
            print(f"    {r['batch']:>6}  {r['posecli']:12,.0f} ({r['posecli_best']:9,.0f})"
                  f"  {smplx}   {100 * r['posecli'] / bound:5.1f} %"
                  + ("  (vs batch-1 floor)" if r["batch"] == 1 else ""))
        diffs = [r["max_diff_vs_smplx"] for r in rows if "max_diff_vs_smplx" in r]
        if diffs:
            print(f"    same vertices as smplx within {diffs[0]:.1e} (batch 16)")
        mem = res["memory"][name]
        print(f"    10,000 frames: peak {mem['peak_mb']:,.0f} MB for {mem['vertices_mb']:,.0f} MB"
              f" of vertices = {mem['ratio']:.2f}x the output (tracemalloc)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer rounds (about 90 s)")
    ap.add_argument("--no-smplx", action="store_true", help="posecli and the machine only")
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        json.dump(run(args.quick, with_smplx=False), sys.stdout)
        return 0
    env = {k: os.environ.get(k) for k in OPENBLAS_VARS}
    print(f"posecli forward benchmark, {datetime.date.today().isoformat()}")
    print(f"  {cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy "
          f"{np.__version__}")
    print(f"  BLAS: {blas_description()}")
    print("  " + ", ".join(f"{k}={v if v is not None else 'unset'}" for k, v in env.items()))
    print(f"  before: {pressure()}")
    res = run(args.quick, with_smplx=not args.no_smplx)
    if res["smplx"]:
        from importlib.metadata import version

        import torch
        print(f"  smplx {version('smplx')}, torch {torch.__version__}, "
              f"{torch.get_num_threads()} threads")
    report(res, "Figures (environment as given)")
    if any(v is not None for v in env.values()):
        child_env = {k: v for k, v in os.environ.items() if k not in OPENBLAS_VARS}
        cmd = [sys.executable, __file__, "--child"] + (["--quick"] if args.quick else [])
        done = subprocess.run(cmd, env=child_env, capture_output=True, text=True, check=True)
        unset = json.loads(done.stdout)
        report(unset, "posecli with OPENBLAS_CORETYPE and OPENBLAS_L2_SIZE unset (child process)")
        res["openblas_unset"] = unset
    print(f"\n  after: {pressure()}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
