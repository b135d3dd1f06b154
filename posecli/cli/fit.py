"""``posecli fit``: a body from keypoints (joint positions over time), then its outputs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from posecli.cli.app import _run, cli
from posecli.cli.options import frame_rate, mesh_options, render_options, render_settings
from posecli.errors import PosecliError

__all__ = ["fit"]

_BY_COUNT = {22: "smpl22", 24: "smpl24", 25: "openpose25", 33: "mediapipe33"}


def _betas(ctx, param, value):
    if value is None:
        return None
    try:
        out = [float(v) for v in value.split(",") if v.strip()]
    except ValueError:
        raise click.BadParameter(f"expected numbers separated by commas, found {value!r}",
                                 ctx, param) from None
    if not out or not all(abs(v) < 1e3 for v in out):
        raise click.BadParameter(f"expected numbers below 1000 in size, found {value!r}", ctx,
                                 param)
    return out


@cli.command()
@click.argument("model")
@click.argument("keypoints")
@click.option("-o", "--output", metavar="FILE", help="Output: a mesh per frame "
              "('out/frame_{frame:04d}.obj'), an animated or skinned .glb/.gltf, a .bvh, "
              "pictures (.png per frame, .gif/.webp/.mp4 animated) -- as `posecli pose` writes.")
@click.option("--layout", default="auto", show_default=True, metavar="NAME|FILE.yaml",
              help="What the keypoints are: joints (the model's own), smpl24, smpl22 (HumanML3D, "
              "MDM), h36m17, coco17, mediapipe33, openpose25, or a YAML map from keypoint to "
              "joint or vertices; auto: from the file's names, or its count (22, 24, 25, 33).")
@click.option("--fps", type=float, callback=frame_rate, help="Frames per second of the "
              "keypoints (default: the file's, else 30).")
@click.option("--units", type=click.Choice(["m", "cm", "mm"]), help="Units of the keypoint "
              "coordinates (default: the file's, else m).")
@click.option("--keypoints-up", "kp_up", type=click.Choice(["y", "z"]), default="y",
              show_default=True, help="Up axis of the keypoints: z turns Z-up data to Y-up.")
@click.option("--shape", type=click.Choice(["fit", "fixed"]), default="fit", show_default=True,
              help="Fit one shape to the whole sequence (from bone lengths, then jointly), or "
              "keep --betas (zeros by default).")
@click.option("--betas", callback=_betas, metavar="B1,B2,...", help="Shape coefficients: "
              "the start of --shape fit, the shape of --shape fixed.")
@click.option("--smooth", type=click.FloatRange(0, 1e9), default=10.0, show_default=True,
              help="Weight of the joints' accelerations over time (0: frames fitted alone).")
@click.option("--iterations", type=click.IntRange(0, 10_000), default=20, show_default=True,
              help="Levenberg-Marquardt steps per stage.")
@click.option("--robust", type=click.FloatRange(0, 100), default=0.15, show_default=True,
              metavar="METRES", help="Scale of the robust cost (Geman-McClure): keypoints "
              "further off than this count less (0: plain least squares).")
@click.option("--no-limits", is_flag=True, help="Leave out the prior that keeps the joints "
              "within the built-in human limits.")
@click.option("--save-motion", metavar="FILE.npz", help="Also write the fitted motion (poses, "
              "trans, betas, mocap_framerate) as a motion file of MODEL.")
@click.option("--json-report", metavar="FILE", help="Also write the residuals: per frame and "
              "per keypoint (metres), the shape, the times.")
@click.option("--dtype", type=click.Choice(["float32", "float64"]), default="float32",
              show_default=True, help="Precision of the posed outputs (the fit is float64).")
@mesh_options
@render_options
@_run
def fit(model, keypoints, output, layout, fps, units, kp_up, shape, betas, smooth, iterations,
        robust, no_limits, save_motion, json_report, dtype, fmt, ascii, normals, skinned,
        correctives, skinning, up, bvh_order, **render) -> None:
    """Fit MODEL to KEYPOINTS (3D joint positions over time) and write the body.

    KEYPOINTS is a .npy/.npz array (frames, K, 3 or 4 with a confidence), a JSON or CSV file
    (as `posecli pose --joints` writes them), or a BVH (its joints' positions). NaN or a
    confidence of 0 marks a missing keypoint; frames without any are filled in by the
    smoothness term.

    \b
    Examples:
      posecli fit makehuman mdm_sample.npy --layout smpl22 -o walk.gif
      posecli fit tiny kp.json --layout h36m17 --fps 50 -o walk.glb --save-motion fit.npz
      posecli fit model.npz markers.csv --layout markers.yaml --units mm -o 'out/{frame}.ply'
    """
    from posecli import limits
    from posecli.fit.layouts import layout_names, resolve, resolve_user
    from posecli.fit.solve import FitOptions, fit_bytes
    from posecli.fit.solve import fit as solve
    from posecli.io import check_output
    from posecli.readers import load_model
    from posecli.readers.keypoints import read_keypoints
    from posecli.run.outputs import OutputPlan, template_fields, write_sequence
    from posecli.writers import format_of

    if output is None and save_motion is None and json_report is None:
        raise click.UsageError("nothing to write: give -o, --save-motion or --json-report")
    if output is not None:
        fmt = format_of(output, fmt)
        unknown = template_fields(output) - {"frame"}
        if unknown:
            raise PosecliError(f"{output}: unknown template field {{{sorted(unknown)[0]}}}: "
                               "expected {frame}")
        if up == "z" and fmt in ("glb", "gltf"):
            raise click.UsageError("glTF is Y-up by definition: --up z applies to OBJ and PLY")
        if output != "-":
            check_output(output.format(frame=0) if "frame" in template_fields(output)
                         else output)
    for extra in (save_motion, json_report):
        if extra:
            check_output(extra)
    if save_motion and Path(save_motion).suffix.lower() != ".npz":
        raise click.UsageError(f"--save-motion writes an NPZ motion file: {save_motion} does "
                               "not end in .npz")
    body = load_model(model, dtype="float64")
    kp = read_keypoints(keypoints, units=units, up=kp_up)
    kmap = _layout(layout, body, kp, keypoints, layout_names, resolve, resolve_user)
    count = kp.positions.shape[1]
    if count != len(kmap.names):
        raise PosecliError(f"{keypoints}: {count} keypoints per frame, the layout {kmap.layout} "
                           f"has {len(kmap.names)}")
    positions, confidence = _ordered(kp, kmap, keypoints)
    limits.check_memory(fit_bytes(kp.num_frames, body.num_joints, count),
                        f"{keypoints}: fitting {kp.num_frames:,} frames of {count} keypoints")
    if betas is not None and len(betas) > body.num_betas:
        raise PosecliError(f"--betas: {body.name} has {body.num_betas} shape coefficients, "
                           f"found {len(betas)}")
    start = None if betas is None else body.pad_betas(betas).astype(float)
    options = FitOptions(shape=shape, betas=start, smooth=smooth, iterations=iterations,
                         robust=robust, limits=0.0 if no_limits else FitOptions.limits)
    with _Progress(kp.num_frames) as progress:
        result = solve(body, kmap, positions, confidence, options, progress=progress.update)
    rate = fps or kp.fps or 30.0
    click.echo(_report_line(kp.num_frames, result, body), err=True)
    seq = _sequence(body, result, rate)
    extras = {}
    if save_motion:
        from posecli.writers.motion import motion_npz

        extras[save_motion] = motion_npz(seq)
    if json_report:
        extras[json_report] = _json_report(result, kmap, rate).encode()
    if output is None:
        from posecli.io import atomic_write

        for path, data in extras.items():
            atomic_write(path, data)
        return
    model_out = body.astype(dtype)
    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals,
                                    "render": render_settings(render)},
                      skinned=skinned, correctives=correctives == "morph", up=up,
                      bvh_order=bvh_order.upper(), skinning=skinning)
    write_sequence(model_out, seq, plan, source=keypoints, extra=extras or None)


def _layout(layout, body, kp, source, layout_names, resolve, resolve_user):
    if layout == "auto":
        return resolve(_guess(body, kp, source), body)
    if layout in layout_names():
        return resolve(layout, body)
    if Path(layout).suffix.lower() in (".yaml", ".yml"):
        from posecli.io import read_text
        from posecli.textdocs import load_yaml

        text, where = read_text(layout, what="layout file")
        return resolve_user(load_yaml(text, where), body, layout)
    raise PosecliError(f"--layout: expected one of {', '.join(layout_names())} or a .yaml "
                       f"file, found {layout!r}")


def _guess(body, kp, source) -> str:
    from posecli.fit.layouts import LAYOUTS

    count = kp.positions.shape[1]
    if kp.names is not None:
        if set(kp.names) <= set(body.joint_names):
            return "joints"
        for name, table in LAYOUTS.items():
            if set(kp.names) <= {n for n, _ in table}:
                return name
    if count == body.num_joints and kp.names is None:
        return "joints"
    if count in _BY_COUNT:
        return _BY_COUNT[count]
    raise PosecliError(f"{source}: {count} keypoints per frame: give --layout (17 could be "
                       "h36m17 or coco17)" if count == 17 else
                       f"{source}: {count} keypoints per frame match no built-in layout: "
                       "give --layout")


def _ordered(kp, kmap, source):
    """The keypoints in the layout's order (by name when the file names them)."""
    if kp.names is None or tuple(kp.names) == kmap.names:
        return kp.positions, kp.confidence
    index = {n: i for i, n in enumerate(kp.names)}
    missing = [n for n in kmap.names if n not in index]
    if missing:
        raise PosecliError(f"{source}: the layout {kmap.layout} needs {', '.join(missing[:5])}"
                           f"{' ...' if len(missing) > 5 else ''}, which the file does not name")
    order = [index[n] for n in kmap.names]
    return kp.positions[:, order], kp.confidence[:, order]


def _sequence(body, result, fps):
    import numpy as np

    from posecli.kernels.rotations import rotvec_to_matrix
    from posecli.motion.sequence import Sequence

    frames = len(result.pose)
    return Sequence(times=np.arange(frames) / fps, rotations=rotvec_to_matrix(result.pose),
                    betas=np.broadcast_to(result.betas, (frames, len(result.betas))).copy(),
                    transl=result.transl, fps=fps if frames > 1 else None,
                    animated=frames > 1)


def _report_line(frames, result, body) -> str:
    shape = ", ".join(f"{b:.2f}" for b in result.betas[:10])
    more = " ..." if len(result.betas) > 10 else ""
    return (f"fit: {frames} frames, keypoint error mean {1000 * result.mpjpe:.1f} mm, 95th "
            f"percentile {1000 * result.p95:.1f} mm, shape [{shape}{more}], "
            f"{result.seconds:.2f} s")


def _json_report(result, kmap, fps) -> str:
    import numpy as np

    def clean(a):
        return [None if not np.isfinite(v) else round(float(v), 6) for v in a]

    per_frame = np.nanmean(np.where(np.isnan(result.errors), np.nan, result.errors), axis=1)
    per_point = np.nanmean(result.errors, axis=0)
    return json.dumps({
        "frames": len(result.errors), "fps": fps, "layout": kmap.layout,
        "mpjpe": result.mpjpe, "p95": result.p95, "betas": result.betas.tolist(),
        "seconds": result.seconds, "stages": result.stages,
        "per_frame": clean(per_frame),
        "per_keypoint": dict(zip(kmap.names, clean(per_point), strict=True)),
    }, indent=1) + "\n"


class _Progress:
    """A progress bar on stderr once the fit has taken a second, on a terminal only."""

    def __init__(self, total: int) -> None:
        import threading
        import time

        self.lock = threading.Lock()  # chunks of frames report from posecli's threads
        self.total, self.done = total, 0
        self.started, self.bar = time.monotonic(), None
        self.enabled = sys.stderr.isatty()

    def __enter__(self):
        return self

    def update(self, frames: int) -> None:
        with self.lock:
            self._update(frames)

    def _update(self, frames: int) -> None:
        import time

        self.done += frames
        if not self.enabled:
            return
        if self.bar is None and time.monotonic() - self.started > 1.0:
            self.bar = click.progressbar(length=self.total, label="posecli fit", file=sys.stderr)
            self.bar.__enter__()
        if self.bar is not None:
            self.bar.update(min(self.done, self.total) - self.bar.pos)

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)
