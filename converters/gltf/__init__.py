"""glTF 2.0: .glb, .gltf with its buffers and VRM's .vrm read; GLB and .gltf + .bin written, with
the skinned mesh and its base colour textures.

Modules: :mod:`.read` (files to motions), :mod:`.document` (the JSON and its buffers, every value
checked where it is read), :mod:`.mesh` (the skinned mesh read), :mod:`.write` (a motion to a
file). ``gltf`` reads every extension and writes .gltf; ``glb`` writes .glb.
"""

from __future__ import annotations

from mocap.pipeline.formats import Format

from .read import read_gltf
from .write import write_glb, write_gltf

__all__ = ["GLB", "GLTF", "read_gltf", "write_glb", "write_gltf"]

GLB = Format(
    name="glb",
    extensions=(".glb",),
    description="binary glTF 2.0, skinned mesh and animation (write; read as gltf)",
    write=write_glb,
    requires=("trimesh",),
    install_hint="pip install trimesh",
)

GLTF = Format(
    name="gltf",
    extensions=(".gltf", ".glb", ".vrm"),
    description="glTF 2.0: .glb, .gltf with its buffers and VRM's .vrm (a .glb) read; .gltf + .bin written",
    read=read_gltf,
    write=write_gltf,
    requires=("trimesh",),
    install_hint="pip install trimesh",
)
