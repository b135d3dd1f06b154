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
        except BrokenPipeError:  # the reader went away (| head): stop quietly
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            raise SystemExit(1) from None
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
      posecli info makehuman
      posecli pose makehuman configs/makehuman_wave.yaml -o wave.obj
      cat pose.yaml | posecli pose model.npz - -o - --format ply > posed.ply
      posecli batch model.npz poses/*.yaml -o 'out/{stem}.ply' --jobs 2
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
@click.option("--keypoints", type=click.Choice(["joints", "smplx"]), default="joints",
              show_default=True, help="What --joints writes: the model's joints, or those plus "
              "the family's extra keypoints as smplx appends them (SMPL 45, SMPL-X 127 ...).")
@click.option("--up", type=click.Choice(["y", "z"]), default="y", show_default=True,
              help="Up axis of the written meshes and points: z maps (x, y, z) to (x, -z, y) "
              "for Z-up consumers (OBJ, PLY and points only; glTF is Y-up by definition).")
@click.option("--save-spec", metavar="FILE", help="Also write the solved pose (after IK) as a "
              "plain pose spec that reproduces it exactly.")
@click.option("--dtype", type=click.Choice(["float32", "float64"]), default="float32",
              show_default=True, help="Precision of the computation.")
@_run
def pose(model, spec, output, fmt, ascii, normals, joints_file, skinned, correctives, fps,
         frame_range, motion_up, keypoints, up, save_spec, dtype) -> None:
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

    if up == "z" and fmt in ("glb", "gltf"):
        raise click.UsageError("glTF is Y-up by definition: --up z applies to OBJ and PLY")
    if save_spec:
        _check_folder(save_spec)

    body = load_model(model, dtype=dtype)
    frames = parse_frames(frame_range) if frame_range else None
    read = read_input(spec, body, fps=fps, frames=frames, motion_up=motion_up)
    for line in read.report:
        click.echo(line, err=True)
    if save_spec:
        if not read.doc:
            raise PosecliError(f"{spec}: --save-spec writes pose specs; a motion file has none")
        _save_spec(save_spec, read.doc)
    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals}, skinned=skinned,
                      correctives=correctives == "morph", up=up, keypoints=keypoints)
    write_sequence(body, read.seq, plan, joints_file=joints_file)


def _save_spec(path: str, doc: dict) -> None:
    import yaml

    from .io import atomic_write

    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100)
    atomic_write(path, ("# solved by posecli; reproduces the pose exactly\n" + text).encode())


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
@click.argument("inputs", nargs=-1)
@click.option("-o", "--output", required=True, metavar="TEMPLATE",
              help="Output template with {stem} (input file name without extension), {index} "
              "(input number), {frame} and {ext} fields, e.g. 'out/{stem}_{frame:05d}.ply'.")
@click.option("-f", "--format", "fmt", type=click.Choice(_formats(), case_sensitive=False),
              help="Mesh format (default: from the template's extension; needed with {ext}).")
@click.option("--from-list", "from_list", metavar="FILE",
              help="Read input paths from FILE, one per line ('-': standard input).")
@click.option("--ascii", is_flag=True, help="Write PLY as ASCII instead of binary.")
@click.option("--normals", is_flag=True, help="Write vertex normals in OBJ and PLY.")
@click.option("--skinned", is_flag=True, help="Single poses as skinned glTF rigs.")
@click.option("--correctives", type=click.Choice(["morph", "none"]), default="morph",
              show_default=True, help="Pose correctives in skinned glTF.")
@click.option("--fps", type=float, help="Resample motion files and timelines to this rate.")
@click.option("--frames", "frame_range", metavar="START:STOP:STEP",
              help="Only these frames of every input.")
@click.option("--motion-up", type=click.Choice(["y", "z"]), default="y", show_default=True,
              help="Up axis of motion files; z turns Z-up captures into Y-up.")
@click.option("--up", type=click.Choice(["y", "z"]), default="y", show_default=True,
              help="Up axis of the written meshes: z maps (x, y, z) to (x, -z, y).")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Worker processes on this machine.")
@click.option("--scheduler", metavar="tcp://HOST:PORT",
              help="Run on a Dask distributed cluster (pip install 'posecli[dask]').")
@click.option("--keep-going", is_flag=True, help="Skip bad inputs, finish the rest, exit 1 "
              "listing them.")
@click.option("--skip-existing", is_flag=True, help="Leave outputs that already exist "
              "(resume an interrupted run).")
@click.option("--json-report", metavar="FILE", help="Write the run's summary as JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary.")
@click.option("--dtype", type=click.Choice(["float32", "float64"]), default="float32",
              show_default=True, help="Precision of the computation.")
@_run
def batch(model, inputs, output, fmt, from_list, ascii, normals, skinned, correctives, fps,
          frame_range, motion_up, up, jobs, scheduler, keep_going, skip_existing, json_report,
          quiet, dtype) -> None:
    """Pose MODEL for many INPUTS (pose specs, motion files) in one run, model loaded once.

    An INPUT of '-' reads a stream of pose documents from standard input (multi-document YAML
    or JSON lines). Every output file has the bytes `posecli pose` writes for it.

    \b
    Examples:
      posecli batch tiny poses/*.yaml -o 'out/{stem}.obj'
      find mocap -name '*.npz' |
        posecli batch model.npz --from-list - -o 'out/{stem}_{frame:05d}.ply' -j 2
      posecli batch model.npz - -o 'out/{index:04d}.ply' < poses.jsonl
      posecli batch model.npz motions/*.npz -o 'out/{stem}.glb' --scheduler tcp://scheduler:8786
    """
    import time

    from . import batch as b
    from .exchange import format_of
    from .formats import load_model
    from .io import atomic_write, read_text
    from .jobs import OutputPlan, template_fields
    from .motion import parse_frames

    if "-" in inputs and from_list == "-":
        raise click.UsageError("standard input cannot hold both a file list and pose documents")
    if not inputs and not from_list:
        raise click.UsageError("give INPUTS, --from-list FILE, or '-' for documents on stdin")
    if scheduler and jobs > 1:
        raise click.UsageError("--jobs and --scheduler exclude each other")
    if "ext" in template_fields(output) and not fmt:
        raise click.UsageError("--format is required when the template has {ext}")
    fmt = format_of(output.replace("{ext}", fmt or ""), fmt)
    if skinned and fmt not in ("glb", "gltf"):
        raise click.UsageError("--skinned writes glTF: use a .glb or .gltf template")

    paths = [p for p in inputs if p != "-"]
    if from_list:
        text, source = read_text(from_list, what="file list")
        paths += b.read_list(text, source)
    items = list(b.items_from_paths(paths))
    if "-" in inputs:
        items += b.items_from_stream(sys.stdin.read())
    base = b.check_template(output, many_inputs=len(items) > 1)
    if not Path(base).is_dir():
        raise PosecliError(f"{output}: the output folder '{base}' does not exist")

    body = load_model(model, dtype=dtype)
    if up == "z" and fmt in ("glb", "gltf"):
        raise click.UsageError("glTF is Y-up by definition: --up z applies to OBJ and PLY")
    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals}, skinned=skinned,
                      correctives=correctives == "morph", up=up)
    report = b.Report()
    tasks = b.plan_tasks(body, items, plan, base, fps=fps,
                         frames=parse_frames(frame_range) if frame_range else None,
                         motion_up=motion_up, skip_existing=skip_existing, report=report)
    if scheduler:
        results = b.run_dask(scheduler, model, dtype, tasks, plan)
    elif jobs > 1:
        results = b.run_processes(model, dtype, tasks, plan, jobs)
    else:
        results = b.run_serial(body, tasks, plan)
    started = time.perf_counter()
    with _Progress(len(items), enabled=not quiet) as progress:
        b.run_tasks(results, report, keep_going=keep_going, progress=progress.update)
    report.seconds = time.perf_counter() - started
    if json_report:
        atomic_write(json_report, (json.dumps(report.as_dict(), indent=1) + "\n").encode())
    if report.failures and not keep_going:
        raise PosecliError(report.failures[0][1])
    for _, error in report.failures:
        click.echo(f"posecli: failed: {error}", err=True)
    if not quiet:
        click.echo(report.summary(), err=True)
    if report.failures:
        raise click.exceptions.Exit(1)


class _Progress:
    """A progress bar on stderr, shown once a run has taken a second and only on a terminal."""

    def __init__(self, total: int, enabled: bool) -> None:
        import time

        self.total, self.enabled = total, enabled and sys.stderr.isatty()
        self.started, self.bar, self.done, self.last = time.monotonic(), None, 0, -1

    def __enter__(self):
        return self

    def update(self, task, frames: int) -> None:
        import time

        if task.index != self.last:
            self.done, self.last = self.done + 1, task.index
        if not self.enabled:
            return
        if self.bar is None and time.monotonic() - self.started > 1.0:
            self.bar = click.progressbar(length=self.total, label="posecli batch", file=sys.stderr)
            self.bar.__enter__()
        if self.bar is not None:
            self.bar.update(self.done - self.bar.pos)

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)


@cli.command()
@click.argument("model")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON object instead of text.")
@_run
def info(model, as_json) -> None:
    """Describe MODEL: counts, dtype, joint tree, shape parameters, metadata.

    MODEL is a model file (.npz) or the name of a built-in model (see `posecli models`).
    """
    from .families import describe_family
    from .formats import load_model

    body = load_model(model)
    facts = body.describe()
    facts.update({k: v for k, v in describe_family(body).items() if k not in facts})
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
    documented = facts.pop("shape_parameters", None)
    for key, value in facts.items():
        if key in ("joint_names", "parents", "shape_names"):
            continue
        shown = value if not isinstance(value, (dict, list)) else "(nested; see --json)"
        click.echo(f"{key}: {shown}")
    if isinstance(documented, list) and all(isinstance(d, dict) for d in documented):
        click.echo("shape parameters:")
        width = max(len(str(d.get("name", ""))) for d in documented)
        for d in documented:
            span = d.get("range", ["?", "?"])
            click.echo(f"  {d.get('name', '?'):<{width}}  [{span[0]:>4}, {span[1]:>4}]  "
                       f"{d.get('meaning', '')}")
    elif body.shape_names:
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
@click.argument("source")
@click.argument("target")
@click.option("--compress", is_flag=True, help="Deflate the arrays (smaller, slower to load).")
@_run
def convert(source, target, compress) -> None:
    """Convert the model SOURCE (any readable model: native or smplx NPZ, SMPL-family pkl, a
    built-in name) to posecli's native NPZ TARGET, losslessly.

    \b
    Examples:
      posecli convert SMPL_NEUTRAL.pkl smpl_neutral.npz
      posecli convert MANO_RIGHT.pkl mano_right.npz --compress
    """
    from .convert import convert_model

    convert_model(source, target, compress=compress)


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
