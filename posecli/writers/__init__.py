"""Mesh writers, one module per format, gathered into one registry.

Every exporter is ``export(mesh, **options) -> bytes`` and touches no file; a format whose output
is several files (``.gltf`` + ``.bin``) registers in ``MULTI_FILE`` as
``export(mesh, name=..., **options) -> {file name: bytes}`` with the main file first.
:func:`posecli.io.write_files` writes them atomically.
"""

from __future__ import annotations

from posecli.writers.gltf import EXPORTERS as _GLTF
from posecli.writers.gltf import MULTI_FILE as _GLTF_MULTI
from posecli.writers.images import EXPORTERS as _IMAGES
from posecli.writers.mesh import Mesh
from posecli.writers.obj import EXPORTERS as _OBJ
from posecli.writers.ply import EXPORTERS as _PLY

# format name -> exporter returning the bytes of one file
EXPORTERS = {**_OBJ, **_PLY, **_GLTF, **_IMAGES}
# format name -> exporter returning {file name: bytes}, main file first
MULTI_FILE: dict = {**_GLTF_MULTI}
FORMATS = tuple(sorted({*EXPORTERS, *MULTI_FILE}))

__all__ = ["EXPORTERS", "FORMATS", "MULTI_FILE", "Mesh"]


def format_of(path: str, explicit: str | None = None) -> str:
    """The format named by ``explicit`` or by the extension of ``path``."""
    from posecli.errors import PosecliError

    if explicit:
        return explicit.lower()
    suffix = path.rsplit(".", 1)[-1].lower() if "." in path.rsplit("/", 1)[-1] else ""
    if suffix not in FORMATS:
        found = f"'.{suffix}'" if suffix else "no extension"
        raise PosecliError(f"{path}: unknown output format: expected an extension among "
                           f"{', '.join('.' + f for f in FORMATS)}, found {found}")
    return suffix


def serialize(mesh: Mesh, fmt: str, name: str, **options) -> dict[str, bytes]:
    """``{file name: bytes}`` of ``mesh`` in ``fmt``; ``name`` is the main file's name."""
    if fmt in MULTI_FILE:
        stem = name.rsplit(".", 1)[0] if name.lower().endswith("." + fmt) else name
        return MULTI_FILE[fmt](mesh, name=stem, **options)
    return {name: EXPORTERS[fmt](mesh, **options)}
