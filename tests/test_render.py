"""Pictures: rasteriser against plain per-pixel loops, silhouettes against independently
projected triangles, depth order, symmetry, exact backgrounds, animations read back, bad
options."""

from __future__ import annotations

import io
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

import posecli
from posecli.cli import cli
from posecli.render.options import RenderOptions
from posecli.render.raster import rasterise
from posecli.render.scene import bounds_of, plan_stage, render_frame

CROSS = """\
degrees: true
pose:
  left_shoulder: {euler: [0, -80, 0], order: XYZ}
  left_elbow: {euler: [0, -100, 0], order: XYZ}
  right_shoulder: {euler: [0, 0, 65], order: XYZ}
"""
ARMS_DOWN = """\
degrees: true
pose:
  left_shoulder: {euler: [0, 0, -65], order: XYZ}
  right_shoulder: {euler: [0, 0, 65], order: XYZ}
"""
WALK = """\
fps: 10
degrees: true
keyframes:
  - {time: 0.0, pose: {left_hip: [-25, 0, 0], right_hip: [20, 0, 0]}}
  - {time: 0.8, pose: {left_hip: [20, 0, 0], right_hip: [-25, 0, 0]}, transl: [0, 0, 0.4]}
"""


def rgb(path):
    """The picture at ``path`` (a path or bytes) as an (H, W, 3) int array."""
    source = io.BytesIO(path) if isinstance(path, bytes) else path
    with Image.open(source) as img:
        return np.asarray(img.convert("RGB")).astype(int)


def ok(result):
    assert result.exit_code == 0, result.output
    return result


def posed(model_name, text):
    from posecli.motion.spec import load_document, parse_pose_spec

    body = posecli.load_model(model_name)
    spec = parse_pose_spec(load_document(text, "x"), body, "x")
    out = body.forward(pose=spec.rotations, betas=spec.betas, transl=spec.transl)
    return body, out.vertices.astype(np.float64), out.joints


def plain_mask(xy, faces, width, height):
    """Pixels whose centre lies in a triangle: a loop over triangles, each tested on its box."""
    mask = np.zeros((height, width), dtype=bool)
    for a, b, c in xy[faces]:
        lo = np.maximum(np.floor(np.minimum(np.minimum(a, b), c)).astype(int), 0)
        hi = np.minimum(np.ceil(np.maximum(np.maximum(a, b), c)).astype(int) + 1,
                        [width, height])
        if (hi <= lo).any():
            continue
        px, py = np.meshgrid(np.arange(lo[0], hi[0]) + 0.5, np.arange(lo[1], hi[1]) + 0.5)

        def side(p, q, px=px, py=py):
            return (q[0] - p[0]) * (py - p[1]) - (q[1] - p[1]) * (px - p[0])

        s1, s2, s3 = side(a, b), side(b, c), side(c, a)
        inside = ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))
        mask[lo[1]:hi[1], lo[0]:hi[0]] |= inside
    return mask


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


# The rasteriser ------------------------------------------------------------------------------

def test_rasteriser_matches_a_plain_per_pixel_z_buffer():
    rng = np.random.default_rng(3)
    w, h, n = 40, 30, 25
    xy = rng.uniform([-5, -5], [w + 5, h + 5], size=(3 * n, 2))
    depth = rng.uniform(1, 10, size=3 * n)
    faces = np.arange(3 * n).reshape(n, 3)
    frags = rasterise(xy, depth, faces, w, h, cull=False)
    want = plain_z_buffer(xy, depth, faces, w, h)
    assert (frags.face == want).mean() > 0.999  # a sample exactly on an edge may differ


def plain_z_buffer(xy, depth, faces, w, h):
    """Nearest triangle per pixel centre: a loop over pixels and triangles."""
    want = np.full((h, w), -1)
    for j in range(h):
        for i in range(w):
            best = np.inf
            for f, (a, b, c) in enumerate(faces):
                m = np.array([[xy[b, 0] - xy[a, 0], xy[c, 0] - xy[a, 0]],
                              [xy[b, 1] - xy[a, 1], xy[c, 1] - xy[a, 1]]])
                if abs(np.linalg.det(m)) < 1e-9:
                    continue
                u, v = np.linalg.solve(m, [i + 0.5 - xy[a, 0], j + 0.5 - xy[a, 1]])
                if u >= -1e-9 and v >= -1e-9 and u + v <= 1 + 1e-9:
                    z = depth[a] + u * (depth[b] - depth[a]) + v * (depth[c] - depth[a])
                    if z < best:
                        best, want[j, i] = z, f
    return want


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6), st.integers(4, 14), st.integers(4, 14))
def test_rasteriser_property_random_scenes(seed, n, w, h):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-3, max(w, h) + 3, size=(3 * n, 2))
    depth = rng.uniform(1, 10, size=3 * n)
    faces = np.arange(3 * n).reshape(n, 3)
    got = rasterise(xy, depth, faces, w, h, cull=False).face
    want = plain_z_buffer(xy, depth, faces, w, h)
    assert (got != want).sum() <= 2  # samples within 1e-5 of an edge may go either way


@settings(max_examples=50, deadline=None)
@given(st.floats(-720, 720), st.floats(-90, 90))
def test_convention_view_basis_is_a_right_handed_rotation(yaw, pitch):
    from posecli.render.camera import view_basis

    basis = view_basis(yaw, pitch)
    assert np.allclose(basis @ basis.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(basis) == pytest.approx(1.0)
    assert basis[0, 1] == 0.0  # the image's right is horizontal: no roll


def test_convention_views_look_where_named():
    from posecli.render.camera import VIEWS, view_basis

    towards_camera = {name: view_basis(*VIEWS[name])[2] for name in VIEWS}
    assert np.allclose(towards_camera["front"], [0, 0, 1])  # the bodies face +Z
    assert np.allclose(towards_camera["left"], [1, 0, 0])  # the body's left is +X
    assert np.allclose(towards_camera["top"], [0, 1, 0], atol=1e-12)
    assert np.allclose(view_basis(*VIEWS["top"])[1], [0, 0, -1], atol=1e-12)  # front down


def test_interpenetrating_triangles_cross_where_their_depths_cross():
    # Painter's algorithm draws one triangle over the other; a z-buffer shows both halves.
    xy = np.array([[0, 0], [40, 0], [20, 40], [0, 0], [40, 0], [20, 40]], dtype=float)
    depth = np.array([0.0, 2.0, 1.0, 1.0, 1.0, 1.0])  # first triangle tilted, second flat
    frags = rasterise(xy, depth, np.array([[0, 1, 2], [3, 4, 5]]), 40, 40, cull=False)
    assert frags.face[5, 5] == 0 and frags.face[5, 34] == 1


def test_back_faces_are_culled_and_kept_on_request():
    xy = np.array([[0, 0], [10, 0], [10, 10]], dtype=float)  # clockwise as seen (y down)
    faces = np.array([[0, 1, 2]])
    assert (rasterise(xy, np.ones(3), faces, 12, 12).face < 0).all()
    assert (rasterise(xy, np.ones(3), faces, 12, 12, cull=False).face == 0).sum() > 30


# Silhouettes, depth order, symmetry ---------------------------------------------------------

def _stage(vertices, **kw):
    options = RenderOptions(width=256, height=256, floor=False, **kw)
    return options, plan_stage(bounds_of(vertices), options)


def test_silhouette_matches_independently_projected_triangles_ortho_front():
    body, verts, _ = posed("tiny", ARMS_DOWN)
    options, stage = _stage(verts, view=(0.0, 0.0), perspective=False)
    _, alpha = render_frame(verts, body.faces, stage, options)
    cam = stage.camera(0)
    # Orthographic front view, written out: x right, y up, centred on the camera's target.
    rel = verts - cam.target
    xy = np.stack([128 + rel[:, 0] * cam.focal, 128 - rel[:, 1] * cam.focal], axis=1)
    assert iou(alpha >= 0.5, plain_mask(xy, body.faces, 256, 256)) >= 0.98


def test_silhouette_matches_independently_projected_triangles_perspective():
    body, verts, _ = posed("tiny", CROSS)
    options, stage = _stage(verts)
    _, alpha = render_frame(verts, body.faces, stage, options)
    cam = stage.camera(0)
    yaw, pitch = np.radians(options.view)
    back = np.array([np.cos(pitch) * np.sin(yaw), np.sin(pitch), np.cos(pitch) * np.cos(yaw)])
    right = np.array([np.cos(yaw), 0, -np.sin(yaw)])
    up = np.cross(back, right)
    rel = verts - (cam.target + cam.distance * back)
    z = -(rel @ back)
    xy = np.stack([128 + cam.focal * (rel @ right) / z, 128 - cam.focal * (rel @ up) / z], 1)
    assert iou(alpha >= 0.5, plain_mask(xy, body.faces, 256, 256)) >= 0.98


def _dominant_joint(body):
    names = np.array(body.joint_names)
    return names[np.asarray(body.weights).argmax(axis=1)]


def test_depth_order_arm_across_chest_front_and_back():
    body, verts, _ = posed("tiny", CROSS)
    joint = _dominant_joint(body)
    forearm = verts[joint == "left_elbow"].mean(axis=0)
    face_joint = joint[body.faces[:, 0]]
    seen = {}
    for name, view in (("front", (0.0, 0.0)), ("back", (180.0, 0.0))):
        options, stage = _stage(verts, view=view)
        cam = stage.camera(0)
        xy, depth = cam.project(verts)
        frags = rasterise(xy, cam.depth_key(depth), body.faces, 256, 256)
        (px, py), _ = cam.project(forearm)
        seen[name] = face_joint[frags.face[int(py), int(px)]]
        # the rendered picture agrees: the body covers that pixel in both views
        _, alpha = render_frame(verts, body.faces, stage, options)
        assert alpha[int(py), int(px)] == 1.0
    assert seen["front"] in ("left_elbow", "left_wrist", "left_shoulder")
    assert seen["back"] in ("spine1", "spine2", "spine3", "pelvis", "left_collar")


def test_symmetric_body_lit_from_the_camera_gives_a_mirror_symmetric_picture(monkeypatch):
    import posecli.render.shading as shading

    # the default key light comes from the upper left; a light from the camera is symmetric
    monkeypatch.setattr(shading, "LIGHTS", ((np.array([0.0, 0.3, 1.0]), np.ones(3), 0.2),))
    body, verts, _ = posed("makehuman", "pose: {}")
    options = RenderOptions(width=256, height=256, view=(0.0, 0.0), perspective=False)
    image, _ = render_frame(verts, body.faces, plan_stage(bounds_of(verts), options), options)
    diff = np.abs(image.astype(int) - image[:, ::-1])
    assert diff.mean() < 1.0  # levels of 255 over the picture: shading at one sample a pixel
    assert (diff.max(axis=2) > 40).mean() < 0.005  # a few edge pixels


def test_symmetric_body_from_the_front_is_mirror_symmetric():
    body, verts, _ = posed("makehuman", "pose: {}")
    options, stage = _stage(verts, view=(0.0, 0.0), perspective=False)
    _, alpha = render_frame(verts, body.faces, stage, options)
    diff = np.abs(alpha - alpha[:, ::-1])
    assert diff.mean() < 0.01
    assert (diff > 0.5).mean() < 0.005
    assert alpha.sum() > 2000


# CLI: pictures, backgrounds, determinism ----------------------------------------------------

@pytest.fixture
def specs(tmp_path):
    out = {}
    for name, text in (("cross", CROSS), ("walk", WALK), ("down", ARMS_DOWN)):
        out[name] = tmp_path / f"{name}.yaml"
        out[name].write_text(text)
    return out


def test_png_background_exact_and_same_bytes_twice(runner, tmp_path, specs):
    args = ["pose", "tiny", str(specs["cross"]), "--size", "200x150", "--background", "#123456"]
    ok(runner.invoke(cli, args + ["-o", str(tmp_path / "a.png")]))
    ok(runner.invoke(cli, args + ["-o", str(tmp_path / "b.png")]))
    data = (tmp_path / "a.png").read_bytes()
    assert data == (tmp_path / "b.png").read_bytes()
    img = rgb(data)
    assert img.shape == (150, 200, 3)
    bg = (img == [0x12, 0x34, 0x56]).all(axis=2)
    assert bg[0].all() and bg[:, 0].all() and bg[:, -1].all()  # top row, sides
    assert 0.5 < bg.mean() < 0.97  # a body and a floor were drawn, the rest is exact
    body = ~bg & (np.abs(img - [0x12, 0x34, 0x56]).sum(axis=2) > 60)
    assert body.sum() > 500


def test_floor_shadow_darkens_under_the_feet(tmp_path):
    body, verts, _ = posed("tiny", ARMS_DOWN)
    options = RenderOptions(width=160, height=160, view=(0.0, 20.0))
    stage = plan_stage(bounds_of(verts), options)
    lit, alpha = render_frame(verts, body.faces, stage, options)
    cam = stage.camera(0)
    feet = verts[verts[:, 1] < verts[:, 1].min() + 0.02].mean(axis=0)
    (px, py), _ = cam.project(feet + [0, 0, 0.06])  # just in front of the toes, on the floor
    floor_pixel = lit[int(py) + 2, int(px)].astype(int)
    bg = np.array(options.background)
    assert alpha[int(py) + 2, int(px)] == 0
    assert (floor_pixel < bg - 8).all()


@pytest.mark.parametrize("ext", ["jpg", "webp", "gif"])
def test_still_formats_read_back(runner, tmp_path, specs, ext):
    out = tmp_path / f"p.{ext}"
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["down"]), "-o", str(out),
                           "--size", "96x64"]))
    with Image.open(out) as img:
        assert img.size == (96, 64)
        assert getattr(img, "n_frames", 1) == 1


def test_views_skeleton_and_wireframe_change_the_picture(runner, tmp_path, specs):
    pics = {}
    for name, extra in (("plain", []), ("back", ["--view", "back"]),
                        ("angles", ["--view", "30,10"]), ("ortho", ["--camera", "ortho"]),
                        ("skeleton", ["--skeleton"]), ("labels", ["--skeleton", "labels"]),
                        ("wire", ["--wireframe"])):
        out = tmp_path / f"{name}.png"
        ok(runner.invoke(cli, ["pose", "tiny", str(specs["down"]), "-o", str(out),
                               "--size", "128x128", *extra]))
        pics[name] = rgb(out)
    for name in pics:
        if name != "plain":
            assert (pics[name] != pics["plain"]).any(), name
    assert (pics["labels"] != pics["skeleton"]).any()
    # the default view is the three-quarter view, 32 degrees to the left, 12 up: not 30,10
    orange = (pics["skeleton"][..., 0] > 200) & (pics["skeleton"][..., 2] < 80)
    assert orange.sum() > 20
    assert pics["wire"].sum() < pics["plain"].sum()


def test_png_to_standard_output(runner, specs):
    result = ok(runner.invoke(cli, ["pose", "tiny", str(specs["down"]), "-o", "-", "--format",
                                    "png", "--size", "32x40"]))
    assert rgb(result.stdout_bytes).shape == (40, 32, 3)


def test_batch_pictures_have_the_bytes_pose_writes(runner, tmp_path, specs):
    (tmp_path / "out").mkdir()
    ok(runner.invoke(cli, ["batch", "tiny", str(specs["down"]), str(specs["cross"]), "-o",
                           str(tmp_path / "out" / "{stem}.png"), "-q"]))
    for name in ("down", "cross"):
        ok(runner.invoke(cli, ["pose", "tiny", str(specs[name]), "-o",
                               str(tmp_path / f"{name}.png")]))
        assert (tmp_path / "out" / f"{name}.png").read_bytes() == \
            (tmp_path / f"{name}.png").read_bytes()


def test_subprocess_png(tmp_path, specs):
    out = tmp_path / "p.png"
    proc = subprocess.run([sys.executable, "-m", "posecli", "pose", "tiny", str(specs["down"]),
                           "-o", str(out), "--size", "64x64"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert rgb(out).shape == (64, 64, 3)


def test_rows_drawn_in_bands_match_one_pass(monkeypatch):
    import posecli.render.scene as scene

    body, verts, _ = posed("tiny", CROSS)
    options, stage = _stage(verts)
    one, alpha_one = render_frame(verts, body.faces, stage, options)
    monkeypatch.setattr(scene, "BAND_SAMPLES", 5000)  # a band of a few rows
    banded, alpha_banded = render_frame(verts, body.faces, stage, options)
    assert (one == banded).all() and (alpha_one == alpha_banded).all()


def test_rasteriser_shifts_with_the_picture():
    rng = np.random.default_rng(5)
    xy = rng.uniform(0, 30, size=(30, 2))
    faces = rng.integers(0, 30, size=(20, 3))
    depth = rng.uniform(1, 2, size=30)
    a = rasterise(xy, depth, faces, 40, 40, cull=False)
    b = rasterise(xy + [7, 3], depth, faces, 47, 43, cull=False)
    assert (b.face[3:, 7:] == a.face).all()


def test_png_encoder_round_trips_through_pillow():
    from posecli.render.encode import encode_png

    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, size=(17, 23, 3), dtype=np.uint8)
    image[5:9] = 250  # smooth rows too
    assert (rgb(encode_png(image)) == image).all()


def test_same_picture_at_any_scale_and_degenerate_meshes_draw_nothing():
    body, verts, _ = posed("tiny", CROSS)
    options = RenderOptions(width=96, height=96)
    metres, _ = render_frame(verts, body.faces, plan_stage(bounds_of(verts), options), options)
    mm = verts * 1000
    millimetres, _ = render_frame(mm, body.faces, plan_stage(bounds_of(mm), options), options)
    assert np.abs(metres.astype(int) - millimetres).max() <= 2
    point = np.zeros((3, 3))
    flat, alpha = render_frame(point, np.array([[0, 1, 2]]),
                               plan_stage(bounds_of(point), options), options)
    assert alpha.max() == 0 and flat.shape == (96, 96, 3)


def test_render_picture_from_python_equals_the_cli(runner, tmp_path, specs):
    from posecli.render.encode import encode_still
    from posecli.render.frames import render_picture

    body, verts, joints = posed("tiny", CROSS)
    image = render_picture(verts.astype(np.float32), body.faces,
                           RenderOptions(width=80, height=60, skeleton="bones"),
                           joints=joints, parents=body.parents)
    out = tmp_path / "p.png"
    ok(runner.invoke(cli, ["pose", "tiny", str(specs["cross"]), "-o", str(out), "--size",
                           "80x60", "--skeleton"]))
    assert encode_still(image, "png") == out.read_bytes()


def test_colour_of_a_pixel_facing_the_camera_is_the_hand_computed_one():
    """A square facing a front orthographic camera: every vertex normal points at the camera,
    so the centre pixel's colour is clay albedo times (ambient + half the sky term + each
    light's wrapped Lambert term), encoded with gamma 1/2.2, worked out here in float64."""
    verts = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    options = RenderOptions(width=64, height=64, floor=False, view=(0.0, 0.0), perspective=False)
    image, alpha = render_frame(verts, faces, plan_stage(bounds_of(verts), options), options)
    assert alpha[32, 32] == 1.0
    albedo = np.array([0.62, 0.56, 0.50])
    light = np.array([0.07, 0.075, 0.085]) + 0.5 * np.array([0.08, 0.085, 0.095])
    # n = (0, 0, 1): n . d / |d| = d_z / |d|; wrapped: (n . d / |d| + wrap) / (1 + wrap)
    key = (0.45 / np.sqrt(0.75**2 + 0.60**2 + 0.45**2) + 0.15) / 1.15
    fill = (0.45 / np.sqrt(0.85**2 + 0.10**2 + 0.45**2) + 0.25) / 1.25
    light += key * np.array([1.05, 1.00, 0.94]) + fill * np.array([0.26, 0.30, 0.36])
    want = 255 * (albedo * light) ** (1 / 2.2)
    np.testing.assert_allclose(want, [183.62, 175.87, 168.89], atol=0.01)  # a light clay
    np.testing.assert_allclose(image[32, 32].astype(float), want, atol=0.51)
