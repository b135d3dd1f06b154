"""Many inputs, one model: ``posecli batch``.

Inputs are planned one at a time into :class:`Task` units (an input's frames in chunks), which run
in this process, in a pool of processes (``jobs``) or on a Dask cluster; each task writes its own
files with the same bytes ``posecli pose`` writes. Results come back in input order, so a report
and a failure are the same whatever runs them.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from posecli import limits
from posecli.errors import PosecliError
from posecli.motion.sequence import Sequence
from posecli.motion.spec import kind_of
from posecli.run.outputs import (
    OutputPlan,
    write_frames,
    write_sequence,
)
from posecli.textdocs import load_json, load_yaml_all

__all__ = [
    "BatchItem", "Ledger", "Report", "Task", "items_from_paths",
    "items_from_stream", "read_list", "run_tasks",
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
    """A file list: one path per line; blank lines and lines starting with '#' are skipped.

    '-' is refused (standard input is not a file in a list), as is a NUL character (no path
    holds one).
    """
    paths = []
    for number, line in enumerate(text.splitlines(), start=1):
        entry = line.strip()
        if not entry or entry.startswith("#"):
            continue
        if entry == "-":
            raise PosecliError(f"{source}: line {number}: expected a file path, found '-' "
                               "(standard input cannot be an entry of a file list)")
        if "\0" in entry:
            raise PosecliError(f"{source}: line {number}: expected a file path, found a NUL "
                               "character")
        paths.append(entry)
        limits.check("INPUTS", len(paths), f"{source}: line {number}")
    return paths


def items_from_stream(text: str, source: str = "<stdin>") -> list[BatchItem]:
    """Pose documents from a stream: JSON lines (each line one object) or multi-document YAML
    (documents separated by '---'), each bounded in depth, nodes and integer digits."""
    items = []
    if text.lstrip().startswith("{"):
        for number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            where = f"{source}: line {number}"
            items.append((where, load_json(line, where)))
            limits.check("INPUTS", len(items), where)
    else:
        docs = load_yaml_all(text, source)
        items = [(f"{source}: document {k}", d) for k, d in enumerate(docs) if d is not None]
        limits.check("INPUTS", len(items), f"{source}: document {len(docs) - 1}")
    out = []
    for k, (name, doc) in enumerate(items):
        if not isinstance(doc, dict):
            raise PosecliError(f"{name}: expected a mapping of keys (pose, betas, ...), found "
                               f"{kind_of(doc)}")
        out.append(BatchItem(name=name, stem=f"doc{k:06d}", doc=doc))
    return out


def run_task(model, task: Task, plan: OutputPlan) -> tuple[int, int, str | None]:
    """Pose and write one task -> (frames posed, files written, error or None). A failed task
    leaves none of its files."""
    if task.error is not None:
        return 0, 0, task.error
    if task.seq is None:
        return 0, 0, None
    from posecli.io import keep_replaced

    try:
        with keep_replaced():
            files = _write_task(model, task, plan)
    except PosecliError as exc:
        return 0, 0, str(exc) if str(exc).startswith(task.name) else f"{task.name}: {exc}"
    except OSError as exc:
        return 0, 0, f"{task.name}: {exc.filename or ''}: {exc.strerror or exc}"
    return task.seq.num_frames, files, None


def _write_task(model, task: Task, plan: OutputPlan) -> int:
    """Write one task's files -> how many."""
    if task.rig:
        return len(write_sequence(model, task.seq, replace(plan, template=task.targets[0]),
                                  source=task.name))
    write_frames(model, task.seq, list(task.targets), plan, source=task.name)
    return len(task.targets)


class Ledger:
    """What was handed to an executor and not yet reported, so a stopped or failed input's
    files can be removed: ``track`` wraps the tasks; :func:`run_tasks` settles it."""

    def __init__(self, fmt: str) -> None:
        from collections import deque

        self.fmt = fmt
        self.pending: deque = deque()  # (input index, targets, last task of its input)

    def track(self, tasks: Iterable[Task]) -> Iterator[Task]:
        """The tasks, each once the files it will replace are kept (in this process, so a
        failed run puts them back whichever process writes them)."""
        from posecli.io import keep_files

        previous = None
        for task in tasks:
            keep_files(self.files(task.targets))
            if previous is not None:
                self.pending.append((previous.index, previous.targets,
                                     previous.index != task.index))
                yield previous
            previous = task
        if previous is not None:
            self.pending.append((previous.index, previous.targets, True))
            yield previous

    def files(self, targets: Iterable[str]) -> list[str]:
        from posecli.run.outputs import output_files

        return [f for t in targets for f in output_files(t, self.fmt)]


def run_tasks(results: Iterable[tuple[Task, tuple[int, int, str | None]]], report: Report, *,
              keep_going: bool, progress=None, ledger: Ledger | None = None) -> Report:
    """Gather task results in input order into ``report``; stop at the first failure unless
    ``keep_going``. With a ``ledger``, an input that fails (or is cut short by a stop) leaves
    none of the files it wrote in this run (files skipped as existing are never touched)."""
    from posecli.io import remove_outputs

    last_index = -1
    current: list[str] = []  # files written so far by the input being reported
    counted = [0, 0]  # and its frames and files in the report
    failed = -1
    stopped = False
    for task, result in results:
        frames, files, error = result[:3]
        entry = ledger.pending.popleft() if ledger is not None and ledger.pending else None
        if task.index != last_index:
            report.inputs += 1
            last_index, current, counted = task.index, [], [0, 0]
        if ledger is not None and task.index == failed:
            remove_outputs(ledger.files(task.targets) if error is None else [])
            continue
        if ledger is not None and error is None:
            current.extend(ledger.files(task.targets))
        report.frames += frames
        report.files += files
        counted = [counted[0] + frames, counted[1] + files]
        if progress is not None:
            progress(task, frames)
        if error is not None:
            report.failures.append((task.name, error))
            if ledger is not None:  # none of a failed input's files stay
                remove_outputs(current)
                report.frames -= counted[0]
                report.files -= counted[1]
                failed, current, counted = task.index, [], [0, 0]
            if not keep_going:
                stopped = True
                break
        elif entry is not None and entry[2]:
            current, counted = [], [0, 0]  # the input is complete
    if stopped and ledger is not None:
        close = getattr(results, "close", None)
        if close is not None:
            close()  # the executor lets the tasks in flight finish writing
        # Results come in input order, so every input after the failed one is cut short: its
        # tasks handed out and not reported are all it wrote (inputs before it are finished
        # work and stay).
        remove_outputs(f for _, targets, _ in ledger.pending for f in ledger.files(targets))
        ledger.pending.clear()
    return report


# Executors ---------------------------------------------------------------------------------
# Each turns tasks into (task without its arrays, result) pairs in input order, keeping at most
# a few tasks in flight so memory stays bounded however many inputs there are.


