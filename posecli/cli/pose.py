"""``posecli pose``: one model, one input, its outputs.
"""

from __future__ import annotations

from pathlib import Path

import click

from posecli.cli.app import _run, cli
from posecli.cli.options import (
    input_options,
    mesh_options,
    model_options,
    render_options,
    render_settings,
    retarget_options,
    save_motion_option,
)
from posecli.errors import PosecliError

__all__ = ["pose"]


@cli.command()
@click.argument("model")
@click.argument("spec")
@click.option("-o", "--output", required=True, metavar="FILE",
              help="Output mesh (.obj, .ply, .glb, .gltf, ...), motion (.bvh) or picture (.png, "
              ".jpg, .webp; .gif, .webp, .mp4 animated); '-' writes to standard output. For "
              "several frames use a template such as 'out/frame_{frame:04d}.obj', or a "
              ".glb/.gltf/.bvh/.gif for one animated file. Missing folders are created; a device "
              "or FIFO is written to, a link written through.")
@click.option("--joints", "joints_file", metavar="FILE",
              help="Also write the posed joints with their names (.json, .npy or .csv; "
              "'{frame}' in the name for one file per frame, else one file of every frame).")
@click.option("--keypoints", type=click.Choice(["joints", "smplx", "smpl24", "smpl22", "h36m17",
                                               "coco17", "mediapipe33", "openpose25"]),
              default="joints", show_default=True, help="What --joints writes: the model's "
              "joints, those plus the family's extra keypoints as smplx appends them (SMPL 45, "
              "SMPL-X 127 ...), or a keypoint layout as `posecli fit --layout` reads it.")
@click.option("--save-spec", metavar="FILE", help="Also write the solved pose (after IK) as a "
              "plain pose spec that reproduces it exactly.")
@mesh_options
@input_options
@retarget_options
@save_motion_option
@model_options
@render_options
@_run
def pose(model, spec, output, fmt, ascii, normals, joints_file, skinned, correctives, fps,
         frame_range, motion_up, keypoints, up, save_spec, dtype, bvh_order, bvh_scale,
         source_model=None, joint_map=None, contacts=(), partial=False, save_motion=None,
         skinning=None, **render) -> None:
    """Pose MODEL with SPEC and write the mesh.

    SPEC is a pose spec (YAML; a timeline when it has keyframes), a motion file (.npz, AMASS
    style; .bvh) or '-' for a spec on standard input. MODEL is a model file (.npz) or the name
    of a built-in model (see `posecli models`). A BVH file whose skeleton is not MODEL's, or a
    spec or motion file made for --source-model, is retargeted onto MODEL.

    \b
    Examples:
      posecli pose tiny configs/wave.yaml -o wave.obj
      posecli pose model.npz pose.yaml -o posed.glb --joints joints.json
      posecli pose model.npz - -o - --format ply < pose.yaml > posed.ply
      posecli pose tiny configs/walk.yaml -o 'walk/frame_{frame:04d}.ply'
      posecli pose tiny configs/walk.yaml -o walk.glb
      posecli pose model.npz motion.npz --motion-up z --fps 30 -o motion.glb
      posecli pose makehuman walk.bvh --contacts feet -o walk.glb
      posecli pose makehuman configs/walk.yaml --source-model tiny -o walk.glb
      posecli pose tiny configs/walk.yaml -o walk.bvh --bvh-order ZYX --bvh-scale 100
      posecli pose makehuman configs/makehuman_wave.yaml -o wave.png --skeleton
      posecli pose tiny configs/walk.yaml -o walk.gif --size 512x512
    """
    from posecli.io import check_output
    from posecli.motion.sequence import parse_frames
    from posecli.readers import load_model
    from posecli.run.inputs import Retarget, read_input
    from posecli.run.outputs import OutputPlan, template_fields, write_sequence
    from posecli.writers import format_of

    if output == "-" and not fmt:
        raise click.UsageError("--format is required when the output is '-' (standard output)")
    if output == "-" and "frame" in template_fields(output):
        raise click.UsageError("a frame template cannot be standard output")
    fmt = format_of(output, fmt)
    if output == "-" and fmt == "gltf":
        raise click.UsageError("a .gltf is several files: use --format glb for standard output")
    if skinned and fmt not in ("glb", "gltf"):
        raise click.UsageError("--skinned writes glTF: use a .glb or .gltf output")
    unknown = template_fields(output) - {"frame"}
    if unknown:
        raise PosecliError(f"{output}: unknown template field {{{sorted(unknown)[0]}}}: "
                           "expected {frame}")
    if up == "z" and fmt in ("glb", "gltf"):
        raise click.UsageError("glTF is Y-up by definition: --up z applies to OBJ and PLY")
    # What can be told about the outputs before anything is read (the rest once the frames are
    # known, still before the first write); missing folders are created only when writing.
    if joints_file:
        _check_points_file(joints_file)
    if output != "-":
        check_output(output.format(frame=0) if "frame" in template_fields(output) else output)
    pictures = render_settings(render)
    if save_spec:
        check_output(save_spec)
    if save_motion:
        check_output(save_motion)

    bvh_in = spec != "-" and Path(spec).suffix.lower() == ".bvh"
    if bvh_scale is not None and not bvh_in and fmt != "bvh":
        raise click.UsageError("--bvh-scale applies to a BVH input or output")
    body = load_model(model, dtype=dtype)
    frames = parse_frames(frame_range) if frame_range else None
    read = read_input(spec, body, fps=fps, frames=frames, motion_up=motion_up,
                      bvh_scale=bvh_scale if bvh_in else None,
                      retarget=Retarget(source_model, joint_map, contacts, partial))
    for line in read.report:
        click.echo(line, err=True)
    if save_spec and not read.doc:
        raise PosecliError(f"{spec}: --save-spec writes pose specs; a motion file has none")
    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals, "render": pictures},
                      skinned=skinned, correctives=correctives == "morph", up=up,
                      keypoints=keypoints,
                      bvh_order=bvh_order.upper(),
                      bvh_scale=bvh_scale if bvh_scale and not bvh_in else 1.0,
                      skinning=skinning)
    extra = {}
    if save_spec:
        extra[save_spec] = _spec_bytes(read.doc)
    if save_motion:
        from posecli.writers.motion import motion_npz

        extra[save_motion] = motion_npz(read.seq)
    write_sequence(body, read.seq, plan, joints_file=joints_file,
                   source="<stdin>" if spec == "-" else spec, extra=extra or None)


def _spec_bytes(doc: dict) -> bytes:
    """The --save-spec file: the solved document as a plain pose spec."""
    import yaml

    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
    return ("# solved by posecli; reproduces the pose exactly\n" + text).encode()


def _check_points_file(path: str) -> None:
    from posecli.writers.points import POINT_FORMATS

    suffix = Path(path).suffix.lower()
    if suffix.lstrip(".") not in POINT_FORMATS:
        raise PosecliError(f"{path}: unknown joints format: expected "
                           f"{', '.join('.' + f for f in POINT_FORMATS)}, found "
                           f"'{suffix or 'no extension'}'")
    from posecli.io import check_output
    from posecli.run.outputs import template_fields

    check_output(path.format(frame=0) if "frame" in template_fields(path) else path)
