"""Options that ``pose`` and ``batch`` share, declared once.

Each group is a decorator that adds its options; the command receives them as keyword
arguments under the names below and hands them on as one mapping.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import click

__all__ = [
    "fbx_options", "frame_rate", "input_options", "mesh_options", "model_options",
    "option_group", "positive_scale", "render_options", "render_settings", "retarget_options",
    "save_motion_option", "scheduler_address", "SectionedCommand",
]


_ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]  # the Tait-Bryan orders of a BVH output


def _formats() -> list[str]:
    from posecli.writers import FORMATS

    return list(FORMATS)


def option_group(*options: Callable, section: str | None = None) -> Callable:
    """A decorator applying ``options`` in the order listed (as they show in ``--help``);
    ``section``: the heading they show under in a :class:`SectionedCommand`'s help (the
    outermost group's heading wins)."""

    def apply(func: Callable) -> Callable:
        before = len(getattr(func, "__click_params__", ()))
        for option in reversed(options):
            func = option(func)
        for param in getattr(func, "__click_params__", [])[before:]:
            if section and not getattr(param, "section", None):
                param.section = section
        return func

    return apply


class SectionedCommand(click.Command):
    """A command whose ``--help`` lists its options under headings, in :attr:`SECTIONS`
    order, from the ``section`` each option carries (:func:`option_group`); options without
    one come last, under "Other options"."""

    SECTIONS = ("Input", "Retarget and contacts", "Outputs", "Pictures", "Model")

    def format_options(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        sections: dict[str, list] = {name: [] for name in self.SECTIONS}
        for param in self.get_params(ctx):
            record = param.get_help_record(ctx) if isinstance(param, click.Option) else None
            if record is not None:
                name = getattr(param, "section", None) or "Other options"
                sections.setdefault(name, []).append(record)
        for name, records in sections.items():
            if records:
                with formatter.section(name):
                    formatter.write_dl(records)


# What is written and how: format, mesh details, rigs, up axis.
mesh_options = option_group(
    click.option("-f", "--format", "fmt", type=click.Choice(_formats(), case_sensitive=False),
                 help="Output format (default: from the output's extension; needed with "
                 "-o - and with {ext})."),
    click.option("--ascii", is_flag=True, help="Write PLY and STL as ASCII instead of binary."),
    click.option("--normals", is_flag=True, help="Write vertex normals in OBJ and PLY "
                 "(glTF always has them)."),
    click.option("--skinned", is_flag=True, help="Write single poses as skinned glTF rigs "
                 "(re-posable) instead of static meshes."),
    click.option("--correctives", type=click.Choice(["morph", "none"]), default="morph",
                 show_default=True, help="Pose correctives in a skinned glTF or a USD or "
                 "FBX rig: as morph targets (blend shapes), or left out."),
    click.option("--skinning", type=click.Choice(["lbs", "dqs", "cor"]), help="Skinning method "
                 "of mesh outputs: lbs (linear blend), dqs (dual quaternions) or cor (optimised "
                 "centres of rotation). Default: the model's own (cor for makehuman, lbs for "
                 "the SMPL family and tiny). A glTF, USD or FBX rig carries dqs and cor as a morph "
                 "target (blend shape) per frame."),
    click.option("--up", type=click.Choice(["y", "z"]), default="y", show_default=True,
                 help="Up axis of the written meshes and points: z maps (x, y, z) to "
                 "(x, -z, y) for Z-up consumers (OBJ, PLY, BVH, USD, FBX and points; glTF is Y-up "
                 "by definition)."),
    click.option("--fbx-units", type=click.Choice(["cm", "m"]), help="Length unit of an FBX "
                 "output (default cm, what Unity, Unreal and Maya expect); UnitScaleFactor "
                 "states it, so a reader that honours it sees metres either way."),
    click.option("--bvh-order", type=click.Choice(_ORDERS, case_sensitive=False), default="ZXY",
                 show_default=True, help="Rotation order of the channels of a BVH output "
                 "(ZXY: Zrotation Xrotation Yrotation, R = Rz Rx Ry)."),
    section="Outputs",
)

def fbx_options(fmt: str | None, units: str | None) -> dict:
    """The rig options of an output in ``fmt`` (``OutputPlan.rig_options``): an FBX's length
    unit, "cm" unless --fbx-units says otherwise; --fbx-units with another format is a usage
    error."""
    if fmt == "fbx":
        return {"units": units or "cm"}
    if units is not None:
        raise click.UsageError("--fbx-units applies to an FBX output, found "
                               f"{'.' + fmt if fmt else 'no output'}")
    return {}


MIN_FPS, MAX_FPS = 1e-3, 1e6  # as a timeline's own fps (posecli.motion.timeline)


def frame_rate(ctx: click.Context, param: click.Parameter, value: float | None
               ) -> float | None:
    """Option callback: a finite frame rate in MIN_FPS..MAX_FPS (a usage error otherwise:
    NaN, inf, 0, negative and 1e-30 never reach the resampling)."""
    if value is not None and not MIN_FPS <= value <= MAX_FPS:  # false for NaN too
        raise click.BadParameter(f"expected frames per second in {MIN_FPS:g}..{MAX_FPS:g}, "
                                 f"found {value:g}", ctx=ctx, param=param)
    return value


def positive_scale(ctx: click.Context, param: click.Parameter, value: float | None
                   ) -> float | None:
    """Option callback: a finite scale above 0 (NaN, inf, 0 and negative are usage errors)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"expected a finite number above 0, found {value:g}",
                                 ctx=ctx, param=param)
    return value


# How inputs are read: frame rate, frame range, the up axis of motion files.
input_options = option_group(
    click.option("--fps", type=float, callback=frame_rate, help="Frames per second of the "
                 "output (resamples a motion file with slerp; overrides a timeline's fps)."),
    click.option("--frames", "frame_range", metavar="START:STOP:STEP",
                 help="Only these frames (Python slice rules, after --fps)."),
    click.option("--motion-up", type=click.Choice(["auto", "y", "z"]), default="auto",
                 show_default=True, help="Up axis of a motion file; z turns a Z-up capture "
                 "(AMASS) into Y-up; auto: a BVH file's from its rest skeleton (root to head, "
                 "as `posecli info FILE.bvh` shows), y for anything else."),
    click.option("--bvh-scale", type=float, callback=positive_scale, metavar="FACTOR",
                 help="Metres per file unit of BVH files, read and written alike, e.g. 0.01 "
                 "for centimetres (default: a BVH input's guessed from its skeleton's height, as "
                 "`posecli info FILE.bvh` shows; a BVH output keeps a BVH input's units, "
                 "else metres)."),
    section="Input",
)

# How the model is computed.
model_options = option_group(
    click.option("--dtype", type=click.Choice(["float32", "float64"]), default="float32",
                 show_default=True, help="Precision of the computation."),
    section="Model",
)


_ADDRESS = re.compile(r"(?:tcp|tls)://(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9.-]{0,252}))"
                      r":(?P<port>[0-9]{1,5})")


def scheduler_address(ctx: click.Context, param: click.Parameter, value: str | None
                      ) -> str | None:
    """Option callback: a Dask scheduler address ``tcp://HOST:PORT``, checked before Dask is
    imported (a usage error, exit 2, otherwise)."""
    if value is None:
        return None
    match = _ADDRESS.fullmatch(value)
    if match is None or not 0 < int(match["port"]) < 65536:
        from posecli.textdocs import shown

        raise click.BadParameter(f"expected an address tcp://HOST:PORT (port 1..65535), found "
                                 f"{shown(value)}", ctx=ctx, param=param)
    return value


def _contact_groups(ctx, param, value):
    if not value:
        return ()
    groups = tuple(dict.fromkeys(g.strip().lower() for g in value.split(",")))
    for group in groups:
        if group not in ("feet", "hands"):
            raise click.BadParameter(f"expected feet, hands or feet,hands, found {value!r}")
    return groups


# How an input made for another skeleton is brought onto the model (a .bvh always is).
retarget_options = option_group(
    click.option("--source-model", metavar="NAME_OR_FILE", help="The model a motion file or "
                 "pose spec was made for: retarget it onto MODEL."),
    click.option("--map", "joint_map", metavar="FILE", help="Joint correspondence for a "
                 "retarget (YAML 'target joint: source joint' or null), over the built-in "
                 "one."),
    click.option("--contacts", metavar="feet|hands|feet,hands", callback=_contact_groups,
                 help="Keep the target's feet (hands) where the source plants them "
                 "(retargets only)."),
    click.option("--partial", is_flag=True, default=False, help="Allow a retarget that "
                 "leaves main body parts (thighs, shins, upper arms, forearms, spine, head) "
                 "unmapped; without it that is an error."),
    click.option("--plant/--no-plant", default=True, show_default=True,
                 help="Bend the target's legs (each bone by at most 8 degrees) to put its "
                 "soles where the source has its feet while they are near the floor; "
                 "--no-plant: every mapped bone points exactly where the source's does."),
    section="Retarget and contacts",
)

save_motion_option = option_group(click.option(
    "--save-motion", metavar="FILE.npz|FILE.bvh", help="Also write the frames as a motion "
    "file of MODEL: .npz (AMASS style: poses, trans, betas, mocap_framerate) or .bvh (MODEL's "
    "skeleton, with --bvh-order and --up)."), section="Outputs")


# How pictures (.png, .jpg, .webp, .gif, .mp4 outputs) look. The command takes them as
# ``**render`` and hands them to render_settings.
render_options = option_group(
    click.option("--view", "render_view", metavar="VIEW",
                 help="Picture outputs: front, back, left, right, top, three-quarter (default), "
                 "turntable (an orbit: an animation), or YAW,PITCH in degrees (e.g. 30,10)."),
    click.option("--size", "render_size", metavar="WxH",
                 help="Picture size in pixels (default 1024x1024), e.g. 1024x768."),
    click.option("--background", "render_background", metavar="COLOUR",
                 help="Picture background: a name (light, white, black, grey, dark, blue, "
                 "beige), #rrggbb or R,G,B."),
    click.option("--skeleton", "render_skeleton", is_flag=False, flag_value="bones",
                 type=click.Choice(["bones", "labels", "none"]), default=None,
                 help="Draw the joints and bones over the mesh; with the value 'labels', "
                 "name the joints too."),
    click.option("--wireframe", "render_wireframe", is_flag=True,
                 help="Draw the edges of the visible triangles."),
    click.option("--camera", "render_camera", type=click.Choice(["perspective", "ortho"]),
                 default=None, help="Picture projection (default perspective)."),
    section="Pictures",
)


def render_settings(render: dict):
    """The picture options of a command (its ``render_*`` keyword arguments) as one object, or
    None when none is given (the pictures' defaults; nothing imported for a mesh output)."""
    if not any(render.values()):
        return None
    from posecli.render.options import RenderOptions

    return RenderOptions.from_text(
        view=render.get("render_view"), size=render.get("render_size"),
        background=render.get("render_background"), skeleton=render.get("render_skeleton"),
        wireframe=bool(render.get("render_wireframe")), camera=render.get("render_camera"))
