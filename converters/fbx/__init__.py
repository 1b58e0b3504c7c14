"""Autodesk FBX: read with ufbx (binary and ASCII), written as binary 7.4, skinned meshes both ways.

Modules: :mod:`.read` (files to motions), :mod:`.scene` (ufbx's scene, its references kept
right), :mod:`.sample` (the takes' keys), :mod:`.mesh` (the skinned mesh read), :mod:`.write` (a
motion to a file), :mod:`.document` and :mod:`.write_mesh` (the records written), :mod:`.binary`
(the binary encoding). ``converters/README.md`` has what each reader needs of a written file.
"""

from __future__ import annotations

from mocap.pipeline.formats import Format

from .read import _INSTALL_HINT, read_fbx
from .write import write_fbx

__all__ = ["FBX", "read_fbx", "write_fbx"]

FBX = Format(
    name="fbx",
    extensions=(".fbx",),
    version="5",
    description="Autodesk FBX: binary and ASCII read (ufbx), binary 7.4 written, skinned mesh carried",
    read=read_fbx,
    write=write_fbx,
    requires=("ufbx",),
    install_hint=_INSTALL_HINT,
)
