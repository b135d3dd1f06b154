"""``posecli fit``: a body from keypoints (joint positions over time), then its outputs."""

from __future__ import annotations

import json

import click

from posecli.cli.app import _run, cli
from posecli.cli.options import (
    fbx_options,
    frame_rate,
    mesh_options,
    render_options,
    render_settings,
)

__all__ = ["fit"]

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
              "('out/frame_{frame:04d}.obj'), an animated or skinned .glb/.gltf, a USD or FBX rig "
              "(.usda/.usdc/.usdz), a .bvh, "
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
@click.option("--save-motion", metavar="FILE.npz|FILE.bvh", help="Also write the fitted motion "
              "as a motion file of MODEL: .npz (AMASS style: poses, trans, betas, "
              "mocap_framerate) or .bvh (MODEL's skeleton).")
@click.option("--json-report", metavar="FILE", help="Also write the residuals: per frame and "
              "per keypoint (metres), the shape, the times.")
@click.option("--dtype", type=click.Choice(["float32", "float64"]), default="float32",
              show_default=True, help="Precision of the posed outputs (the fit is float64).")
@mesh_options
@render_options
@_run
def fit(model, keypoints, output, layout, fps, units, kp_up, shape, betas, smooth, iterations,
        robust, no_limits, save_motion, json_report, dtype, fmt, ascii, normals, skinned,
        correctives, skinning, up, bvh_order, fbx_units, **render) -> None:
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
    from posecli.cli.checks import (
        check_fields,
        check_first_file,
        check_output_kind,
        check_save_motion,
    )
    from posecli.fit.solve import FitOptions
    from posecli.io import check_output
    from posecli.readers import load_model
    from posecli.run.fitting import FitRequest, prepare, solve
    from posecli.run.outputs import OutputPlan, motion_bytes, write_sequence

    if output is None and save_motion is None and json_report is None:
        raise click.UsageError("nothing to write: give -o, --save-motion or --json-report")
    if output is not None:
        fields = check_fields(output, {"frame"}, "-o")
        fmt = check_output_kind(output, fmt, skinned=skinned, up=up, fields=fields)
        check_first_file(output, fields)
    rig_options = fbx_options(fmt if output is not None else None, fbx_units)
    motion_fmt = check_save_motion(save_motion) if save_motion else None
    if json_report:
        check_output(json_report)
    body = load_model(model, dtype=dtype)  # fitted in float64 from it, as `batch --fit` does
    options = FitOptions(shape=shape, betas=None if betas is None else tuple(betas),
                         smooth=smooth, iterations=iterations, robust=robust,
                         limits=0.0 if no_limits else FitOptions.limits)
    request = FitRequest(layout=layout, units=units, up=kp_up, fps=fps, options=options)
    prepared = prepare(keypoints, body, request)
    with _Progress(prepared.num_frames) as progress:
        fitted = solve(prepared, options, progress=progress.update)
    result, seq, rate = fitted.result, fitted.seq, fitted.fps
    click.echo(_report_line(prepared.num_frames, result), err=True)
    extras = {}
    if save_motion:
        extras[save_motion] = motion_bytes(body, seq, motion_fmt, save_motion,
                                           order=bvh_order.upper(), up=up)
    if json_report:
        extras[json_report] = _json_report(result, fitted.kmap, rate).encode()
    if output is None:
        from posecli.io import atomic_write

        for path, data in extras.items():
            atomic_write(path, data)
        return
    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals,
                                    "render": render_settings(render)},
                      skinned=skinned, correctives=correctives == "morph", up=up,
                      bvh_order=bvh_order.upper(), skinning=skinning, rig_options=rig_options)
    from posecli.cli.progress import stage_bars

    with stage_bars("fit"):  # the outputs' slow stages (rendering, encoding, meshes)
        write_sequence(body, seq, plan, source=keypoints, extra=extras or None)


def _report_line(frames, result) -> str:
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
    """Frames fitted, as a bar (:class:`~posecli.cli.progress.DelayedBar`); chunks of frames
    report from posecli's threads."""

    def __init__(self, total: int) -> None:
        import threading

        from posecli.cli.progress import DelayedBar

        self.lock = threading.Lock()
        self.bar, self.done = DelayedBar("posecli fit", total), 0

    def __enter__(self):
        return self

    def update(self, frames: int) -> None:
        with self.lock:
            self.done += frames
            self.bar.show(self.done)

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)
