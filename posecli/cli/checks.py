"""Checks that ``pose``, ``batch`` and ``fit`` make of their options, in one place and worded
once, before anything is read or written: a wrong combination of options is a usage error
(exit 2, one line naming the option).
"""

from __future__ import annotations

from pathlib import Path

import click

from posecli.errors import PosecliError

__all__ = [
    "check_bvh_scale", "check_fields", "check_first_file", "check_output_kind",
    "check_points_file", "check_save_motion", "check_save_spec",
]

GLTF = ("glb", "gltf")
SAVE_MOTION_FORMATS = ("npz", "bvh")
SAVE_SPEC_FORMATS = ("yaml", "yml", "json")


def check_fields(template: str, known: set[str] | frozenset[str], option: str) -> set[str]:
    """The ``{fields}`` of the ``option`` template -> their names; a malformed template or a
    field not in ``known`` is a usage error naming the option."""
    from posecli.motion.spec import suggest
    from posecli.run.outputs import template_fields
    from posecli.textdocs import cut

    try:
        fields = template_fields(template)
    except PosecliError as exc:
        raise click.UsageError(f"{option}: {exc}") from None
    unknown = sorted(fields - set(known))
    if unknown:
        expected = ", ".join("{" + f + "}" for f in sorted(known)) or "no fields"
        raise click.UsageError(f"{option}: {cut(template, 200)}: unknown template field "
                               f"{cut('{' + unknown[0] + '}', 60)}"
                               f"{suggest(unknown[0], known)} (expected {expected})")
    return fields


def check_first_file(template: str, fields: set[str]) -> None:
    """What a write to the template's first file would meet, told before writing."""
    from posecli.io import check_output
    from posecli.run.outputs import FIELD_SAMPLES

    if template != "-":
        check_output(template.format(**{f: FIELD_SAMPLES[f] for f in fields}))


def check_output_kind(output: str, fmt: str | None, *, skinned: bool, up: str,
                      fields: set[str]) -> str:
    """The format of the mesh, motion or picture output ``output`` (``fmt``: --format) -> its
    name, refusing what cannot be written: standard output without --format, a frame template
    or a .gltf on standard output, --skinned other than a rig (glTF, FBX, USD), --up z with
    glTF or a picture."""
    from posecli.writers import SKINNED_FORMATS, format_of
    from posecli.writers.images import IMAGE_FORMATS

    if (output == "-" or "ext" in fields) and not fmt:
        where = "the output is '-' (standard output)" if output == "-" else "the template has {ext}"
        raise click.UsageError(f"--format is required when {where}")
    if output == "-" and "frame" in fields:
        raise click.UsageError("a frame template cannot be standard output")
    fmt = format_of(output.replace("{ext}", fmt or ""), fmt)
    if output == "-" and fmt == "gltf":
        raise click.UsageError("a .gltf is several files: use --format glb for standard output")
    if skinned and fmt not in SKINNED_FORMATS:
        raise click.UsageError("--skinned writes rigs: use a .glb, .gltf, .fbx, .usda, .usdc "
                               "or .usdz output")
    if up == "z" and (fmt in GLTF or fmt in IMAGE_FORMATS):
        kind = "glTF is Y-up by definition" if fmt in GLTF else "pictures are drawn Y-up"
        raise click.UsageError(f"{kind}: --up z applies to OBJ, PLY, STL, BVH, FBX, USD and "
                               "points")
    return fmt


def check_points_file(path: str, option: str = "--joints") -> None:
    """A joints file: {frame} its only field (else a usage error), a points format by its
    extension (else an input error, as the output's)."""
    from posecli.writers.points import POINT_FORMATS

    fields = check_fields(path, {"frame"}, option)
    suffix = Path(path).suffix.lower()
    if suffix.lstrip(".") not in POINT_FORMATS:
        raise PosecliError(f"{path}: unknown joints format: expected "
                               f"{', '.join('.' + f for f in POINT_FORMATS)}, found "
                               f"'{suffix or 'no extension'}'")
    check_first_file(path, fields)


def _save_format(path: str, option: str, formats: tuple[str, ...], what: str) -> str:
    check_fields(path, set(), option)
    fmt = Path(path).suffix.lower().lstrip(".")
    if fmt not in formats:
        raise click.UsageError(f"{option}: {path}: {what}: expected an extension among "
                               f"{', '.join('.' + f for f in formats)}, found "
                               f"'{Path(path).suffix or 'no extension'}'")
    check_first_file(path, set())
    return fmt


def check_save_motion(path: str, option: str = "--save-motion") -> str:
    """--save-motion's format by its extension: "npz" (AMASS style) or "bvh"."""
    return _save_format(path, option, SAVE_MOTION_FORMATS, "a motion file")


def check_save_spec(path: str, option: str = "--save-spec") -> str:
    """--save-spec's format by its extension: "yaml" (.yaml, .yml) or "json"."""
    fmt = _save_format(path, option, SAVE_SPEC_FORMATS, "a pose spec")
    return "yaml" if fmt == "yml" else fmt


def check_bvh_scale(scale: float | None, bvh_in: bool, fmt: str | None) -> None:
    """--bvh-scale needs a BVH to apply to: an input, or the output."""
    if scale is not None and not bvh_in and fmt != "bvh":
        raise click.UsageError("--bvh-scale applies to a BVH input or a BVH output")
