"""``posecli batch``: many inputs, one model.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from posecli.cli.app import _run, cli, one_line
from posecli.cli.options import (
    input_options,
    mesh_options,
    model_options,
    retarget_options,
    scheduler_address,
)
from posecli.cli.render_sheet import finish_sheet, start_sheet
from posecli.errors import PosecliError

__all__ = ["batch"]


@cli.command()
@click.argument("model")
@click.argument("inputs", nargs=-1)
@click.option("-o", "--output", required=True, metavar="TEMPLATE",
              help="Output template with {stem} (input file name without extension), {index} "
              "(input number), {frame} and {ext} fields, e.g. 'out/{stem}_{frame:05d}.ply'. "
              "Missing folders are created; two outputs on one file refuse the run.")
@click.option("--from-list", "from_list", metavar="FILE",
              help="Read input paths from FILE, one per line ('-': standard input).")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Worker processes on this machine.")
@click.option("--scheduler", metavar="tcp://HOST:PORT", callback=scheduler_address,
              help="Run on a Dask distributed cluster (pip install 'posecli[dask]').")
@click.option("--keep-going", is_flag=True, help="Skip bad inputs, finish the rest, exit 1 "
              "listing them.")
@click.option("--skip-existing", is_flag=True, help="Leave outputs that already exist "
              "(resume an interrupted run).")
@click.option("--json-report", metavar="FILE", help="Write the run's summary as JSON.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar and no summary.")
@click.option("--contact-sheet", metavar="FILE", help="Also write a grid of labelled "
              "thumbnails of every input (a frame every N for long motions): .png, .jpg, .webp.")
@mesh_options
@input_options
@retarget_options
@model_options
@_run
def batch(model, inputs, output, fmt, from_list, ascii, normals, skinned, correctives, fps,
          frame_range, motion_up, up, jobs, scheduler, keep_going, skip_existing, json_report,
          quiet, dtype, bvh_order, bvh_scale, contact_sheet, source_model=None, joint_map=None,
          contacts=(), partial=False, skinning=None) -> None:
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
      posecli batch tiny poses/*.yaml -o 'out/{stem}.obj' --contact-sheet sheet.png
    """
    import time

    from posecli.io import atomic_write, check_output, read_text
    from posecli.motion.sequence import parse_frames
    from posecli.readers import load_model
    from posecli.run import batch as b
    from posecli.run import executors as x
    from posecli.run import plan as plan_mod
    from posecli.run.inputs import Retarget
    from posecli.run.outputs import OutputPlan, template_fields
    from posecli.writers import format_of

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
        text, source = read_text("-", what="pose documents")
        items += b.items_from_stream(text, source)
    base = plan_mod.check_template(output, many_inputs=len(items) > 1)
    if json_report:
        check_output(json_report)

    sheet = start_sheet(contact_sheet, skip_existing) if contact_sheet else None
    body = load_model(model, dtype=dtype)
    if up == "z" and fmt in ("glb", "gltf"):
        raise click.UsageError("glTF is Y-up by definition: --up z applies to OBJ and PLY")
    bvh_in = any(i.path and Path(i.path).suffix.lower() == ".bvh" for i in items)
    if bvh_scale is not None and not bvh_in and fmt != "bvh":
        raise click.UsageError("--bvh-scale applies to BVH inputs or a BVH output")
    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals}, skinned=skinned,
                      correctives=correctives == "morph", up=up, bvh_order=bvh_order.upper(),
                      bvh_scale=bvh_scale if bvh_scale and not bvh_in else 1.0,
                      skinning=skinning)
    report = b.Report()
    # Every input is read and every output planned before the first file is written: a bad
    # input stops the run here (unless --keep-going), two outputs on one file always do.
    reading = {"fps": fps, "frames": parse_frames(frame_range) if frame_range else None,
               "motion_up": motion_up, "bvh_scale": bvh_scale if bvh_in else None,
               "retarget": Retarget(source_model, joint_map, contacts, partial)}
    planned = plan_mod.plan_inputs(body, items, plan, base, skip_existing=skip_existing,
                            report=report, **reading)
    bad = next((p for p in planned if p.error is not None), None)
    if bad is not None and not keep_going:
        raise PosecliError(bad.error)
    ledger = b.Ledger(fmt)
    tasks = ledger.track(plan_mod.tasks_from_plan(body, planned, plan, base, **reading))
    tasks = sheet.watch(tasks) if sheet else tasks
    if scheduler:
        results = x.run_dask(scheduler, model, dtype, tasks, plan)
    elif jobs > 1:
        results = x.run_processes(model, dtype, tasks, plan, jobs)
    else:
        results = x.run_serial(body, tasks, plan)
    started = time.perf_counter()
    try:
        with _Progress(len(items), enabled=not quiet) as progress:
            b.run_tasks(results, report, keep_going=keep_going, progress=progress.update,
                        ledger=ledger)
    except KeyboardInterrupt:
        results.close()
        click.echo("posecli: interrupted: the files written are whole; run again with "
                   "--skip-existing to finish", err=True)
        raise click.exceptions.Exit(130) from None
    finally:
        results.close()  # a run stopped early: let work in flight finish, stop the workers
    report.seconds = time.perf_counter() - started
    if json_report:
        atomic_write(json_report, (json.dumps(report.as_dict(), indent=1) + "\n").encode())
    if report.failures and not keep_going:
        raise PosecliError(report.failures[0][1])
    if sheet:
        finish_sheet(sheet, body, contact_sheet, report.failures)
    for _, error in report.failures:
        click.echo(f"posecli: failed: {one_line(error)}", err=True)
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
