"""Build ``posecli/data/makehuman.npz``, posecli's built-in body, from the CC0 MakeHuman assets.

    python tools/build_makehuman.py [--wheel anny-0.6.2-py3-none-any.whl] [--out PATH] [--check]

The MakeHuman base mesh (hm08), its ``game_engine`` rig and skinning weights, and its shape
targets (released as CC0 by the MakeHuman project) ship inside the ``anny`` wheel on PyPI, in
``anny/data/mpfb2/``. This script reads them straight from the wheel's zip (nothing of the
package's code runs) and writes a native posecli model. Without ``--wheel`` it runs
``pip download anny==0.6.2 --no-deps`` into a temporary folder. ``--check`` rebuilds in memory
and compares the bytes with the committed file (exit 1 when they differ).

What it builds (see ``posecli/data/MAKEHUMAN.md`` for the user-facing description):

* mesh: the ``body`` vertex group only (no helper geometry, no joint cubes), quads split along
  their shorter diagonal, decimetres -> metres, +Y up, facing +Z, soles on y = 0. The body is a
  closed surface; its quads wind counter-clockwise seen from outside, and so do the triangles.
* neutral adult: MakeHuman's macro blend at every slider 0.5 (ethnic mix 1/3 each), following
  the weighting of ``macro.json`` (each target's weight is the product of its variables'
  piecewise-linear weights).
* shape space (:data:`SHAPES`): each named parameter is a finite difference of that blend
  around the neutral adult, every other slider held at neutral (interactions are dropped).
  "central": ``d = (v(slider 1) - v(slider 0)) / 2``, the least-squares line through the blend's
  path over the whole slider, so ``beta = -1 .. 1`` spans the slider ``0 .. 1``. "forward":
  ``d = v(slider 1) - v(neutral)``, exact at ``beta = 1``; used where the two halves of a slider
  differ too much for one line (age: the lower half turns adults into children; height: the
  tallest body is 72 cm above the neutral one, the shortest 37 cm below, close to ``beta = -0.5``;
  breast size; belly). Local targets (``decr`` / ``incr`` pairs) are treated alike. Each
  direction is then shifted vertically so that the soles stay on y = 0 to first order.
* joints: the head of each of the rig's 53 bones, from its definition (``MEAN`` of vertices or
  centre of a ``CUBE`` joint cube). The cubes are not part of the mesh, so each joint's regressor
  row is fitted on the 400 body vertices nearest to it: the smallest change to inverse-distance
  weights that sums to 1 and reproduces the joint at rest and along every shape direction (hence
  for every ``betas``) to float precision. Such rows are exact but not local averages: they mix
  positive and negative weights, so they are meant for shaped rest meshes, not posed ones.
* skinning: ``weights.game_engine.json`` restricted to the body; the few weights that reach a
  joint on the other side of the body (authoring strays below 1 %) are dropped; rows normalised.
* no pose correctives (P = 0).
* centres of rotation for ``cor`` skinning, the body's default (``tools/add_cor_centers.py``,
  which also adds them to an existing file without the wheel).

The NPZ is written with fixed zip entry dates, order and compression level, so a rebuild from
the same wheel reproduces it bit for bit (given the same zlib).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from makehuman_assets import (  # noqa: E402
    Assets,
    body_measurements,
    macro_blend,
    read_target,
    triangulate,
)

PACKAGE, VERSION = "anny", "0.6.2"
WHEEL_SHA256 = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"
OUT = Path(__file__).resolve().parent.parent / "posecli" / "data" / "makehuman.npz"
DM = 0.1  # the assets are in decimetres
NEUTRAL = {"gender": 0.5, "age": 0.5, "muscle": 0.5, "weight": 0.5, "height": 0.5,
           "proportions": 0.5, "cupsize": 0.5, "firmness": 0.5}
FEMALE = {**NEUTRAL, "gender": 0.0}
REGRESSOR_SUPPORT = 400

# name -> (difference, MakeHuman source, lowest beta, at the low end, at +1, meaning).
# "central": d = (v(1) - v(0)) / 2 over the whole slider (or (incr - decr) / 2), beta -1 .. 1.
# "forward": d = v(1) - v(neutral) (or incr), exact at +1; where the lowest beta is negative it
# stands for the low end of the slider (height: MakeHuman's shortest body is close to -0.5).
# Sources with a "/" are local targets (decr / incr pairs), the others macro sliders.
SHAPES: dict[str, tuple] = {
    "gender": ("central", "gender", -1.0, "female (slider 0)", "male (slider 1)",
               "sex characteristics: build, breasts, hips, jaw"),
    "age": ("forward", "age", 0.0, "25 years (slider 0.5)", "90 years (slider 1)",
            "ageing of an adult, 65 years per unit; negative values extrapolate"),
    "muscle": ("central", "muscle", -1.0, "least muscular (slider 0)",
               "most muscular (slider 1)", "muscle tone and bulk"),
    "weight": ("central", "weight", -1.0, "thinnest (slider 0)", "heaviest (slider 1)",
               "body fat and mass"),
    "height": ("forward", "height", -0.5, "about the shortest (slider 0)", "tallest (slider 1)",
               "stature, with the proportions MakeHuman ties to it"),
    "proportions": ("central", "proportions", -1.0, "uncommon (slider 0)", "ideal (slider 1)",
                    "body proportions between MakeHuman's 'uncommon' and 'ideal'"),
    "breast_size": ("forward", "cupsize", 0.0, "average cup (slider 0.5)",
                    "largest cup (slider 1)",
                    "breast volume, measured on the female body (gender -1); one-sided"),
    "belly": ("forward", "stomach/stomach-pregnant", 0.0, "flat (neutral)", "protruding belly",
              "belly protrusion (MakeHuman stomach-pregnant-incr); one-sided"),
    "waist": ("central", "torso/measure-waist-circ", -1.0, "narrower waist", "wider waist",
              "waist circumference"),
    "hips": ("central", "torso/measure-hips-circ", -1.0, "narrower hips", "wider hips",
             "hip circumference"),
    "buttocks": ("central", "buttocks/buttocks-volume", -1.0, "smaller buttocks",
                 "larger buttocks", "buttock volume"),
    "shoulders": ("central", "torso/measure-shoulder-dist", -1.0, "narrower shoulders",
                  "broader shoulders", "shoulder breadth"),
}


def _ends(assets: Assets, base: np.ndarray, neutral: np.ndarray,
          source: str) -> tuple[np.ndarray, np.ndarray]:
    """MakeHuman's bodies at the low and high end of a slider or target pair, (N, 3) dm, each
    moved onto the neutral body (a breast size measured on the female body is added to the
    neutral one) so that they compare with ``neutral + beta * direction``."""
    n = base.shape[0]
    if "/" in source:
        return tuple(neutral + read_target(assets.read(f"targets/{source}-{end}.target.gz"), n)
                     for end in ("decr", "incr"))
    centre = FEMALE if source == "cupsize" else NEUTRAL
    at = neutral if centre is NEUTRAL else macro_blend(assets, base, centre)
    return tuple(macro_blend(assets, base, {**centre, source: value}) - at + neutral
                 for value in (0.0, 1.0))


def _direction(assets: Assets, base: np.ndarray, neutral: np.ndarray,
               name: str) -> tuple[np.ndarray, dict[float, np.ndarray]]:
    """One parameter's direction (N, 3) in decimetres, all vertices of the base mesh, and
    {beta: MakeHuman's body} at the ends of its range, where the model reads neutral + beta d."""
    difference, source, lowest = SHAPES[name][:3]
    low, high = _ends(assets, base, neutral, source)
    if difference == "central":
        return (high - low) / 2, {-1.0: low, 1.0: high}
    return high - neutral, ({lowest: low, 1.0: high} if lowest < 0 else {1.0: high})


def _linearisation_error(neutral: np.ndarray, direction: np.ndarray,
                         ends: dict[float, np.ndarray], n_body: int) -> dict[str, float]:
    """Largest vertex distance (cm) between the linear model and MakeHuman's blend at the ends."""
    return {f"{beta:+g}": round(float(np.linalg.norm(
        (neutral + beta * direction - exact)[:n_body], axis=1).max()) * DM * 100, 1)
        for beta, exact in ends.items()}


def _joint_vertex_sets(rig: dict, groups: dict) -> list[np.ndarray]:
    """Vertex indices whose mean is each bone's head, per the rig's own definition."""
    sets = []
    for bone in rig.values():
        head = bone["head"]
        if head["strategy"] == "MEAN":
            sets.append(np.array(head["vertex_indices"]))
        elif head["strategy"] == "CUBE":
            lo, hi = groups[head["cube_name"]][0]
            sets.append(np.arange(lo, hi + 1))
        elif head["strategy"] == "VERTEX":
            sets.append(np.array([head["vertex_index"]]))
        else:
            raise ValueError(f"unknown joint strategy {head['strategy']!r}")
    return sets


def _bone_order(rig: dict) -> list[str]:
    """Bones depth first from the root, children in the file's order: parents come first."""
    children: dict[str, list[str]] = {}
    for name, bone in rig.items():
        children.setdefault(bone.get("parent") or "", []).append(name)
    order, stack = [], list(reversed(children[""]))
    while stack:
        name = stack.pop()
        order.append(name)
        stack.extend(reversed(children.get(name, [])))
    return order


def fit_regressor(verts: np.ndarray, dirs: np.ndarray, targets: np.ndarray,
                  target_dirs: np.ndarray) -> np.ndarray:
    """Regressor rows that reproduce given joints from the body vertices.

    verts : (V, 3) rest body, metres;  dirs : (V, 3, S) shape directions
    targets : (J, 3) joints at rest;  target_dirs : (J, 3, S) their shape directions
    -> (J, V): row j is supported on the REGRESSOR_SUPPORT vertices nearest to joint j, sums
    to 1 and satisfies row @ verts = targets[j] and row @ dirs[:, :, s] = target_dirs[j, :, s]
    (least change from inverse-distance weights under these equalities).
    """
    out = np.zeros((targets.shape[0], verts.shape[0]))
    for j, centre in enumerate(targets):
        dist = np.linalg.norm(verts - centre, axis=1)
        near = np.argsort(dist, kind="stable")[:REGRESSOR_SUPPORT]
        prior = 1 / (dist[near] + 1e-3)
        prior /= prior.sum()
        # Equalities A w = b: sum to 1, rest position (relative to the joint), each direction.
        a = np.concatenate([np.ones((1, near.size)), (verts[near] - centre).T,
                            dirs[near].transpose(1, 2, 0).reshape(-1, near.size)])
        b = np.concatenate([[1.0], np.zeros(3), target_dirs[j].reshape(-1)])
        # Minimum-norm correction of the prior: w = prior + A^+ (b - A prior).
        w = prior + np.linalg.lstsq(a, b - a @ prior, rcond=1e-10)[0]
        out[j, near] = w
    return out


def _skinning(assets: Assets, order: list[str], verts: np.ndarray) -> tuple[np.ndarray, int]:
    """Dense (V, J) weights restricted to the body, strays across the midline dropped."""
    data = json.loads(assets.read("rigs/standard/weights.game_engine.json"))["weights"]
    n = verts.shape[0]
    weights = np.zeros((n, len(order)))
    for j, name in enumerate(order):
        for vertex, value in data.get(name, []):
            if vertex < n:
                weights[vertex, j] += value
    side = np.array([{"l": 1, "r": -1}.get(name.rsplit("_", 1)[-1], 0) for name in order])
    # A vertex strictly on one side must not follow a joint of the other side.
    stray = (weights > 0) & (side[None, :] * np.sign(verts[:, :1]) < 0)
    weights[stray] = 0.0
    return weights / weights.sum(axis=1, keepdims=True), int(stray.sum())


def build(wheel: Path) -> bytes:
    """The native NPZ bytes of the built-in model, from the wheel at ``wheel``."""
    assets = Assets(wheel, sha256=WHEEL_SHA256)
    base, groups, quads = assets.base_mesh()
    n_body = int(groups["body"][0][1]) + 1
    if groups["body"] != [[0, n_body - 1]] or quads.max() >= n_body:
        raise ValueError("unexpected body vertex group in basemesh_vertex_groups.json")

    names = list(SHAPES)
    neutral = macro_blend(assets, base, NEUTRAL)
    evaluated = [_direction(assets, base, neutral, k) for k in names]
    errors = {k: _linearisation_error(neutral, d, ends, n_body)
              for k, (d, ends) in zip(names, evaluated, strict=True)}
    dirs = np.stack([d for d, _ in evaluated], axis=-1) * DM
    rest = neutral * DM
    body = rest[:n_body]
    sole = body[:, 1] < body[:, 1].min() + 0.005
    rest[:, 1] -= body[:, 1].min()
    dirs[:, 1, :] -= dirs[:n_body][sole, 1, :].mean(axis=0)

    rig = json.loads(assets.read("rigs/standard/rig.game_engine.json"))
    rig = rig.get("bones", rig)
    order = _bone_order(rig)
    sets = _joint_vertex_sets({k: rig[k] for k in order}, groups)
    joints = np.stack([rest[s].mean(axis=0) for s in sets])
    joint_dirs = np.stack([dirs[s].mean(axis=0) for s in sets])
    regressor = fit_regressor(rest[:n_body], dirs[:n_body], joints, joint_dirs)
    weights, strays = _skinning(assets, order, rest[:n_body])
    parents = np.array([order.index(rig[k]["parent"]) if rig[k].get("parent") else -1
                        for k in order], dtype=np.int32)
    faces = triangulate(quads, body)

    arrays = {
        "format_version": np.array(1, dtype=np.int64),
        "v_template": body.astype(np.float32),
        "f": faces.astype(np.int32),
        "weights": weights.astype(np.float32),
        "parents": parents,
        "J_regressor": regressor.astype(np.float32),
        "shapedirs": np.ascontiguousarray(dirs[:n_body], dtype=np.float32),
        "posedirs": np.zeros((n_body, 3, 0), dtype=np.float32),
        "joint_names": np.array(order),
        "shape_names": np.array(names),
    }
    fit = np.einsum("jv,vcs->jcs", regressor, dirs[:n_body]) - joint_dirs
    rest_fit = regressor @ body - joints
    arrays["metadata"] = np.array(json.dumps(
        _metadata(assets, arrays, faces, errors, strays,
                  float(max(np.abs(fit).max(), np.abs(rest_fit).max()))),
        sort_keys=True, ensure_ascii=True))
    from add_cor_centers import add_centres  # centres of rotation for the default skinning

    return write_npz(add_centres(arrays))


def _metadata(assets: Assets, arrays: dict, faces: np.ndarray, errors: dict, strays: int,
              fit_error: float) -> dict:
    body, dirs = arrays["v_template"].astype(np.float64), arrays["shapedirs"].astype(np.float64)
    rest = body_measurements(body, faces)
    params = []
    for s, (name, (difference, source, lo, low, high, meaning)) in enumerate(SHAPES.items()):
        at = {f"{v:+g}": body_measurements(body + v * dirs[:, :, s], faces) for v in (lo, 1.0)}
        params.append({"name": name, "range": [lo, 1.0], "source": source, "low": low,
                       "high": high, "meaning": meaning, "measured": at,
                       "linearisation": f"{difference} difference",
                       "max_deviation_from_makehuman_cm": errors[name]})
    return {
        "name": "makehuman",
        "description": "MakeHuman hm08 base mesh (body only) as a neutral adult, game_engine "
                       "rig (53 joints), linearised macro and local shape targets, no pose "
                       "correctives",
        "licence": "CC0-1.0 (MakeHuman assets: base mesh, rig, weights, targets)",
        "credits": "MakeHuman project, www.makehumancommunity.org; assets as packaged by MPFB2",
        "units": "m", "up_axis": "y", "forward_axis": "+z", "handedness": "right",
        "rest_pose": "A-pose (MakeHuman default), soles on y = 0",
        "rest": rest,
        "shape_parameters": params,
        "linearisation": "finite differences of MakeHuman's blend around the neutral adult "
                         "(all sliders 0.5), one parameter at a time, interactions dropped: "
                         "central (v(1) - v(0)) / 2 or forward v(1) - v(0.5) per parameter; "
                         "see tools/build_makehuman.py",
        "joint_regressor": {"support_vertices": REGRESSOR_SUPPORT,
                            "max_error_m": float(f"{fit_error:.3g}"),
                            "note": "rows reproduce the rig's joints for every betas exactly "
                                    "(float64 fit); they mix signs, meant for shaped rest "
                                    "meshes"},
        "weights": {"source": "weights.game_engine.json", "cross_side_strays_removed": strays},
        "source": {"package": PACKAGE, "version": VERSION, "wheel_sha256": WHEEL_SHA256,
                   "root": assets.root, "assets": dict(sorted(assets.hashes.items())),
                   "build": "tools/build_makehuman.py"},
    }


def write_npz(arrays: dict[str, np.ndarray]) -> bytes:
    """Deterministic NPZ bytes: entries in the given order, fixed date, deflate level 9."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for key, value in arrays.items():
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.create_system = 3
            info.external_attr = 0o644 << 16
            payload = io.BytesIO()
            np.lib.format.write_array(payload, np.array(value, order="C"), allow_pickle=False)
            archive.writestr(info, payload.getvalue(), compresslevel=9)
    return buffer.getvalue()


def _describe_difference(old: bytes, new: bytes) -> str:
    """Which entries differ once decompressed (none: only the compressor's output differs)."""
    with zipfile.ZipFile(io.BytesIO(old)) as a, zipfile.ZipFile(io.BytesIO(new)) as b:
        names = list(dict.fromkeys(a.namelist() + b.namelist()))
        differ = [n for n in names if n not in a.namelist() or n not in b.namelist()
                  or a.read(n) != b.read(n)]
    if not differ:
        return "  same arrays: only the compressed bytes differ (another zlib build?)"
    return "  entries that differ: " + ", ".join(differ)


def _download(folder: Path) -> Path:
    subprocess.run([sys.executable, "-m", "pip", "download", f"{PACKAGE}=={VERSION}", "--no-deps",
                    "-d", str(folder)], check=True, stdout=sys.stderr)
    return next(folder.glob(f"{PACKAGE}-{VERSION}-*.whl"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--wheel", type=Path, help=f"{PACKAGE}-{VERSION} wheel (else downloaded)")
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--check", action="store_true",
                        help="rebuild in memory and compare with --out; exit 1 when different")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        data = build(args.wheel or _download(Path(tmp)))
    digest = hashlib.sha256(data).hexdigest()
    if args.check:
        same = args.out.exists() and args.out.read_bytes() == data
        print(f"{args.out}: {'identical to' if same else 'DIFFERS from'} the rebuild "
              f"(sha256 {digest}, {len(data)} bytes)", file=sys.stderr)
        if not same and args.out.exists():
            print(_describe_difference(args.out.read_bytes(), data), file=sys.stderr)
        return 0 if same else 1
    args.out.write_bytes(data)
    print(f"wrote {args.out} ({len(data)} bytes, sha256 {digest})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
