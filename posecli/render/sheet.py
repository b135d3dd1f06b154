"""Contact sheets: a grid of labelled thumbnails, to check many outputs at a glance.

Thumbnails come from posed frames (``posecli batch --contact-sheet``: every input, a frame
every N for long motions) or from meshes on disk (``posecli render-sheet``). Each thumbnail is
framed on its own input (all of its sampled frames share one camera).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from posecli import limits
from posecli.errors import PosecliError
from posecli.render.camera import VIEWS
from posecli.render.options import RenderOptions

__all__ = ["PER_INPUT", "SheetCollector", "mesh_thumbnails", "sheet", "thumbnail_options"]

PER_INPUT = 8  # thumbnails of one input at most: a frame every ceil(frames / 8)
GAP = 4


def thumbnail_options(options: RenderOptions, count: int, size: tuple[int, int] | None = None
                      ) -> RenderOptions:
    """The picture options of a sheet's thumbnails: smaller as the sheet holds more (unless
    ``size`` is given); a turntable view becomes the three-quarter view."""
    if size is None:
        size = (160, 200) if count <= 100 else (120, 150) if count <= 400 else (80, 100)
    view = VIEWS["three-quarter"] if options.turntable else options.view
    return replace(options, width=size[0], height=size[1], view=view, skeleton="none")


def sheet(tiles: list[tuple[str, np.ndarray]], *, columns: int | None = None,
          background: tuple[int, int, int] = (255, 255, 255)) -> np.ndarray:
    """Labelled tiles (label, (h, w, 3) uint8, all the same size) in a grid, row by row."""
    from posecli.render.overlay import label

    if not tiles:
        raise PosecliError("contact sheet: no pictures to show")
    h, w = tiles[0][1].shape[:2]
    n = len(tiles)
    cols = columns or max(1, min(n, math.ceil(math.sqrt(n * h / w * 1.6))))
    rows = math.ceil(n / cols)
    out = np.empty((rows * (h + GAP) + GAP, cols * (w + GAP) + GAP, 3), dtype=np.uint8)
    out[:] = background
    for k, (text, tile) in enumerate(tiles):
        r, c = divmod(k, cols)
        y, x = GAP + r * (h + GAP), GAP + c * (w + GAP)
        out[y:y + h, x:x + w] = label(tile, text)
    return out


def _failed_tile(options: RenderOptions) -> np.ndarray:
    tile = np.empty((options.height, options.width, 3), dtype=np.uint8)
    tile[:] = (250, 225, 225)
    return tile


def kept_count(frames: int) -> int:
    """How many thumbnails an input of ``frames`` frames gets: every ``step``-th frame, the
    smallest power of two ``step`` that keeps at most PER_INPUT (as :class:`_Kept` keeps)."""
    step = 1
    while -(-frames // step) > PER_INPUT:
        step *= 2
    return max(1, -(-frames // step))


@dataclass
class _Kept:
    """The frames kept of one input: every ``step``-th, ``step`` a power of two doubled
    whenever more than PER_INPUT would be kept (memory stays small for any length)."""

    name: str
    step: int = 1
    total: int = 0
    frames: list = field(default_factory=list)  # (frame number, rotations, betas, transl)

    def add(self, seq) -> None:
        for k in range(seq.num_frames):
            frame = self.total + k
            if frame % self.step == 0:
                self.frames.append((frame, seq.rotations[k], seq.betas[k], seq.transl[k]))
            while len(self.frames) > PER_INPUT:
                self.step *= 2
                self.frames = [f for f in self.frames if f[0] % self.step == 0]
        self.total += seq.num_frames


@dataclass
class SheetCollector:
    """Watches a batch's tasks as they are planned and keeps a few frames of each input.

    ``watch`` passes the tasks through unchanged; ``tiles`` poses and renders what it kept.
    Frame numbers count the frames of an input in the order its tasks come.
    """

    kept: dict = field(default_factory=dict)  # input index -> _Kept
    failed: dict = field(default_factory=dict)  # input index -> name

    def watch(self, tasks: Iterable) -> Iterator:
        for task in tasks:
            if task.error is not None:
                self.failed[task.index] = task.name
            elif task.seq is not None:
                self.kept.setdefault(task.index, _Kept(task.name)).add(task.seq)
            yield task

    def count(self) -> int:
        return sum(len(k.frames) for k in self.kept.values()) + len(self.failed)

    @staticmethod
    def check(frames: Iterable[int | None], what: str = "--contact-sheet") -> None:
        """Refuse a sheet of more than POSECLI_MAX_SHEET_THUMBNAILS thumbnails, told from the
        inputs' frame counts (None: an input that failed, one tile) before any is posed."""
        count = sum(1 if n is None else kept_count(n) for n in frames)
        limits.check("SHEET_THUMBNAILS", count, what)

    def tiles(self, model, options: RenderOptions, failed_names: Iterable[str] = ()
              ) -> list[tuple[str, np.ndarray]]:
        """Thumbnails of every input in input order (failed inputs as marked tiles)."""
        from pathlib import Path

        from posecli.render.frames import render_sequence

        count = self.count()
        limits.check("SHEET_THUMBNAILS", count, "--contact-sheet")
        thumb = thumbnail_options(options, count)
        failed = set(failed_names)
        out = []
        for index in sorted({*self.kept, *self.failed}):
            kept = self.kept.get(index)
            if kept is None or kept.name in failed:
                name = kept.name if kept is not None else self.failed[index]
                out.append((f"{Path(name).stem}: failed", _failed_tile(thumb)))
                continue
            frames = [f[0] for f in kept.frames]
            posed = model.forward(pose=np.stack([f[1] for f in kept.frames]).astype(model.dtype),
                                  betas=np.stack([f[2] for f in kept.frames]),
                                  transl=np.stack([f[3] for f in kept.frames]))
            pictures = render_sequence(lambda o=posed: zip(o.vertices, o.joints, strict=True),
                                       len(frames), model.faces, thumb)
            stem = Path(kept.name).stem
            for frame, picture in zip(frames, pictures, strict=True):
                out.append((f"{stem} {frame}" if kept.total > 1 else stem, picture))
        return out


def mesh_thumbnails(paths: list[str], options: RenderOptions,
                    size: tuple[int, int] | None = None) -> list[tuple[str, np.ndarray]]:
    """Thumbnails of meshes on disk (OBJ, PLY, GLB/glTF ... read with trimesh; a skinned or
    animated glTF shows as trimesh loads it, in its bind pose)."""
    from pathlib import Path

    from posecli.render.frames import render_sequence

    limits.check("SHEET_THUMBNAILS", len(paths), "render-sheet")
    thumb = thumbnail_options(options, len(paths), size)
    tiles = []
    for path in paths:
        vertices, faces = _read_mesh(path)
        picture = next(render_sequence(lambda v=vertices: [(v, None)], 1, faces, thumb,
                                       two_sided=True))
        tiles.append((Path(path).stem, picture))
    return tiles


def _read_mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    from pathlib import Path

    try:
        import trimesh
    except ImportError:
        raise PosecliError(f"{path}: reading meshes needs trimesh: pip install "
                           "'posecli[formats]'") from None
    if not Path(path).is_file():
        raise PosecliError(f"{path}: no such mesh file")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many kinds on a bad file
        raise PosecliError(f"{path}: cannot be read as a mesh ({type(exc).__name__}: "
                           f"{str(exc)[:120]})") from None
    vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(vertices) == 0 or len(faces) == 0 or faces.ndim != 2 or faces.shape[1] != 3:
        raise PosecliError(f"{path}: expected a triangle mesh, found {len(vertices)} vertices "
                           f"and {len(faces)} faces")
    if not np.isfinite(vertices).all():
        raise PosecliError(f"{path}: expected finite vertex positions, found NaN or inf")
    limits.check("VERTICES", len(vertices), path)
    return vertices, faces
