"""Many inputs, one model: ``posecli batch``.

Inputs are planned one at a time into :class:`Task` units (an input's frames in chunks), which run
in this process, in a pool of processes (``jobs``) or on a Dask cluster; each task writes its own
files with the same bytes ``posecli pose`` writes. Results come back in input order, so a report
and a failure are the same whatever runs them.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.motion.sequence import Sequence
from posecli.run.inputs import Retarget, document_input, read_input
from posecli.run.outputs import (
    OutputPlan,
    template_fields,
    whole_file,
    write_frames,
    write_sequence,
)

__all__ = [
    "BatchItem", "Report", "Task", "check_template", "items_from_paths", "items_from_stream",
    "plan_tasks", "read_list", "run_tasks",
]

TEMPLATE_FIELDS = {"stem", "index", "frame", "ext"}
TASK_FRAMES = 256  # frames per task: enough to amortise, small enough to spread over workers


@dataclass(frozen=True)
class BatchItem:
    """One input: a file path, or a pose document read from a stream (``doc``)."""

    name: str
    stem: str
    path: str | None = None
    doc: dict | None = None


@dataclass(frozen=True)
class Task:
    """Frames of one input to pose and write (picklable: it crosses process boundaries)."""

    index: int
    name: str
    seq: Sequence | None = None
    targets: tuple[str, ...] = ()
    rig: bool = False
    error: str | None = None  # the input could not be read: the task only reports it


@dataclass
class Report:
    inputs: int = 0
    frames: int = 0
    files: int = 0
    skipped: int = 0
    failures: list = field(default_factory=list)
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"inputs": self.inputs, "frames": self.frames, "files": self.files,
                "skipped_existing": self.skipped,
                "failures": [{"input": n, "error": e} for n, e in self.failures],
                "seconds": round(self.seconds, 3),
                "frames_per_second": round(self.frames / self.seconds, 1) if self.seconds else 0}

    def summary(self) -> str:
        rate = self.frames / self.seconds if self.seconds else 0.0
        return (f"posecli batch: {self.inputs} inputs, {self.frames} frames, {self.files} files"
                f" ({self.skipped} existing skipped), {len(self.failures)} failed, "
                f"{self.seconds:.2f} s, {rate:.0f} frames/s")


def items_from_paths(paths: Iterable[str]) -> Iterator[BatchItem]:
    for path in paths:
        yield BatchItem(name=path, stem=Path(path).stem, path=path)


def read_list(text: str, source: str) -> list[str]:
    """A file list: one path per line; blank lines and lines starting with '#' are skipped."""
    return [line.strip() for line in text.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def items_from_stream(text: str, source: str = "<stdin>") -> list[BatchItem]:
    """Pose documents from a stream: JSON lines (each line one object) or multi-document YAML
    (documents separated by '---')."""
    import json

    import yaml

    items = []
    if text.lstrip().startswith("{"):
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                doc = json.loads(line)
            except json.JSONDecodeError as exc:
                raise PosecliError(f"{source}: line {number}, column {exc.colno}: JSON syntax "
                                   f"error: {exc.msg}") from None
            items.append((f"{source}: line {number}", doc))
    else:
        try:
            docs = list(yaml.safe_load_all(text))
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark
            at = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
            raise PosecliError(f"{source}: {at}YAML syntax error: {exc.problem}") from None
        items = [(f"{source}: document {k}", d) for k, d in enumerate(docs) if d is not None]
    out = []
    for k, (name, doc) in enumerate(items):
        if not isinstance(doc, dict):
            raise PosecliError(f"{name}: expected a mapping of keys (pose, betas, ...), found "
                               f"{type(doc).__name__}")
        out.append(BatchItem(name=name, stem=f"doc{k:06d}", doc=doc))
    return out


def check_template(template: str, many_inputs: bool) -> Path:
    """Validate an output template -> the folder every output must stay in."""
    fields = template_fields(template)
    unknown = fields - TEMPLATE_FIELDS
    if unknown:
        raise PosecliError(f"{template}: unknown template field {{{sorted(unknown)[0]}}}; "
                           f"expected {', '.join('{' + f + '}' for f in sorted(TEMPLATE_FIELDS))}")
    if ".." in Path(template).parts:
        raise PosecliError(f"{template}: '..' in an output template is refused: outputs stay "
                           "inside the template's folder")
    if many_inputs and not fields & {"stem", "index"}:
        raise PosecliError(f"{template}: several inputs need {{stem}} or {{index}} in the "
                           "output template, or their files would overwrite each other")
    static = template.split("{", 1)[0]
    base = Path(static if static.endswith(os.sep) else os.path.dirname(static) or ".")
    return base


def resolve(template: str, base: Path, **values: Any) -> str:
    """Fill the template; refuse a result outside ``base`` (a field from an input name may
    hold '..' or an absolute path)."""
    path = template.format(**values)
    root = os.path.abspath(base)
    full = os.path.abspath(path)
    if os.path.commonpath([root, full]) != root or full == root:
        raise PosecliError(f"{path}: refused: the output would land outside '{base}' "
                           f"(from template {template!r})")
    return path


def plan_tasks(model, items: Iterable[BatchItem], plan: OutputPlan, base: Path, *,
               fps: float | None = None, frames: slice | None = None, motion_up: str = "y",
               bvh_scale: float | None = None, skip_existing: bool = False,
               report: Report | None = None, retarget: Retarget | None = None
               ) -> Iterator[Task]:
    """Read each input (in the order given) and cut it into tasks; an unreadable input becomes
    a task that carries its error."""
    per_frame = "frame" in template_fields(plan.template)
    for index, item in enumerate(items):
        try:
            if item.doc is not None:
                seq = document_input(item.doc, model, item.name, fps=fps, frames=frames,
                                     retarget=retarget).seq
            else:
                seq = read_input(item.path, model, fps=fps, frames=frames,
                                 motion_up=motion_up, bvh_scale=bvh_scale,
                                 retarget=retarget).seq
            values = {"stem": item.stem, "index": index, "ext": plan.fmt}
            rig = whole_file(plan, seq)
            if rig or seq.num_frames == 1 and not per_frame:
                targets = [resolve(plan.template, base, frame=0, **values)]
                count = 1
            elif not per_frame:
                raise PosecliError(f"{item.name}: {seq.num_frames} frames need '{{frame}}' in "
                                   "the output template")
            else:
                targets = [resolve(plan.template, base, frame=k, **values)
                           for k in range(seq.num_frames)]
                count = len(targets)
        except PosecliError as exc:
            yield Task(index, item.name, error=str(exc))
            continue
        if skip_existing:
            _remove_stale_parts(targets)
        keep = [k for k in range(count) if not (skip_existing and os.path.exists(targets[k]))]
        if report is not None:
            report.skipped += count - len(keep)
        if rig:
            if keep:
                yield Task(index, item.name, seq, tuple(targets), rig=True)
            continue
        for start in range(0, len(keep), TASK_FRAMES):
            chosen = np.array(keep[start:start + TASK_FRAMES])
            yield Task(index, item.name, seq.select(chosen),
                       tuple(targets[k] for k in chosen))
        if not keep:
            yield Task(index, item.name)  # nothing left to do, still counted as an input


def _remove_stale_parts(targets: list[str]) -> None:
    """Delete temporary files a killed run left beside these targets (``.NAME.XXXX.part``)."""
    by_folder: dict[str, set[str]] = {}
    for target in targets:
        by_folder.setdefault(os.path.dirname(target) or ".", set()).add(os.path.basename(target))
    for folder, names in by_folder.items():
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for entry in entries:
            n = entry.name
            if n.startswith(".") and n.endswith(".part") and n[1:].rsplit(".", 2)[0] in names:
                Path(entry.path).unlink(missing_ok=True)


def run_task(model, task: Task, plan: OutputPlan) -> tuple[int, int, str | None]:
    """Pose and write one task -> (frames posed, files written, error or None)."""
    if task.error is not None:
        return 0, 0, task.error
    if task.seq is None:
        return 0, 0, None
    try:
        if task.rig:
            files = write_sequence(model, task.seq, replace(plan, template=task.targets[0]))
        else:
            files = list(task.targets)
            write_frames(model, task.seq, files, plan)
    except PosecliError as exc:
        return 0, 0, f"{task.name}: {exc}"
    except OSError as exc:
        return 0, 0, f"{task.name}: {exc.filename or ''}: {exc.strerror or exc}"
    return task.seq.num_frames, len(files), None


def run_tasks(results: Iterable[tuple[Task, tuple[int, int, str | None]]], report: Report, *,
              keep_going: bool, progress=None) -> Report:
    """Gather task results in input order into ``report``; stop at the first failure unless
    ``keep_going``."""
    last_index = -1
    for task, (frames, files, error) in results:
        if task.index != last_index:
            report.inputs += 1
            last_index = task.index
        report.frames += frames
        report.files += files
        if progress is not None:
            progress(task, frames)
        if error is not None:
            report.failures.append((task.name, error))
            if not keep_going:
                break
    return report


# Executors ---------------------------------------------------------------------------------
# Each turns tasks into (task without its arrays, result) pairs in input order, keeping at most
# a few tasks in flight so memory stays bounded however many inputs there are.


