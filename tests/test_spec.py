import numpy as np
import pytest

import posecli
from posecli.kernels.rotations import euler_to_matrix, quat_to_matrix, rotvec_to_matrix
from posecli.motion.spec import SpecError, load_document, parse_pose_spec


@pytest.fixture(scope="module")
def tiny():
    return posecli.load_model("tiny")


def parse(text, model):
    return parse_pose_spec(load_document(text, "spec.yaml"), model, "spec.yaml")


def test_every_notation(tiny):
    spec = parse("""
betas: [0.5, -1.0]
transl: [0.1, 0.0, -0.2]
degrees: false
pose:
  pelvis: [0.0, 0.3, 0.0]
  left_elbow: {euler: [0, -90, 0], order: XYZ, degrees: true}
  neck: {quat_wxyz: [0.995, 0.0998, 0, 0]}
  head: {matrix: [[1,0,0],[0,1,0],[0,0,1]]}
  right_knee: {axis_angle: [0.4, 0, 0]}
  left_knee: {quat_xyzw: [0, 0, 0.6, 0.8]}
  right_elbow: {euler: [0.1, 0.2, 0.3], order: zyx}
""", tiny)
    names = tiny.joint_names
    r = spec.rotations
    np.testing.assert_allclose(spec.betas, [0.5, -1.0, 0, 0])
    np.testing.assert_allclose(spec.transl, [0.1, 0.0, -0.2])
    np.testing.assert_allclose(r[names.index("pelvis")], rotvec_to_matrix([0, 0.3, 0]))
    np.testing.assert_allclose(r[names.index("left_elbow")],
                               euler_to_matrix(np.radians([0, -90, 0]), "XYZ"), atol=1e-15)
    q = np.array([0.995, 0.0998, 0, 0])
    np.testing.assert_allclose(r[names.index("neck")],
                               quat_to_matrix(q / np.linalg.norm(q), scalar_first=True))
    np.testing.assert_allclose(r[names.index("head")], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(r[names.index("left_knee")], quat_to_matrix([0, 0, 0.6, 0.8]))
    np.testing.assert_allclose(r[names.index("right_elbow")],
                               euler_to_matrix([0.1, 0.2, 0.3], "zyx"))
    untouched = [i for i, n in enumerate(names) if n == "spine1"]
    np.testing.assert_array_equal(r[untouched[0]], np.eye(3))


def test_degrees_default_applies_to_bare_lists(tiny):
    a = parse("degrees: true\npose: {left_knee: [90, 0, 0]}", tiny)
    b = parse("pose: {left_knee: [1.5707963267948966, 0, 0]}", tiny)
    np.testing.assert_allclose(a.rotations, b.rotations, atol=1e-15)
    c = parse("degrees: true\npose: {left_knee: {axis_angle: [1.5707963267948966, 0, 0], "
              "degrees: false}}", tiny)
    np.testing.assert_allclose(c.rotations, b.rotations, atol=1e-15)


def test_named_shape_parameters(tiny):
    spec = parse("shape: {girth: 0.7, height: -1}", tiny)
    np.testing.assert_allclose(spec.betas, [-1, 0.7, 0, 0])


def test_slightly_rounded_inputs_are_normalised(tiny):
    spec = parse("pose: {neck: {quat_xyzw: [0, 0, 0, 1.0005]}, head: {matrix: "
                 "[[0.7071, -0.7071, 0], [0.7071, 0.7071, 0], [0, 0, 1]]}}", tiny)
    head = spec.rotations[tiny.joint_names.index("head")]
    np.testing.assert_allclose(head @ head.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(head), 1, atol=1e-14)


def test_empty_document_is_rest(tiny):
    spec = parse("", tiny)
    np.testing.assert_array_equal(spec.rotations, np.broadcast_to(np.eye(3), (24, 3, 3)))


BAD_SPECS = [
    ("yaml syntax", "pose:\n  left_knee: [1, 2\n", r"spec.yaml: line \d+, column \d+: YAML"),
    ("top level list", "- 1\n- 2\n", "expected a mapping of keys"),
    ("unknown top key", "poses: {}\n", "poses: unknown key; did you mean pose"),
    ("unknown joint", "pose: {left_elbw: [0, 0, 0]}",
     "pose.left_elbw: unknown joint 'left_elbw' for model 'tiny'; did you mean left_elbow"),
    ("short vector", "pose: {left_elbow: [0, 0]}", "pose.left_elbow: expected 3 numbers, found 2"),
    ("string in vector", "pose: {left_elbow: [0, a, 0]}",
     r"pose.left_elbow\[1\]: expected a number, found the string 'a'"),
    ("NaN", "pose: {left_elbow: [0, .nan, 0]}",
     r"pose.left_elbow\[1\]: expected a finite number, found nan"),
    ("infinity", "transl: [0, .inf, 0]", r"transl\[1\]: expected a finite number, found inf"),
    ("bool as number", "betas: [true]", r"betas\[0\]: expected a number, found the boolean"),
    ("transl length", "transl: [0, 0]", "transl: expected 3 numbers, found 2"),
    ("too many betas", "betas: [1, 2, 3, 4, 5]",
     "betas: model 'tiny' has 4 shape parameters, found 5 values"),
    ("non-unit quaternion", "pose: {neck: {quat_wxyz: [1, 1, 0, 0]}}",
     "pose.neck.quat_wxyz: expected a unit quaternion .* found norm 1.41421"),
    ("bare quat", "pose: {neck: {quat: [0, 0, 0, 1]}}", "pose.neck.quat: ambiguous"),
    ("not a rotation", "pose: {head: {matrix: [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}}",
     "pose.head.matrix: expected a rotation matrix .* determinant -1"),
    ("scaled matrix", "pose: {head: {matrix: [[2, 0, 0], [0, 2, 0], [0, 0, 2]]}}",
     "expected a rotation matrix"),
    ("matrix rows", "pose: {head: {matrix: [[1, 0, 0], [0, 1, 0]]}}",
     "pose.head.matrix: expected 3 rows of 3 numbers"),
    ("euler without order", "pose: {head: {euler: [0, 0, 0]}}", "pose.head.order: missing"),
    ("bad euler order", "pose: {head: {euler: [0, 0, 0], order: XXY}}",
     "pose.head.order: expected three axis letters"),
    ("mixed-case order", "pose: {head: {euler: [0, 0, 0], order: XyZ}}",
     "pose.head.order: expected three axis letters"),
    ("two notations", "pose: {head: {euler: [0, 0, 0], axis_angle: [0, 0, 0], order: XYZ}}",
     "expected exactly one of"),
    ("unknown rotation key", "pose: {head: {axis_angel: [0, 0, 0]}}",
     "pose.head.axis_angel: unknown key; did you mean axis_angle"),
    ("rotation scalar", "pose: {head: 3}", "pose.head: expected an axis-angle list"),
    ("pose not mapping", "pose: [1, 2, 3]", "pose: expected a mapping of joint names"),
    ("degrees not bool", "degrees: yes please", "degrees: expected true or false"),
    ("shape unknown name", "shape: {heigth: 1}",
     "shape.heigth: unknown shape parameter for model 'tiny'; did you mean height"),
    ("betas and shape", "betas: [1]\nshape: {height: 1}", "either 'betas' or 'shape'"),
]


@pytest.mark.parametrize("text,message", [c[1:] for c in BAD_SPECS],
                         ids=[c[0] for c in BAD_SPECS])
def test_bad_specs(tiny, text, message):
    with pytest.raises(SpecError, match=message) as info:
        parse(text, tiny)
    assert str(info.value).startswith("spec.yaml: ")
    assert "\n" not in str(info.value)


def test_yaml_is_safe_loaded(tiny):
    with pytest.raises(SpecError, match="YAML"):
        parse("!!python/object/apply:os.system ['echo hacked']", tiny)
