"""posecli's native model file: an NPZ in the SMPL family's layout, read without pickle.

Keys (SMPL-family names; everything but ``v_template``, ``f``, ``weights`` and a tree optional):

==================  ============  ==================================================
``v_template``      (V, 3) float  rest mesh, metres
``f``               (F, 3) int    triangles, counter-clockwise seen from outside
``weights``         (V, J) float  skinning weights, non-negative, rows sum to 1
``kintree_table``   (2, J) int    row 0 parents (root -1 or 4294967295), row 1 joint ids
``parents``         (J,) int      instead of ``kintree_table``
``J_regressor``     (J, V) float  dense; or CSR as ``J_regressor_data``, ``_indices``,
                                  ``_indptr`` and ``_shape``; or fixed ``J`` (J, 3)
``shapedirs``       (V, 3, S)     shape blend shapes (S may be 0)
``posedirs``        (V, 3, P)     pose correctives, P = 9 (J - 1)
``joint_names``     (J,) str      default ``joint_0 ...``
``shape_names``     (S,) str      default ``beta_0 ...``
``cor_centers``     (V, 3) float  centres of rotation for ``skinning="cor"`` (optional)
``format_version``  () int        1
``metadata``        () str        JSON object: units, up axis, source, licence, and for
                                  the SMPL family ``family``, ``num_shape``,
                                  ``expression_start``, ``num_expression``
==================  ============  ==================================================

Optional extras a model family carries, kept in :attr:`BodyModel.extras`:

=============================  ==============  ================================================
``hands_components{l,r,}``     (C, 45) float   hand pose PCA basis (left, right, or MANO's one)
``hands_mean{l,r,}``           (45,) float     mean hand pose, axis-angle of 15 joints
``lmk_faces_idx``              (L,) int        faces holding the face landmarks (SMPL-X)
``lmk_bary_coords``            (L, 3) float    barycentric coordinates in those faces
``dynamic_lmk_faces_idx``      (A, L2) int     contour landmark faces per head-turn angle
``dynamic_lmk_bary_coords``    (A, L2, 3)      their barycentric coordinates
``vt`` / ``ft``                (T, 2) / (F, 3) texture coordinates and their faces
=============================  ==============  ================================================
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.kernels.kinematics import tree_levels
from posecli.model.body import BodyModel
from posecli.readers.npz import PickledMember, read_npz, shown

__all__ = ["MODEL_KEYS", "PickledMember", "load_native", "model_from_arrays", "model_to_arrays",
           "read_npz", "read_parents", "shown"]

FORMAT_VERSION = 1
_WEIGHT_SUM_TOLERANCE = 1e-4
_ROOT_UINT32 = 4294967295
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def load_native(path: str | Path, *, dtype: Any = np.float32) -> BodyModel:
    """Read and validate a native (or smplx-style) NPZ model."""
    path = Path(path)
    return model_from_arrays(read_npz(path, keys=MODEL_KEYS), source=str(path), dtype=dtype,
                             name=path.stem)


class _Checker:
    """Validation helpers that prefix every message with the file and key."""

    def __init__(self, arrays: Mapping[str, Any], source: str) -> None:
        self.arrays = arrays
        self.source = source

    def fail(self, key: str, message: str) -> PosecliError:
        return PosecliError(f"{self.source}: key '{shown(key)}': {message}")

    def get(self, key: str, required: bool = True) -> np.ndarray | None:
        if key not in self.arrays:
            if required:
                raise PosecliError(f"{self.source}: missing key '{key}' (keys found: "
                                   f"{listed(self.arrays)})")
            return None
        value = np.asarray(self.arrays[key])
        if value.dtype == object:
            raise self.fail(key, "expected a numeric array, found an object array")
        return value

    def numeric(self, key: str, shape: tuple, required: bool = True, kind: str = "float"):
        value = self.get(key, required)
        if value is None:
            return None
        allowed = "fiu" if kind == "float" else "iu"
        if value.dtype.kind not in allowed:
            raise self.fail(key, f"expected a {kind} array, found dtype {value.dtype}")
        if value.ndim != len(shape) or any(s is not None and s != n
                                           for s, n in zip(shape, value.shape, strict=True)):
            want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
            raise self.fail(key, f"expected shape {want}, found {shown(value.shape)}")
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise self.fail(key, "expected finite values, found NaN or infinity")
        if value.dtype.kind == "f" and value.size and float(np.abs(value).max()) > _FLOAT32_MAX:
            raise self.fail(key, f"expected values within float32 range, found "
                                 f"{np.abs(value).max():.3g} (a corrupted file?)")
        return value

    def names(self, key: str, count: int, default_prefix: str) -> tuple[str, ...]:
        value = self.get(key, required=False)
        if value is None:
            return tuple(f"{default_prefix}{i}" for i in range(count))
        if value.dtype.kind not in "US" or value.shape != (count,):
            raise self.fail(key, f"expected {count} strings, found {value.dtype} array of "
                                 f"shape {value.shape}")
        try:
            names = tuple(str(n.decode() if isinstance(n, bytes) else n)
                          for n in value.tolist())
        except UnicodeDecodeError:
            raise self.fail(key, "expected UTF-8 names, found undecodable bytes") from None
        if len(set(names)) != count:
            counts: dict[str, int] = {}
            for n in names:
                counts[n] = counts.get(n, 0) + 1
            dup = sorted(n for n, c in counts.items() if c > 1)
            raise self.fail(key, f"expected unique names, found duplicates "
                                 f"{', '.join(repr(shown(n, 30)) for n in dup[:5])}")
        return names


def _parent_values(raw: np.ndarray, key: str, check: _Checker) -> np.ndarray:
    """Parents as int64, -1 for the root (stored as -1 or as 4294967295, uint32's -1); any other
    value outside 0..J-1 is refused (before a cast could wrap it around)."""
    count = raw.shape[0]
    limits.check("JOINTS", count, f"{check.source}: key '{key}'")
    values = [int(p) for p in raw.tolist()]
    for j, p in enumerate(values):
        if p == _ROOT_UINT32:
            values[j] = p = -1
        if not -1 <= p < count:
            raise check.fail(key, f"joint {j} has parent {shown(p, 24)}, expected an index "
                                  f"below {count} (or -1 for the root)")
    return np.array(values, dtype=np.int64)


def _parents(check: _Checker) -> np.ndarray:
    if "kintree_table" in check.arrays:
        table = check.numeric("kintree_table", (2, None), kind="int")
        parents = _parent_values(table[0], "kintree_table", check)
        ids = [int(i) for i in table[1].tolist()]
        if sorted(ids) != list(range(len(ids))):
            raise check.fail("kintree_table", f"expected row 1 to hold joint ids 0..{len(ids)-1}"
                                              f", found {shown(ids[:10])}")
        out = np.empty_like(parents)
        out[np.array(ids, dtype=np.int64)] = parents
        parents = out
    else:
        parents = _parent_values(check.numeric("parents", (None,), kind="int"), "parents", check)
    try:
        tree_levels(parents)
    except PosecliError as exc:
        key = "kintree_table" if "kintree_table" in check.arrays else "parents"
        raise check.fail(key, str(exc)) from None
    return parents


def _regressor(check: _Checker, v_template: np.ndarray, n_joints: int) -> np.ndarray:
    n_verts = v_template.shape[0]
    if "J_regressor" in check.arrays:
        return check.numeric("J_regressor", (n_joints, n_verts))
    if "J_regressor_data" in check.arrays:
        shape = check.numeric("J_regressor_shape", (2,), kind="int")
        if tuple(shape.tolist()) != (n_joints, n_verts):
            raise check.fail("J_regressor_shape", f"expected the sparse J_regressor's shape "
                                                  f"({n_joints}, {n_verts}), found "
                                                  f"{shown(tuple(shape.tolist()))}")
        data = check.numeric("J_regressor_data", (None,))
        indices = check.numeric("J_regressor_indices", (data.shape[0],), kind="int")
        indptr = check.numeric("J_regressor_indptr", (n_joints + 1,), kind="int")
        if indices.size and (indices.min() < 0 or indices.max() >= n_verts):
            raise check.fail("J_regressor_indices", f"expected vertex indices below {n_verts}")
        if np.any(np.diff(indptr) < 0) or indptr[0] != 0 or indptr[-1] != data.shape[0]:
            raise check.fail("J_regressor_indptr", "expected a non-decreasing CSR row pointer "
                                                   f"from 0 to {data.shape[0]}")
        limits.check("ARRAY_BYTES", n_joints * n_verts * 8,
                     f"{check.source}: key 'J_regressor_shape': the dense regressor")
        dense = np.zeros((n_joints, n_verts), dtype=np.float64)
        rows = np.repeat(np.arange(n_joints), np.diff(indptr))
        np.add.at(dense, (rows, indices), data)
        return dense
    if "J" in check.arrays:
        # Fixed joints: a regressor that reproduces them exactly is not available in general, so
        # joints stay where they are under shape changes (documented limitation of such files).
        raise check.fail("J", "fixed joints without a J_regressor are not supported yet; add "
                              "'J_regressor' (J, V)")
    raise PosecliError(f"{check.source}: missing key 'J_regressor' (or its CSR parts "
                       "'J_regressor_data', '_indices', '_indptr', '_shape')")


def model_from_arrays(
    arrays: Mapping[str, Any], *, source: str, dtype: Any = np.float32, name: str = "model",
) -> BodyModel:
    """Validate arrays in the native layout and build a :class:`BodyModel` in ``dtype``."""
    check = _Checker(arrays, source)
    v_template = check.numeric("v_template", (None, 3))
    n_verts = v_template.shape[0]
    limits.check("VERTICES", n_verts, f"{check.source}: key 'v_template'")
    if n_verts == 0:
        raise check.fail("v_template", "expected at least one vertex, found none")
    faces = check.numeric("f", (None, 3), kind="int")
    if faces.size and (faces.min() < 0 or faces.max() >= n_verts):
        bad = faces[(faces < 0) | (faces >= n_verts)][0]
        raise check.fail("f", f"expected vertex indices in 0..{n_verts - 1}, found {int(bad)}")
    parents = _parents(check)
    n_joints = parents.shape[0]
    weights = check.numeric("weights", (n_verts, n_joints))
    if np.any(weights < 0):
        v = int(np.argwhere(weights < 0)[0, 0])
        raise check.fail("weights", f"expected non-negative weights, found {weights[v].min():g}"
                                    f" at vertex {v}")
    sums = weights.sum(axis=1, dtype=np.float64)
    off = np.abs(sums - 1) > _WEIGHT_SUM_TOLERANCE
    if np.any(off):
        v = int(np.flatnonzero(off)[0])
        raise check.fail("weights", f"expected each vertex's weights to sum to 1, found "
                                    f"{sums[v]:.6g} at vertex {v} ({int(off.sum())} vertices)")
    regressor = _regressor(check, v_template, n_joints)
    shapedirs = check.numeric("shapedirs", (n_verts, 3, None), required=False)
    if shapedirs is None:
        shapedirs = np.zeros((n_verts, 3, 0))
    posedirs = check.numeric("posedirs", (n_verts, 3, None), required=False)
    if posedirs is None:
        posedirs = np.zeros((n_verts, 3, 0))
    elif posedirs.shape[2] not in (0, 9 * (n_joints - 1)):
        raise check.fail("posedirs", f"expected shape ({n_verts}, 3, {9 * (n_joints - 1)}) for "
                                     f"{n_joints} joints, found {posedirs.shape}")
    metadata = _metadata(check)
    centres = check.numeric("cor_centers", (n_verts, 3), required=False)
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise PosecliError(f"dtype: expected float32 or float64, found {dtype}")
    extras = _extras(check, len(faces), dtype)
    return BodyModel(
        v_template=np.ascontiguousarray(v_template, dtype=dtype),
        faces=np.ascontiguousarray(faces, dtype=np.int64),
        weights=np.ascontiguousarray(weights, dtype=dtype),  # as stored, like the reference
        parents=parents,
        J_regressor=np.ascontiguousarray(regressor, dtype=dtype),
        shapedirs=np.ascontiguousarray(shapedirs, dtype=dtype),
        posedirs=np.ascontiguousarray(posedirs, dtype=dtype),
        joint_names=check.names("joint_names", n_joints, "joint_"),
        shape_names=check.names("shape_names", shapedirs.shape[2], "beta_"),
        name=name,
        metadata=metadata,
        extras=extras,
        cor_centers=None if centres is None else np.array(centres, dtype=dtype),
    )


# Extra key -> (shape with "C" etc. free and "F" the face count, kind, index bound key or None)
EXTRA_KEYS: dict[str, tuple[tuple[Any, ...], str, str | None]] = {
    **{f"hands_components{s}": ((None, 45), "float", None) for s in ("l", "r", "")},
    **{f"hands_mean{s}": ((45,), "float", None) for s in ("l", "r", "")},
    "lmk_faces_idx": ((None,), "int", "f"),
    "lmk_bary_coords": (("lmk_faces_idx", 3), "float", None),
    "dynamic_lmk_faces_idx": ((None, None), "int", "f"),
    "dynamic_lmk_bary_coords": (("dynamic_lmk_faces_idx", "dynamic_lmk_faces_idx", 3), "float",
                                None),
    "vt": ((None, 2), "float", None),
    "ft": ((None, 3), "int", "vt"),
}
# Every key :func:`model_from_arrays` reads; the other members of a model file stay unread.
MODEL_KEYS = frozenset(("v_template", "f", "weights", "kintree_table", "parents", "J_regressor",
                        "J_regressor_data", "J_regressor_indices", "J_regressor_indptr",
                        "J_regressor_shape", "J", "shapedirs", "posedirs", "joint_names",
                        "shape_names", "metadata", "format_version", "cor_centers",
                        *EXTRA_KEYS))
_PAIRS = {"lmk_bary_coords": "lmk_faces_idx", "dynamic_lmk_bary_coords": "dynamic_lmk_faces_idx",
          "ft": "vt", **{f"hands_mean{s}": f"hands_components{s}" for s in ("l", "r", "")}}


def _extras(check: _Checker, n_faces: int, dtype: np.dtype) -> dict[str, np.ndarray]:
    """Validated copies of the optional family arrays present (floats in ``dtype``)."""
    out: dict[str, np.ndarray] = {}
    for key, (shape, kind, bound) in EXTRA_KEYS.items():
        if key not in check.arrays:
            continue
        partner = _PAIRS.get(key)
        if partner and partner not in check.arrays:
            raise PosecliError(f"{check.source}: key '{key}' needs key '{partner}' beside it")
        dims = tuple(out[s].shape[i] if isinstance(s, str) else s
                     for i, s in enumerate(shape))
        value = check.numeric(key, dims, kind=kind)
        if bound is not None and value.size:
            limit = n_faces if bound == "f" else len(out[bound])
            if value.min() < 0 or value.max() >= limit:
                raise check.fail(key, f"expected indices in 0..{limit - 1}, found "
                                      f"{int(value.min())}..{int(value.max())}")
        out[key] = np.array(value, dtype=dtype if kind == "float" else np.int64)
    return out


def read_parents(arrays: Mapping[str, Any], source: str) -> np.ndarray:
    """The validated ``parents (J,)`` of arrays in the native layout (``kintree_table`` or
    ``parents``)."""
    return _parents(_Checker(arrays, source))


def _metadata(check: _Checker) -> dict[str, Any]:
    meta: dict[str, Any] = {"units": "m", "up_axis": "y"}
    raw = check.get("metadata", required=False)
    if raw is not None:
        if raw.dtype.kind not in "US" or raw.ndim != 0:
            raise check.fail("metadata", f"expected a JSON string, found {raw.dtype} array of "
                                         f"shape {raw.shape}")
        item = raw.item()
        meta.update(parse_metadata(item.decode("latin-1") if isinstance(item, bytes) else item,
                                   check.source))
        shape_parameters(meta, check)
    version = check.get("format_version", required=False)
    if version is not None:
        if version.ndim != 0 or version.dtype.kind not in "iu" or int(version) > FORMAT_VERSION:
            raise check.fail("format_version", f"expected an integer <= {FORMAT_VERSION}, found "
                                               f"{shown(version)}")
    return meta


_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)


def parse_metadata(text: str, source: str) -> dict[str, Any]:
    """The JSON object of a model's ``metadata``, its nesting depth checked (``NESTING``) before
    it is parsed, so a deeply nested document gives one line, not a RecursionError."""
    where = f"{source}: key 'metadata'"
    bare = _STRING.sub("", str(text))
    if "[" in bare or "{" in bare:
        steps = np.frombuffer(bare.encode("utf-8", "replace"), dtype=np.uint8)
        # depth after each character: +1 for [ and {, -1 for ] and }
        delta = (np.isin(steps, (91, 123)).astype(np.int64)
                 - np.isin(steps, (93, 125)).astype(np.int64))
        limits.check("NESTING", int(np.cumsum(delta).max()), f"{where}: JSON nesting depth")
    try:
        parsed = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise PosecliError(f"{where}: expected a JSON object, found invalid JSON "
                           f"({shown(exc, 80)})") from None
    if not isinstance(parsed, dict):
        raise PosecliError(f"{where}: expected a JSON object, found {type(parsed).__name__}")
    if "skinning" in parsed:
        from posecli.model.skinning import check_method

        check_method(parsed["skinning"], f"{where}: 'skinning'")
    family = parsed.get("family")
    if family is not None and not isinstance(family, str):
        raise PosecliError(f"{where}: 'family': expected a name (a string), found "
                           f"{type(family).__name__}")
    for name in ("num_shape", "expression_start", "num_expression"):
        value = parsed.get(name)
        if value is not None and (not isinstance(value, int) or isinstance(value, bool)
                                  or value < 0):
            raise PosecliError(f"{where}: '{name}': expected a non-negative integer, found "
                               f"{shown(json.dumps(value), 40)}")
    return parsed


def shape_parameters(meta: Mapping[str, Any], check: _Checker) -> None:
    """Check the documented ``shape_parameters`` table of a model's metadata, if it has one: one
    object per shape component, each with a ``name`` string, ``range`` two numbers and a
    ``meaning`` string where given."""
    table = meta.get("shape_parameters")
    if table is None:
        return
    count = check.arrays["shapedirs"].shape[-1] if "shapedirs" in check.arrays else 0
    where = "metadata 'shape_parameters'"
    if not isinstance(table, list) or len(table) != count or not table:
        found = (f"{len(table)} entries" if isinstance(table, list) else type(table).__name__)
        raise check.fail("metadata", f"{where}: expected a list of {count} entries (one per "
                                     f"shape component), found {found}")
    for i, entry in enumerate(table):
        ok = (isinstance(entry, dict) and isinstance(entry.get("name"), str)
              and isinstance(entry.get("meaning", ""), str))
        span = entry.get("range", [0, 0]) if isinstance(entry, dict) else None
        ok = ok and isinstance(span, list) and len(span) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in span)
        if not ok:
            raise check.fail("metadata", f"{where}[{i}]: expected an object with 'name' (a "
                                         "string), 'range' (two numbers) and 'meaning' (a "
                                         f"string), found {shown(json.dumps(entry), 40)}")


def listed(keys: Any, count: int = 12) -> str:
    """Some of ``keys``, fit for a one-line message."""
    names = sorted(str(k) for k in keys)
    text = ", ".join(shown(k, 30) for k in names[:count])
    more = f" and {len(names) - count} more" if len(names) > count else ""
    return (text + more) or "none"


def model_to_arrays(model: BodyModel) -> dict[str, np.ndarray]:
    """The native NPZ arrays of ``model`` (a lossless round trip through
    :func:`model_from_arrays`); centres of rotation are written when the model has them, given
    or computed."""
    centres = model.known_cor_centers
    return {
        **({} if centres is None else {"cor_centers": centres}),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "v_template": model.v_template,
        "f": model.faces.astype(np.int32 if model.num_vertices < 2**31 else np.int64),
        "weights": model.weights,
        "parents": model.parents,
        "J_regressor": model.J_regressor,
        "shapedirs": model.shapedirs,
        "posedirs": model.posedirs,
        "joint_names": np.array(model.joint_names, dtype=str),
        "shape_names": np.array(model.shape_names, dtype="U") if model.shape_names
        else np.zeros(0, dtype="U1"),
        "metadata": np.array(json.dumps(dict(model.metadata), sort_keys=True)),
        **{k: np.asarray(v) for k, v in model.extras.items()},
    }
