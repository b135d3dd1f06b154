"""The ``posecli`` command: parse, call, write, report. No maths here."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from . import __version__
from .errors import PosecliError


class InputError(click.ClickException):
    """Bad input: one line on stderr, exit status 1."""

    exit_code = 1

    def show(self, file=None) -> None:
        click.echo(f"posecli: error: {self.format_message()}", err=True, file=file)


def _run(func):
    """Turn the project's errors (and OS errors on I/O) into one-line messages."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except PosecliError as exc:
            raise InputError(str(exc)) from None
        except OSError as exc:
            name = f"{exc.filename}: " if exc.filename else ""
            raise InputError(f"{name}{exc.strerror or exc}") from None

    return wrapper


def _formats() -> list[str]:
    from .exchange import FORMATS

    return list(FORMATS)


MODEL_HELP = "MODEL is a model file (.npz) or the name of a built-in model (see `posecli models`)."


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "-V", "--version", prog_name="posecli")
def cli() -> None:
    """Pose parametric body meshes (SMPL family, built-in bodies) from YAML pose specs.

    \b
    Examples:
      posecli models
      posecli info tiny
      posecli pose tiny configs/tiny_wave.yaml -o wave.obj
      cat pose.yaml | posecli pose model.npz - -o - --format ply > posed.ply
    """


@cli.command()
@click.argument("model")
@click.argument("spec")
@click.option("-o", "--output", required=True, metavar="FILE",
              help="Output mesh (.obj, .ply, .glb, .gltf); '-' writes to standard output. "
              "For several frames use a template such as 'out/frame_{frame:04d}.obj', or a "
              ".glb/.gltf for one animated file.")
@click.option("-f", "--format", "fmt", type=click.Choice(_formats(), case_sensitive=False),
              help="Mesh format (default: from the output's extension; needed with -o -).")
@click.option("--ascii", is_flag=True, help="Write PLY as ASCII instead of binary.")
@click.option("--normals", is_flag=True, help="Write vertex normals in OBJ and PLY "
              "(glTF always has them).")
@click.option("--joints", "joints_file", metavar="FILE",
              help="Also write the posed joints with their names (.json, .npy or .csv; "
              "'{frame}' in the name for one file per frame).")
@click.option("--skinned", is_flag=True, help="Write a single pose as a skinned glTF (a rig "
              "that can be re-posed) instead of a static mesh.")
@click.option("--correctives", type=click.Choice(["morph", "none"]), default="morph",
              show_default=True, help="Pose correctives in a skinned glTF: as morph targets, "
              "or left out.")
@click.option("--fps", type=float, help="Frames per second of the output (resamples a motion "
              "file with slerp; overrides a timeline's fps).")
@click.option("--frames", "frame_range", metavar="START:STOP:STEP",
              help="Only these frames (Python slice rules, after --fps).")
@click.option("--motion-up", type=click.Choice(["y", "z"]), default="y", show_default=True,
              help="Up axis of a motion file; z turns a Z-up capture (AMASS) into Y-up.")
@click.option("--dtype", type=click.Choice(["float32", "float64"]), default="float32",
              show_default=True, help="Precision of the computation.")
@_run
def pose(model, spec, output, fmt, ascii, normals, joints_file, skinned, correctives, fps,
         frame_range, motion_up, dtype) -> None:
    """Pose MODEL with SPEC and write the mesh.

    SPEC is a pose spec (YAML; a timeline when it has keyframes), a motion file (.npz, AMASS
    style) or '-' for a spec on standard input. MODEL is a model file (.npz) or the name of a
    built-in model (see `posecli models`).

    \b
    Examples:
      posecli pose tiny configs/wave.yaml -o wave.obj
      posecli pose model.npz pose.yaml -o posed.glb --joints joints.json
      posecli pose model.npz - -o - --format ply < pose.yaml > posed.ply
      posecli pose tiny configs/walk.yaml -o 'walk/frame_{frame:04d}.ply'
      posecli pose tiny configs/walk.yaml -o walk.glb
      posecli pose model.npz motion.npz --motion-up z --fps 30 -o motion.glb
    """
    from .exchange import format_of
    from .formats import load_model
    from .jobs import OutputPlan, read_input, template_fields, write_sequence
    from .motion import parse_frames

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
    if joints_file:
        _check_points_file(joints_file)
    if output != "-":
        _check_folder(output.format(frame=0) if "frame" in template_fields(output) else output)

    body = load_model(model, dtype=dtype)
    frames = parse_frames(frame_range) if frame_range else None
    seq, _ = read_input(spec, body, fps=fps, frames=frames, motion_up=motion_up)
    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals}, skinned=skinned,
                      correctives=correctives == "morph")
    write_sequence(body, seq, plan, joints_file=joints_file)


def _check_points_file(path: str) -> None:
    from .exchange.points import POINT_FORMATS

    suffix = Path(path).suffix.lower()
    if suffix.lstrip(".") not in POINT_FORMATS:
        raise PosecliError(f"{path}: unknown joints format: expected "
                           f"{', '.join('.' + f for f in POINT_FORMATS)}, found "
                           f"'{suffix or 'no extension'}'")
    _check_folder(path.format(frame=0) if "{frame" in path else path)


def _check_folder(path: str) -> None:
    folder = Path(path).parent
    if not folder.is_dir():
        raise PosecliError(f"{path}: the output folder '{folder}' does not exist")


@cli.command()
@click.argument("model")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON object instead of text.")
@_run
def info(model, as_json) -> None:
    """Describe MODEL: counts, dtype, joint tree, shape parameters, metadata.

    MODEL is a model file (.npz) or the name of a built-in model (see `posecli models`).
    """
    from .formats import load_model

    body = load_model(model)
    facts = body.describe()
    path = Path(model)
    if path.is_file():
        facts["file"] = str(path)
        facts["file_size"] = path.stat().st_size
    facts["joint_names"] = list(body.joint_names)
    facts["parents"] = body.parents.tolist()
    facts["shape_names"] = list(body.shape_names)
    if as_json:
        click.echo(json.dumps(facts, indent=1, default=str))
        return
    for key, value in facts.items():
        if key in ("joint_names", "parents", "shape_names"):
            continue
        click.echo(f"{key}: {value}")
    if body.shape_names:
        click.echo(f"shape parameters: {', '.join(body.shape_names[:20])}"
                   + (" ..." if len(body.shape_names) > 20 else ""))
    click.echo("joint tree:")
    for line in _tree_lines(body.joint_names, body.parents):
        click.echo(f"  {line}")


def _tree_lines(names, parents) -> list[str]:
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        children.setdefault(int(p), []).append(j)
    lines: list[str] = []
    stack = [(j, 0) for j in reversed(children.get(-1, []))]
    while stack:
        j, depth = stack.pop()
        lines.append(f"{'  ' * depth}{j:>3} {names[j]}")
        stack.extend((c, depth + 1) for c in reversed(children.get(j, [])))
    return lines


@cli.command()
@_run
def models() -> None:
    """List the built-in models, one per line: name, then description."""
    from .formats.builtin import BUILTINS

    width = max(len(n) for n in BUILTINS)
    for name, (description, _) in BUILTINS.items():
        click.echo(f"{name:<{width}}  {description}")


def main(argv: list[str] | None = None) -> None:
    """Entry point (``argv`` defaults to ``sys.argv[1:]``)."""
    cli.main(args=argv, prog_name="posecli")


if __name__ == "__main__":  # pragma: no cover
    main(sys.argv[1:])
