"""A clip of skeletal animation: a Skeleton plus per-frame root translation and local rotations."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from types import MappingProxyType
from typing import Any

import numpy as np

from .errors import MotionError
from .mesh import SkinnedMesh
from .rotations import FloatArray
from .skeleton import MAX_EXTENT_M, Skeleton, frozen_array

__all__ = ["Motion", "SourceInfo", "as_frame_time", "MIN_FRAME_TIME_S", "MAX_FRAME_TIME_S", "MAX_FRAMES"]

_UNIT_TOLERANCE = 1e-3

#: The shortest frame time a motion may have (100,000 frames per second: beyond any capture system).
MIN_FRAME_TIME_S = Fraction(1, 100_000)
#: The longest (one frame an hour).
MAX_FRAME_TIME_S = Fraction(3600)
#: The most frames a reader makes of one take (over five hours at 60 fps), so that a file that
#: claims a longer take is refused before its arrays are allocated.
MAX_FRAMES = 1_200_000


def as_frame_time(value: Fraction | float | int | str) -> Fraction:
    """An exact frame time in seconds from a Fraction, a decimal string ("0.0083333") or a number.

    Strings and Fractions are kept exactly; a float is taken as its shortest decimal (``repr``), so
    ``1/120`` from a float stays what it printed as rather than the binary expansion.
    """
    try:
        if isinstance(value, Fraction):
            result = value
        elif isinstance(value, float):
            result = Fraction(repr(value))
        else:
            result = Fraction(value)
    except (ValueError, ZeroDivisionError, TypeError):
        raise MotionError(f"frame time: expected a positive number of seconds, got {value!r}") from None
    if not MIN_FRAME_TIME_S <= result <= MAX_FRAME_TIME_S:
        raise MotionError(f"frame time: expected {float(MIN_FRAME_TIME_S):g} to {float(MAX_FRAME_TIME_S):g} seconds, got {str(value)[:40]}")
    return result


@dataclass(frozen=True)
class SourceInfo:
    """Where a motion came from and how it was stored there.

    Attributes:
        path: the file name the motion was read from ('' for generated motions).
        format: converter name ("bvh", ...), '' for generated motions.
        units: the file's length unit ("m", "cm", "inch", "cmu", ...), as detected or declared.
        meters_per_unit: the factor that converted the file's lengths to meters.
        up_axis: the file's up axis before conversion to +Y ("y" or "z").
        rotation_orders: per joint, the Euler order of its rotation channels ("ZXY", ...), or ''.
        channels: per joint, the file's channel layout (BVH names such as "Xposition"), if any.
        extras: further format-specific facts (JSON-compatible values only).
    """

    path: str = ""
    format: str = ""
    units: str = "m"
    meters_per_unit: float = 1.0
    up_axis: str = "y"
    rotation_orders: tuple[str, ...] = ()
    channels: tuple[tuple[str, ...], ...] = ()
    extras: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (self.meters_per_unit > 0 and np.isfinite(self.meters_per_unit)):
            raise MotionError(f"source info: meters_per_unit must be positive, got {self.meters_per_unit!r}")
        if self.up_axis not in ("y", "z"):
            raise MotionError(f"source info: up_axis must be 'y' or 'z', got {self.up_axis!r}")
        object.__setattr__(self, "rotation_orders", tuple(self.rotation_orders))
        object.__setattr__(self, "channels", tuple(tuple(c) for c in self.channels))
        object.__setattr__(self, "extras", MappingProxyType(dict(self.extras)))

    def on_new_skeleton(self, **extras: Any) -> SourceInfo:
        """The same origin (file, format, units, up axis) for a motion on another skeleton: the
        per-joint channel layout is dropped, ``extras`` are added to the existing ones."""
        return dataclasses.replace(self, rotation_orders=(), channels=(), extras={**dict(self.extras), **extras})

    def to_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "format": self.format,
            "units": self.units,
            "meters_per_unit": self.meters_per_unit,
            "up_axis": self.up_axis,
            "rotation_orders": list(self.rotation_orders),
            "channels": [list(c) for c in self.channels],
            "extras": dict(self.extras),
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SourceInfo:
        return cls(
            path=str(data.get("path", "")),
            format=str(data.get("format", "")),
            units=str(data.get("units", "m")),
            meters_per_unit=float(data.get("meters_per_unit", 1.0)),
            up_axis=str(data.get("up_axis", "y")),
            rotation_orders=tuple(data.get("rotation_orders", ())),
            channels=tuple(tuple(c) for c in data.get("channels", ())),
            extras=dict(data.get("extras", {})),
        )


@dataclass(frozen=True, eq=False)
class Motion:
    """One clip on one skeleton, in meters, +Y up, rotations (w, x, y, z).

    Attributes:
        name: the clip's name (the file stem, or ``<file>@<take>`` for multi-take files).
        skeleton: the joint hierarchy.
        frame_time_s: seconds per frame, exact (a Fraction; ``fps`` is its inverse).
        root_translation_m: ``(F, 3)`` root joint position per frame.
        local_rotations_quat_wxyz: ``(F, J, 4)`` full local rotation of every joint per frame (the
            rest pose is ``skeleton.rest_rotations_quat_wxyz``).
        local_translations_m: ``(F, J, 3)`` local translation per joint and frame, for sources that
            animate joint positions (BVH position channels below the root, glTF translations), or
            ``None``: then every non-root joint sits at its rest offset. Row 0 (the root) is ignored
            in favour of ``root_translation_m``.
        source: where the motion came from.
        mesh: the skinned character that came with the skeleton (FBX), or ``None``; writers that
            can carry a mesh put it back when the motion is on this skeleton.
    """

    name: str
    skeleton: Skeleton
    frame_time_s: Fraction
    root_translation_m: FloatArray
    local_rotations_quat_wxyz: FloatArray
    local_translations_m: FloatArray | None = None
    source: SourceInfo = field(default_factory=SourceInfo)
    mesh: SkinnedMesh | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "frame_time_s", as_frame_time(self.frame_time_s))
        if self.mesh is not None:
            if not isinstance(self.mesh, SkinnedMesh):
                raise MotionError(f"motion {self.name!r}: expected a SkinnedMesh, got {type(self.mesh).__name__}")
            missing = [n for n in self.mesh.skin_joints if n not in self.skeleton.names]
            if missing:
                raise MotionError(f"motion {self.name!r}: mesh {self.mesh.name!r} is bound to joints the skeleton lacks: {missing}")
        skel = self.skeleton
        if not isinstance(skel, Skeleton):
            raise MotionError(f"motion {self.name!r}: expected a Skeleton, got {type(skel).__name__}")
        rot = frozen_array(self.local_rotations_quat_wxyz, (None, skel.num_joints, 4), f"motion {self.name!r} local_rotations_quat_wxyz")
        frames = rot.shape[0]
        if frames == 0:
            raise MotionError(f"motion {self.name!r}: expected at least one frame, got none")
        root = frozen_array(self.root_translation_m, (frames, 3), f"motion {self.name!r} root_translation_m")
        self._check_finite(root[:, None, :], "root_translation_m", names=(skel.names[0],))
        squared = np.einsum("fji,fji->fj", rot, rot)
        deviation = float(np.max(np.abs(squared - 1.0)))  # NaN propagates
        if not deviation < 2 * _UNIT_TOLERANCE:
            self._check_finite(rot, "local_rotations_quat_wxyz", names=skel.names)
            f, j = (int(x) for x in np.argwhere(~(np.abs(squared - 1.0) < 2 * _UNIT_TOLERANCE))[0])
            raise MotionError(
                f"motion {self.name!r}: joint {skel.names[j]!r} frame {f}: rotation is not a unit "
                f"quaternion (norm {np.sqrt(squared[f, j]):.6g})"
            )
        if deviation > 1e-12:
            rot = rot / np.sqrt(squared)[..., None]
            rot.setflags(write=False)
        translations = None
        if self.local_translations_m is not None:
            translations = frozen_array(
                self.local_translations_m, (frames, skel.num_joints, 3), f"motion {self.name!r} local_translations_m"
            )
            self._check_finite(translations, "local_translations_m", names=skel.names)
        object.__setattr__(self, "root_translation_m", root)
        object.__setattr__(self, "local_rotations_quat_wxyz", rot)
        object.__setattr__(self, "local_translations_m", translations)

    def _check_finite(self, array: FloatArray, what: str, *, names: tuple[str, ...]) -> None:
        """Finite, and for lengths within :data:`MAX_EXTENT_M` (quaternions are checked for unit norm)."""
        usable = np.abs(array) <= MAX_EXTENT_M  # NaN fails too
        if not usable.all():
            f, j = (int(x) for x in np.argwhere(~usable.all(axis=-1))[0])
            raise MotionError(
                f"motion {self.name!r}: joint {names[j]!r} frame {f}: {what} is not finite or over {MAX_EXTENT_M:g} m {array[f, j].tolist()}"
            )

    def frames(self, start: int = 0, stop: int | None = None) -> Motion:
        """The clip cut to frames ``start..stop-1`` (Python slice rules)."""
        cut = slice(start, stop)
        return dataclasses.replace(
            self,
            root_translation_m=self.root_translation_m[cut],
            local_rotations_quat_wxyz=self.local_rotations_quat_wxyz[cut],
            local_translations_m=None if self.local_translations_m is None else self.local_translations_m[cut],
        )

    @property
    def num_frames(self) -> int:
        return int(self.local_rotations_quat_wxyz.shape[0])

    @property
    def fps(self) -> float:
        """Frames per second (float); ``1 / frame_time_s`` exactly is :attr:`fps_exact`."""
        return float(1 / self.frame_time_s)

    @property
    def fps_exact(self) -> Fraction:
        return 1 / self.frame_time_s

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame."""
        return float((self.num_frames - 1) * self.frame_time_s)

    def joint_translations_m(self) -> FloatArray:
        """``(F, J, 3)`` local translation of every joint per frame (root row = root translation)."""
        if self.local_translations_m is None:
            out = np.broadcast_to(self.skeleton.offsets_m, (self.num_frames, self.skeleton.num_joints, 3)).copy()
        else:
            out = np.array(self.local_translations_m)
        out[:, 0] = self.root_translation_m
        return out

    def replace(self, **changes: Any) -> Motion:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)
