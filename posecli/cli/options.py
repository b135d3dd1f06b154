"""Options that ``pose`` and ``batch`` share, declared once.

Each group is a decorator that adds its options; the command receives them as keyword
arguments under the names below and hands them on as one mapping.
"""

from __future__ import annotations

from collections.abc import Callable

import click

__all__ = ["input_options", "mesh_options", "model_options", "option_group", "render_options",
           "render_settings"]


def _formats() -> list[str]:
    from posecli.writers import FORMATS

    return list(FORMATS)


def option_group(*options: Callable) -> Callable:
    """A decorator applying ``options`` in the order listed (as they show in ``--help``)."""

    def apply(func: Callable) -> Callable:
        for option in reversed(options):
            func = option(func)
        return func

    return apply


# What is written and how: format, mesh details, rigs, up axis.
mesh_options = option_group(
    click.option("-f", "--format", "fmt", type=click.Choice(_formats(), case_sensitive=False),
                 help="Output format (default: from the output's extension; needed with "
                 "-o - and with {ext})."),
    click.option("--ascii", is_flag=True, help="Write PLY as ASCII instead of binary."),
    click.option("--normals", is_flag=True, help="Write vertex normals in OBJ and PLY "
                 "(glTF always has them)."),
    click.option("--skinned", is_flag=True, help="Write single poses as skinned glTF rigs "
                 "(re-posable) instead of static meshes."),
    click.option("--correctives", type=click.Choice(["morph", "none"]), default="morph",
                 show_default=True, help="Pose correctives in a skinned glTF: as morph "
                 "targets, or left out."),
    click.option("--up", type=click.Choice(["y", "z"]), default="y", show_default=True,
                 help="Up axis of the written meshes and points: z maps (x, y, z) to "
                 "(x, -z, y) for Z-up consumers (OBJ, PLY and points; glTF is Y-up by "
                 "definition)."),
)

# How inputs are read: frame rate, frame range, the up axis of motion files.
input_options = option_group(
    click.option("--fps", type=float, help="Frames per second of the output (resamples a "
                 "motion file with slerp; overrides a timeline's fps)."),
    click.option("--frames", "frame_range", metavar="START:STOP:STEP",
                 help="Only these frames (Python slice rules, after --fps)."),
    click.option("--motion-up", type=click.Choice(["y", "z"]), default="y", show_default=True,
                 help="Up axis of a motion file; z turns a Z-up capture (AMASS) into Y-up."),
)

# How the model is computed.
model_options = option_group(
    click.option("--dtype", type=click.Choice(["float32", "float64"]), default="float32",
                 show_default=True, help="Precision of the computation."),
)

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
)


def render_settings(render: dict):
    """The picture options of a command (its ``render_*`` keyword arguments) as one object."""
    from posecli.render.options import RenderOptions

    return RenderOptions.from_text(
        view=render.get("render_view"), size=render.get("render_size"),
        background=render.get("render_background"), skeleton=render.get("render_skeleton"),
        wireframe=bool(render.get("render_wireframe")), camera=render.get("render_camera"))
