import json

import numpy as np
import pytest

from posecli.errors import PosecliError
from posecli.model.synthetic import random_model_arrays
from posecli.readers import load_model
from posecli.readers.native import load_native, model_from_arrays, model_to_arrays

from reference import forward as reference_forward


def base():
    return random_model_arrays(30, 4, 2, seed=1)


def with_(**changes):
    arrays = base()
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v(arrays) if callable(v) else v
    return arrays


def _cycle(a):
    return np.array([-1, 2, 3, 1])


def _two_roots(a):
    return np.array([-1, 0, -1, 2])


def _neg_weight(a):
    w = a["weights"].copy()
    w[3, :2] = [1.5, -0.5]
    w[3, 2:] = 0
    return w


def _unnormalised(a):
    return a["weights"] * 1.1


BAD_MODELS = [
    ("missing v_template", with_(v_template=None), "missing key 'v_template'"),
    ("missing weights", with_(weights=None), "missing key 'weights'"),
    ("missing tree", with_(parents=None), "missing key 'parents'"),
    ("wrong v_template shape", with_(v_template=np.zeros((30, 2))),
     r"key 'v_template': expected shape \(\?, 3\), found \(30, 2\)"),
    ("weights wrong V", with_(weights=lambda a: a["weights"][:20]),
     r"key 'weights': expected shape \(30, 4\), found \(20, 4\)"),
    ("faces out of range", with_(f=lambda a: np.vstack([a["f"], [[0, 1, 30]]])),
     "key 'f': expected vertex indices in 0..29, found 30"),
    ("negative faces", with_(f=lambda a: np.vstack([a["f"], [[0, -1, 2]]])),
     "found -1"),
    ("float faces", with_(f=lambda a: a["f"].astype(float)), "key 'f': expected a int array"),
    ("negative weights", with_(weights=_neg_weight), "expected non-negative weights"),
    ("weights not summing to 1", with_(weights=_unnormalised),
     "expected each vertex's weights to sum to 1, found 1.1"),
    ("cycle", with_(parents=_cycle), "key 'parents': .*exactly one root|cycle"),
    ("two roots", with_(parents=_two_roots), "exactly one root .*found 2"),
    ("parent out of range", with_(parents=np.array([-1, 0, 9, 1])), "expected an index below 4"),
    ("NaN vertex", with_(v_template=lambda a: np.where(np.arange(30)[:, None] == 4, np.nan,
                                                       a["v_template"])),
     "key 'v_template': expected finite values"),
    ("posedirs wrong P", with_(posedirs=np.zeros((30, 3, 10))),
     r"key 'posedirs': expected shape \(30, 3, 27\)"),
    ("regressor wrong shape", with_(J_regressor=np.zeros((3, 30))),
     r"key 'J_regressor': expected shape \(4, 30\)"),
    ("joint names count", with_(joint_names=np.array(["a", "b"])), "expected 4 strings"),
    ("duplicate joint names", with_(joint_names=np.array(["a", "b", "a", "c"])),
     "duplicates"),
    ("metadata not JSON", with_(metadata=np.array("{not json")), "expected a JSON object"),
    ("future format", with_(format_version=np.array(99)), "key 'format_version'"),
]


@pytest.mark.parametrize("arrays,message", [c[1:] for c in BAD_MODELS],
                         ids=[c[0] for c in BAD_MODELS])
def test_bad_model_arrays(tmp_path, arrays, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(PosecliError, match=message) as info:
        load_native(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_object_array_refused_without_unpickling(tmp_path):
    path = tmp_path / "obj.npz"
    arrays = base()
    arrays["joint_names"] = np.array([{"a": 1}, None, 3, "x"], dtype=object)
    np.savez(path, **arrays)
    with pytest.raises(PosecliError, match="key 'joint_names': expected a numeric or string "
                                           "array, found an object array"):
        load_native(path)


@pytest.mark.parametrize("content,message", [
    (b"", "expected an NPZ archive"),
    (b"PK\x03\x04garbage", "expected an NPZ archive"),
    (b"not a zip at all" * 10, "expected an NPZ archive"),
])
def test_unreadable_files(tmp_path, content, message):
    path = tmp_path / "broken.npz"
    path.write_bytes(content)
    with pytest.raises(PosecliError, match=message):
        load_native(path)


def test_truncated_file(tmp_path):
    path = tmp_path / "full.npz"
    np.savez(path, **base())
    cut = tmp_path / "cut.npz"
    cut.write_bytes(path.read_bytes()[:-200])
    with pytest.raises(PosecliError, match="cut.npz"):
        load_native(cut)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(PosecliError, match="no such file"):
        load_model(tmp_path / "nope.npz")
    with pytest.raises(PosecliError, match="did you mean tiny"):
        load_model("tinyy")


def test_kintree_table_uint32_root_and_unsorted_ids(tmp_path):
    arrays = base()
    parents = arrays.pop("parents")
    order = np.array([2, 0, 3, 1])  # columns in a shuffled order
    table = np.stack([np.where(parents < 0, 4294967295, parents)[order], order]).astype(np.uint32)
    arrays["kintree_table"] = table
    path = tmp_path / "k.npz"
    np.savez(path, **arrays)
    model = load_native(path)
    np.testing.assert_array_equal(model.parents, parents)


def test_sparse_regressor_parts(tmp_path):
    arrays = base()
    dense = arrays.pop("J_regressor")
    rows, cols = np.nonzero(dense)
    arrays.update(J_regressor_data=dense[rows, cols], J_regressor_indices=cols,
                  J_regressor_indptr=np.searchsorted(rows, np.arange(dense.shape[0] + 1)),
                  J_regressor_shape=np.array(dense.shape))
    model = model_from_arrays(arrays, source="x", dtype=np.float64)
    np.testing.assert_allclose(model.J_regressor, dense)


def test_round_trip_native(tmp_path):
    arrays = base()
    arrays["metadata"] = np.array(json.dumps({"units": "m", "note": "x"}))
    model = model_from_arrays(arrays, source="x", dtype=np.float64)
    path = tmp_path / "rt.npz"
    np.savez(path, **model_to_arrays(model))
    again = load_native(path, dtype=np.float64)
    for key in ("v_template", "faces", "weights", "parents", "J_regressor", "shapedirs",
                "posedirs"):
        np.testing.assert_array_equal(getattr(again, key), getattr(model, key))
    assert again.joint_names == model.joint_names
    assert again.metadata["note"] == "x"


def test_optional_parts_missing():
    arrays = with_(shapedirs=None, posedirs=None)
    model = model_from_arrays(arrays, source="x")
    assert model.num_betas == 0 and model.num_pose_correctives == 0
    assert model.joint_names == ("joint_0", "joint_1", "joint_2", "joint_3")
    out = model.forward(pose=np.full((4, 3), 0.2))
    v, j, _ = reference_forward(model.astype(np.float64), np.full((4, 3), 0.2))
    np.testing.assert_allclose(out.vertices, v, atol=1e-5)
    np.testing.assert_allclose(out.joints, j, atol=1e-5)
