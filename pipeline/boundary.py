"""Units and axes at the file boundary: detect a file's length unit and up axis, convert to ours.

Inside mocap everything is meters and +Y up (:mod:`mocap.pipeline.conventions`). Converters call
:func:`resolve_units` and :func:`detect_up_axis` on a skeleton's rest offsets in file units, then
:func:`z_up_to_y_up` when the file is Z-up; writers call :func:`unit_for_writing` and
:func:`y_up_to_z_up` to go back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from . import rotations as rot
from .conventions import METERS_PER_UNIT
from .errors import ConfigError
from .formats import Warn
from .motion import SourceInfo
from .rotations import FloatArray

__all__ = [
    "rest_points",
    "resolve_units",
    "detect_unit",
    "detect_up_axis",
    "unit_for_writing",
    "Z_UP_TO_Y_UP",
    "change_basis",
]

#: Rotation taking a Z-up frame (front -Y) to mocap's Y-up frame (front +Z): -90 degrees about X.
Z_UP_TO_Y_UP = rot.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.array(-math.pi / 2))

# A humanoid's rest height in meters is taken to lie in this range when detecting units.
_PLAUSIBLE_HEIGHT_M = (0.9, 2.4)
# The order in which units are tried: the first whose height is plausible wins.
_DETECTION_ORDER = ("m", "cm", "cmu", "inch", "mm", "cmu_cm")


def rest_points(
    offsets: FloatArray, parents: Sequence[int], site_parents: Sequence[int], site_offsets: FloatArray
) -> FloatArray:
    """Rest positions ``(J + E, 3)`` of joints then end sites, from offsets alone (no rotations)."""
    pos = np.zeros((len(parents), 3))
    for j, p in enumerate(parents):
        pos[j] = offsets[j] if p < 0 else pos[p] + offsets[j]
    sites = pos[list(site_parents)] + np.asarray(site_offsets).reshape(-1, 3)
    return np.concatenate((pos, sites), axis=0)


def _extent(points: FloatArray, axis: int) -> float:
    return float(points[:, axis].max() - points[:, axis].min()) if len(points) else 0.0


def detect_up_axis(
    offsets: FloatArray,
    parents: Sequence[int],
    site_parents: Sequence[int],
    site_offsets: FloatArray,
    declared: str,
    path: Path,
    warn: Warn,
) -> str:
    """``"y"`` or ``"z"``: the declared axis, or the taller of the rest pose's Y and Z extents."""
    if declared in ("y", "z"):
        return declared
    if declared != "auto":
        raise ConfigError(f"stages.import.up_axis: expected 'auto', 'y' or 'z', got {declared!r}")
    points = rest_points(offsets, parents, site_parents, site_offsets)
    y, z = _extent(points, 1), _extent(points, 2)
    if z > 1.5 * y:
        warn(f"{path.name}: rest pose is {z:.3g} tall along Z and {y:.3g} along Y; reading it as Z-up")
        return "z"
    return "y"


def resolve_units(
    offsets: FloatArray,
    parents: Sequence[int],
    site_parents: Sequence[int],
    site_offsets: FloatArray,
    up_axis: str,
    declared: str | float,
    path: Path,
    warn: Warn,
) -> tuple[str, float]:
    """``(unit name, meters per unit)``: the declared unit, or one detected from the rest height."""
    if not isinstance(declared, str):
        value = float(declared)
        if not (value > 0 and math.isfinite(value)):
            raise ConfigError(f"stages.import.units: expected a positive number of meters per unit, got {declared!r}")
        return f"x{value:g}", value
    if declared != "auto":
        if declared not in METERS_PER_UNIT:
            raise ConfigError(
                f"stages.import.units: invalid unit {declared!r}. Valid units: {['auto', *METERS_PER_UNIT]} or a number"
            )
        return declared, METERS_PER_UNIT[declared]
    points = rest_points(offsets, parents, site_parents, site_offsets)
    return detect_unit(_extent(points, 1 if up_axis == "y" else 2), path, warn)


def detect_unit(height: float, path: Path, warn: Warn) -> tuple[str, float]:
    """``(unit name, meters per unit)`` that makes a humanoid of ``height`` file units plausible."""
    if height <= 0:
        warn(f"{path.name}: the rest pose has no height; assuming meters (set stages.import.units)")
        return "m", 1.0
    low, high = _PLAUSIBLE_HEIGHT_M
    for name in _DETECTION_ORDER:
        if low <= height * METERS_PER_UNIT[name] <= high:
            return name, METERS_PER_UNIT[name]
    # Nothing plausible: take the unit giving the height nearest 1.7 m, and say so.
    name = min(_DETECTION_ORDER, key=lambda n: abs(math.log(height * METERS_PER_UNIT[n] / 1.7)))
    warn(
        f"{path.name}: rest height {height:.4g} fits no unit for a humanoid; assuming {name} "
        f"({height * METERS_PER_UNIT[name]:.3g} m tall); set stages.import.units to override"
    )
    return name, METERS_PER_UNIT[name]


#: Units that DCC applications offer; a writer asked for the source's unit when it is none of these
#: (CMU's) can ask for a fallback instead.
COMMON_UNITS = ("m", "cm", "mm", "inch", "ft")


def unit_for_writing(source: SourceInfo, option: str, *, uncommon_fallback: str | None = None) -> tuple[str, float]:
    """``(unit name, meters per unit)`` for a writer: the source's unit, or a named one; with
    ``uncommon_fallback``, a source unit outside :data:`COMMON_UNITS` is replaced by it."""
    if option == "source":
        if uncommon_fallback is not None and source.units not in COMMON_UNITS:
            return uncommon_fallback, METERS_PER_UNIT[uncommon_fallback]
        return source.units, source.meters_per_unit
    if option not in METERS_PER_UNIT:
        raise ConfigError(f"stages.export.units: invalid unit {option!r}. Valid units: {['source', *METERS_PER_UNIT]}")
    return option, METERS_PER_UNIT[option]


def whole_frame_rate(fps: Fraction) -> Fraction:
    """``fps``, or the whole number within 0.01 % of it.

    BVH prints frame times rounded (0.008333 s is 1/120 s); applications sample on a grid of whole
    frames, and Blender's drifts off keys a hair away from it (0.1 frame after 1000 frames).
    """
    nearest = round(fps)
    return Fraction(nearest) if nearest > 0 and abs(fps - nearest) <= Fraction(1, 10_000) * nearest else fps


def change_basis(
    basis: FloatArray,
    *,
    positions: Sequence[FloatArray | None] = (),
    rotations: Sequence[FloatArray | None] = (),
) -> tuple[list[Any], list[Any]]:
    """Express positions ``(..., 3)`` and rotations ``(..., 4)`` in a frame turned by ``basis``.

    Positions become ``basis * p``; rotations become ``basis * q * conj(basis)``, so that forward
    kinematics in the new frame gives the old world positions turned by ``basis``. ``None`` entries
    pass through.
    """
    inverse = rot.conjugate(basis)
    new_positions = [None if p is None else rot.rotate(np.broadcast_to(basis, p.shape[:-1] + (4,)), p) for p in positions]
    new_rotations = [None if q is None else rot.multiply(rot.multiply(basis, q), inverse) for q in rotations]
    return new_positions, new_rotations
