"""``posecli pose``: one model, one input, its outputs.
"""

from __future__ import annotations

from pathlib import Path

import click

from posecli.cli.app import _run, cli
from posecli.cli.options import (
    SectionedCommand,
    fbx_options,
    input_options,
    mesh_options,
    model_options,
    option_group,
    render_options,
    render_settings,
    retarget_options,
    save_motion_option,
)
from posecli.errors import PosecliError

__all__ = ["pose"]


@cli.command(cls=SectionedCommand)
@click.argument("model")
@click.argument("spec")
@option_group(
    click.option("-o", "--output", required=True, metavar="FILE",
                 help="Output mesh (.obj, .ply, .glb, .gltf, ...), rig (.usda, .usdc, .usdz, "
                 ".fbx), motion (.bvh) or picture (.png, .jpg, .webp; .gif, .webp, .mp4 "
                 "animated); '-' writes to standard output. For several frames use a template "
                 "such as 'out/frame_{frame:04d}.obj', or a .glb/.gltf/.usda/.usdc/.usdz/.fbx/"
                 ".bvh/.gif for one animated file. Missing folders are created; a device or "
                 "FIFO is written to, a link written through."),
    click.option("--joints", "joints_file", metavar="FILE",
                 help="Also write the posed joints with their names (.json, .npy or .csv; "
                 "'{frame}' in the name for one file per frame, else one file of every "
                 "frame)."),
    click.option("--keypoints", type=click.Choice(["joints", "smplx", "smpl24", "smpl22",
                                                   "h36m17", "coco17", "mediapipe33",
                                                   "openpose25"]),
                 default="joints", show_default=True, help="What --joints writes: the "
                 "model's joints, those plus the family's extra keypoints as smplx appends "
                 "them (SMPL 45, SMPL-X 127 ...), or a keypoint layout as `posecli fit "
                 "--layout` reads it."),
    click.option("--save-spec", metavar="FILE.yaml|FILE.json", help="Also write the solved "
                 "pose (after IK) as a plain pose spec that reproduces it exactly (YAML, or "
                 "JSON by the extension)."),
    section="Outputs",
)
@mesh_options
@input_options
@retarget_options
@save_motion_option
@model_options
@render_options
@_run
def pose(model, spec, output, fmt, ascii, normals, joints_file, skinned, correctives, fps,
         frame_range, motion_up, keypoints, up, save_spec, dtype, bvh_order, bvh_scale, fbx_units,
         source_model=None, joint_map=None, contacts=(), partial=False, plant=True,
         save_motion=None, skinning=None, **render) -> None:
    """Pose MODEL with SPEC and write the mesh.

    SPEC is a pose spec (YAML; a timeline when it has keyframes), a motion file (.npz, AMASS
    style; .bvh; a binary .fbx animation) or '-' for a spec on standard input. MODEL is a model
    file (.npz) or the name of a built-in model (see `posecli models`). A BVH or FBX file whose
    skeleton is not MODEL's, or a spec or motion file made for --source-model, is retargeted
    onto MODEL.

    \b
    Examples:
      posecli pose tiny configs/wave.yaml -o wave.obj
      posecli pose model.npz pose.yaml -o posed.glb --joints joints.json
      posecli pose model.npz - -o - --format ply < pose.yaml > posed.ply
      posecli pose tiny configs/walk.yaml -o 'walk/frame_{frame:04d}.ply'
      posecli pose tiny configs/walk.yaml -o walk.glb
      posecli pose model.npz motion.npz --motion-up z --fps 30 -o motion.glb
      posecli pose makehuman walk.bvh --contacts feet -o walk.glb
      posecli pose makehuman dance.fbx -o dance.glb
      posecli pose makehuman configs/walk.yaml --source-model tiny -o walk.glb
      posecli pose tiny configs/walk.yaml -o walk.bvh --bvh-order ZYX --bvh-scale 0.01
      posecli pose makehuman configs/makehuman_wave.yaml -o wave.usdz --up z
      posecli pose makehuman configs/walk.yaml --source-model tiny -o walk.fbx --fbx-units cm
      posecli pose makehuman configs/makehuman_wave.yaml -o wave.png --skeleton
      posecli pose tiny configs/walk.yaml -o walk.gif --size 512x512
    """
    from posecli.cli.checks import (
        check_bvh_scale,
        check_fields,
        check_first_file,
        check_output_kind,
        check_points_file,
        check_save_motion,
        check_save_spec,
    )
    from posecli.cli.progress import stage_bars
    from posecli.motion.sequence import parse_frames
    from posecli.readers import load_model
    from posecli.run.inputs import Retarget
    from posecli.run.outputs import OutputPlan

    # Every output is checked before anything is read; missing folders are created only when
    # writing, and a failed run puts back every file it replaced.
    fields = check_fields(output, {"frame"}, "-o")
    fmt = check_output_kind(output, fmt, skinned=skinned, up=up, fields=fields)
    check_first_file(output, fields)
    rig_options = fbx_options(fmt, fbx_units)
    if joints_file:
        check_points_file(joints_file)
    saves = {}  # the --save-* files -> their formats, the spec first
    if save_spec:
        saves[save_spec] = check_save_spec(save_spec)
    if save_motion:
        saves[save_motion] = check_save_motion(save_motion)
    pictures = render_settings(render)
    bvh_in = spec != "-" and Path(spec).suffix.lower() == ".bvh"
    check_bvh_scale(bvh_scale, bvh_in, "bvh" if "bvh" in saves.values() else fmt)

    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals, "render": pictures},
                      skinned=skinned, correctives=correctives == "morph", up=up,
                      keypoints=keypoints, bvh_order=bvh_order.upper(),
                      bvh_scale=bvh_scale,
                      skinning=skinning, rig_options=rig_options)
    reading = {"fps": fps, "frames": parse_frames(frame_range) if frame_range else None,
               "motion_up": motion_up, "bvh_scale": bvh_scale if bvh_in else None,
               "retarget": Retarget(source_model, joint_map, contacts, partial=partial,
                                    plant=plant, skinning=skinning)}
    with stage_bars("pose"):
        _pose(load_model(model, dtype=dtype), spec, reading, plan, joints_file, saves)


def _pose(body, spec: str, reading: dict, plan, joints_file, saves: dict) -> None:
    """Read the input, then write the outputs and the --save-* files (``saves``)."""
    from posecli.motion.sequence import outputs_cost
    from posecli.run.budget import output_cost
    from posecli.run.inputs import read_input
    from posecli.run.outputs import bvh_units, motion_bytes, write_sequence

    with outputs_cost(output_cost(body, plan, joints_file)):  # frames refused before made
        read = read_input(spec, body, **reading)
    for line in read.report:
        click.echo(line, err=True)
    extra = {}
    for path, fmt in saves.items():
        if fmt in ("yaml", "json"):
            if not read.doc:
                raise PosecliError(f"{spec}: --save-spec writes pose specs; a motion file has "
                                   "none")
            extra[path] = _spec_bytes(read.doc, fmt)
        else:
            extra[path] = motion_bytes(body, read.seq, fmt, path, order=plan.bvh_order,
                                       scale=bvh_units(plan, read.seq), up=plan.up)
    write_sequence(body, read.seq, plan, joints_file=joints_file,
                   source="<stdin>" if spec == "-" else spec, extra=extra or None)


def _spec_bytes(doc: dict, fmt: str) -> bytes:
    """The --save-spec file: the solved document as a plain pose spec (YAML or JSON)."""
    if fmt == "json":
        import json

        return (json.dumps(doc, indent=1) + "\n").encode()
    import yaml

    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
    return ("# solved by posecli; reproduces the pose exactly\n" + text).encode()
