"""A rig motion onto the user's own character: the target skeleton, its mesh, its proportions.

A **character** is a file with a skeleton (FBX, glTF/GLB/VRM, BVH), with or without a skinned
mesh, with or without animation: what counts is its bind pose (the rest pose its file gives its
skeleton; any animation is ignored). It is read once, mapped onto the rig with the same presets and
topology fallback as any input, from that one standing frame, and kept (:class:`Character`).

:func:`onto_character` then puts a rig motion (the physics result, or the mapped motion) on it:

1. **Directions.** Mapping the bind pose gave each rig bone a world rotation ``M_b``; the motion
   gives ``R_b(t)``. Each target joint mapped to ``b`` turns in the world by what the rig bone
   turned from there, ``W_j(t) = R_b(t) M_b^-1 W_bind_j``, so its bone points where the rig's
   points, whatever the target's rest pose (T, A) or joint frames. Joints the rig does not drive
   (fingers, toes, face, helpers, a root bone) keep their bind pose relative to their parent.
2. **Root.** The hips move as the rig's root moves from where the mapped bind pose put it,
   scaled by the ratio of leg lengths; the bind pose's floor (its lowest vertex, else its lowest
   joint) is put on y = 0.
3. **Contacts.** A foot is planted where the rig's is (the one definition,
   :func:`mocap.pipeline.contact.planted`, on the rig's ankles). A planted ankle is held where it
   stands on average over the plant, at its bind height above the floor, eased in and out over
   :data:`EASE_S`; no ankle goes below its bind height. The hips drop where a leg could not reach;
   each leg is then solved by two-bone IK in its own knee plane, the foot keeping its world
   rotation.
4. **Root motion.** ``"keep"``: the hips carry the travel (a root bone above them stays at rest).
   ``"in_place"``: the horizontal travel is taken off the hips and, where the target has a root
   bone above them, written on that bone instead.

Shapes: ``F`` frames, ``J`` target joints, ``B`` rig bones; rotations (w, x, y, z).
"""

from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.assets import asset_digest
from mocap.pipeline.contact import planted
from mocap.pipeline.errors import InputError, MocapError
from mocap.pipeline.formats import ReadOptions
from mocap.pipeline.kinematics import forward_kinematics, rest_pose, skinned_vertices
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import Rig, load_rig

from .mapping import Mapping
from .reference import SourcePose, clip_reference, source_pose
from .retarget import retarget
from .topology import NotHumanoid

__all__ = ["EASE_S", "Character", "RootMotion", "bind_pose", "load_character", "onto_character", "read_character"]

RootMotion = Literal["keep", "in_place"]

#: Seconds over which a planted ankle's hold eases in before the plant and out after it.
EASE_S = 0.1
#: A leg reaches at most this share of its length (a straight knee has no plane to bend in).
_REACH = 0.995
_SIDES = ("left", "right")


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

    @property
    def pelvis(self) -> int:
        return self.mapping.chains["hip"][0]

    def leg(self, side: str) -> tuple[int, int, int]:
        """Target joints ``(hip, knee, ankle)`` of a leg."""
        return tuple(self.mapping.chains[f"{side}_{b}"][0] for b in ("upper_leg", "lower_leg", "foot"))  # type: ignore[return-value]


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
    missing = [b for b in ("hip", *(f"{s}_{p}" for s in _SIDES for p in ("upper_leg", "lower_leg", "foot"))) if not mapping.chains.get(b)]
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
    soles = {side: _sole(character, pose, mapping.chains[f"{side}_foot"][0], skin) for side in _SIDES}
    names = mapped.motion.skeleton.names
    ankles = {side: positions[0, names.index(f"{side}_foot")] for side in _SIDES}
    return Character(path=path, bind=character, mapping=mapping, rig_world=world[0], rig_root=positions[0, 0], rig_ankles=ankles, soles=soles, scale=mapped.scale,
                     floor=floor, rig=rig)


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
    return rot.rotate(rot.conjugate(pose.rotations[0, ankle]), points - pose.points[0, ankle])


def _standing(points: np.ndarray, mapping: Mapping) -> int:
    """Which of a character's poses ``(F, P, 3)`` stands best: the spine most upright, then the
    legs straightest (where its feet are says nothing here: the poses are not frames of a take)."""
    spine = points[:, mapping.chains["neck"][0] if mapping.chains.get("neck") else mapping.chains["torso"][0]] - points[:, mapping.chains["hip"][0]]
    score = 2.0 * spine[:, 1] / np.maximum(np.linalg.norm(spine, axis=-1), 1e-9)
    for side in _SIDES:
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


def onto_character(rig_motion: Motion, character: Character, *, root_motion: RootMotion = "keep") -> Motion:
    """``rig_motion`` ``(F frames)`` on the character (see the module docstring)."""
    skeleton = character.bind.skeleton
    parents = skeleton.parents
    frames = rig_motion.num_frames
    names = [b.name for b in character.rig.bones]
    rig_pos, rig_world = forward_kinematics(rig_motion)
    bind_pos, bind_world = (a[0] for a in forward_kinematics(character.bind))
    change = rot.multiply(rig_world, rot.conjugate(character.rig_world)[None])  # R_b M_b^-1, (F, B, 4)
    owner = {j: names.index(bone) for bone, chain in character.mapping.chains.items() for j in chain}
    bind_local = np.asarray(skeleton.rest_rotations_quat_wxyz)
    world = np.empty((frames, skeleton.num_joints, 4))
    for j, parent in enumerate(parents):
        if j in owner:
            world[:, j] = rot.multiply(change[:, owner[j]], bind_world[j][None])
        else:
            world[:, j] = bind_local[j] if parent < 0 else rot.multiply(world[:, parent], bind_local[j][None])
    world = rot.normalize(world)
    lift = np.array([0.0, -character.floor, 0.0])
    pelvis = character.pelvis
    size = float(np.linalg.norm(np.asarray(rig_motion.skeleton.offsets_m)[1:]) / np.linalg.norm(np.asarray(character.rig.skeleton().offsets_m)[1:]))
    hips = bind_pos[pelvis] + lift + (rig_pos[:, 0] - character.rig_root * size) / (character.scale * size)  # (F, 3); a rig scaled to its source too
    left, right = (character.leg(side)[0] for side in _SIDES)
    lateral = rot.rotate(world[:, pelvis], rot.rotate(rot.conjugate(bind_world[pelvis]), _unit(bind_pos[left] - bind_pos[right])))
    hips, world = _legs(rig_motion, rig_pos, character, hips, world, bind_pos + lift, lateral, size)
    return _assemble(rig_motion, character, world, hips, bind_pos + lift, root_motion)


def _legs(rig_motion: Motion, rig_pos: np.ndarray, character: Character, hips: np.ndarray, world: np.ndarray, bind_pos: np.ndarray,
          lateral: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """The hips lowered where a planted foot could not reach, and the legs solved for their ankles."""
    dt = float(rig_motion.frame_time_s)
    rig_names = [b.name for b in character.rig.bones]
    skeleton = character.bind.skeleton
    offsets = np.asarray(skeleton.offsets_m)
    positions = _positions(skeleton.parents, offsets, world, hips, character.pelvis, bind_pos)
    goals, lengths = {}, {}
    for side in _SIDES:
        hip, knee, ankle = character.leg(side)
        lengths[side] = (float(np.linalg.norm(bind_pos[knee] - bind_pos[hip])), float(np.linalg.norm(bind_pos[ankle] - bind_pos[knee])))
        rig_ankle = rig_pos[:, rig_names.index(f"{side}_foot")]
        down = planted(rig_ankle, dt)
        rise = (rig_ankle[:, 1] - character.rig_ankles[side][1] * size) / (character.scale * size)  # a heel up lifts the ankle
        goals[side] = _ankle_goal(positions[:, ankle], down, float(bind_pos[ankle, 1]), rise, max(1, round(EASE_S / dt)))
        sole = rot.rotate(world[:, ankle, None], character.soles[side][None])[..., 1].min(axis=1)  # (F,) the foot's lowest point
        goals[side][:, 1] = np.maximum(goals[side][:, 1], -sole)  # the foot's lowest point on or above the floor
    drop = np.zeros(len(hips))
    for side in _SIDES:
        hip = character.leg(side)[0]
        reach = _REACH * sum(lengths[side])
        offset = positions[:, hip] - hips  # the hip joint moves with the hips
        drop = np.maximum(drop, _drop_to_reach(hips + offset, goals[side], reach))
    hips = hips - np.outer(_smooth_max(drop, max(1, round(EASE_S / dt))), [0.0, 1.0, 0.0])
    positions = _positions(skeleton.parents, offsets, world, hips, character.pelvis, bind_pos)
    for side in _SIDES:
        world = _solve_leg(skeleton.parents, world, positions, character.leg(side), goals[side], lengths[side], lateral)
    return hips, world


def _ankle_goal(ankle: np.ndarray, down: np.ndarray, height: float, rise: np.ndarray, ease: int) -> np.ndarray:
    """Where an ankle ``(F, 3)`` goes: held over each plant (gaps shorter than ``ease`` frames
    closed), at ``height`` plus the rig ankle's ``rise`` ``(F,)`` over its standing height while
    held."""
    down = down.copy()
    runs = _runs(down)
    for (_, end), (start, _) in itertools.pairwise(runs):
        if start - end < ease:
            down[end:start] = True
    goal = ankle.copy()
    weight = np.zeros(len(ankle))
    held = np.zeros_like(ankle)
    for start, end in _runs(down):
        spot = ankle[start:end].mean(axis=0)
        lo, hi = max(0, start - ease), min(len(ankle), end + ease)
        ramp = np.ones(hi - lo)
        before, after = start - lo, hi - end
        ramp[:before] = (np.arange(before) + 1) / (before + 1)
        if after:
            ramp[-after:] = (np.arange(after)[::-1] + 1) / (after + 1)
        take = ramp > weight[lo:hi]
        held[lo:hi][take] = spot
        held[lo:hi, 1] = np.where(take, height + np.maximum(rise[lo:hi], 0.0), held[lo:hi, 1])
        weight[lo:hi] = np.maximum(weight[lo:hi], ramp)
    return goal + (held - goal) * weight[:, None]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, end)]`` of the runs of True in ``mask`` ``(F,)``."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(np.int8), [0]))))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def _drop_to_reach(hip: np.ndarray, goal: np.ndarray, reach: float) -> np.ndarray:
    """How far ``(F,)`` the hip joints ``(F, 3)`` go down so that ``goal`` ``(F, 3)`` is within ``reach``."""
    flat = goal - hip
    flat[:, 1] = 0.0
    horizontal = np.minimum(np.linalg.norm(flat, axis=1), reach)
    below = hip[:, 1] - goal[:, 1]  # the vertical the leg may span
    allowed = np.sqrt(reach * reach - horizontal * horizontal)
    return np.maximum(0.0, below - allowed)


def _smooth_max(values: np.ndarray, width: int) -> np.ndarray:
    """The largest value within ``width`` frames, eased: a drop comes in and goes out gradually."""
    padded = np.pad(values, width, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * width + 1)
    peak = windows.max(axis=1)
    kernel = np.hanning(2 * width + 3)[1:-1]
    return np.maximum(np.convolve(np.pad(peak, width, mode="edge"), kernel / kernel.sum(), mode="valid"), values)


def _positions(parents: tuple[int, ...], offsets: np.ndarray, world: np.ndarray, hips: np.ndarray, pelvis: int, bind_pos: np.ndarray) -> np.ndarray:
    """World joint positions ``(F, J, 3)``: the pelvis at ``hips`` ``(F, 3)``, its ancestors at their
    bind positions, every other joint at its offset ``(J, 3)`` turned by its parent's world rotation."""
    out = np.empty(world.shape[:2] + (3,))
    fixed = _ancestors(parents, pelvis)
    for j, p in enumerate(parents):
        if j == pelvis:
            out[:, j] = hips
        elif j in fixed or p < 0:
            out[:, j] = bind_pos[j]
        else:
            out[:, j] = out[:, p] + rot.rotate(world[:, p], offsets[j])
    return out


def _solve_leg(parents: tuple[int, ...], world: np.ndarray, positions: np.ndarray, leg: tuple[int, int, int], goal: np.ndarray,
               lengths: tuple[float, float], lateral: np.ndarray) -> np.ndarray:
    """``world`` with one leg turned so its ankle reaches ``goal`` ``(F, 3)``: the thigh and its
    helpers by one rotation, the shin and its helpers by another, the foot keeping its own.
    ``lateral`` ``(F, 3)``: the body's left, the knee plane's normal where the leg is straight."""
    hip, knee, ankle = leg
    l1, l2 = lengths
    top, mid, end = positions[:, hip], positions[:, knee], positions[:, ankle]
    thigh, shin = _unit(mid - top), _unit(end - mid)
    normal = _unit(np.cross(thigh, shin) + 0.05 * lateral)
    reach = goal - top
    distance = np.clip(np.linalg.norm(reach, axis=1), abs(l1 - l2) + 1e-4, (l1 + l2) * (1.0 - 1e-4))
    h = _unit(reach)
    n = _unit(normal - h * np.einsum("fi,fi->f", normal, h)[:, None])
    angle = np.arccos(np.clip((l1 * l1 + distance * distance - l2 * l2) / (2.0 * l1 * distance), -1.0, 1.0))
    new_thigh = h * np.cos(angle)[:, None] - np.cross(n, h) * np.sin(angle)[:, None]
    new_knee = top + l1 * new_thigh
    new_shin = _unit(top + h * distance[:, None] - new_knee)
    first = _between(thigh, new_thigh)
    second = rot.multiply(_between(rot.rotate(first, shin), new_shin), first)
    below_hip, below_knee, below_ankle = (_subtree(parents, j) for j in leg)
    out = world.copy()
    for j in below_hip - below_knee:
        out[:, j] = rot.multiply(first, world[:, j])
    for j in below_knee - below_ankle:
        out[:, j] = rot.multiply(second, world[:, j])
    return rot.normalize(out)


def _assemble(rig_motion: Motion, character: Character, world: np.ndarray, hips: np.ndarray, bind_pos: np.ndarray, root_motion: RootMotion) -> Motion:
    """The character's motion from its joints' world rotations and the hips' path."""
    skeleton = character.bind.skeleton
    parents = skeleton.parents
    pelvis = character.pelvis
    local = np.empty_like(world)
    for j, p in enumerate(parents):
        local[:, j] = world[:, j] if p < 0 else rot.multiply(rot.conjugate(world[:, p]), world[:, j])
    travel = np.zeros_like(hips)
    if root_motion == "in_place":
        travel[:, [0, 2]] = hips[:, [0, 2]] - bind_pos[pelvis, [0, 2]]
    translations = None
    if pelvis == 0:
        root = hips - travel
    else:  # a root bone above the hips: it carries the travel taken off them
        root = bind_pos[0] + travel
        parent = parents[pelvis]
        translations = np.broadcast_to(np.asarray(skeleton.offsets_m), local.shape[:2] + (3,)).copy()
        translations[:, pelvis] = rot.rotate(rot.conjugate(world[:, parent]), hips - (bind_pos[parent] + travel))
        translations[:, 0] = root
    return Motion(
        name=rig_motion.name,
        skeleton=skeleton,
        frame_time_s=rig_motion.frame_time_s,
        root_translation_m=root,
        local_rotations_quat_wxyz=rot.normalize(local),
        local_translations_m=translations,
        source=character.bind.source,
        mesh=character.bind.mesh,
    )


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The shortest rotations ``(F, 4)`` taking unit vectors ``a`` to ``b`` ``(F, 3)``."""
    q = np.concatenate((1.0 + np.einsum("fi,fi->f", a, b)[:, None], np.cross(a, b)), axis=1)
    opposite = q[:, 0] < 1e-9  # half a turn: about any axis normal to a
    if opposite.any():
        axis = np.cross(a[opposite], [1.0, 0.0, 0.0])
        axis[np.linalg.norm(axis, axis=1) < 1e-6] = np.cross(a[opposite][np.linalg.norm(axis, axis=1) < 1e-6], [0.0, 1.0, 0.0])
        q[opposite] = np.concatenate((np.zeros((len(axis), 1)), _unit(axis)), axis=1)
    return rot.normalize(q)


def _ancestors(parents: tuple[int, ...], joint: int) -> set[int]:
    out = set()
    while parents[joint] >= 0:
        joint = parents[joint]
        out.add(joint)
    return out


def _subtree(parents: tuple[int, ...], joint: int) -> set[int]:
    """``joint`` and every joint below it (parents come first)."""
    out = {joint}
    for j, p in enumerate(parents):
        if p in out:
            out.add(j)
    return out
