"""Intermediates that stages pass to each other, and how each is stored in a bundle.

Every value a stage returns must be one of the registered artifact types, so that the cache can
store it without pickle. Built-in kinds:

- ``"clips"``: :class:`Clips`, the motions read from one input file (the ``import`` stage's output).
- ``"motion"``: one :class:`~mocap.pipeline.Motion`.
- ``"files"``: :class:`FileSet`, named output files (the ``export`` stage's output).
- ``"report"``: :class:`Report`, JSON facts a stage adds to the clip's report.json under its name.
- ``"trace"``: :class:`Trace`, series over a simulation (the ``track`` stage's levels, root-assist
  force and ground contacts, which the ``preview`` stage plots).

A plug-in package adds a kind with :func:`register_artifact`.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from types import MappingProxyType
from typing import Any

import numpy as np

from .bundle import Bundle
from .errors import MocapError
from .mesh import SkinnedMesh
from .motion import Motion, SourceInfo
from .rotations import AnyArray
from .skeleton import Skeleton

__all__ = ["Clips", "FileSet", "Report", "Trace", "register_artifact", "encode_artifacts", "decode_artifacts", "artifact_kind"]


@dataclass(frozen=True)
class Clips:
    """The clips read from one file, in file order (one for BVH; one per take for FBX)."""

    motions: tuple[Motion, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "motions", tuple(self.motions))
        if not self.motions:
            raise MocapError("clips: expected at least one clip, got none")
        names = [m.name for m in self.motions]
        if len(set(names)) != len(names):
            raise MocapError(f"clips: clip names must be unique, got {names}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.motions)


@dataclass(frozen=True)
class FileSet:
    """Output files by relative path (``"walk.bvh"``, ``"preview/walk.0001.png"``), as bytes.

    Paths use ``/``, have no empty, ``.`` or ``..`` parts and never start at the root, so every
    file lands inside the clip's output folder.
    """

    files: Mapping[str, bytes]

    def __post_init__(self) -> None:
        for name in self.files:
            parts = name.split("/") if isinstance(name, str) else [""]
            if "\\" in name or any(part in ("", ".", "..") for part in parts) or ":" in parts[0]:
                raise MocapError(f"file set: invalid file name {name!r}; expected a relative path such as 'walk.bvh' or 'preview/walk.0001.png'")
        object.__setattr__(self, "files", MappingProxyType(dict(self.files)))


@dataclass(frozen=True)
class Trace:
    """Series recorded over a simulation: row i is at ``i * dt_s`` seconds.

    Attributes:
        dt_s: seconds between rows.
        series: name -> array, rows first: ``(T,)`` or ``(T, K)``.
        columns: for a 2-D series, the names of its K columns (``"ground_contact"``: the bones).
    """

    dt_s: float
    series: Mapping[str, AnyArray]
    columns: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.dt_s > 0:
            raise MocapError(f"trace: expected dt_s > 0, got {self.dt_s}")
        series = {name: np.array(value) for name, value in self.series.items()}
        rows = {name: array.shape[0] if array.ndim else -1 for name, array in series.items()}
        if len(set(rows.values())) > 1 or -1 in rows.values():
            raise MocapError(f"trace: expected every series to have the same number of rows, got {rows}")
        for name, labels in self.columns.items():
            shape = series[name].shape if name in series else None
            if shape is None or len(shape) != 2 or shape[1] != len(labels):
                raise MocapError(f"trace: columns of {name!r}: expected a (T, {len(labels)}) series, got shape {shape}")
        for array in series.values():
            array.setflags(write=False)
        object.__setattr__(self, "series", MappingProxyType(series))
        object.__setattr__(self, "columns", MappingProxyType({k: tuple(v) for k, v in self.columns.items()}))

    @property
    def rows(self) -> int:
        return int(next(iter(self.series.values())).shape[0]) if self.series else 0


@dataclass(frozen=True)
class Report:
    """JSON-compatible facts for report.json (a stage's output named ``tracking`` lands there as
    ``"tracking": {...}``)."""

    data: Mapping[str, Any]

    def __post_init__(self) -> None:
        try:
            json.dumps(self.data, allow_nan=False)
        except (TypeError, ValueError) as exc:
            raise MocapError(f"report: expected JSON-compatible values, got {exc}") from None
        object.__setattr__(self, "data", MappingProxyType(dict(self.data)))


_Encoder = Callable[[Any, str, dict[str, Any], dict[str, AnyArray], dict[str, bytes]], None]
_Decoder = Callable[[str, Mapping[str, Any], Mapping[str, AnyArray], Mapping[str, bytes]], Any]
_KINDS: dict[str, tuple[type, _Encoder, _Decoder]] = {}


def register_artifact(kind: str, cls: type, encode: _Encoder, decode: _Decoder) -> None:
    """Teach the cache to store ``cls`` values under ``kind``.

    ``encode(value, prefix, meta, arrays, files)`` adds JSON values to ``meta`` and arrays/files
    under names starting with ``prefix``; ``decode(prefix, meta, arrays, files)`` rebuilds the value.
    """
    _KINDS[kind] = (cls, encode, decode)


def artifact_kind(value: object) -> str:
    """The registered kind of ``value``."""
    for kind, (cls, _, _) in _KINDS.items():
        if isinstance(value, cls):
            return kind
    raise MocapError(
        f"a stage returned a {type(value).__name__}, which cannot be cached; expected one of "
        f"{sorted(c.__name__ for c, _, _ in _KINDS.values())}"
    )


def encode_artifacts(values: Mapping[str, Any], meta: Mapping[str, Any] | None = None) -> Bundle:
    """One bundle holding named artifacts (and extra JSON ``meta``)."""
    index: dict[str, Any] = {}
    arrays: dict[str, AnyArray] = {}
    files: dict[str, bytes] = {}
    for name, value in values.items():
        kind = artifact_kind(value)
        item_meta: dict[str, Any] = {}
        _KINDS[kind][1](value, f"{name}/", item_meta, arrays, files)
        index[name] = {"kind": kind, "meta": item_meta}
    return Bundle(kind="artifacts", meta={"artifacts": index, **(meta or {})}, arrays=arrays, files=files)


def decode_artifacts(bundle: Bundle) -> dict[str, Any]:
    """The named artifacts of a bundle made by :func:`encode_artifacts`."""
    out: dict[str, Any] = {}
    for name, entry in bundle.meta.get("artifacts", {}).items():
        kind = entry["kind"]
        if kind not in _KINDS:
            raise MocapError(f"intermediate holds an artifact of unknown kind {kind!r} (is its plug-in installed?)")
        out[name] = _KINDS[kind][2](f"{name}/", entry["meta"], bundle.arrays, bundle.files)
    return out


# ------------------------------------------------------------------------------------ built-ins


def _encode_motion(motion: Motion, prefix: str, meta: dict[str, Any], arrays: dict[str, AnyArray], files: dict[str, bytes]) -> None:
    skel = motion.skeleton
    meta.update(
        name=motion.name,
        frames=motion.num_frames,
        joints=list(skel.names),
        parents=list(skel.parents),
        end_site_parents=list(skel.end_site_parents),
        frame_time_s=f"{motion.frame_time_s.numerator}/{motion.frame_time_s.denominator}",
        source=motion.source.to_json(),
        has_translations=motion.local_translations_m is not None,
    )
    arrays[prefix + "offsets_m"] = np.asarray(skel.offsets_m)
    arrays[prefix + "rest_rotations_quat_wxyz"] = np.asarray(skel.rest_rotations_quat_wxyz)
    arrays[prefix + "end_site_offsets_m"] = np.asarray(skel.end_site_offsets_m)
    arrays[prefix + "root_translation_m"] = motion.root_translation_m
    arrays[prefix + "local_rotations_quat_wxyz"] = motion.local_rotations_quat_wxyz
    if motion.local_translations_m is not None:
        arrays[prefix + "local_translations_m"] = motion.local_translations_m
    mesh = motion.mesh
    if mesh is not None:
        meta["mesh"] = {
            "name": mesh.name,
            "materials": list(mesh.materials),
            "skin_joints": list(mesh.skin_joints),
            "image_types": list(mesh.image_types),
            "material_images": list(mesh.material_images),
        }
        for k, image in enumerate(mesh.images):
            files[f"{prefix}mesh_image{k}"] = image
        for key in _MESH_ARRAYS:
            value = getattr(mesh, key)
            if value is not None:
                arrays[prefix + "mesh_" + key] = np.asarray(value)


def _decode_motion(prefix: str, meta: Mapping[str, Any], arrays: Mapping[str, AnyArray], files: Mapping[str, bytes]) -> Motion:
    skeleton = Skeleton(
        names=tuple(meta["joints"]),
        parents=tuple(meta["parents"]),
        offsets_m=arrays[prefix + "offsets_m"],
        rest_rotations_quat_wxyz=arrays[prefix + "rest_rotations_quat_wxyz"],
        end_site_parents=tuple(meta["end_site_parents"]),
        end_site_offsets_m=arrays[prefix + "end_site_offsets_m"],
    )
    return Motion(
        name=str(meta["name"]),
        skeleton=skeleton,
        frame_time_s=Fraction(meta["frame_time_s"]),
        root_translation_m=arrays[prefix + "root_translation_m"],
        local_rotations_quat_wxyz=arrays[prefix + "local_rotations_quat_wxyz"],
        local_translations_m=arrays.get(prefix + "local_translations_m") if meta.get("has_translations") else None,
        source=SourceInfo.from_json(meta["source"]),
        mesh=_decode_mesh(prefix, meta["mesh"], arrays, files) if meta.get("mesh") else None,
    )


_MESH_ARRAYS = ("positions_m", "face_sizes", "corner_vertices", "normals", "uvs", "face_materials", "bind_world", "weight_joint", "weight_vertex", "weight_value")


def _decode_mesh(prefix: str, meta: Mapping[str, Any], arrays: Mapping[str, AnyArray], files: Mapping[str, bytes]) -> SkinnedMesh:
    values: dict[str, Any] = {key: arrays.get(prefix + "mesh_" + key) for key in _MESH_ARRAYS}
    types = tuple(meta.get("image_types", ()))
    return SkinnedMesh(
        name=str(meta["name"]),
        materials=tuple(meta["materials"]),
        skin_joints=tuple(meta["skin_joints"]),
        images=tuple(files[f"{prefix}mesh_image{k}"] for k in range(len(types))),
        image_types=types,
        material_images=tuple(meta.get("material_images", ())),
        **values,
    )


def _encode_clips(clips: Clips, prefix: str, meta: dict[str, Any], arrays: dict[str, AnyArray], files: dict[str, bytes]) -> None:
    meta["clips"] = []
    for i, motion in enumerate(clips.motions):
        item: dict[str, Any] = {}
        _encode_motion(motion, f"{prefix}{i}/", item, arrays, files)
        meta["clips"].append(item)


def _decode_clips(prefix: str, meta: Mapping[str, Any], arrays: Mapping[str, AnyArray], files: Mapping[str, bytes]) -> Clips:
    return Clips(tuple(_decode_motion(f"{prefix}{i}/", m, arrays, files) for i, m in enumerate(meta["clips"])))


def _encode_files(fileset: FileSet, prefix: str, meta: dict[str, Any], arrays: dict[str, AnyArray], files: dict[str, bytes]) -> None:
    meta["names"] = sorted(fileset.files)
    for name, data in fileset.files.items():
        files[prefix + name] = data


def _decode_files(prefix: str, meta: Mapping[str, Any], arrays: Mapping[str, AnyArray], files: Mapping[str, bytes]) -> FileSet:
    return FileSet({name: files[prefix + name] for name in meta["names"]})


def _encode_trace(trace: Trace, prefix: str, meta: dict[str, Any], arrays: dict[str, AnyArray], files: dict[str, bytes]) -> None:
    meta.update(dt_s=trace.dt_s, names=sorted(trace.series), columns={k: list(v) for k, v in trace.columns.items()})
    for name, value in trace.series.items():
        arrays[prefix + name] = value


def _decode_trace(prefix: str, meta: Mapping[str, Any], arrays: Mapping[str, AnyArray], files: Mapping[str, bytes]) -> Trace:
    return Trace(dt_s=float(meta["dt_s"]), series={n: arrays[prefix + n] for n in meta["names"]}, columns={k: tuple(v) for k, v in meta["columns"].items()})


def _encode_report(report: Report, prefix: str, meta: dict[str, Any], arrays: dict[str, AnyArray], files: dict[str, bytes]) -> None:
    meta["data"] = dict(report.data)


def _decode_report(prefix: str, meta: Mapping[str, Any], arrays: Mapping[str, AnyArray], files: Mapping[str, bytes]) -> Report:
    return Report(meta["data"])


register_artifact("motion", Motion, _encode_motion, _decode_motion)
register_artifact("report", Report, _encode_report, _decode_report)
register_artifact("clips", Clips, _encode_clips, _decode_clips)
register_artifact("files", FileSet, _encode_files, _decode_files)
register_artifact("trace", Trace, _encode_trace, _decode_trace)
