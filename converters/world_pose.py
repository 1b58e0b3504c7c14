"""Motions from sampled world matrices: what the FBX and glTF readers share.

A reader samples the world matrix of every skeleton node (and of its end sites) at the rest pose
and at each frame of each take, in meters and +Y up as far as the file declares them; this module
turns that into clips: positions and rotations with any scale divided out, local offsets and
rotations from the rest pose, per-frame local translations when joints other than the root move,
and the declared unit replaced (with a warning) when it makes the skeleton implausibly sized.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.boundary import detect_unit
from mocap.pipeline.conventions import METERS_PER_UNIT
from mocap.pipeline.errors import ConfigError, InputError
from mocap.pipeline.formats import BIND_POSE_TAKE, ReadOptions, Warn
from mocap.pipeline.motion import Motion, SourceInfo
from mocap.pipeline.skeleton import Skeleton

__all__ = ["JointLocals", "SampledScene", "motions_from_world"]


@dataclass(frozen=True)
class JointLocals:
    """A take as local poses, for readers that have them (the FBX reader's baked keys).

    Attributes:
        root_position: ``(F, 3)`` world position of the root joint.
        root_rotation: ``(F, 4)`` its world rotation.
        translations: ``(F, J, 3)`` each joint's translation in its parent's frame (row 0 unused).
        rotations: ``(F, J, 4)`` each joint's rotation relative to its parent (row 0 unused).
    """

    root_position: np.ndarray
    root_rotation: np.ndarray
    translations: np.ndarray
    rotations: np.ndarray


@dataclass(frozen=True)
class SampledScene:
    """World matrices of a skeleton, as a reader sampled them.

    Attributes:
        names: ``J`` joint names (made unique here).
        parents: ``J`` parent indices, parents first.
        site_parents: ``E`` joints carrying an end site.
        joint_slice, site_slice: where the joints and the end sites are among the ``N`` sampled nodes.
        rest: ``(N, 4, 4)`` world matrices of the rest pose.
        takes: ``[(take name, world)]``: world matrices ``(F, N, 4, 4)``, or the joints' local
            poses (:class:`JointLocals`).
        fps: the rate the takes were sampled at.
        declared_unit_m: meters per unit the file declares (its matrices are already in meters).
        up: the file's original up axis ("y" or "z", for the report).
    """

    names: list[str]
    parents: list[int]
    site_parents: list[int]
    joint_slice: slice
    site_slice: slice
    rest: np.ndarray
    takes: list[tuple[str, np.ndarray | JointLocals]]
    fps: float
    declared_unit_m: float
    up: str


def _unique(names: list[str]) -> list[str]:
    seen: dict[str, int] = {}
    out = []
    for name in names:
        base = name or "joint"
        count = seen.get(base, 0)
        seen[base] = count + 1
        out.append(base if count == 0 else f"{base}.{count}")
    return out


def _split(world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions ``(..., 3)``, rotations ``(..., 4)`` and scales ``(..., 3)`` of world matrices."""
    scale = np.linalg.norm(world[..., :3, :3], axis=-2)
    rotation = world[..., :3, :3] / np.maximum(scale[..., None, :], 1e-12)
    return world[..., :3, 3].copy(), rot.from_matrix(rotation), scale


def _locals(parents: list[int], pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local translations and rotations from world ones, joints on axis -2."""
    local_t = pos.copy()
    local_q = quat.copy()
    for j, p in enumerate(parents):
        if p >= 0:
            inverse = rot.conjugate(quat[..., p, :])
            local_t[..., j, :] = rot.rotate(inverse, pos[..., j, :] - pos[..., p, :])
            local_q[..., j, :] = rot.multiply(inverse, quat[..., j, :])
    return local_t, local_q


def _check_finite(path: Path, names: list[str], what: str, values: np.ndarray, joints: np.ndarray | slice) -> None:
    """An InputError naming the first joint whose sampled transform is not finite (NaN, infinite)."""
    bad = ~np.isfinite(values[..., joints, :, :]).all(axis=(-2, -1))
    if bad.any():
        where = np.argwhere(bad)[0]
        joint = names[int(where[-1])] if len(names) > int(where[-1]) else f"node {int(where[-1])}"
        frame = f" at frame {int(where[0])}" if bad.ndim > 1 else ""
        raise InputError(path, f"{what}: joint {joint!r} has a transform that is not finite{frame}")


def motions_from_world(path: Path, data: SampledScene, format_name: str, options: ReadOptions, warn: Warn) -> list[Motion]:
    """One Motion per take of ``data``."""
    _check_finite(path, data.names, "rest pose", data.rest, data.joint_slice)
    for take, world in data.takes:
        if isinstance(world, JointLocals):
            for part in (world.root_position, world.root_rotation, world.translations, world.rotations):
                if not np.isfinite(part).all():
                    raise InputError(path, f"take {take!r}: a joint's animation is not finite (NaN or infinite keys)")
        else:
            _check_finite(path, data.names, f"take {take!r}", world, data.joint_slice)
    parents = data.parents
    names = _unique(data.names)
    joints, site_slice = data.joint_slice, data.site_slice
    rest_pos, rest_quat, rest_scale = _split(data.rest)
    declared = data.declared_unit_m
    # Units: ufbx gave meters by the declared unit; check that against a humanoid's height.
    height = float(np.ptp(np.concatenate((rest_pos[joints], rest_pos[site_slice]))[:, 1]))
    factor = 1.0
    unit_name = _unit_name(declared)
    if isinstance(options.units, (int, float)) or options.units != "auto":
        if isinstance(options.units, str) and options.units not in METERS_PER_UNIT:
            raise ConfigError(f"stages.import.units: invalid unit {options.units!r}. Valid units: {['auto', *METERS_PER_UNIT]} or a number")
        wanted = float(options.units) if not isinstance(options.units, str) else METERS_PER_UNIT[options.units]
        factor, unit_name = wanted / declared, str(options.units)
    elif height > 0 and not 0.25 <= height <= 6.0:  # far off: not a mislabelled unit near the truth
        name, meters = detect_unit(height / declared, path, lambda _: None)
        if 0.9 <= height / declared * meters <= 2.4:
            warn(
                f"{path.name}: declares {unit_name} but the skeleton would be {height:.3g} m tall; read as "
                f"{name} ({height / declared * meters:.3g} m); set stages.import.units to override"
            )
            factor, unit_name = meters / declared, name
    if np.any(np.abs(rest_scale[joints] - rest_scale[joints][:1]) > 1e-3):
        warn(f"{path.name}: joints carry different scales; mocap keeps positions and drops the scale")
    rest_pos = rest_pos * factor
    rest_t, rest_q = _locals(parents, rest_pos[joints], rest_quat[joints])
    sites = rest_pos[site_slice]
    site_offsets = np.array([rot.rotate(rot.conjugate(rest_quat[joints][p]), s - rest_pos[joints][p]) for p, s in zip(data.site_parents, sites)]).reshape(-1, 3)
    skeleton = Skeleton(
        names=tuple(names),
        parents=tuple(parents),
        offsets_m=rest_t,
        rest_rotations_quat_wxyz=rest_q,
        end_site_parents=tuple(data.site_parents),
        end_site_offsets_m=site_offsets,
    )
    fps = data.fps
    frame_time = Fraction(1, int(round(fps))) if abs(fps - round(fps)) < 1e-9 else Fraction(1.0 / fps).limit_denominator(1_000_000)
    takes = data.takes
    if not takes and options.bind_pose:
        takes = [(BIND_POSE_TAKE, data.rest[None])]
    if not takes:
        raise InputError(path, "has a skeleton but no animation (no take); nothing to read as motion")
    motions = []
    for take, world in takes:
        if isinstance(world, JointLocals):
            local_t, local_q = world.translations * factor, world.rotations.copy()
            local_t[:, 0], local_q[:, 0] = world.root_position * factor, world.root_rotation
        else:
            pos, quat = _split(world[:, joints])[:2]
            local_t, local_q = _locals(parents, pos * factor, quat)
        moving = np.abs(local_t[:, 1:] - rest_t[None, 1:]).max() if len(parents) > 1 else 0.0
        clip = path.stem if len(takes) == 1 else f"{path.stem}@{take}"
        if local_q.shape[0] > 1 and np.abs(local_q - local_q[:1]).max() < 1e-9 and np.abs(local_t - local_t[:1]).max() < 1e-9:
            warn(f"{path.name}: take {take!r} is static: no joint moves in its {local_q.shape[0]} frames")
        motions.append(
            Motion(
                name=clip,
                skeleton=skeleton,
                frame_time_s=frame_time,
                root_translation_m=local_t[:, 0],
                local_rotations_quat_wxyz=local_q,
                local_translations_m=local_t if moving > 1e-5 else None,
                source=SourceInfo(
                    path=str(path),
                    format=format_name,
                    units=unit_name,
                    meters_per_unit=declared * factor,
                    up_axis="z" if data.up.endswith("z") else "y",
                    extras={"take": take, "declared_meters_per_unit": declared},
                ),
            )
        )
    return motions


def _unit_name(meters: float) -> str:
    for name, value in METERS_PER_UNIT.items():
        if math.isclose(value, meters, rel_tol=1e-9):
            return name
    return f"x{meters:g}"


