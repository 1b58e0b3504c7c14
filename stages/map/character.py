"""The user's own character, read and mapped onto the rig once, to put rig motions on
(:mod:`.onto`).

A **character** is a file with a skeleton (FBX, glTF/GLB/VRM, BVH), with or without a skinned
mesh, with or without animation (its animation is ignored). What counts is the pose it stands in:
its rest pose, or, for a skinned character, its skin's bind pose, whichever stands best
(:func:`bind_pose`). It is mapped onto the rig with the same presets and topology fallback as any
input, from that one frame, and kept with what putting motion on it needs (:class:`Character`):
the rig's pose it maps to, its floor (its skin's lowest vertex, else its lowest joint), its feet's
points, its legs. :func:`load_character` does it once per process and file content.

Shapes: ``J`` joints of the character, ``B`` rig bones; rotations (w, x, y, z), meters, +Y up.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from mocap.pipeline import rotations as rot
from mocap.pipeline.assets import asset_digest
from mocap.pipeline.errors import InputError, MocapError
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.kinematics import forward_kinematics, rest_pose, skinned_vertices
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import Rig, load_rig

from .mapping import Mapping
from .reference import SourcePose, clip_reference, source_pose
from .retarget import retarget
from .topology import NotHumanoid

__all__ = ["SIDES", "Character", "bind_pose", "load_character", "read_character"]

SIDES = ("left", "right")
_LIMB_BONES = {"leg": ("upper_leg", "lower_leg", "foot"), "arm": ("upper_arm", "lower_arm", "hand")}


@dataclass(frozen=True, eq=False)
class Character:
    """A target character, read and mapped.

    Attributes:
        path: the file it was read from.
        bind: the bind pose, one frame, with the character's mesh.
        mapping: its joints assigned to the rig.
        rig_world: ``(B, 4)`` the rig bones' world rotations in the mapped bind pose (``M_b``).
        rig_root: ``(3,)`` the rig root's position in the mapped bind pose.
        rig_ankles: side -> ``(3,)`` the rig's ankle there.
        soles: side -> ``(P, 3)`` the foot's points (its skin's vertices, else its joints and end
            sites) in the ankle joint's frame: a foot stays above the floor as they do.
        scale: rig leg length / the character's.
        floor: height of the bind pose's floor (m).
        rig: the rig it was mapped onto.
        owner: ``(J,)`` the rig bone each joint turns with, -1 for joints the rig does not drive.
        bind_world: ``(J, 4)`` the joints' world rotations in the bind pose.
        bind_pos: ``(J, 3)`` their positions, the floor at y = 0.
        limbs: ``"left_leg"``, ``"right_leg"``, ``"left_arm"``, ``"right_arm"`` -> the joint indices
            ``(K,)`` that turn with the limb's upper bone (its top joint and its helpers: the
            thigh) and with its lower bone (the shin); arms only where the mapping has hands.
        bends: the same keys -> ``(3,)`` the normal of the limb's bending plane where it is
            straight, in the pelvis' frame (a knee: the body's left; an elbow: across the arm,
            so that it bends forward).
    """

    path: Path
    bind: Motion
    mapping: Mapping
    rig_world: np.ndarray
    rig_root: np.ndarray
    rig_ankles: dict[str, np.ndarray]
    soles: dict[str, np.ndarray]
    scale: float
    floor: float
    rig: Rig
    owner: np.ndarray
    bind_world: np.ndarray
    bind_pos: np.ndarray
    limbs: dict[str, tuple[np.ndarray, np.ndarray]]
    bends: dict[str, np.ndarray]

    @property
    def pelvis(self) -> int:
        return self.mapping.chains["hip"][0]

    def leg(self, side: str) -> tuple[int, int, int]:
        """The character's joints ``(hip, knee, ankle)`` of a leg."""
        return self.limb(f"{side}_leg")

    def limb(self, name: str) -> tuple[int, int, int]:
        """The character's joints ``(top, middle, end)`` of ``"left_leg"``, ..., ``"right_arm"``."""
        side, kind = name.split("_")
        return tuple(self.mapping.chains[f"{side}_{b}"][0] for b in _LIMB_BONES[kind])  # type: ignore[return-value]


def bind_pose(motion: Motion) -> Motion:
    """``motion``'s character posed as its file rests it: its rest pose, and for a skinned character
    the skin's bind pose as a second frame. Either may be the standing one: Kenney's rest pose is
    mid-stride and its bind pose stands; CesiumMan's bind pose lies along glTF's old Z-up and its
    rest pose stands. The joints the skin does not bind keep their rest pose relative to their
    parents. Any animation is dropped; the mesh is kept."""
    skeleton = motion.skeleton
    rest_pos, rest_rot = rest_pose(skeleton)
    poses = [(rest_pos, rest_rot)]
    mesh = motion.mesh
    if mesh is not None and mesh.bind_world is not None and len(mesh.skin_joints):
        bound = {skeleton.index(n): np.asarray(m) for n, m in zip(mesh.skin_joints, mesh.bind_world)}
        pos, world = np.empty_like(rest_pos), np.empty_like(rest_rot)
        local_rest = np.asarray(skeleton.rest_rotations_quat_wxyz)
        offsets = np.asarray(skeleton.offsets_m)
        for j, p in enumerate(skeleton.parents):
            if j in bound:
                u, _, vt = np.linalg.svd(bound[j][:3, :3])  # the rotation of a matrix that may carry a scale
                world[j] = rot.from_matrix(u @ vt)
                pos[j] = bound[j][:3, 3]
            elif p < 0:
                pos[j], world[j] = rest_pos[j], rest_rot[j]
            else:
                world[j] = rot.multiply(world[p], local_rest[j])
                pos[j] = pos[p] + rot.rotate(world[p], offsets[j])
        poses.append((pos, world))
    pos = np.stack([p for p, _ in poses])
    world = np.stack([w for _, w in poses])
    local = np.empty_like(world)
    translations = np.empty_like(pos)
    for j, p in enumerate(skeleton.parents):
        local[:, j] = world[:, j] if p < 0 else rot.multiply(rot.conjugate(world[:, p]), world[:, j])
        translations[:, j] = pos[:, j] if p < 0 else rot.rotate(rot.conjugate(world[:, p]), pos[:, j] - pos[:, p])
    moved = skeleton.num_joints > 1 and np.abs(translations[:, 1:] - np.asarray(skeleton.offsets_m)[1:]).max() > 1e-6
    return Motion(
        name=motion.name.split("@")[0],
        skeleton=skeleton,
        frame_time_s=motion.frame_time_s,
        root_translation_m=translations[:, 0],
        local_rotations_quat_wxyz=rot.normalize(local),
        local_translations_m=translations if moved else None,
        source=motion.source,
        mesh=mesh,
    )


def read_character(path: Path) -> Motion:
    """The character of ``path``: its poses at rest (:func:`bind_pose`), read with its mesh."""
    from mocap.pipeline.registry import reader_for

    motions = reader_for(path)(path, ReadOptions(mesh=True, bind_pose=True), lambda _: None)
    if not motions:
        raise InputError(path, "holds no skeleton to use as a character")
    return bind_pose(motions[0])


def _map(poses: Motion, path: Path, rig: Rig) -> Character:
    from . import MapConfig, detect_mapping  # the package's own entry points (no cycle at import)

    pose = source_pose(poses)
    try:
        mapping, _ = detect_mapping(poses.skeleton, MapConfig(), points=pose.points)
    except NotHumanoid as exc:
        raise InputError(path, f"cannot be the target character: not a humanoid skeleton: {'; '.join(exc.problems)}{exc.hint}") from None
    missing = [b for b in ("hip", *(f"{s}_{p}" for s in SIDES for p in ("upper_leg", "lower_leg", "foot"))) if not mapping.chains.get(b)]
    if missing:
        raise InputError(path, f"cannot be the target character: no joint for the rig's {', '.join(missing)}")
    standing = _standing(pose.points, mapping)
    character = poses.frames(standing, standing + 1)
    pose = source_pose(character)
    reference = clip_reference(pose, mapping, character.skeleton, frame_time_s=float(character.frame_time_s))
    mapped = retarget(character, mapping, rig, pose=pose, reference=reference)
    positions, world = forward_kinematics(mapped.motion)
    skin = skinned_vertices(character)[0] if character.mesh is not None else None
    floor = float(np.min(skin[:, 1] if skin is not None else pose.points[0, :, 1]))
    soles = {side: _sole(character, pose, mapping.chains[f"{side}_foot"][0], skin) for side in SIDES}
    names = mapped.motion.skeleton.names
    ankles = {side: positions[0, names.index(f"{side}_foot")] for side in SIDES}
    bones = [b.name for b in rig.bones]
    owner = np.full(character.skeleton.num_joints, -1, dtype=np.int64)
    for bone, chain in mapping.chains.items():
        owner[list(chain)] = bones.index(bone)
    parents = character.skeleton.parents
    left, right = (mapping.chains[f"{side}_upper_leg"][0] for side in SIDES)
    bind_pos = pose.points[0, : character.skeleton.num_joints] - np.array([0.0, floor, 0.0])
    bind_world = pose.rotations[0]
    pelvis = mapping.chains["hip"][0]
    to_pelvis = rot.conjugate(bind_world[pelvis])
    lateral = rot.rotate(to_pelvis, _unit(bind_pos[left] - bind_pos[right]))
    up = rot.rotate(to_pelvis, np.array([0.0, 1.0, 0.0]))
    limbs: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    bends: dict[str, np.ndarray] = {}
    for side in SIDES:
        for kind, parts in _LIMB_BONES.items():
            if not all(mapping.chains.get(f"{side}_{b}") for b in parts):
                continue
            top, middle, end = (mapping.chains[f"{side}_{b}"][0] for b in parts)
            below_top, below_middle, below_end = (_subtree(parents, j) for j in (top, middle, end))
            limbs[f"{side}_{kind}"] = (np.array(sorted(below_top - below_middle)), np.array(sorted(below_middle - below_end)))
            if kind == "leg":
                bends[f"{side}_{kind}"] = lateral
            else:  # an elbow bends the forearm forward: about the upper arm's line crossed with forward
                arm = rot.rotate(to_pelvis, _unit(bind_pos[middle] - bind_pos[top]))
                forward = _unit(np.cross(lateral, up))
                bends[f"{side}_{kind}"] = _unit(np.cross(arm, forward) if abs(arm @ forward) < 0.9 else np.cross(arm, -up))
    return Character(path=path, bind=character, mapping=mapping, rig_world=world[0], rig_root=positions[0, 0], rig_ankles=ankles, soles=soles,
                     scale=mapped.scale, floor=floor, rig=rig, owner=owner, bind_world=bind_world, bind_pos=bind_pos, limbs=limbs, bends=bends)


def _sole(character: Motion, pose: SourcePose, ankle: int, skin: np.ndarray | None) -> np.ndarray:
    """The points ``(P, 3)`` of the foot below ``ankle`` in the ankle's frame: the skin's vertices
    bound mostly to the foot's joints, else the joints and end sites of the foot."""
    skeleton = character.skeleton
    below = _subtree(skeleton.parents, ankle)
    mesh = character.mesh
    points = None
    if mesh is not None and skin is not None and mesh.weight_joint is not None and mesh.weight_vertex is not None and mesh.weight_value is not None:
        foot = np.array([skeleton.index(n) in below for n in mesh.skin_joints])
        share = np.bincount(mesh.weight_vertex, weights=np.where(foot[mesh.weight_joint], mesh.weight_value, 0.0), minlength=mesh.num_vertices)
        if np.any(share >= 0.5):
            points = skin[share >= 0.5]
    if points is None:
        joints = [j for j in below] + [skeleton.num_joints + i for i, p in enumerate(skeleton.end_site_parents) if p in below]
        points = pose.points[0, joints]
    local = rot.rotate(rot.conjugate(pose.rotations[0, ankle]), points - pose.points[0, ankle])
    try:  # a foot's lowest point, however it turns, is a corner of its hull
        return local[ConvexHull(local).vertices]
    except QhullError:  # flat or too few points
        return local


def _standing(points: np.ndarray, mapping: Mapping) -> int:
    """Which of a character's poses ``(F, P, 3)`` stands best: the spine most upright, then the
    legs straightest (where its feet are says nothing here: the poses are not frames of a take)."""
    spine = points[:, mapping.chains["neck"][0] if mapping.chains.get("neck") else mapping.chains["torso"][0]] - points[:, mapping.chains["hip"][0]]
    score = 2.0 * spine[:, 1] / np.maximum(np.linalg.norm(spine, axis=-1), 1e-9)
    for side in SIDES:
        hip, knee, ankle = (mapping.chains[f"{side}_{b}"][0] for b in ("upper_leg", "lower_leg", "foot"))
        length = np.linalg.norm(points[:, knee] - points[:, hip], axis=-1) + np.linalg.norm(points[:, ankle] - points[:, knee], axis=-1)
        score += np.linalg.norm(points[:, ankle] - points[:, hip], axis=-1) / np.maximum(length, 1e-9)
    return int(np.argmax(score))


_LOADED: dict[tuple[str, str, str], Character] = {}


def load_character(path: Path, rig: str = "paper18") -> Character:
    """The character of ``path`` mapped onto ``rig``, read and mapped once per process for each
    content of the file (a batch's clips share it; an edited file is read again)."""
    try:
        digest = asset_digest(Path(path), setting="stages.export.target")
    except MocapError as exc:
        raise InputError(path, f"cannot read the target character ({' '.join(str(exc).split())})") from None
    key = (os.path.realpath(path), digest, rig)
    found = _LOADED.get(key)
    if found is None:
        found = _LOADED[key] = _map(read_character(Path(path)), Path(path), load_rig(rig))
    return found


def _unit(v: np.ndarray) -> np.ndarray:
    return v / max(float(np.linalg.norm(v)), 1e-12)


def _subtree(parents: tuple[int, ...], joint: int) -> set[int]:
    """``joint`` and every joint below it (parents come first)."""
    out = {joint}
    for j, p in enumerate(parents):
        if p in out:
            out.add(j)
    return out
