"""Mesh writers, one module per format, gathered into one registry.

Every exporter is ``export(mesh, **options) -> bytes`` and touches no file; a format whose output
is several files (``.gltf`` + ``.bin``) registers in ``MULTI_FILE`` as
``export(mesh, name=..., **options) -> {file name: bytes}`` with the main file first.
:func:`posecli.io.write_files` writes them atomically. A format that holds a whole motion rather
than a mesh (``.bvh``) registers in ``SEQUENCE_EXPORTERS`` as ``export(skeleton_motion,
**options) -> bytes``; :mod:`posecli.run.outputs` sends sequences there. A format that holds a
whole skinned, animated body (USD, FBX) registers in ``RIG_EXPORTERS`` as ``export(model, *,
fmt, betas, rotations, transl, times, fps, correctives, skinning, up, name, **format_options)
-> bytes``, the format's own options (FBX's ``units``) from ``OutputPlan.rig_options``.
"""

from __future__ import annotations

from posecli.writers.bvh import SEQUENCE_EXPORTERS
from posecli.writers.gltf import EXPORTERS as _GLTF
from posecli.writers.gltf import MULTI_FILE as _GLTF_MULTI
from posecli.writers.images import EXPORTERS as _IMAGES
from posecli.writers.mesh import Mesh
from posecli.writers.obj import EXPORTERS as _OBJ
from posecli.writers.ply import EXPORTERS as _PLY
from posecli.writers.trimesh_formats import EXPORTERS as _TRIMESH


def _imported(module: str, name: str):
    """An exporter imported on its first call (the rig writers stay off the start-up path)."""
    def export(*args, **kwargs):
        import importlib

        return getattr(importlib.import_module(module), name)(*args, **kwargs)

    return export


_USD = {fmt: _imported("posecli.writers.usd", "skinned_usd") for fmt in ("usda", "usdc", "usdz")}
_FBX = {"fbx": _imported("posecli.writers.fbx", "skinned_fbx")}

# format name -> exporter returning the bytes of one file
EXPORTERS = {**_OBJ, **_PLY, **_GLTF, **_TRIMESH, **_IMAGES}
# format name -> exporter returning {file name: bytes}, main file first
MULTI_FILE: dict = {**_GLTF_MULTI}
# format name -> exporter of a whole rig (model and frames) returning the bytes of one file
RIG_EXPORTERS: dict = {**_USD, **_FBX}
FORMATS = tuple(sorted({*EXPORTERS, *MULTI_FILE, *SEQUENCE_EXPORTERS, *RIG_EXPORTERS}))
# formats that always hold a skinned rig, or do with --skinned
SKINNED_FORMATS = frozenset({"glb", "gltf", *RIG_EXPORTERS})
# formats written by an optional dependency: checked before any work is done
NEEDS_TRIMESH = frozenset(_TRIMESH)
NEEDS_USD = frozenset(_USD)

__all__ = ["EXPORTERS", "FORMATS", "MULTI_FILE", "NEEDS_TRIMESH", "NEEDS_USD", "RIG_EXPORTERS",
           "SEQUENCE_EXPORTERS", "SKINNED_FORMATS", "Mesh", "format_of", "serialize"]


def format_of(path: str, explicit: str | None = None) -> str:
    """The format named by ``explicit`` or by the extension of ``path``; an explicit format that
    contradicts a known format extension is an error (``-`` and names without a known format
    extension take any format)."""
    from posecli.errors import PosecliError

    name = path.rsplit("/", 1)[-1]
    suffix = name.rsplit(".", 1)[-1].lower() if "." in name else ""
    if explicit:
        explicit = explicit.lower()
        if suffix in FORMATS and suffix != explicit:
            raise PosecliError(f"{path}: expected an extension matching --format {explicit} "
                               f"('.{explicit}'), found '.{suffix}'")
        return _available(explicit, path)
    if suffix not in FORMATS:
        found = f"'.{suffix}'" if suffix else "no extension"
        raise PosecliError(f"{path}: unknown output format: expected an extension among "
                           f"{', '.join('.' + f for f in FORMATS)}, found {found}")
    return _available(suffix, path)


def _available(fmt: str, path: str) -> str:
    if fmt in NEEDS_TRIMESH:
        from posecli.writers.trimesh_formats import check_available

        check_available(fmt, path)
    if fmt in NEEDS_USD:
        from posecli.writers.usd import check_available as check_usd

        check_usd(fmt, path)
    return fmt


def serialize(mesh: Mesh, fmt: str, name: str, **options) -> dict[str, bytes]:
    """``{file name: bytes}`` of ``mesh`` in ``fmt``; ``name`` is the main file's name."""
    if fmt in MULTI_FILE:
        stem = name.rsplit(".", 1)[0] if name.lower().endswith("." + fmt) else name
        return MULTI_FILE[fmt](mesh, name=stem, **options)
    return {name: EXPORTERS[fmt](mesh, **options)}
