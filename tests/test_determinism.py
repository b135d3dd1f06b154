"""Same input, same bytes: whatever the BLAS, OpenMP and posecli threads, the kernels (compiled or
NumPy), the jobs and the scheduler, the frames posed beside a frame, the chunking and the offset.

The property holds by construction (posecli/kernels/ordered.py); these tests hold it to account
in several ways: through real processes with every thread variable at 1, 2, 3 and 8; in-process
under threadpoolctl limits; on random frame subsets, chunk sizes and offsets (hypothesis); by
reading the forward pass's own code for any contraction handed to BLAS or to a NumPy reduction;
against digests pinned in this file, so that a machine whose CPU, BLAS or compiler computes
another bit fails here; and through the command line for every output format.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from posecli.kernels import parallel
from posecli.model.smpl_tables import SMPL_JOINT_NAMES, SMPL_PARENTS
from posecli.readers import load_model
from posecli.readers.native import model_from_arrays

ROOT = Path(__file__).resolve().parent.parent
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "POSECLI_THREADS")
METHODS = ("lbs", "dqs", "cor")


# An SMPL-sized model whose every number is exact in float32 (small integers over powers of two),
# so that it is the same model on every machine, whatever its libm or NumPy.
def exact_arrays(num_vertices=6890, num_joints=24, num_betas=10, seed=5):
    rng = np.random.default_rng(seed)
    v, j = num_vertices, num_joints
    template = rng.integers(-1024, 1024, size=(v, 3)) / 1024.0
    weights = np.zeros((v, j))
    for _ in range(4):  # four influences of integer weight, summing to 64 / 64
        joint = rng.integers(0, j, size=v)
        np.add.at(weights, (np.arange(v), joint), 16)
    weights /= 64.0
    regressor = np.zeros((j, v))
    for joint in range(j):
        regressor[joint, rng.choice(v, size=8, replace=False)] = 1 / 8
    faces = np.stack([np.arange(v - 2), np.arange(1, v - 1), np.arange(2, v)], axis=1)
    return {
        "v_template": template, "f": faces[::2].astype(np.int64), "weights": weights,
        "kintree_table": np.stack([SMPL_PARENTS, np.arange(j)]).astype(np.int64),
        "J_regressor": regressor,
        "shapedirs": rng.integers(-64, 64, size=(v, 3, num_betas)) / 4096.0,
        "posedirs": rng.integers(-64, 64, size=(v, 3, 9 * (j - 1))) / 4096.0,
        "joint_names": np.array(SMPL_JOINT_NAMES),
    }


def exact_inputs(count, num_joints=24, num_betas=10, seed=0):
    rng = np.random.default_rng(seed)
    pose = rng.integers(-1600, 1600, size=(count, num_joints, 3)) / 4096.0
    pose[::4, 6:] = 0  # frames with few joints turned, beside dense frames
    pose[1::7] = 0  # frames at rest
    betas = rng.integers(-512, 512, size=(count, num_betas)) / 256.0
    betas[2::5] = 0
    transl = rng.integers(-256, 256, size=(count, 3)) / 1024.0
    return pose, betas, transl


def digests(count=9) -> dict[str, str]:
    """SHA-256 of the vertices, joints and transforms of ``count`` frames, per model, dtype and
    skinning method."""
    out = {}
    pose, betas, transl = exact_inputs(count)
    for name, (model, methods) in exact_models().items():
        for dtype in ("float32", "float64"):
            for method in methods:
                res = model.astype(dtype).forward(pose, betas, transl, skinning=method)
                out[f"{name}-{dtype}-{method}"] = _digest(res)
    body = load_model("makehuman")
    pose, betas, transl = exact_inputs(count, body.num_joints, body.num_betas, seed=1)
    for method in METHODS:
        out[f"makehuman-{method}"] = _digest(body.forward(pose, betas, transl, skinning=method))
    return out


def exact_models() -> dict:
    """name -> (model, skinning methods): SMPL-sized (its centres of rotation would take long to
    compute in every process) and a small one for ``cor``."""
    return {"smpl": (model_from_arrays(exact_arrays(), source="exact", dtype=np.float32),
                     ("lbs", "dqs")),
            "small": (model_from_arrays(exact_arrays(600), source="exact", dtype=np.float32),
                      ("cor",))}


def _digest(res) -> str:
    h = hashlib.sha256()
    for a in (res.vertices, res.joints, res.transforms):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:24]


# Computed once and written here; a machine that computes any other bit fails. They change only
# when the documented order of operations changes (then write the new ones, and say why).
PINNED = {
    "smpl-float32-lbs": "328806c4f836125ef810522c",
    "smpl-float32-dqs": "169d9b8959ef38a19695fdca",
    "smpl-float64-lbs": "c0ee41994c5318f1434a017d",
    "smpl-float64-dqs": "02ef8297aaaebd95feede834",
    "small-float32-cor": "7314bcca1d10df429874aab9",
    "small-float64-cor": "d0607fedb8fed7c3b4d0a6fa",
    "makehuman-lbs": "1d597784e3ab1c4443af5ac6",
    "makehuman-dqs": "75a835c725e6a66e9aa9df74",
    "makehuman-cor": "4e2425d9f0f7ff9456917e8b",
}


@pytest.fixture(scope="module")
def here():
    return digests()


def test_pinned_digests_hold_on_this_machine(here):
    assert here == PINNED


@pytest.mark.parametrize("threads", [1, 2, 3, 8])
def test_every_thread_variable_gives_the_same_bytes(here, threads):
    env = {**os.environ, "PYTHONPATH": str(ROOT), **{k: str(threads) for k in THREAD_VARS}}
    assert _child(env) == here


def test_numpy_kernels_give_the_compiled_kernels_bytes(here):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "POSECLI_KERNELS": "numpy"}
    assert _child(env) == here


def _child(env) -> dict:
    code = ("import json, sys; sys.path.insert(0, 'tests'); "
            "from test_determinism import digests; print(json.dumps(digests()))")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


# In-process: thread limits, companions, chunks and offsets --------------------------------------
@pytest.fixture(scope="module")
def models():
    return {method: model for model, methods in exact_models().values() for method in methods}


FRAMES = 70
_reference: dict = {}


def _alone(model, method, dtype):
    """Every frame posed on its own, one thread: the reference the others must equal."""
    key = (method, dtype)
    if key not in _reference:
        m = model.astype(dtype)
        pose, betas, transl = exact_inputs(FRAMES)
        parallel.set_threads(1)
        try:
            frames = [m.forward(pose[k], betas[k], transl[k], skinning=method)
                      for k in range(FRAMES)]
        finally:
            parallel.set_threads(parallel._default())
        _reference[key] = tuple(np.stack([getattr(f, a) for f in frames])
                                for a in ("vertices", "joints", "transforms"))
    return _reference[key]


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_a_frame_has_the_same_bits_in_any_company(models, data):
    method = data.draw(st.sampled_from(METHODS))
    dtype = data.draw(st.sampled_from(["float32", "float64"]))
    frames = data.draw(st.lists(st.integers(0, FRAMES - 1), min_size=1, max_size=30))
    chunk = data.draw(st.one_of(st.none(), st.integers(1, 40)))
    threads = data.draw(st.sampled_from([1, 2, 3, 8]))
    blas = data.draw(st.sampled_from([1, 2]))
    pose, betas, transl = exact_inputs(FRAMES)
    model = models[method]
    want = _alone(model, method, dtype)
    from threadpoolctl import threadpool_limits

    parallel.set_threads(threads)
    try:
        with threadpool_limits(limits=blas):
            got = model.astype(dtype).forward(pose[frames], betas[frames], transl[frames],
                                              skinning=method, chunk_size=chunk)
    finally:
        parallel.set_threads(parallel._default())
    for a, b in zip((got.vertices, got.joints, got.transforms), want, strict=True):
        assert a.tobytes() == b[frames].tobytes()


def test_no_betas_no_pose_and_rest_frames_agree_alone_and_batched(models):
    smpl32 = models["lbs"]
    pose, betas, transl = exact_inputs(12)
    for p, b in ((None, betas), (pose, None), (None, None)):
        batched = smpl32.forward(p, b, transl)
        for k in (0, 1, 11):
            alone = smpl32.forward(None if p is None else p[k], None if b is None else b[k],
                                   transl[k])
            assert alone.vertices.tobytes() == batched.vertices[k].tobytes()
    zeros = smpl32.forward(pose, np.zeros((12, 10)), transl)
    assert zeros.vertices.tobytes() == smpl32.forward(pose, None, transl).vertices.tobytes()


# The code itself: no contraction of the forward pass goes to BLAS or to a NumPy reduction -------
FORWARD_MODULES = ["kernels/forward.py", "kernels/ordered.py", "kernels/dqs.py", "kernels/cor.py",
                   "kernels/blendshapes.py", "kernels/kinematics.py", "kernels/geometry.py"]
FORWARD_FUNCTIONS = {"kernels/rotations.py": ["rotvec_to_matrix", "matrix_to_quat"],
                     "model/body.py": ["forward", "shape", "__post_init__"]}
# Calls whose order of summation is a library's: BLAS products and NumPy's reductions.
FORBIDDEN = {"matmul", "dot", "vdot", "inner", "outer", "tensordot", "einsum", "sum", "mean",
             "prod", "cumsum", "cumprod", "average", "norm", "solve", "lstsq", "inv", "trace",
             "reduce", "cross"}
# Plan-time uses on integers or in NumPy's own fixed-order code, each with its reason.
ALLOWED = {
    ("kernels/ordered.py", "cumsum"): "integer offsets of the compressed rows",
    ("kernels/ordered.py", "prod"): "the integer element count of a shape",
    ("model/body.py", "prod"): "math.prod of the batch shape",
}


def _forbidden_calls(path: str, functions: list[str] | None) -> list[str]:
    tree = ast.parse((ROOT / "posecli" / path).read_text())
    roots = [tree] if functions is None else [
        node for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)
        and node.name in functions]
    assert functions is None or len(roots) == len(functions)
    found = []
    for root in roots:
        for node in ast.walk(root):
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.MatMult):
                found.append(f"{path}:{node.lineno}: @")
            elif isinstance(node, ast.Call):
                # np.sum(...), x.sum(...), np.linalg.norm(...); a bare sum() is Python's own
                # (integers here, and left to right on floats)
                attribute = isinstance(node.func, ast.Attribute)
                name = node.func.attr if attribute else getattr(node.func, "id", "")
                if name in FORBIDDEN and (attribute or name != "sum") and \
                        (path, name) not in ALLOWED:
                    found.append(f"{path}:{node.lineno}: {name}()")
    return found


def test_the_forward_pass_hands_no_contraction_to_blas_or_a_numpy_reduction():
    found = [f for m in FORWARD_MODULES for f in _forbidden_calls(m, None)]
    found += [f for m, fns in FORWARD_FUNCTIONS.items() for f in _forbidden_calls(m, fns)]
    assert found == []


def test_the_scan_finds_what_it_looks_for(tmp_path, monkeypatch):
    (tmp_path / "posecli" / "kernels").mkdir(parents=True)
    (tmp_path / "posecli" / "kernels" / "bad.py").write_text(
        "import numpy as np\n"
        "def f(a, b):\n    return a @ b + np.einsum('ij->i', a) + a.sum(axis=0)\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert len(_forbidden_calls("kernels/bad.py", None)) == 3


# Through the command line, every format -------------------------------------------------------
FORMATS = ("ply", "obj", "glb", "bvh", "png")
INPUTS = ["spec0.yaml", "spec1.yaml", "walk.npz"]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """The exact model, two one-frame pose specs (all joints turned, two joints) and a 6-frame
    motion, in one folder."""
    here = tmp_path_factory.mktemp("determinism")
    np.savez(here / "model.npz", **exact_arrays())
    pose, betas, transl = exact_inputs(6, seed=3)
    np.savez(here / "walk.npz", poses=pose.reshape(6, 72), trans=transl, betas=betas[0],
             mocap_framerate=np.array(30.0))
    for k, turned in enumerate((SMPL_JOINT_NAMES[1:], ["left_elbow", "neck"])):
        lines = [f"  {name}: {{axis_angle: {pose[k, j].tolist()}}}"
                 for j, name in enumerate(SMPL_JOINT_NAMES) if name in turned]
        (here / f"spec{k}.yaml").write_text("betas: [0.5, -1.25, 0.375]\ntransl: [0.125, 0, 0]"
                                            "\npose:\n" + "\n".join(lines) + "\n")
    return here


def _env(threads=1):
    return {**os.environ, "PYTHONPATH": str(ROOT), **{k: str(threads) for k in THREAD_VARS}}


def _template(fmt):
    return "{stem}." + fmt if fmt in ("glb", "bvh") else "{stem}_{frame:02d}." + fmt


def _extra(fmt):
    return ["--normals"] if fmt == "obj" else []


def _inputs(fmt):
    """(model, inputs) of a format: pictures of the small built-in body (the exact model's
    random triangles would take long to draw), one animated file per motion."""
    if fmt == "png":
        return "tiny", ["spec0.yaml", "spec1.yaml"]
    return "model.npz", [i for i in INPUTS if fmt not in ("glb", "bvh") or i == "walk.npz"]


def _batch(cwd, out, fmt, *extra, threads=1):
    (cwd / out).mkdir(exist_ok=True)
    model, inputs = _inputs(fmt)
    done = subprocess.run([sys.executable, "-m", "posecli", "batch", model, *inputs,
                           "-o", f"{out}/{_template(fmt)}", "-q", *_extra(fmt), *extra],
                          cwd=cwd, env=_env(threads), capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return _files(cwd / out)


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(Path(folder).iterdir())}


def _differing(a, b):
    assert a.keys() == b.keys() and a
    return sorted(name for name in a if a[name] != b[name])


@pytest.fixture(scope="module")
def reference(workspace):
    return {fmt: _batch(workspace, f"one-{fmt}", fmt) for fmt in FORMATS}


@pytest.mark.parametrize("fmt", FORMATS)
def test_threads_and_jobs_give_the_same_bytes(workspace, reference, fmt):
    assert _differing(_batch(workspace, f"two-{fmt}", fmt, threads=2), reference[fmt]) == []
    assert _differing(_batch(workspace, f"jobs-{fmt}", fmt, "--jobs", "2", threads=2),
                      reference[fmt]) == []


@pytest.mark.parametrize("fmt", FORMATS)
def test_pose_writes_the_bytes_batch_writes_under_any_threads(workspace, reference, fmt,
                                                              tmp_path):
    model, inputs = _inputs(fmt)
    name = inputs[-1] if fmt in ("glb", "bvh") else inputs[0]  # a motion, else a spec
    out = tmp_path / _template(fmt).format(stem=Path(name).stem, frame=0)
    for threads in (1, 2):
        done = subprocess.run([sys.executable, "-m", "posecli", "pose", model, name,
                               "-o", str(out), *_extra(fmt)], cwd=workspace,
                              env=_env(threads), capture_output=True, timeout=300)
        assert done.returncode == 0, done.stderr
        assert out.read_bytes() == reference[fmt][out.name]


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
        for fmt in FORMATS:
            files = _batch(workspace, f"dask-{fmt}", fmt, "--scheduler",
                           cluster.scheduler_address)
            assert _differing(files, reference[fmt]) == [], fmt
    assert list(elsewhere.iterdir()) == []  # relative template and model resolved here
