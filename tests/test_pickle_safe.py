"""The restricted unpickler: what model pickles hold is read back exactly, anything that would
run code is refused before it runs, and broken files give one clear line."""

from __future__ import annotations

import builtins
import copyreg
import os
import pickle
import subprocess
import sys
import types

import numpy as np
import pytest

from posecli import PosecliError, load_model
from posecli.readers.pickle_safe import load_npz_member, load_pickle, loads_pickle

import smpl_files as sf


def _loads(data: bytes):
    return loads_pickle(data, "test.pkl")


# What model files hold ---------------------------------------------------------------------------
ARRAYS = [
    np.arange(12, dtype=np.float64).reshape(3, 4) / 7,
    np.linspace(-1, 1, 10, dtype=np.float32),
    np.array([[0, 1, 2], [4294967295, 5, 6]], dtype=np.int64),
    np.arange(6, dtype=np.uint32).reshape(2, 3),
    np.array([True, False, True]),
    np.arange(5, dtype=">f8"),
    np.zeros((0, 3)),
    np.array(3.5),
]


@pytest.mark.parametrize("index", range(len(ARRAYS)))
def test_python2_arrays_round_trip(index):
    arr = ARRAYS[index]
    out = _loads(sf.py2_dumps({"a": arr}))["a"]
    assert out.shape == arr.shape and out.dtype == arr.dtype.newbyteorder("=")
    np.testing.assert_array_equal(out, arr)
    assert out.dtype.isnative and out.flags.c_contiguous and out.flags.writeable


@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5])
@pytest.mark.parametrize("index", [0, 2, 5])
def test_python3_arrays_round_trip(protocol, index):
    arr = ARRAYS[index]
    for a in (arr, np.asfortranarray(arr)):
        out = _loads(pickle.dumps({"a": a, "n": np.float64(2.5), "i": np.int32(-3)},
                                  protocol=protocol))
        np.testing.assert_array_equal(out["a"], a)
        assert out["n"] == 2.5 and out["i"] == -3


def test_python2_strings_and_containers():
    obj = {"bs_style": "lbs", "name": "caf\xe9", "u": sf.Unicode("\u00e9t\u00e9"),
           "info": {"n": 70000, "neg": -5, "big": 2**40, "f": 0.25, "t": (1, 2, 3, 4)},
           "l": [1, "x", None, True], "e": (), "s": sf.Reduce(sf.Global("__builtin__", "set"),
                                                            (["a", "b"],))}
    out = _loads(sf.py2_dumps(obj))
    assert out["bs_style"] == "lbs" and out["name"] == "caf\xe9" and out["u"] == "\u00e9t\u00e9"
    assert out["info"] == {"n": 70000, "neg": -5, "big": 2**40, "f": 0.25, "t": (1, 2, 3, 4)}
    assert out["l"] == [1, "x", None, True] and out["e"] == () and out["s"] == {"a", "b"}
    # the writer agrees with the stock unpickler on plain data
    plain = {k: v for k, v in obj.items() if k not in ("s",)}
    plain["u"] = "\u00e9t\u00e9"
    assert sf.pickle_roundtrip_check(plain) == plain


def test_scipy_sparse_without_scipy_installed_layout():
    dense = np.zeros((4, 6))
    dense[[0, 1, 3, 3], [5, 0, 2, 3]] = [1.5, -2.0, 0.25, 4.0]
    out = _loads(sf.py2_dumps({"J_regressor": sf.csc_matrix(dense)}))
    np.testing.assert_array_equal(out["J_regressor"], dense)


@pytest.mark.parametrize("protocol", [2, 5])
@pytest.mark.parametrize("kind", ["csc_matrix", "csr_matrix", "coo_matrix", "csc_array"])
def test_real_scipy_sparse(protocol, kind):
    sp = pytest.importorskip("scipy.sparse")
    rng = np.random.default_rng(0)
    dense = rng.random((7, 30)) * (rng.random((7, 30)) < 0.2)
    mat = getattr(sp, kind)(dense)
    out = _loads(pickle.dumps({"m": mat}, protocol=protocol))["m"]
    np.testing.assert_array_equal(out, dense)


def test_chumpy_objects():
    x = np.arange(24, dtype=np.float64).reshape(2, 3, 4)
    ch = sf.chumpy_ch(x)
    sel = sf.chumpy_select(sf.chumpy_ch(x.ravel()), np.array([5, 1, 0, 23]), (2, 2))
    reshape = sf.NewObj(sf.Global("chumpy.reordering", "Reshape"),
                        {"a": sf.chumpy_ch(x), "newshape": (4, 6)})
    transpose = sf.NewObj(sf.Global("chumpy.reordering", "transpose"),
                          {"a": sf.chumpy_ch(x), "axes": (2, 0, 1)})
    out = _loads(sf.py2_dumps({"ch": ch, "sel": sel, "r": reshape, "t": transpose}))
    np.testing.assert_array_equal(out["ch"], x)
    np.testing.assert_array_equal(out["sel"], [[5, 1], [0, 23]])
    np.testing.assert_array_equal(out["r"], x.reshape(4, 6))
    np.testing.assert_array_equal(out["t"], x.transpose(2, 0, 1))


@pytest.fixture()
def fake_chumpy(monkeypatch):
    """Stand-in classes importable as chumpy.ch.Ch, so the stock pickler writes them as chumpy
    wrote its objects (protocol 2: NEWOBJ then BUILD with the __dict__)."""
    package, module = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")

    class Ch:
        pass

    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    module.Ch = Ch
    package.ch = module
    monkeypatch.setitem(sys.modules, "chumpy", package)
    monkeypatch.setitem(sys.modules, "chumpy.ch", module)
    return Ch


@pytest.mark.parametrize("protocol", [0, 1, 2, 4])
def test_chumpy_written_by_the_stock_pickler(fake_chumpy, protocol):
    ch = fake_chumpy()
    ch.__dict__.update(x=np.ones((2, 3)), _dirty_vars={"x"}, _itr=None)
    data = pickle.dumps({"shapedirs": ch}, protocol=protocol)
    np.testing.assert_array_equal(_loads(data)["shapedirs"], np.ones((2, 3)))


def test_object_arrays_hold_only_what_was_read():
    arr = np.empty(2, dtype=object)
    arr[0], arr[1] = {"a": 1}, np.arange(3)
    out = _loads(pickle.dumps({"o": arr}, protocol=3))["o"]
    assert out.dtype == object and out[0] == {"a": 1}
    np.testing.assert_array_equal(out[1], np.arange(3))


# What would run code ------------------------------------------------------------------------------
class _Reduce:
    """An object whose pickle calls ``func(*args)`` when read."""

    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return self.func, self.args


def _payloads(marker):
    touch = f"touch {marker}"
    write = f"open({str(marker)!r}, 'w').write('ran')"
    return {
        "os.system": pickle.dumps(_Reduce(os.system, touch), protocol=2),
        "os.system by name": (b"\x80\x02cos\nsystem\nq\x00X" + len(touch).to_bytes(4, "little")
                              + touch.encode() + b"\x85R."),
        "eval": pickle.dumps(_Reduce(eval, write), protocol=2),
        "builtins.exec": pickle.dumps(_Reduce(builtins.exec, write), protocol=4),
        "subprocess": pickle.dumps(_Reduce(subprocess.check_call, ["touch", str(marker)]),
                                   protocol=5),
        "protocol 0 INST": f"(S'{touch}'\nios\nsystem\n.".encode(),
        "nested in a chumpy state": sf.py2_dumps({"shapedirs": sf.NewObj(
            sf.Global("chumpy.ch", "Ch"),
            {"x": sf.Reduce(sf.Global("posix", "system"), (touch,))})}),
        "nested in an array's data": sf.py2_dumps({"v": sf.Reduce(
            sf.Global("numpy.core.multiarray", "_reconstruct"),
            (sf.Reduce(sf.Global("builtins", "eval"), (write,)), (0,), "b"))}),
        "pickle.loads inside": pickle.dumps(_Reduce(pickle.loads, pickle.dumps(
            _Reduce(os.system, touch))), protocol=2),
        "getattr": sf.py2_dumps(sf.Reduce(sf.Global("__builtin__", "getattr"), (sf.Reduce(
            sf.Global("__builtin__", "__import__"), ("os",)), "system"))),
        "importlib": b"\x80\x02cimportlib\nimport_module\nX\x02\x00\x00\x00os\x85R.",
        "numpy.load": pickle.dumps(_Reduce(np.load, str(marker)), protocol=2),
    }


@pytest.mark.parametrize("name", list(_payloads("m")))
def test_code_is_refused_and_never_runs(tmp_path, name):
    marker = tmp_path / "marker"
    data = _payloads(marker)[name]
    path = tmp_path / "evil.pkl"
    path.write_bytes(data)
    with pytest.raises(PosecliError) as exc:
        load_pickle(path)
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg and "refused" in msg
    assert "nothing in the file was run" in msg or "bare" in msg
    with pytest.raises(PosecliError):
        load_model(path)
    assert not marker.exists()


def test_copyreg_extension_codes_are_refused(tmp_path):
    marker = tmp_path / "marker"
    copyreg.add_extension("posix", "system", 0xF1)
    try:
        data = b"\x80\x02\x82\xf1X" + len(f"touch {marker}").to_bytes(4, "little") + \
            f"touch {marker}".encode() + b"\x85R."
        with pytest.raises(PosecliError, match="posix.system"):
            _loads(data)
    finally:
        copyreg.remove_extension("posix", "system", 0xF1)
    assert not marker.exists()


def test_refused_message_names_the_global():
    data = pickle.dumps(_Reduce(os.system, "true"), protocol=2)
    with pytest.raises(PosecliError, match=r"asks for '(posix|os)\.system'"):
        _loads(data)


@pytest.mark.parametrize("label,data,message", [
    ("memory bomb", sf.py2_dumps({"a": sf.Reduce(
        sf.Global("numpy.core.multiarray", "_reconstruct"),
        (sf.Global("numpy", "ndarray"), (0,), "b"))}), "malformed numpy array state"),
    ("unknown chumpy class", sf.py2_dumps({"a": sf.NewObj(sf.Global("chumpy.ch_ops", "add"),
                                                          {})}), "chumpy class"),
    ("persistent id", b"\x80\x02X\x01\x00\x00\x00aQ.", "persistent"),
    ("bare class", sf.py2_dumps({"a": sf.Global("numpy", "ndarray")}), "bare"),
    ("structured dtype", pickle.dumps(np.zeros(2, dtype=[("a", "f4")]), protocol=2),
     "structured"),
    ("empty", b"", "empty file"),
    ("zip", b"PK\x03\x04rest", "ZIP archive"),
    ("truncated", sf.py2_dumps({"a": np.arange(10.0)})[:-30], "truncated"),
    ("garbage", b"\x80\x02\xff\xfe", "corrupted"),
])
def test_broken_pickles_give_one_line(label, data, message):
    with pytest.raises(PosecliError, match=message) as exc:
        _loads(data)
    assert "\n" not in str(exc.value)


def test_array_size_is_checked_before_allocating():
    """An array state claiming 10**12 elements over 8 bytes of data is refused unallocated."""
    pickler = sf.Py2Pickler()
    pickler.out += b"\x80\x02}U\x01a"
    pickler.save(sf.Reduce(sf.Global("numpy.core.multiarray", "_reconstruct"),
                           (sf.Global("numpy", "ndarray"), (0,), "b")))
    pickler.save((1, (10**12,), np.dtype("f8"), False, b"\x00" * 8))
    pickler.out += b"bs."
    with pytest.raises(PosecliError, match="needs 8000000000000 bytes"):
        _loads(bytes(pickler.out))


def test_cycles_are_refused():
    loop: list = []
    loop.append(loop)
    with pytest.raises(PosecliError, match="cyclic"):
        _loads(pickle.dumps(loop, protocol=2))


# NPZ object members ---------------------------------------------------------------------------
def test_npz_object_members(tmp_path):
    sp = pytest.importorskip("scipy.sparse")
    dense = np.eye(3, 5)
    path = tmp_path / "m.npz"
    marker = tmp_path / "marker"
    np.savez(path, J_regressor=np.array(sp.csc_matrix(dense), dtype=object),
             evil=np.array(_Reduce(os.system, f"touch {marker}"), dtype=object))
    np.testing.assert_array_equal(load_npz_member(path, "J_regressor"), dense)
    with pytest.raises(PosecliError, match="refused"):
        load_npz_member(path, "evil")
    assert not marker.exists()


def test_unused_pickled_npz_keys_are_never_read(tmp_path):
    """An smplx-style NPZ holds pickled dicts (joint2num ...): posecli never unpickles a key it
    does not use, so even a hostile one there does nothing."""
    marker = tmp_path / "marker"
    raw = sf.family_arrays("mano", num_betas=10, seed=3)
    raw["joint2num"] = np.array(_Reduce(os.system, f"touch {marker}"), dtype=object)
    path = sf.write_npz(tmp_path / "MANO_RIGHT.npz", raw)
    model = load_model(path)
    assert model.num_joints == 16 and "joint2num" in model.metadata["ignored_keys"]
    assert not marker.exists()


def test_reader_imports_no_heavy_package(tmp_path):
    path = sf.write_pkl(tmp_path / "MANO_RIGHT.pkl", sf.family_arrays("mano", num_betas=10))
    code = ("import sys; from posecli import load_model; m = load_model(sys.argv[1]); "
            "bad = [k for k in ('scipy', 'chumpy', 'torch', 'smplx') if k in sys.modules]; "
            "assert not bad, bad; print(m.num_joints)")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                         text=True, env=env, check=True)
    assert out.stdout.strip() == "16"
