"""The 18-bone rig definition: bones, masses, lengths, rest offsets, joint kinds and limits.

Loaded from a rig preset (``configs/rig/paper18.toml``) and validated against the bone names and
parents of :mod:`mocap.pipeline.conventions`. The physics stage builds the MuJoCo body from this;
the map stage retargets onto its :meth:`Rig.skeleton`.
"""

from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .assets import Asset, packaged
from .conventions import RIG_BONES, RIG_PARENTS
from .errors import ConfigError
from .memo import per_object
from .skeleton import Skeleton

__all__ = ["Dof", "Shape", "Control", "Bone", "Rig", "load_rig", "rig_presets", "rig_assets"]

JointKind = Literal["free", "ball", "universal", "hinge"]
_DOF_COUNT = {"free": 0, "ball": 3, "universal": 2, "hinge": 1}
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True, kw_only=True)
class Dof:
    """One rotational degree of freedom: unit ``axis`` in the parent frame at rest, limits in rad."""

    axis: tuple[float, float, float]
    lower: float
    upper: float


@dataclass(frozen=True, kw_only=True)
class Shape:
    """A bone's collision shape, in the bone's frame.

    ``capsule``: from the bone's origin to its child's origin (or its tip), ``radius_m``;
    the hip's runs across, between the two hip joints. ``head``: a sphere of ``radius_m`` above the
    neck's tip. ``box``: ``half_extents_m`` around ``center_m``.
    """

    type: Literal["capsule", "head", "box"]
    radius_m: float = 0.0
    half_extents_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class Control:
    """PD servo of a bone's joint, per DOF: stiffness kp (N m / rad), damping ratio, torque limit."""

    stiffness_nm_per_rad: float
    damping_ratio: float
    torque_limit_nm: float


@dataclass(frozen=True, kw_only=True)
class Bone:
    name: str
    parent: str | None
    mass_kg: float
    length_m: float
    offset_m: tuple[float, float, float]
    end_m: tuple[float, float, float] | None
    joint: JointKind
    dofs: tuple[Dof, ...]
    shape: Shape | None = None
    control: Control | None = None


@dataclass(frozen=True, kw_only=True)
class Rig:
    name: str
    description: str
    bones: tuple[Bone, ...]

    @property
    def total_mass_kg(self) -> float:
        return float(sum(b.mass_kg for b in self.bones))

    def bone(self, name: str) -> Bone:
        for b in self.bones:
            if b.name == name:
                return b
        raise ConfigError(f"Invalid bone name {name!r}. Valid names: {[b.name for b in self.bones]}")

    def skeleton(self) -> Skeleton:
        """The rig's rest skeleton (T-pose), bones in :data:`RIG_BONES` order (built once per rig)."""
        return _rest_skeleton(self)



@per_object()
def _rest_skeleton(rig: Rig) -> Skeleton:
    index = {b.name: i for i, b in enumerate(rig.bones)}
    sites = [(index[b.name], b.end_m) for b in rig.bones if b.end_m is not None]
    return Skeleton(
        names=tuple(b.name for b in rig.bones),
        parents=tuple(-1 if b.parent is None else index[b.parent] for b in rig.bones),
        offsets_m=np.array([b.offset_m for b in rig.bones]),
        end_site_parents=tuple(i for i, _ in sites),
        end_site_offsets_m=np.array([s for _, s in sites]).reshape(-1, 3),
    )


def rig_presets() -> list[str]:
    folder = resources.files("mocap.configs").joinpath("rig")
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def _vector(value: Any, where: str) -> tuple[float, float, float]:
    if not (isinstance(value, list) and len(value) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        raise ConfigError(f"{where}: expected three numbers, got {value!r}")
    if not all(math.isfinite(v) for v in value):
        raise ConfigError(f"{where}: expected finite numbers, got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]))


def _number(table: dict[str, Any], key: str, where: str, *, positive: bool = False) -> float:
    value = table.get(key)
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise ConfigError(f"{where}.{key}: expected a number, got {value!r}")
    if positive and not value > 0:
        raise ConfigError(f"{where}.{key}: expected a positive number, got {value!r}")
    return float(value)


def _dof(entry: Any, where: str) -> Dof:
    if not isinstance(entry, dict) or set(entry) != {"axis", "limits"}:
        raise ConfigError(f"{where}: expected {{ axis = \"x\", limits = [lower, upper] }}, got {entry!r}")
    axis = entry["axis"]
    if not isinstance(axis, str) or axis.lstrip("-") not in _AXES or axis.count("-") > 1:
        raise ConfigError(f"{where}.axis: expected one of x, y, z, -x, -y, -z, got {axis!r}")
    sign = -1.0 if axis.startswith("-") else 1.0
    limits = entry["limits"]
    if not (isinstance(limits, list) and len(limits) == 2 and all(isinstance(v, (int, float)) for v in limits)):
        raise ConfigError(f"{where}.limits: expected [lower, upper] in radians, got {limits!r}")
    lower, upper = float(limits[0]), float(limits[1])
    if not lower <= upper or abs(lower) > math.pi or abs(upper) > math.pi:
        raise ConfigError(f"{where}.limits: expected lower <= upper within [-pi, pi], got {limits!r}")
    unit = _AXES[axis.lstrip("-")]
    return Dof(axis=(sign * unit[0], sign * unit[1], sign * unit[2]), lower=lower, upper=upper)


def _shape(entry: Any, where: str) -> Shape:
    if not isinstance(entry, dict) or entry.get("type") not in ("capsule", "head", "box"):
        raise ConfigError(f"{where}: expected {{ type = \"capsule\" | \"head\" | \"box\", ... }}, got {entry!r}")
    allowed = {"capsule": {"type", "radius_m"}, "head": {"type", "radius_m"}, "box": {"type", "half_extents_m", "center_m"}}[entry["type"]]
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown} for a {entry['type']}. Valid keys: {sorted(allowed)}")
    if entry["type"] == "box":
        half = _vector(entry.get("half_extents_m"), f"{where}.half_extents_m")
        if min(half) <= 0:
            raise ConfigError(f"{where}.half_extents_m: expected positive sizes, got {list(half)}")
        return Shape(type="box", half_extents_m=half, center_m=_vector(entry.get("center_m", [0, 0, 0]), f"{where}.center_m"))
    return Shape(type=entry["type"], radius_m=_number(entry, "radius_m", where, positive=True))


def _control(entry: Any, where: str) -> Control:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: expected {{ stiffness_nm_per_rad, damping_ratio, torque_limit_nm }}, got {entry!r}")
    allowed = {"stiffness_nm_per_rad", "damping_ratio", "torque_limit_nm"}
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}. Valid keys: {sorted(allowed)}")
    return Control(
        stiffness_nm_per_rad=_number(entry, "stiffness_nm_per_rad", where, positive=True),
        damping_ratio=_number(entry, "damping_ratio", where, positive=True),
        torque_limit_nm=_number(entry, "torque_limit_nm", where, positive=True),
    )


def _read_rig(preset: str | Path) -> tuple[str, dict[str, Any]]:
    """Where a rig comes from (for messages) and its parsed TOML: a preset name or a TOML path."""
    path = Path(preset)
    if path.suffix == ".toml":
        where = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read rig ({exc.strerror or exc})") from None
    else:
        names = rig_presets()
        if str(preset) not in names:
            raise ConfigError(f"Invalid rig preset {str(preset)!r}. Valid presets: {names}")
        where = f"configs/rig/{preset}.toml"
        text = resources.files("mocap.configs").joinpath(f"rig/{preset}.toml").read_text(encoding="utf-8")
    try:
        return where, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: invalid TOML: {exc}") from None


def _with_base(where: str, data: dict[str, Any]) -> dict[str, Any]:
    """``data`` on top of the preset its ``base`` key names: each of its ``[bones.NAME]`` tables
    replaces keys of the base's table for that bone. The base is a preset name (never a path), and
    has no base of its own."""
    base = data["base"]
    names = rig_presets()
    if not isinstance(base, str) or base not in names:
        raise ConfigError(f"{where}: base: expected one of the rig presets {names}, got {base!r}")
    base_where, base_data = _read_rig(base)
    if "base" in base_data:
        raise ConfigError(f"{where}: base: {base_where} has a base of its own; a base must be a whole rig")
    overrides = data.get("bones", {})
    if not isinstance(overrides, dict):
        raise ConfigError(f"{where}: expected [bones.NAME] tables")
    base_bones = base_data.get("bones")
    if not isinstance(base_bones, dict):
        raise ConfigError(f"{base_where}: expected [bones.NAME] tables")
    unknown = sorted(set(overrides) - set(base_bones))
    if unknown:
        raise ConfigError(f"{where}: unknown bones {unknown}. Valid bones: {list(RIG_BONES)}")
    bones = {name: {**table, **overrides.get(name, {})} for name, table in base_bones.items()}
    return {**base_data, **{k: v for k, v in data.items() if k != "base"}, "bones": bones}


def rig_assets(preset: str | Path, setting: str) -> dict[str, Asset]:
    """The files a rig is read from, by ``setting`` (the config key that names it): a preset's
    packaged TOML, or a rig file and the preset its ``base`` names (for cache keys)."""
    try:
        where, data = _read_rig(preset)  # an unknown preset is an error that lists the valid ones
    except ConfigError as exc:
        raise ConfigError(f"{setting}: {exc}") from None
    if Path(preset).suffix != ".toml":
        return {setting: packaged(f"rig/{preset}.toml")}
    found: dict[str, Asset] = {setting: Path(preset)}
    base = data.get("base")
    if isinstance(base, str) and base in rig_presets():
        found[f"{setting}.base"] = packaged(f"rig/{base}.toml")
    return found


def load_rig(preset: str | Path = "paper18") -> Rig:
    """A rig from a preset name in ``configs/rig/`` or a path to a rig TOML file.

    A rig may start from a preset (``base = "paper18"``) and give only what differs, bone by bone.
    A preset is read once per process (the map, track, export and preview stages of every clip
    each ask for it); a file is read every time.
    """
    return _load_rig(preset) if Path(preset).suffix == ".toml" else _load_preset(str(preset))


@functools.cache
def _load_preset(name: str) -> Rig:
    return _load_rig(name)


def _load_rig(preset: str | Path) -> Rig:
    path = Path(preset)
    where, data = _read_rig(preset)
    if "base" in data:
        data = _with_base(where, data)
    bones_table = data.get("bones")
    if not isinstance(bones_table, dict):
        raise ConfigError(f"{where}: expected [bones.NAME] tables")
    if set(bones_table) != set(RIG_BONES):
        missing = sorted(set(RIG_BONES) - set(bones_table))
        extra = sorted(set(bones_table) - set(RIG_BONES))
        raise ConfigError(f"{where}: bones must be exactly the 18 rig bones; missing {missing}, unknown {extra}")
    bones = []
    for name in RIG_BONES:
        table = bones_table[name]
        at = f"{where}: bones.{name}"
        allowed = {"parent", "mass_kg", "length_m", "offset_m", "end_m", "joint", "dofs", "shape", "control"}
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise ConfigError(f"{at}: unknown keys {unknown}. Valid keys: {sorted(allowed)}")
        parent = table.get("parent", "") or None
        if parent != RIG_PARENTS[name]:
            raise ConfigError(f"{at}.parent: expected {RIG_PARENTS[name]!r}, got {parent!r}")
        joint = table.get("joint")
        if joint not in _DOF_COUNT:
            raise ConfigError(f"{at}.joint: expected one of {list(_DOF_COUNT)}, got {joint!r}")
        if (joint == "free") != (parent is None):
            raise ConfigError(f"{at}.joint: the root and only the root has a free joint, got {joint!r}")
        dofs = tuple(_dof(d, f"{at}.dofs[{i}]") for i, d in enumerate(table.get("dofs", [])))
        if len(dofs) != _DOF_COUNT[joint]:
            raise ConfigError(f"{at}.dofs: a {joint} joint has {_DOF_COUNT[joint]} DOFs, got {len(dofs)}")
        bones.append(
            Bone(
                name=name,
                parent=parent,
                mass_kg=_number(table, "mass_kg", at, positive=True),
                length_m=_number(table, "length_m", at, positive=True),
                offset_m=_vector(table.get("offset_m"), f"{at}.offset_m"),
                end_m=None if "end_m" not in table else _vector(table["end_m"], f"{at}.end_m"),
                joint=joint,
                dofs=dofs,
                shape=None if "shape" not in table else _shape(table["shape"], f"{at}.shape"),
                control=None if "control" not in table else _control(table["control"], f"{at}.control"),
            )
        )
    return Rig(name=str(data.get("name", path.stem)), description=str(data.get("description", "")), bones=tuple(bones))
