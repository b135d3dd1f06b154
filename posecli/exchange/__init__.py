"""Mesh writers, one module per format, gathered into one registry.

Every exporter is ``export(mesh, **options) -> bytes`` and touches no file; a format whose output
is several files (``.gltf`` + ``.bin``) registers in ``MULTI_FILE`` as
``export(mesh, name=..., **options) -> {file name: bytes}`` with the main file first.
:func:`posecli.io.write_files` writes them atomically.
"""

from __future__ import annotations

from .gltf import EXPORTERS as _GLTF
from .gltf import MULTI_FILE as _GLTF_MULTI
from .mesh import Mesh
from .obj import EXPORTERS as _OBJ
from .ply import EXPORTERS as _PLY

# format name -> exporter returning the bytes of one file
EXPORTERS = {**_OBJ, **_PLY, **_GLTF}
# format name -> exporter returning {file name: bytes}, main file first
MULTI_FILE: dict = {**_GLTF_MULTI}
FORMATS = tuple(sorted({*EXPORTERS, *MULTI_FILE}))

__all__ = ["EXPORTERS", "FORMATS", "MULTI_FILE", "Mesh"]
