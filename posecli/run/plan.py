"""Planning a batch: every input read and every output resolved, checked and owned by one
input before the first file is written; then the inputs cut into tasks.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from posecli.errors import PosecliError
from posecli.motion.sequence import Sequence
from posecli.run.batch import TASK_FRAMES, BatchItem, Report, Task
from posecli.run.inputs import Retarget, document_input, read_input
from posecli.run.outputs import (
    OutputPlan,
    template_fields,
    whole_file,
)

__all__ = [
    "Planned", "SEQ_CACHE_BYTES", "check_template", "plan_inputs", "resolve",
    "tasks_from_plan",
]


def check_template(template: str, many_inputs: bool) -> Path:
    """Validate an output template whose fields are known (``posecli.cli.checks``) -> the
    folder every output must stay in."""
    fields = template_fields(template)
    if ".." in Path(template).parts:
        raise PosecliError(f"{template}: '..' in an output template is refused: outputs stay "
                           "inside the template's folder")
    if many_inputs and not fields & {"stem", "index"}:
        raise PosecliError(f"{template}: several inputs need {{stem}} or {{index}} in the "
                           "output template, or their files would overwrite each other")
    static = template.split("{", 1)[0]
    base = Path(static if static.endswith(os.sep) else os.path.dirname(static) or ".")
    return base


def resolve(template: str, base: Path, *, folders: dict | None = None, **values: Any) -> str:
    """Fill the template; refuse a result outside ``base`` (a field from an input name may
    hold '..' or an absolute path; a symbolic link in the folder may point elsewhere).
    ``folders`` caches the resolved folders of one run."""
    path = template.format(**values)
    root = os.path.abspath(base)
    full = os.path.abspath(path)
    if os.path.commonpath([root, full]) != root or full == root:
        raise PosecliError(f"{path}: refused: the output would land outside '{base}' "
                           f"(from template {template!r})")
    real = _real(path, folders)
    real_root = _real_folder(str(base), folders)
    if os.path.commonpath([real_root, real]) != real_root or real == real_root:
        raise PosecliError(f"{path}: refused: a symbolic link leads the output outside "
                           f"'{base}' (to '{real}')")
    return path


def _real_folder(folder: str, cache: dict | None) -> str:
    if cache is None:
        return os.path.realpath(folder)
    if folder not in cache:
        cache[folder] = os.path.realpath(folder)
    return cache[folder]


def _real(path: str, cache: dict | None) -> str:
    """Where a write to ``path`` lands: its folder resolved, and the path itself if a link."""
    if os.path.islink(path):
        return os.path.realpath(path)
    folder, name = os.path.split(path)
    return os.path.join(_real_folder(folder or ".", cache), name)


@dataclass
class Planned:
    """One input, planned: how many outputs it has, which of them to write (``keep``: frame
    numbers, None for all), its frames if small enough to keep, or the error that stops it."""

    index: int
    item: BatchItem
    count: int = 0
    rig: bool = False
    frames: int = 0
    keep: np.ndarray | None = None
    seq: Sequence | None = None
    error: str | None = None


SEQ_CACHE_BYTES = 256 << 20  # frames kept from planning to posing; beyond, inputs are re-read


def _read(item: BatchItem, model, fps, frames, motion_up, bvh_scale=None,
          retarget: Retarget | None = None) -> Sequence:
    if item.doc is not None:
        return document_input(item.doc, model, item.name, fps=fps, frames=frames,
                              retarget=retarget).seq
    return read_input(item.path, model, fps=fps, frames=frames, motion_up=motion_up,
                      bvh_scale=bvh_scale, retarget=retarget).seq


def _targets(item: BatchItem, index: int, seq: Sequence, plan: OutputPlan, base: Path,
             folders: dict) -> tuple[list[str], bool]:
    """The output paths of one input's frames, and whether it is one rig file."""
    per_frame = "frame" in template_fields(plan.template)
    values = {"stem": item.stem, "index": index, "ext": plan.fmt}
    rig = whole_file(plan, seq)
    if rig or seq.num_frames == 1 and not per_frame:
        return [resolve(plan.template, base, folders=folders, frame=0, **values)], rig
    if not per_frame:
        raise PosecliError(f"{item.name}: {seq.num_frames} frames need '{{frame}}' in "
                           "the output template")
    return [resolve(plan.template, base, folders=folders, frame=k, **values)
            for k in range(seq.num_frames)], rig


def plan_inputs(model, items: Iterable[BatchItem], plan: OutputPlan, base: Path, *,
                fps: float | None = None, frames: slice | None = None, motion_up: str = "y",
                bvh_scale: float | None = None, retarget: Retarget | None = None,
                skip_existing: bool = False, report: Report | None = None) -> list[Planned]:
    """Read every input and plan all its outputs before anything is written: an input that
    cannot be read or whose outputs cannot be written becomes a :class:`Planned` with its
    error; two outputs landing on one file (links and '..' resolved) refuse the whole run,
    naming both inputs. Memory: the paths of the outputs, and the frames of the first inputs
    up to ``SEQ_CACHE_BYTES``."""
    from posecli.io import check_output
    from posecli.run.outputs import check_sequence, output_files

    owners: dict[str, tuple[int, int]] = {}  # resolved output -> (input, frame)
    folders: dict[str, str] = {}
    planned: list[Planned] = []
    names: list[str] = []
    cached = 0
    for index, item in enumerate(items):
        names.append(item.name)
        try:
            seq = _read(item, model, fps, frames, motion_up, bvh_scale, retarget)
            check_sequence(model, seq, item.name)
            targets, rig = _targets(item, index, seq, plan, base, folders)
            for k, target in enumerate(targets):
                for name in output_files(target, plan.fmt):
                    check_output(name)
                    real = _real(name, folders)
                    other = owners.setdefault(real, (index, k))
                    if other != (index, k):
                        raise _Collision(_collision(names, other, (index, k), target))
        except PosecliError as exc:
            if isinstance(exc, _Collision):
                raise PosecliError(str(exc)) from None
            planned.append(Planned(index, item, error=str(exc)))
            continue
        entry = Planned(index, item, len(targets), rig, seq.num_frames)
        if skip_existing:
            _remove_stale_parts(targets)
            keep = [k for k, t in enumerate(targets) if not os.path.exists(t)]
            if report is not None:
                report.skipped += len(targets) - len(keep)
            if len(keep) < len(targets):
                entry.keep = np.array(keep, dtype=np.int64)
        size = seq.rotations.nbytes + seq.betas.nbytes + seq.transl.nbytes
        if cached + size <= SEQ_CACHE_BYTES:
            entry.seq, cached = seq, cached + size
        planned.append(entry)
    return planned


class _Collision(PosecliError):
    """Two outputs on one file: the whole run is refused, not only one input."""


def _collision(names: list[str], first: tuple[int, int], second: tuple[int, int],
               target: str) -> str:
    if first[0] == second[0]:
        return (f"{names[first[0]]}: frames {first[1]} and {second[1]} would both be written to "
                f"'{target}'; refused before writing anything")
    return (f"{names[second[0]]}: its output '{target}' is also the output of "
            f"{names[first[0]]}; refused before writing anything (put {{index}} in the "
            "template to tell them apart)")


def tasks_from_plan(model, planned: Iterable[Planned], plan: OutputPlan, base: Path, *,
                    fps: float | None = None, frames: slice | None = None,
                    motion_up: str = "y", bvh_scale: float | None = None,
                    retarget: Retarget | None = None) -> Iterator[Task]:
    """Cut the planned inputs into tasks (re-reading an input whose frames were not kept)."""
    folders: dict[str, str] = {}
    for entry in planned:
        index, item = entry.index, entry.item
        if entry.error is not None:
            yield Task(index, item.name, error=entry.error)
            continue
        seq, entry.seq = entry.seq, None
        try:
            if seq is None:
                seq = _read(item, model, fps, frames, motion_up, bvh_scale, retarget)
            targets, _ = _targets(item, index, seq, plan, base, folders)
            if len(targets) != entry.count:
                raise PosecliError(f"{item.name}: changed while the run was planned "
                                   f"({entry.count} outputs planned, {len(targets)} now)")
        except PosecliError as exc:
            yield Task(index, item.name, error=str(exc))
            continue
        keep = range(entry.count) if entry.keep is None else entry.keep
        if entry.rig:
            if len(keep):
                yield Task(index, item.name, seq, tuple(targets), rig=True)
            else:
                yield Task(index, item.name)
            continue
        for start in range(0, len(keep), TASK_FRAMES):
            chosen = np.asarray(keep[start:start + TASK_FRAMES])
            yield Task(index, item.name, seq.select(chosen), tuple(targets[k] for k in chosen))
        if not len(keep):
            yield Task(index, item.name)  # nothing left to do, still counted as an input


def _remove_stale_parts(targets: list[str]) -> None:
    """Delete temporary files beside these targets whose writer is provably gone (a killed
    run); a live run's, or another host's, stay (see :func:`posecli.io.remove_abandoned_parts`).
    """
    from posecli.io import remove_abandoned_parts

    by_folder: dict[str, set[str]] = {}
    for target in targets:
        real = os.path.realpath(target)
        by_folder.setdefault(os.path.dirname(real), set()).add(os.path.basename(real))
    for folder, names in by_folder.items():
        remove_abandoned_parts(folder, names)
