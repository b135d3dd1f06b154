"""Same input, same bytes: whatever the BLAS threads, the number of jobs, the chunking and the
scheduler, on an SMPL-sized model (large enough for OpenBLAS to split its products over
threads)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from posecli.model.smpl_tables import SMPL_JOINT_NAMES
from posecli.model.synthetic import random_model_arrays
from posecli.readers.native import model_from_arrays

ROOT = Path(__file__).resolve().parent.parent
FRAMES = 65  # a chunk of 64 frames, then a chunk of one (a product of one row)


def _arrays(dtype=np.float32, num_vertices=6890):
    arrays = random_model_arrays(num_vertices, 24, 10, seed=5)
    return {k: v.astype(dtype) if v.dtype == np.float64 else v for k, v in arrays.items()}


@pytest.fixture(scope="module")
def smpl32():
    return model_from_arrays(_arrays(), source="synthetic", dtype=np.float32)


def _inputs(n, seed=0, dtype=np.float32):
    rng = np.random.default_rng(seed)
    pose = rng.normal(scale=0.4, size=(n, 24, 3))
    pose[::4, 6:] = 0  # frames with few joints turned: the sparse path, beside dense frames
    pose[1::7] = 0  # frames at rest
    betas = rng.normal(size=(n, 10))
    transl = rng.normal(scale=0.2, size=(n, 3))
    return pose.astype(dtype), betas.astype(dtype), transl.astype(dtype)


def _arrays_of(out):
    return out.vertices, out.joints, out.transforms


def _threads(n):
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=n)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_frame_alone_in_a_chunk_and_in_a_long_run_agree_bit_for_bit(smpl32, dtype):
    model = smpl32.astype(dtype)
    pose, betas, transl = _inputs(200, dtype=dtype)
    with _threads(2):
        whole = model.forward(pose, betas, transl, chunk_size=256)
    for k in (0, 1, 4, 63, 64, 130, 199):
        with _threads(1):
            alone = model.forward(pose[k], betas[k], transl[k])
        for a, b in zip(_arrays_of(alone), _arrays_of(whole), strict=True):
            np.testing.assert_array_equal(a, b[k])
    for chunk, threads, start in ((64, 1, 0), (64, 2, 37), (1, 2, 170), (7, 1, 11)):
        with _threads(threads):
            part = model.forward(pose[start:], betas[start:], transl[start:], chunk_size=chunk)
        for a, b in zip(_arrays_of(part), _arrays_of(whole), strict=True):
            np.testing.assert_array_equal(a, b[start:])


def test_no_betas_no_pose_and_rest_frames_agree_alone_and_batched(smpl32):
    pose, betas, transl = _inputs(40)
    for p, b in ((None, betas), (pose, None), (None, None)):
        batched = smpl32.forward(p, b, transl)
        for k in (0, 1, 39):
            alone = smpl32.forward(None if p is None else p[k], None if b is None else b[k],
                                   transl[k])
            np.testing.assert_array_equal(alone.vertices, batched.vertices[k])


def test_odd_sizes_and_a_long_contraction_agree_alone_and_batched():
    # 701 vertices (not a multiple of a micro-kernel), 54 joints: 477 + 1 + 30 coefficients,
    # more than one contracted block.
    arrays = random_model_arrays(701, 54, 30, seed=2)
    model = model_from_arrays(arrays, source="synthetic", dtype=np.float64)
    rng = np.random.default_rng(1)
    pose = rng.normal(scale=0.3, size=(50, 54, 3))
    pose[::3, 20:] = 0
    betas = rng.normal(size=(50, 30))
    with _threads(2):
        whole = model.forward(pose, betas)
    assert len(model._plan.blocks) == 3
    for k in (0, 3, 49):
        with _threads(1):
            np.testing.assert_array_equal(model.forward(pose[k], betas[k]).vertices,
                                          whole.vertices[k])


# Through the command ---------------------------------------------------------------------
def _env(threads=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    if threads is not None:
        env["OPENBLAS_NUM_THREADS"] = str(threads)
    return env


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """An SMPL-sized model, one-frame pose specs (all joints, half, two turned) and a 65-frame
    motion, in one folder."""
    here = tmp_path_factory.mktemp("determinism")
    arrays = _arrays()
    arrays["joint_names"] = np.array(SMPL_JOINT_NAMES)
    np.savez(here / "model.npz", **arrays)
    rng = np.random.default_rng(3)
    np.savez(here / "walk.npz", poses=rng.normal(scale=0.3, size=(FRAMES, 72)),
             trans=rng.normal(scale=0.1, size=(FRAMES, 3)), betas=rng.normal(size=10),
             mocap_framerate=np.array(30.0))
    names = SMPL_JOINT_NAMES[1:]
    for k, turned in enumerate((names, names[::2], ["left_elbow", "neck"])):
        lines = [f"  {name}: {{axis_angle: {rng.normal(scale=0.4, size=3).round(3).tolist()}}}"
                 for name in turned]
        (here / f"spec{k}.yaml").write_text("betas: [0.5, -1.2, 0.3]\ntransl: [0.1, 0.2, 0.3]\n"
                                            "pose:\n" + "\n".join(lines) + "\n")
    return here


INPUTS = ["spec0.yaml", "spec1.yaml", "spec2.yaml", "walk.npz"]


def _batch(cwd, out, *extra, threads=None):
    (cwd / out.split("/")[0]).mkdir(exist_ok=True)
    done = subprocess.run([sys.executable, "-m", "posecli", "batch", "model.npz", *INPUTS,
                           "-o", out + "/{stem}_{frame:03d}.ply", "-q", *extra],
                          cwd=cwd, env=_env(threads), capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return _files(cwd / out)


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(Path(folder).iterdir())}


def _differing(a, b):
    assert a.keys() == b.keys()
    return sorted(name for name in a if a[name] != b[name])


@pytest.fixture(scope="module")
def reference(workspace):
    return _batch(workspace, "one", threads=1)


def test_blas_threads_and_jobs_give_the_same_bytes(workspace, reference):
    assert len(reference) == 3 + FRAMES
    assert _differing(_batch(workspace, "two", threads=2), reference) == []
    assert _differing(_batch(workspace, "jobs", "--jobs", "2", threads=2), reference) == []


def test_dask_workers_elsewhere_write_the_same_bytes_where_the_command_runs(
        workspace, reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        client.run(os.chdir, str(elsewhere))  # workers run in another folder
        assert set(client.run(os.getcwd).values()) == {str(elsewhere)}
        files = _batch(workspace, "dask", "--scheduler", cluster.scheduler_address)
    assert list(elsewhere.iterdir()) == []  # relative template and model resolved here
    assert _differing(files, reference) == []
