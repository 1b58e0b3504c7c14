"""The joint hierarchy of a motion: names, parents, rest offsets and rest rotations, end sites."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .errors import MotionError
from .rotations import FloatArray

#: The largest length a skeleton or motion may hold, in meters (a thousand kilometres): past it a
#: number is a broken file's, and arithmetic on it overflows.
MAX_EXTENT_M = 1e6

__all__ = ["Skeleton", "frozen_array", "MAX_EXTENT_M"]


def _immutable(value: object) -> bool:
    """True for a read-only float64 array whose memory nobody can write (it rests on ``bytes``)."""
    if not (isinstance(value, np.ndarray) and value.dtype == np.float64):
        return False
    base: object = value
    while isinstance(base, np.ndarray):
        if base.flags.writeable:
            return False
        base = base.base
    return isinstance(base, bytes)


def frozen_array(value: object, shape: tuple[int | None, ...], what: str) -> FloatArray:
    """A read-only float64 copy of ``value`` checked against ``shape`` (``None`` = any size).

    An array that is already immutable (read-only, backed by ``bytes``) is taken as it is.
    """
    try:
        array = value if isinstance(value, np.ndarray) and _immutable(value) else np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MotionError(f"{what}: expected numbers of shape {_shape_text(shape)}, got {exc}") from None
    if array.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(array.shape, shape)
    ):
        raise MotionError(f"{what}: expected shape {_shape_text(shape)}, got {array.shape}")
    array.setflags(write=False)
    return array


def _shape_text(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in its rest pose, in meters, +Y up.

    Attributes:
        names: ``J`` unique joint names.
        parents: ``J`` parent indices in topological order: joint 0 is the only root (parent -1),
            and every other joint's parent comes before it.
        offsets_m: ``(J, 3)`` rest position of each joint in its parent's frame (the root's is its
            rest position in the world).
        rest_rotations_quat_wxyz: ``(J, 4)`` rest local rotation of each joint (identity for BVH).
        end_site_parents: ``E`` joint indices carrying an end site (BVH ``End Site``, leaf tips).
        end_site_offsets_m: ``(E, 3)`` end-site positions in their joint's frame.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets_m: FloatArray
    rest_rotations_quat_wxyz: FloatArray | None = None
    end_site_parents: tuple[int, ...] = ()
    end_site_offsets_m: FloatArray | None = None
    _index: dict[str, int] = field(init=False, repr=False, compare=False)
    _children: tuple[tuple[int, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = tuple(str(n) for n in self.names)
        parents = tuple(int(p) for p in self.parents)
        count = len(names)
        if count == 0:
            raise MotionError("skeleton: expected at least one joint, got none")
        if len(parents) != count:
            raise MotionError(f"skeleton: expected {count} parent indices, got {len(parents)}")
        index: dict[str, int] = {}
        for i, name in enumerate(names):
            if not name:
                raise MotionError(f"skeleton: joint {i} has an empty name")
            if name in index:
                raise MotionError(f"skeleton: joint name {name!r} is used twice (joints {index[name]} and {i})")
            index[name] = i
        if parents[0] != -1:
            raise MotionError(f"skeleton: joint 0 {names[0]!r} must be the root (parent -1), got {parents[0]}")
        for i in range(1, count):
            if not 0 <= parents[i] < i:
                raise MotionError(
                    f"skeleton: joint {names[i]!r} has parent index {parents[i]}; expected a joint "
                    f"listed before it (0..{i - 1})"
                )
        offsets = frozen_array(self.offsets_m, (count, 3), "skeleton offsets_m")
        if not np.all(np.abs(offsets) <= MAX_EXTENT_M):  # NaN fails too
            bad = int(np.argwhere(~(np.abs(offsets) <= MAX_EXTENT_M))[0, 0])
            raise MotionError(f"skeleton: joint {names[bad]!r} has an offset {offsets[bad].tolist()} m; expected finite lengths under {MAX_EXTENT_M:g} m")
        if self.rest_rotations_quat_wxyz is None:
            rest = np.zeros((count, 4))
            rest[:, 0] = 1.0
        else:
            rest = np.array(self.rest_rotations_quat_wxyz, dtype=np.float64)
        rest = frozen_array(rest, (count, 4), "skeleton rest_rotations_quat_wxyz")
        norms = np.linalg.norm(rest, axis=-1)
        bad_rows = np.flatnonzero(~(np.abs(norms - 1.0) < 1e-3))
        if bad_rows.size:
            j = int(bad_rows[0])
            raise MotionError(f"skeleton: joint {names[j]!r} rest rotation is not a unit quaternion (norm {norms[j]:.6g})")
        rest = frozen_array(rest / norms[:, None], (count, 4), "skeleton rest_rotations_quat_wxyz")
        site_parents = tuple(int(p) for p in self.end_site_parents)
        for p in site_parents:
            if not 0 <= p < count:
                raise MotionError(f"skeleton: end site parent index {p} is out of range 0..{count - 1}")
        sites = frozen_array(
            np.zeros((0, 3)) if self.end_site_offsets_m is None else self.end_site_offsets_m,
            (len(site_parents), 3),
            "skeleton end_site_offsets_m",
        )
        if not np.all(np.abs(sites) <= MAX_EXTENT_M):
            raise MotionError(f"skeleton: an end site has an offset that is not finite or over {MAX_EXTENT_M:g} m")
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets_m", offsets)
        object.__setattr__(self, "rest_rotations_quat_wxyz", rest)
        object.__setattr__(self, "end_site_parents", site_parents)
        object.__setattr__(self, "end_site_offsets_m", sites)
        object.__setattr__(self, "_index", index)
        kids: list[list[int]] = [[] for _ in self.names]
        for i, p in enumerate(self.parents):
            if p >= 0:
                kids[p].append(i)
        object.__setattr__(self, "_children", tuple(tuple(k) for k in kids))

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of the joint called ``name``."""
        try:
            return self._index[name]
        except KeyError:
            raise MotionError(f"Invalid joint name {name!r}. Valid names: {list(self.names)}") from None

    def children(self, joint: int) -> tuple[int, ...]:
        """Indices of the direct children of ``joint``."""
        if 0 <= joint < len(self._children):
            return self._children[joint]
        return tuple(i for i, p in enumerate(self.parents) if p == joint)  # -1: the roots

    def end_sites_of(self, joint: int) -> tuple[int, ...]:
        """Indices into the end-site arrays of the end sites carried by ``joint``."""
        return tuple(i for i, p in enumerate(self.end_site_parents) if p == joint)

    def same_layout(self, other: Skeleton) -> bool:
        """True when ``other`` has the same names and parents."""
        return self.names == other.names and self.parents == other.parents

    def subset_names(self, names: Sequence[str]) -> list[int]:
        """Indices of ``names``, in the order given."""
        return [self.index(n) for n in names]
