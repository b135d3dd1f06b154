"""``posecli batch``: many inputs, one model.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from posecli.cli.app import _run, cli, one_line
from posecli.cli.options import (
    fbx_options,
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
@click.option("--fit", "fit_layout", metavar="LAYOUT", help="The inputs are keypoint files "
              "(.npy, .npz, .json, .csv, .bvh joint positions): fit MODEL to each, LAYOUT as "
              "for `posecli fit --layout` (auto: from the keypoints' names or count); --fps "
              "and --motion-up are the keypoints'.")
@click.option("--units", type=click.Choice(["m", "cm", "mm"]), help="With --fit: units of "
              "the keypoint coordinates (default: the file's, else m).")
@mesh_options
@input_options
@retarget_options
@model_options
@_run
def batch(model, inputs, output, fmt, from_list, ascii, normals, skinned, correctives, fps,
          frame_range, motion_up, up, jobs, scheduler, keep_going, skip_existing, json_report,
          quiet, dtype, bvh_order, bvh_scale, fbx_units, contact_sheet, fit_layout, units,
          source_model=None, joint_map=None, contacts=(), partial=False, plant=True,
          skinning=None) -> None:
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
      posecli batch makehuman clips/*.npy --fit smpl22 --fps 20 -o 'out/{stem}.glb'
    """
    from posecli.cli.checks import check_bvh_scale, check_fields, check_output_kind
    from posecli.io import check_output
    from posecli.motion.sequence import parse_frames
    from posecli.readers import load_model
    from posecli.run import batch as b
    from posecli.run import plan as plan_mod
    from posecli.run.inputs import Retarget
    from posecli.run.outputs import OutputPlan

    _check_sources(inputs, from_list, jobs, scheduler)
    fields = check_fields(output, b.TEMPLATE_FIELDS, "-o")
    fmt = check_output_kind(output, fmt, skinned=skinned, up=up, fields=fields)
    rig_options = fbx_options(fmt, fbx_units)
    fitting = _fitting(fit_layout, units)
    items = _items(inputs, from_list)
    base = plan_mod.check_template(output, many_inputs=len(items) > 1)
    if json_report:
        check_output(json_report)
    sheet = start_sheet(contact_sheet, skip_existing, len(items)) if contact_sheet else None
    bvh_in = not fitting and any(i.path and Path(i.path).suffix.lower() == ".bvh"
                                 for i in items)
    check_bvh_scale(bvh_scale, bvh_in, fmt)

    body = load_model(model, dtype=dtype)
    plan = OutputPlan(output, fmt, {"ascii": ascii, "normals": normals}, skinned=skinned,
                      correctives=correctives == "morph", up=up, bvh_order=bvh_order.upper(),
                      bvh_scale=bvh_scale,
                      skinning=skinning, rig_options=rig_options)
    report = b.Report()
    # Every input is read and every output planned before the first file is written: a bad
    # input stops the run here (unless --keep-going), two outputs on one file always do.
    reading = {"fps": fps, "frames": parse_frames(frame_range) if frame_range else None,
               "motion_up": motion_up, "bvh_scale": bvh_scale if bvh_in else None,
               "retarget": Retarget(source_model, joint_map, contacts, partial=partial,
                                    plant=plant, fit=fitting,
                                    skinning=skinning)}
    planned = plan_mod.plan_inputs(body, items, plan, base, skip_existing=skip_existing,
                                   report=report, **reading)
    bad = next((p for p in planned if p.error is not None), None)
    if bad is not None and not keep_going:
        raise PosecliError(bad.error)
    if sheet:
        sheet.check(None if p.error is not None else p.frames for p in planned)
    tasks = plan_mod.tasks_from_plan(body, planned, plan, base, **reading)
    run = _Run(model, dtype, body, plan, quiet=quiet, keep_going=keep_going)
    run.execute(sheet.watch(tasks) if sheet else tasks, len(items), scheduler, jobs, report)
    if json_report:
        from posecli.io import atomic_write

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


def _fitting(layout: str | None, units: str | None):
    """The fit asked of keypoint inputs (--fit LAYOUT, --units), or None."""
    if units and not layout:
        raise click.UsageError("--units applies to keypoint inputs: give --fit LAYOUT")
    if not layout:
        return None
    from posecli.run.fitting import FitRequest

    return FitRequest(layout=layout, units=units)


def _check_sources(inputs, from_list, jobs: int, scheduler) -> None:
    if "-" in inputs and from_list == "-":
        raise click.UsageError("standard input cannot hold both a file list and pose documents")
    if not inputs and not from_list:
        raise click.UsageError("give INPUTS, --from-list FILE, or '-' for documents on stdin")
    if scheduler and jobs > 1:
        raise click.UsageError("--jobs and --scheduler exclude each other")


def _items(inputs, from_list) -> list:
    """The batch's inputs: the paths given, those listed in --from-list, documents on stdin."""
    from posecli.io import read_text
    from posecli.run import batch as b

    paths = [p for p in inputs if p != "-"]
    if from_list:
        text, source = read_text(from_list, what="file list")
        paths += b.read_list(text, source)
    items = list(b.items_from_paths(paths))
    if "-" in inputs:
        text, source = read_text("-", what="pose documents")
        items += b.items_from_stream(text, source)
    return items


class _Run:
    """Hand the tasks to an executor (here, processes or Dask) and gather the results."""

    def __init__(self, model, dtype, body, plan, *, quiet: bool, keep_going: bool) -> None:
        self.model, self.dtype, self.body, self.plan = model, dtype, body, plan
        self.quiet, self.keep_going = quiet, keep_going

    def execute(self, tasks, total: int, scheduler, jobs: int, report) -> None:
        import time

        from posecli.run import batch as b
        from posecli.run import executors as x

        ledger = b.Ledger(self.plan.fmt)
        tasks = ledger.track(tasks)
        if scheduler:
            results = x.run_dask(scheduler, self.model, self.dtype, tasks, self.plan)
        elif jobs > 1:
            results = x.run_processes(self.model, self.dtype, tasks, self.plan, jobs)
        else:
            results = x.run_serial(self.body, tasks, self.plan)
        started = time.perf_counter()
        try:
            with _Progress(total, enabled=not self.quiet) as progress:
                b.run_tasks(results, report, keep_going=self.keep_going,
                            progress=progress.update, ledger=ledger)
        except KeyboardInterrupt:
            results.close()
            click.echo("posecli: interrupted: the files written are whole; run again with "
                       "--skip-existing to finish", err=True)
            raise click.exceptions.Exit(130) from None
        finally:
            results.close()  # a run stopped early: let work in flight finish, stop the workers
        report.seconds = time.perf_counter() - started


class _Progress:
    """Inputs done, as a bar (:class:`~posecli.cli.progress.DelayedBar`)."""

    def __init__(self, total: int, enabled: bool) -> None:
        from posecli.cli.progress import DelayedBar

        self.bar = DelayedBar("posecli batch", total, enabled=enabled)
        self.done, self.last = 0, -1

    def __enter__(self):
        return self

    def update(self, task, frames: int) -> None:
        if task.index != self.last:
            self.done, self.last = self.done + 1, task.index
        self.bar.show(self.done)

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)
