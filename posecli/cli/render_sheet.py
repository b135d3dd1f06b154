"""``posecli render-sheet``: a contact sheet of meshes on disk; and the contact sheet that
``posecli batch --contact-sheet`` writes.
"""

from __future__ import annotations

from pathlib import Path

import click

from posecli.cli.app import _run, cli
from posecli.cli.options import render_options, render_settings
from posecli.errors import PosecliError

__all__ = ["finish_sheet", "render_sheet", "start_sheet"]

SHEET_FORMATS = ("png", "jpg", "jpeg", "webp")


def _check_sheet_path(path: str) -> str:
    fmt = Path(path).suffix.lower().lstrip(".")
    if fmt not in SHEET_FORMATS:
        raise PosecliError(f"{path}: a contact sheet is a picture: expected an extension among "
                           f"{', '.join('.' + f for f in SHEET_FORMATS)}, found "
                           f"'{Path(path).suffix or 'no extension'}'")
    from posecli.io import check_output
    from posecli.render.encode import require

    check_output(path)  # a missing folder is created when the sheet is written

    require(fmt, path)
    return fmt


def _write_sheet(path: str, tiles, columns: int | None) -> None:
    from posecli.io import atomic_write
    from posecli.render.encode import encode_still
    from posecli.render.sheet import sheet

    atomic_write(path, encode_still(sheet(tiles, columns=columns), _check_sheet_path(path)))


@cli.command("render-sheet")
@click.argument("files", nargs=-1, required=True)
@click.option("-o", "--output", required=True, metavar="FILE",
              help="The contact sheet: .png, .jpg or .webp.")
@click.option("--columns", type=click.IntRange(min=1), help="Thumbnails per row (default: "
              "a roughly square sheet).")
@render_options
@_run
def render_sheet(files, output, columns, **render) -> None:
    """Render meshes on disk (OBJ, PLY, GLB/glTF ..., read with trimesh) as one contact sheet:
    a grid of thumbnails labelled with the file names. --size is the thumbnail size.

    \b
    Examples:
      posecli render-sheet out/*.obj -o sheet.png
      posecli render-sheet a.ply b.glb -o sheet.jpg --view front --size 200x300
    """
    from posecli.render.sheet import mesh_thumbnails

    _check_sheet_path(output)
    from posecli.render.options import RenderOptions

    options = render_settings(render) or RenderOptions()
    size = (options.width, options.height) if render.get("render_size") else None
    _write_sheet(output, mesh_thumbnails(list(files), options, size), columns)


def start_sheet(path: str, skip_existing: bool, inputs: int):
    """Check a batch's ``--contact-sheet`` path, and its bound against the ``inputs`` (a
    thumbnail each at least) -> the collector that watches its tasks."""
    from posecli.render.sheet import SheetCollector

    if skip_existing:
        raise click.UsageError("--contact-sheet shows the frames posed in this run: it cannot "
                               "be combined with --skip-existing")
    _check_sheet_path(path)
    SheetCollector.check([1] * inputs)
    return SheetCollector()


def finish_sheet(collector, model, path: str, failures) -> None:
    """Render the thumbnails the collector kept and write the sheet."""
    from posecli.render.options import RenderOptions

    tiles = collector.tiles(model, RenderOptions(), [name for name, _ in failures])
    _write_sheet(path, tiles, None)
