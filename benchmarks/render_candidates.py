"""How the renderer was chosen: a 1024 x 1024 still of the built-in `makehuman` body (26,756
triangles) with each installed candidate, timed in the same run, plus two checks:

- depth order: two triangles that pass through each other (each in front over half of the
  other); a z-buffer shows both halves, painter's algorithm shows one triangle over the other;
- determinism: two renders give the same pixels.

    pip install pytinyrenderer matplotlib     # the candidates measured here (not needed by posecli)
    pip install vtk                           # optional, 565 MB; its off-screen window needs EGL
                                              # or OSMesa from the system
    python benchmarks/render_candidates.py
"""

from __future__ import annotations

import io
import time

import numpy as np

import posecli
from posecli.render.options import RenderOptions
from posecli.render.raster import rasterise
from posecli.render.scene import bounds_of, plan_stage, render_frame

SIZE = 1024
CROSSING = (np.array([[-1, -1, -1], [1, -1, 1], [0, 1, 0], [-1, -1, 0], [1, -1, 0], [0, 1, 0]],
                     dtype=float), np.array([[0, 1, 2], [3, 4, 5]]))


def best(fn, repeat=3):
    times, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def body():
    model = posecli.load_model("makehuman")
    pose = np.zeros((model.num_joints, 3))
    names = list(model.joint_names)
    pose[names.index("upperarm_l")] = [0, 0, 1.2]
    out = model.forward(pose=pose)
    return out.vertices.astype(np.float64), model.faces


def own(vertices, faces):
    options = RenderOptions(width=SIZE, height=SIZE)
    stage = plan_stage(bounds_of(vertices), options)
    seconds, (img, _) = best(lambda: render_frame(vertices, faces, stage, options))
    again, _ = render_frame(vertices, faces, stage, options)
    # crossing triangles, seen from the front (orthographic: x, y straight to pixels)
    v, f = CROSSING
    xy = (v[:, :2] * [1, -1] + 1.2) * 40
    frags = rasterise(xy, -v[:, 2], f, 96, 96, cull=False)
    both = (int(frags.face[60, 30]), int(frags.face[60, 66])) == (1, 0)
    return seconds, both, bool((img == again).all())


def tinyrenderer(vertices, faces, scale=1):
    import pytinyrenderer as tr

    def scene_image(v, f, size):
        scene = tr.TinySceneRenderer()
        normals = posecli.kernels.geometry.vertex_normals(v, f)
        mesh = scene.create_mesh(v.ravel().tolist(), normals.ravel().tolist(),
                                 [0.0] * (2 * len(v)), f.ravel().tolist(),
                                 [200, 190, 180], 1, 1, 1.0)
        inst = scene.create_object_instance(mesh)
        centre = (v.min(axis=0) + v.max(axis=0)) / 2
        cam = tr.TinyRenderCamera(viewWidth=size, viewHeight=size, near=0.1, far=20.0,
                                  hfov=30, vfov=30, position=list(centre + [1.5, 0.6, 4.0]),
                                  target=list(centre), up=[0, 1, 0])
        light = tr.TinyRenderLight(has_shadow=False)
        return scene.get_camera_image([inst], light, cam)

    seconds, img = best(lambda: scene_image(vertices, faces, SIZE * scale))
    again = scene_image(vertices, faces, SIZE * scale)
    same = bool(np.array_equal(np.array(img.rgb), np.array(again.rgb)))
    # the crossing triangles as two objects, told apart by the segmentation mask
    v, f = CROSSING
    scene = tr.TinySceneRenderer()
    ids = []
    for tri in f:
        mesh = scene.create_mesh(v[tri].ravel().tolist(), [0.0, 0.0, 1.0] * 3, [0.0] * 6,
                                 [0, 1, 2, 0, 2, 1], [255, 255, 255], 1, 1, 1.0)
        ids.append(scene.create_object_instance(mesh))
    cam = tr.TinyRenderCamera(viewWidth=96, viewHeight=96, near=0.1, far=20.0, hfov=40,
                              vfov=40, position=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
    buffers = scene.get_camera_image(ids, tr.TinyRenderLight(has_shadow=False), cam)
    seg = np.array(buffers.segmentation_mask).reshape(96, 96)
    return seconds, set(seg[64].tolist()) - {0} == set(ids), same  # 0: background


def vtk_offscreen(vertices, faces):
    import vtkmodules.all as vtk
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy

    def draw(v, f, size):
        points = vtk.vtkPoints()
        points.SetData(numpy_to_vtk(v, deep=True))
        cells = np.hstack([np.full((len(f), 1), 3), f]).astype(np.int64).ravel()
        polys = vtk.vtkCellArray()
        polys.SetCells(len(f), numpy_to_vtkIdTypeArray(cells, deep=True))
        mesh = vtk.vtkPolyData()
        mesh.SetPoints(points)
        mesh.SetPolys(polys)
        normals = vtk.vtkPolyDataNormals()
        normals.SetInputData(mesh)
        mapper = vtk.vtkPolyDataMapper()
        mapper.SetInputConnection(normals.GetOutputPort())
        actor = vtk.vtkActor()
        actor.SetMapper(mapper)
        renderer = vtk.vtkRenderer()
        renderer.AddActor(actor)
        window = vtk.vtkRenderWindow()
        window.SetOffScreenRendering(1)
        window.AddRenderer(renderer)
        window.SetSize(size, size)
        window.SetMultiSamples(4)
        renderer.ResetCamera()
        window.Render()
        grab = vtk.vtkWindowToImageFilter()
        grab.SetInput(window)
        grab.Update()
        return vtk_to_numpy(grab.GetOutput().GetPointData().GetScalars()).copy()

    seconds, img = best(lambda: draw(vertices, faces, SIZE))
    return seconds, None, bool((img == draw(vertices, faces, SIZE)).all())


def mpl(vertices, faces):
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    def draw(v, f, colours, size):
        fig = Figure(figsize=(size / 100, size / 100), dpi=100)
        ax = fig.add_axes([0, 0, 1, 1], projection="3d")
        ax.add_collection3d(Poly3DCollection(v[f], facecolors=colours, edgecolor="none"))
        lo, hi = v.min(axis=0), v.max(axis=0)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[2], hi[2])
        ax.set_zlim(lo[1], hi[1])
        ax.set_axis_off()
        ax.view_init(elev=12, azim=-58)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return buf.getvalue()

    v_swapped = vertices[:, [0, 2, 1]]  # matplotlib's 3D axes are Z-up
    seconds, png = best(lambda: draw(v_swapped, faces, (0.8, 0.75, 0.7), SIZE), repeat=1)
    again = draw(v_swapped, faces, (0.8, 0.75, 0.7), SIZE)
    v, f = CROSSING
    from PIL import Image

    def front(v, f):
        fig = Figure(figsize=(0.96, 0.96), dpi=100)
        ax = fig.add_axes([0, 0, 1, 1], projection="3d", proj_type="ortho")
        ax.add_collection3d(Poly3DCollection(v[:, [0, 2, 1]][f], facecolors=["red", "blue"],
                                             edgecolor="none", antialiased=False,
                                             shade=False))
        ax.set_xlim(-1.2, 1.2)
        ax.set_ylim(-1.2, 1.2)
        ax.set_zlim(-1.2, 1.2)
        ax.set_axis_off()
        ax.view_init(elev=0, azim=-90)
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        return np.asarray(Image.open(buf).convert("RGB"))

    img = front(v, f)
    colours = {tuple(c) for c in img[40:70].reshape(-1, 3) if c[0] > 200 and c[2] < 80
               or c[2] > 200 and c[0] < 80}
    return seconds, len(colours) == 2, png == again


def main() -> None:
    vertices, faces = body()
    print(f"1024x1024 still of makehuman ({len(faces):,} triangles), best of 3 in this run")
    print(f"{'candidate':<16} {'seconds':>8} {'both halves':>12} {'deterministic':>14}")
    def tiny_supersampled(v, f):  # rendered 2 x 2 larger: what antialiasing it would cost
        return tinyrenderer(v, f, scale=2)

    for name, fn in (("posecli (numpy)", own), ("pytinyrenderer", tinyrenderer),
                     ("  at 2x2 samples", tiny_supersampled), ("matplotlib", mpl),
                     ("vtk off-screen", vtk_offscreen)):
        try:
            seconds, depth_ok, same = fn(vertices, faces)
        except ImportError as exc:
            print(f"{name:<16} not installed ({exc.name})")
            continue
        except Exception as exc:  # noqa: BLE001 - a candidate that cannot run here
            print(f"{name:<16} failed: {type(exc).__name__}: {str(exc)[:80]}")
            continue
        print(f"{name:<16} {seconds:8.3f} {str(depth_ok):>12} {str(same):>14}")


if __name__ == "__main__":
    main()
