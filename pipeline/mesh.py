"""A skinned mesh carried along with a source skeleton, so a writer can put the character back.

Everything is in the motion's frame: meters, right-handed, +Y up. Positions are the bind pose in
world space (the mesh's own transform at bind time already applied), so a writer can give the
mesh an identity transform. Polygons are kept as they were (not triangulated): ``face_sizes``
``(P,)`` corners per polygon and ``corner_vertices`` ``(C,)`` their vertex indices, polygon by
polygon. Per-corner attributes are ``(C, ...)``.

Skinning is linear blend: a vertex v bound with weight w to joint j follows
``w * world_j(t) @ inverse(bind_world_j) @ v``, summed over its joints.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import NDArray

from .errors import MotionError
from .rotations import FloatArray, IntArray
from .skeleton import frozen_array

__all__ = ["SkinnedMesh"]


def _frozen_int(value: object, shape: tuple[int | None, ...], what: str) -> IntArray:
    array = np.array(value, dtype=np.int64)
    if array.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, array.shape)):
        raise MotionError(f"{what}: expected shape {shape}, got {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True, kw_only=True)
class SkinnedMesh:
    """One mesh, its materials and its skin.

    Attributes:
        name: the mesh's name in its file.
        positions_m: ``(V, 3)`` bind-pose vertex positions in world space.
        face_sizes: ``(P,)`` number of corners of each polygon (3 or more).
        corner_vertices: ``(C,)`` vertex index of each corner, C = sum(face_sizes).
        normals: ``(C, 3)`` per-corner normals, or ``None``.
        uvs: ``(C, 2)`` per-corner texture coordinates, or ``None``.
        materials: material names.
        face_materials: ``(P,)`` index into ``materials`` of each polygon (empty when no materials).
        skin_joints: ``K`` names of the joints the skin binds to.
        bind_world: ``(K, 4, 4)`` world matrix of each of those joints at bind time.
        weight_joint: ``(N,)`` index into ``skin_joints`` of each influence.
        weight_vertex: ``(N,)`` vertex of each influence.
        weight_value: ``(N,)`` weight of each influence.
        images: texture images as their files' bytes (PNG, JPEG), when the source had them.
        image_types: each image's MIME type (``image/png``).
        material_images: per material, the index of its base colour image, or -1.

    Texture coordinates have their origin at the bottom left (FBX's and USD's ``st``); glTF's top-left
    origin is converted at its reader and writer.
    """

    name: str
    positions_m: FloatArray
    face_sizes: IntArray
    corner_vertices: IntArray
    normals: FloatArray | None = None
    uvs: FloatArray | None = None
    materials: tuple[str, ...] = ()
    face_materials: IntArray | None = None
    skin_joints: tuple[str, ...] = ()
    bind_world: FloatArray | None = None
    weight_joint: IntArray | None = None
    weight_vertex: IntArray | None = None
    weight_value: FloatArray | None = None
    images: tuple[bytes, ...] = ()
    image_types: tuple[str, ...] = ()
    material_images: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        what = f"mesh {self.name!r}"
        positions = frozen_array(self.positions_m, (None, 3), f"{what} positions_m")
        sizes = _frozen_int(self.face_sizes, (None,), f"{what} face_sizes")
        corners = _frozen_int(self.corner_vertices, (int(sizes.sum()),), f"{what} corner_vertices")
        if len(sizes) and sizes.min() < 3:
            raise MotionError(f"{what}: expected polygons of 3 or more corners, got one of {int(sizes.min())}")
        if len(corners) and (corners.min() < 0 or corners.max() >= len(positions)):
            raise MotionError(f"{what}: a corner names vertex {int(corners.max())}, but there are {len(positions)}")
        object.__setattr__(self, "positions_m", positions)
        object.__setattr__(self, "face_sizes", sizes)
        object.__setattr__(self, "corner_vertices", corners)
        if self.normals is not None:
            object.__setattr__(self, "normals", frozen_array(self.normals, (len(corners), 3), f"{what} normals"))
        if self.uvs is not None:
            object.__setattr__(self, "uvs", frozen_array(self.uvs, (len(corners), 2), f"{what} uvs"))
        object.__setattr__(self, "materials", tuple(self.materials))
        face_materials = _frozen_int(self.face_materials if self.face_materials is not None else np.zeros(len(sizes) if self.materials else 0), (None,), f"{what} face_materials")
        if len(face_materials) and (face_materials.min() < 0 or face_materials.max() >= len(self.materials)):
            raise MotionError(f"{what}: a polygon names material {int(face_materials.max())}, but there are {len(self.materials)}")
        object.__setattr__(self, "face_materials", face_materials)
        joints = tuple(self.skin_joints)
        object.__setattr__(self, "skin_joints", joints)
        object.__setattr__(self, "bind_world", frozen_array(self.bind_world if self.bind_world is not None else np.zeros((0, 4, 4)), (len(joints), 4, 4), f"{what} bind_world"))
        joint = _frozen_int(self.weight_joint if self.weight_joint is not None else (), (None,), f"{what} weight_joint")
        vertex = _frozen_int(self.weight_vertex if self.weight_vertex is not None else (), (len(joint),), f"{what} weight_vertex")
        value = frozen_array(self.weight_value if self.weight_value is not None else np.zeros(0), (len(joint),), f"{what} weight_value")
        if len(joint) and (joint.min() < 0 or joint.max() >= len(joints) or vertex.min() < 0 or vertex.max() >= len(positions)):
            raise MotionError(f"{what}: an influence names a joint or vertex that does not exist")
        object.__setattr__(self, "weight_joint", joint)
        object.__setattr__(self, "weight_vertex", vertex)
        object.__setattr__(self, "weight_value", value)
        images, types = tuple(bytes(i) for i in self.images), tuple(self.image_types)
        if len(types) != len(images):
            raise MotionError(f"{what}: {len(images)} images but {len(types)} image types")
        material_images = tuple(int(i) for i in self.material_images) or (-1,) * len(self.materials)
        if len(material_images) != len(self.materials) or any(not -1 <= i < len(images) for i in material_images):
            raise MotionError(f"{what}: material_images must give each of the {len(self.materials)} materials an image index or -1")
        object.__setattr__(self, "images", images)
        object.__setattr__(self, "image_types", types)
        object.__setattr__(self, "material_images", material_images)

    def influences(self) -> tuple[IntArray, IntArray, FloatArray]:
        """The skin's influences ``(N,)`` each: joint (into ``skin_joints``), vertex, weight."""
        return cast(IntArray, self.weight_joint), cast(IntArray, self.weight_vertex), cast(FloatArray, self.weight_value)

    def polygon_materials(self) -> IntArray:
        """``(P,)`` each polygon's index into ``materials`` (empty when there are none)."""
        return cast(IntArray, self.face_materials)

    def bind_matrices(self) -> FloatArray:
        """``(K, 4, 4)`` the bound joints' world matrices at bind time."""
        return cast(FloatArray, self.bind_world)

    @property
    def num_vertices(self) -> int:
        return int(self.positions_m.shape[0])

    def scaled(self, factor: float) -> SkinnedMesh:
        """The mesh with every length multiplied by ``factor`` (a unit correction)."""
        bind = np.array(self.bind_world)
        bind[:, :3, 3] *= factor
        return dataclasses.replace(self, positions_m=self.positions_m * factor, bind_world=bind)

    def top_influences(self, joint_index: IntArray, count: int = 4) -> tuple[IntArray, NDArray[np.float32]]:
        """Each vertex's ``count`` largest influences: joint numbers ``(V, count)`` (``skin_joints[k]``
        is ``joint_index[k]``) and weights ``(V, count)`` float32 summing to one. A vertex bound to
        nothing follows joint 0 (the root)."""
        weight_joint, weight_vertex, weight_value = self.influences()
        order = np.lexsort((-weight_value, weight_vertex))
        vertex, weight = weight_vertex[order], weight_value[order]
        joint = np.asarray(joint_index)[weight_joint[order]]
        starts = np.flatnonzero(np.r_[True, vertex[1:] != vertex[:-1]]) if len(vertex) else np.zeros(0, dtype=np.int64)
        rank = np.arange(len(vertex)) - np.repeat(starts, np.diff(np.r_[starts, len(vertex)]))
        keep = (rank < count) & (weight > 0)
        indices = np.zeros((self.num_vertices, count), dtype=np.int64)
        weights = np.zeros((self.num_vertices, count), dtype=np.float32)
        indices[vertex[keep], rank[keep]] = joint[keep]
        weights[vertex[keep], rank[keep]] = weight[keep]
        total = weights.sum(axis=1)
        weights[total > 0] /= total[total > 0, None]
        weights[total <= 0, 0] = 1.0
        return indices, weights

    def deformed(self, joint_world: FloatArray, joint_names: tuple[str, ...]) -> FloatArray:
        """Vertex positions ``(F, V, 3)`` under joint world matrices ``(F, J, 4, 4)`` (linear blend)."""
        index = [joint_names.index(n) for n in self.skin_joints]
        weight_joint, weight_vertex, weight_value = self.influences()
        skinning = joint_world[:, index] @ np.linalg.inv(self.bind_matrices())[None]  # (F, K, 4, 4)
        rest = np.concatenate((self.positions_m, np.ones((self.num_vertices, 1))), axis=1)
        moved = np.einsum("fnab,nb->fna", skinning[:, weight_joint], rest[weight_vertex])[..., :3]
        out = np.zeros((joint_world.shape[0], self.num_vertices, 3))
        np.add.at(out, (slice(None), weight_vertex), moved * weight_value[None, :, None])  # type: ignore[arg-type]  # numpy's stubs take no tuple index
        total = np.bincount(weight_vertex, weights=weight_value, minlength=self.num_vertices)
        unbound = total <= 0
        out[:, unbound] = self.positions_m[unbound]
        out[:, ~unbound] /= total[~unbound][None, :, None]
        return out
