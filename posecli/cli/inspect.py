"""``posecli info``, ``models`` and ``convert``: look at models and change their files.
"""

from __future__ import annotations

import json
from pathlib import Path

import click

from posecli.cli.app import _run, cli, one_line
from posecli.cli.options import positive_scale

__all__ = ["convert", "info", "models"]


@cli.command()
@click.argument("model")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON object instead of text.")
@click.option("--bvh-scale", type=float, callback=positive_scale, metavar="FACTOR",
              help="Metres per unit of a BVH file, instead of the guess.")
@_run
def info(model, as_json, bvh_scale) -> None:
    """Describe MODEL: counts, dtype, joint tree, shape parameters, metadata.

    MODEL is a model file (.npz) or the name of a built-in model (see `posecli models`), or a
    motion file (.bvh): its joint tree with channel orders, frames, frame rate, height, and the
    units and up axis it seems to use; or a binary FBX animation (.fbx): its joint tree with
    the animated channels and rotation orders, the stack played, frames, frame rate, height,
    and the units and axes its GlobalSettings state.
    """
    from posecli.model.families import describe_family
    from posecli.readers import load_model

    if Path(model).suffix.lower() == ".bvh":
        _bvh_info(model, as_json, bvh_scale)
        return
    if bvh_scale is not None:
        raise click.UsageError("--bvh-scale applies to BVH files")
    if Path(model).suffix.lower() == ".fbx":
        _fbx_info(model, as_json)
        return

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
        click.echo(one_line(f"{key}: {shown}", None))
    if isinstance(documented, list) and all(isinstance(d, dict) for d in documented):
        click.echo("shape parameters:")
        width = max(len(str(d.get("name", ""))) for d in documented)
        for d in documented:
            span = d.get("range", ["?", "?"])
            click.echo(one_line(f"  {d.get('name', '?')!s:<{width}}  [{span[0]!s:>4}, "
                                f"{span[1]!s:>4}]  {d.get('meaning', '')}", None))
    elif body.shape_names:
        click.echo(one_line(f"shape parameters: {', '.join(body.shape_names[:20])}"
                            + (" ..." if len(body.shape_names) > 20 else ""), None))
    click.echo("joint tree:")
    for line in _tree_lines(body.joint_names, body.parents):
        click.echo(f"  {one_line(line, None)}")


TREE_INDENT = 40  # levels shown by indentation; deeper joints show their depth instead


def _tree_lines(names, parents, notes=None) -> list[str]:
    """One line per joint, depth first, indented by its depth (a chain of 100,000 joints
    stays 100,000 short lines)."""
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        children.setdefault(int(p), []).append(j)
    lines: list[str] = []
    stack = [(j, 0) for j in reversed(children.get(-1, []))]
    while stack:
        j, depth = stack.pop()
        note = f"  {notes[j]}" if notes else ""
        indent = "  " * min(depth, TREE_INDENT) + (f"[depth {depth}] " if depth > TREE_INDENT
                                                   else "")
        lines.append(f"{indent}{j:>3} {names[j]}{note}")
        stack.extend((c, depth + 1) for c in reversed(children.get(j, [])))
    return lines


def _bvh_info(path: str, as_json: bool, scale: float | None) -> None:
    from posecli.readers.bvh import describe_bvh, read_bvh_file

    bvh = read_bvh_file(path)
    notes = [" ".join(c) if c else "(no channels)" for c in bvh.channels]
    _motion_info(describe_bvh(bvh, scale=scale), as_json, notes)


def _fbx_info(path: str, as_json: bool) -> None:
    from posecli.readers.fbx import describe_fbx, read_fbx_file

    facts = describe_fbx(read_fbx_file(path))
    notes = [f"{''.join(c) or '-'} {order}" for c, order in
             zip(facts["channels_per_joint"], facts["rotation_orders"], strict=True)]
    _motion_info(facts, as_json, notes, "animated T R S, rotation order")


def _motion_info(facts: dict, as_json: bool, notes: list[str], what: str = "channels") -> None:
    """Print what a motion file's describe function found, and its joint tree with notes."""
    if as_json:
        click.echo(json.dumps(facts, indent=1))
        return
    for key, value in facts.items():
        if key not in ("joint_names", "parents", "channels_per_joint", "rotation_orders"):
            click.echo(one_line(f"{key}: {value}", None))
    click.echo(f"joint tree ({what}):")
    for line in _tree_lines(facts["joint_names"], facts["parents"], notes):
        click.echo(f"  {one_line(line, None)}")


@cli.command()
@click.argument("source")
@click.argument("target")
@click.option("--compress", is_flag=True, help="Deflate the arrays (smaller, slower to load).")
@click.option("--cor-centers", "cor_centers", is_flag=True, help="Also compute and store the "
              "centres of rotation that --skinning cor needs (else computed on first use).")
@_run
def convert(source, target, compress, cor_centers) -> None:
    """Convert the model SOURCE (any readable model: native or smplx NPZ, SMPL-family pkl, a
    built-in name) to posecli's native NPZ TARGET, losslessly. TARGET's missing folders are
    created; a character device or FIFO is written to as it stands.

    \b
    Examples:
      posecli convert SMPL_NEUTRAL.pkl smpl_neutral.npz
      posecli convert MANO_RIGHT.pkl mano_right.npz --compress
    """
    from posecli.run.convert import convert_model

    convert_model(source, target, compress=compress, cor_centers=cor_centers)


@cli.command()
@_run
def models() -> None:
    """List the built-in models, one per line: name, then description."""
    from posecli.readers.builtin import BUILTINS

    width = max(len(n) for n in BUILTINS)
    for name, (description, _) in BUILTINS.items():
        click.echo(f"{name:<{width}}  {description}")
