"""Which source joints make up each rig bone: presets, their scores, and the Mapping they give.

A :class:`Mapping` names, for every rig bone, the source joints folded into it (the first one starts
the bone) and where the bone ends (a joint, an end site, or the mean of a hand's finger roots),
as indices into the source's points: joints ``0..J-1`` then end sites ``J..J+E-1``, the layout of
:func:`mocap.pipeline.kinematics.world_positions`.
"""

from __future__ import annotations

import dataclasses
import functools
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from mocap.pipeline.conventions import RIG_BONES
from mocap.pipeline.errors import ConfigError
from mocap.pipeline.skeleton import Skeleton

from .names import is_helper, is_thumb, key

__all__ = ["Mapping", "Preset", "ESSENTIAL", "load_preset", "preset_names", "best_preset", "missing_bones", "nearest_preset_hint", "resolve", "mapping_toml"]

#: Rig bones a humanoid must provide (``hip_to_torso``, ``torso`` and the shoulders may fold away).
ESSENTIAL = tuple(b for b in RIG_BONES if b not in ("hip_to_torso", "torso", "left_shoulder", "right_shoulder"))
_NEXT = {  # the rig bones whose start ends each non-leaf bone, first found wins
    "hip": ("torso", "neck"),
    "hip_to_torso": ("torso", "neck"),
    "torso": ("neck",),
    "left_shoulder": ("left_upper_arm",),
    "left_upper_arm": ("left_lower_arm",),
    "left_lower_arm": ("left_hand",),
    "right_shoulder": ("right_upper_arm",),
    "right_upper_arm": ("right_lower_arm",),
    "right_lower_arm": ("right_hand",),
    "left_upper_leg": ("left_lower_leg",),
    "left_lower_leg": ("left_foot",),
    "right_upper_leg": ("right_lower_leg",),
    "right_lower_leg": ("right_foot",),
}


@dataclass(frozen=True, kw_only=True)
class Mapping:
    """A source skeleton's joints assigned to the rig.

    Attributes:
        preset: the preset's name, ``"topology"``, or ``"file:<name>"``.
        confidence: 0..1, how much of the rig the source names (or shape) account for.
        chains: rig bone -> source joint indices folded into it, the bone's start first (may be empty
            for ``hip_to_torso``, ``torso`` and shoulders).
        ends: rig bone -> point indices whose mean is where the bone ends (joints or end sites).
        unmapped: source joints that belong to no rig bone (fingers, props, roots above the hips).
        rest_is_reference: the skeleton's zero pose is the rig's own rest pose, the reference its
            turns are measured from (mocap's own rig; any other skeleton's reference comes from
            its motion).
    """

    preset: str
    confidence: float
    chains: dict[str, tuple[int, ...]]
    ends: dict[str, tuple[int, ...]]
    unmapped: tuple[int, ...]
    rest_is_reference: bool = False

    def start(self, bone: str) -> int | None:
        chain = self.chains.get(bone, ())
        return chain[0] if chain else None

    def named(self, skeleton: Skeleton) -> dict[str, list[str]]:
        return {b: [skeleton.names[j] for j in self.chains.get(b, ())] for b in RIG_BONES}


@dataclass(frozen=True, kw_only=True)
class Preset:
    name: str
    description: str
    bones: dict[str, tuple[str, ...]]  # rig bone -> normalised keys, both sides
    pass_through: tuple[str, ...]
    signature: tuple[str, ...] = ()  # raw-name prefixes only this convention uses
    rest_is_reference: bool = False  # the zero pose is the rig's rest pose (mocap's own rig)


def _mirror(k: str) -> str:
    return ("R:" + k[2:]) if k.startswith("L:") else ("L:" + k[2:]) if k.startswith("R:") else k


def _parse(data: dict[str, Any], where: str) -> Preset:
    bones_in = data.get("bones")
    if not isinstance(bones_in, dict):
        raise ConfigError(f"{where}: expected a [bones] table of rig bone = [source joint names], got {type(bones_in).__name__}")
    bones: dict[str, tuple[str, ...]] = {}
    for bone, names in bones_in.items():
        if bone not in RIG_BONES:
            raise ConfigError(f"{where}: Invalid rig bone name {bone!r}. Valid names: {list(RIG_BONES)}")
        if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
            raise ConfigError(f"{where}: bones.{bone}: expected a list of joint names, got {names!r}")
        bones[bone] = tuple(key(n) for n in names)
    for bone in list(bones):
        if bone.startswith("left_"):
            twin = "right_" + bone[5:]
            bones.setdefault(twin, tuple(_mirror(k) for k in bones[bone]))
    passing = data.get("pass_through", [])
    if not isinstance(passing, list):
        raise ConfigError(f"{where}: pass_through: expected a list of joint names, got {passing!r}")
    keys = tuple(key(n) for n in passing)
    signature = data.get("signature", [])
    if not isinstance(signature, list) or not all(isinstance(x, str) and x for x in signature):
        raise ConfigError(f"{where}: signature: expected a list of name prefixes, got {signature!r}")
    rest_is_reference = data.get("rest_is_reference", False)
    if not isinstance(rest_is_reference, bool):
        raise ConfigError(f"{where}: rest_is_reference: expected true or false, got {rest_is_reference!r}")
    return Preset(
        signature=tuple(signature),
        rest_is_reference=rest_is_reference,
        name=str(data.get("name", Path(where).stem)),
        description=str(data.get("description", "")),
        bones=bones,
        pass_through=keys + tuple(_mirror(k) for k in keys),
    )


def preset_names() -> list[str]:
    """The packaged presets' names (``configs/mappings/*.toml``)."""
    return list(_preset_names())


@functools.lru_cache(maxsize=1)
def _preset_names() -> tuple[str, ...]:
    folder = resources.files("mocap.configs").joinpath("mappings")
    return tuple(sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml")))


def load_preset(name_or_path: str | Path) -> Preset:
    """A preset by name (``configs/mappings/<name>.toml``, read once per process) or from a TOML
    file (read each time: the user may be editing it)."""
    path = Path(name_or_path)
    if path.suffix == ".toml":
        if not path.is_file():
            raise ConfigError(f"{path}: mapping file not found")
        return _parse_text(path.read_text(encoding="utf-8"), str(path))
    names = preset_names()
    if str(name_or_path) not in names:
        raise ConfigError(f"Invalid mapping preset {str(name_or_path)!r}. Valid names: {names}")
    return _packaged_preset(str(name_or_path))


@functools.cache
def _packaged_preset(name: str) -> Preset:
    text = resources.files("mocap.configs").joinpath(f"mappings/{name}.toml").read_text(encoding="utf-8")
    return _parse_text(text, f"configs/mappings/{name}.toml")


def _parse_text(text: str, where: str) -> Preset:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return _parse(data, where)


def _score(preset: Preset, keys: dict[str, int], names: tuple[str, ...] = ()) -> tuple[float, int, float]:
    """Coverage of the essential bones, names found (the convention's own prefix counts for
    three), and the share of the preset's names found."""
    covered = sum(1 for b in ESSENTIAL if any(k in keys for k in preset.bones.get(b, ())))
    listed = [k for names in preset.bones.values() for k in names]
    found = sum(1 for k in listed if k in keys)
    if preset.signature and any(n.startswith(preset.signature) for n in names):
        found += 3
    return covered / len(ESSENTIAL), found, found / max(1, len(listed))


def missing_bones(preset: Preset, skeleton: Skeleton) -> list[str]:
    """The essential rig bones none of whose names in ``preset`` the skeleton has."""
    keys = {key(n) for n in skeleton.names}
    return [b for b in ESSENTIAL if not any(k in keys for k in preset.bones.get(b, ()))]


def nearest_preset_hint(skeleton: Skeleton) -> str:
    """``"; nearest preset: <name> (...)"``: the preset that names most of the skeleton, and what
    it lacks; empty when none names any of it."""
    keys = {key(n): i for i, n in enumerate(skeleton.names)}
    scored = sorted(((_score(load_preset(name), keys, skeleton.names), name) for name in preset_names()), reverse=True)
    (coverage, found, _), name = scored[0]
    if found == 0:
        return ""
    missing = missing_bones(load_preset(name), skeleton)
    lacks = ", ".join(f"{b} ({'/'.join(load_preset(name).bones[b][:2])})" for b in missing[:4]) + (" ..." if len(missing) > 4 else "")
    return f"; nearest preset: {name}, which finds {len(ESSENTIAL) - len(missing)} of the {len(ESSENTIAL)} essential bones (not found: {lacks})"


def best_preset(skeleton: Skeleton) -> tuple[Preset | None, float, dict[str, float]]:
    """The preset that names most of this skeleton, its coverage, and every preset's coverage
    (worked out once per set of names: a batch's clips mostly share a skeleton)."""
    top, coverage, table = _best_preset(skeleton.names)
    return top, coverage, dict(table)


@functools.lru_cache(maxsize=256)
def _best_preset(names: tuple[str, ...]) -> tuple[Preset | None, float, tuple[tuple[str, float], ...]]:
    top, coverage, table = _rank_presets(names)
    return top, coverage, tuple(table.items())


def _rank_presets(names: tuple[str, ...]) -> tuple[Preset | None, float, dict[str, float]]:
    keys = {key(n): i for i, n in enumerate(names)}
    skeleton_names = names
    scored = []
    for name in preset_names():
        preset = load_preset(name)
        scored.append((_score(preset, keys, skeleton_names), name, preset))
    scored.sort(key=lambda s: s[0], reverse=True)
    table = {name: round(score[0], 3) for score, name, _ in scored}
    (coverage, _, _), _, top = scored[0]
    return (top if coverage == 1.0 else None), coverage, table


def _sites(skeleton: Skeleton, joint: int) -> list[int]:
    return [skeleton.num_joints + i for i, p in enumerate(skeleton.end_site_parents) if p == joint]


def _limb_children(skeleton: Skeleton, joint: int) -> list[int]:
    """A joint's children that carry the limb on (helpers beside it left out, unless all are)."""
    kids = skeleton.children(joint)
    real = [c for c in kids if not is_helper(skeleton.names[c])]
    return real or list(kids)


def _tip(skeleton: Skeleton, joint: int) -> tuple[int, ...]:
    """The far end of a limb tip (head, foot) starting at ``joint``: down its single-child line to
    the end site, or to the joint where it branches; helper joints beside it (a toe's share bone)
    are never the line."""
    at = joint
    while len(_limb_children(skeleton, at)) == 1 and not _sites(skeleton, at):
        at = _limb_children(skeleton, at)[0]
    sites = _sites(skeleton, at)
    if sites and not skeleton.children(at):
        return (sites[0],)
    return (at,) if at != joint else tuple(_limb_children(skeleton, at)) or tuple(sites[:1]) or (joint,)


def _palm(skeleton: Skeleton, joint: int) -> tuple[int, ...]:
    """Where a hand starting at ``joint`` ends: the mean of its finger roots (the thumb's, set
    apart and moving on its own, left out), else its tip."""
    children = _limb_children(skeleton, joint)
    fingers = [c for c in children if not is_thumb(skeleton.names[c])]
    if len(fingers) > 1:
        return tuple(fingers)
    return tuple(children) if len(children) > 1 else _tip(skeleton, joint)


_RESOLVED: dict[tuple[int, tuple[str, ...], tuple[int, ...], tuple[int, ...]], tuple[Preset, Mapping]] = {}


def resolve(preset: Preset, skeleton: Skeleton) -> Mapping:
    """Apply a preset's names to a skeleton (once per packaged preset and skeleton layout)."""
    cache_key = (id(preset), skeleton.names, skeleton.parents, tuple(skeleton.end_site_parents))
    cached = _RESOLVED.get(cache_key)
    if cached is not None and cached[0] is preset:
        return cached[1]
    mapping = _resolve(preset, skeleton)
    if preset.name in _preset_names() and _packaged_preset(preset.name) is preset:
        if len(_RESOLVED) > 256:
            _RESOLVED.clear()
        _RESOLVED[cache_key] = (preset, mapping)
    return mapping


def _resolve(preset: Preset, skeleton: Skeleton) -> Mapping:
    keys = {key(n): i for i, n in enumerate(skeleton.names)}
    chains: dict[str, tuple[int, ...]] = {}
    for bone in RIG_BONES:
        chains[bone] = tuple(keys[k] for k in preset.bones.get(bone, ()) if k in keys)
    missing = [b for b in ESSENTIAL if not chains[b]]
    if missing:
        raise ConfigError(f"mapping {preset.name!r}: no source joint found for {missing}")
    coverage, _, precision = _score(preset, keys, skeleton.names)
    confidence = min(1.0, coverage * (0.5 + 0.5 * precision))
    mapping = finish(preset.name, confidence, chains, skeleton, passing={keys[k] for k in preset.pass_through if k in keys})
    return dataclasses.replace(mapping, rest_is_reference=preset.rest_is_reference)


def finish(name: str, confidence: float, chains: dict[str, tuple[int, ...]], skeleton: Skeleton, passing: set[int] | None = None) -> Mapping:
    """Work out the bones' end points and the unmapped joints of a chain assignment."""
    claimed = {j for c in chains.values() for j in c}
    ends: dict[str, tuple[int, ...]] = {}
    for bone in RIG_BONES:
        if not chains[bone]:
            continue
        following = [chains[b][0] for b in _NEXT.get(bone, ()) if chains.get(b)]
        if following:
            ends[bone] = (following[0],)
        elif bone.endswith("hand"):
            ends[bone] = _palm(skeleton, chains[bone][0])
        elif bone == "neck" or bone.endswith("foot"):
            ends[bone] = _tip(skeleton, chains[bone][0])
    unmapped = tuple(j for j in range(skeleton.num_joints) if j not in claimed and j not in (passing or set()))
    return Mapping(preset=name, confidence=round(float(confidence), 3), chains=chains, ends=ends, unmapped=unmapped)


def mapping_toml(mapping: Mapping, skeleton: Skeleton) -> str:
    """A mapping as a preset file (both sides written out), to edit and reuse."""
    passing = [j for j in range(skeleton.num_joints) if j not in mapping.unmapped and not any(j in c for c in mapping.chains.values())]
    lines = [
        f'name = "{mapping.preset}"',
        f'description = "saved from {mapping.preset}"',
        "pass_through = [" + ", ".join(f'"{skeleton.names[j]}"' for j in passing) + "]",
        "[bones]",
    ]
    for bone in RIG_BONES:
        names = ", ".join(f'"{skeleton.names[j]}"' for j in mapping.chains.get(bone, ()))
        lines.append(f"{bone} = [{names}]")
    return "\n".join(lines) + "\n"
