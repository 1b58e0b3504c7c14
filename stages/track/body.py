"""The physical character: a MuJoCo model of the 18-bone rig, built with ``mujoco.MjSpec``.

Frames: mocap's frame is +Y up, facing +Z, left +X; MuJoCo's is +Z up. The model uses MuJoCo's usual
humanoid frame, facing +X with its left at +Y: ``p_mujoco = TO_MUJOCO @ p_mocap``. Rest rotations are
the identity, so every body frame is aligned with the world in the rest pose (a T-pose on the ground).

One body per bone, named after the bone. Its joint is one hinge per DOF (``<bone>:<i>``, in the order
the rig lists them, so a ball joint is an intrinsic rotation about its three axes), with the rig's
per-axis limits. One position servo per hinge (``<bone>:<i>``): the rig's stiffness kp, damping
kd = 2 zeta sqrt(kp I) with I the joint's effective inertia in the rest pose (the diagonal of the
joint-space mass matrix) plus the armature that keeps the stiffness stable at the timestep, torque
clamped to the bone's limit. Parent and child bodies never collide (MuJoCo's parent filter).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from mocap.pipeline.errors import ConfigError
from mocap.pipeline.rig import Bone, Rig

__all__ = ["as_index", "TO_MUJOCO", "TO_MUJOCO_QUAT", "rotations_to_mujoco", "rotations_from_mujoco", "ROOT_POS", "ROOT_QUAT", "ROOT_VEL", "ROOT_SPIN", "SERVOS", "ASSIST", "ASSIST_HORIZONTAL", "ASSIST_VERTICAL",
           "Character", "build_character", "set_gains", "set_assist"]

# Named index sets of the root, whose qpos is laid out as a free joint's (three world slides, then
# a ball joint), and of the actuators: the joint servos, then the root assist's three on the slides.
ROOT_POS = slice(0, 3)  #: qpos: the pelvis's position x, y, z (m, MuJoCo's frame: +Z up)
ROOT_QUAT = slice(3, 7)  #: qpos: its orientation w, x, y, z
ROOT_VEL = slice(0, 3)  #: qvel: its linear velocity (m/s)
ROOT_SPIN = slice(3, 6)  #: qvel: its angular velocity (rad/s), the ball joint's DOFs
SERVOS = slice(0, -3)  #: actuators: the joint servos, in rig order (servo i drives hinge i)
ASSIST = slice(-3, None)  #: actuators: the assist's servos on the x, y and z slides
ASSIST_HORIZONTAL = slice(-3, -1)  #: actuators: the x and y slides' servos
ASSIST_VERTICAL = -1  #: actuators: the z slide's servo

#: Rotation from mocap's frame (+Y up, facing +Z) to MuJoCo's (+Z up, facing +X).
TO_MUJOCO = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
TO_MUJOCO_QUAT = np.array([0.5, 0.5, 0.5, 0.5])  # 120 degrees about (1, 1, 1): x -> y, y -> z, z -> x


def rotations_to_mujoco(q: np.ndarray) -> np.ndarray:
    """Rotations ``(..., 4)`` (w x y z) in mocap's frame as rotations in MuJoCo's:
    ``TO_MUJOCO_QUAT * q * conj(TO_MUJOCO_QUAT)``, which turns the vector part by
    :data:`TO_MUJOCO` (a permutation of the axes, so exact) and keeps the scalar part."""
    out = np.empty(np.shape(q))
    out[..., 0] = q[..., 0]
    out[..., 1:] = q[..., 1:] @ TO_MUJOCO.T
    return out


def rotations_from_mujoco(q: np.ndarray) -> np.ndarray:
    """The inverse of :func:`rotations_to_mujoco`: ``(..., 4)`` back in mocap's frame."""
    out = np.empty(np.shape(q))
    out[..., 0] = q[..., 0]
    out[..., 1:] = q[..., 1:] @ TO_MUJOCO
    return out

_ARMATURE_MIN = 0.002  # kg m^2
_MAX_TIMESTEP = 0.005  # s: the largest physics step the servos are sized for
_FRICTION = (1.0, 0.005, 0.0001)
_SOLREF = (0.01, 1.0)  # stiff contacts: millimetres of penetration under body weight
# The impedance ramps from 0.5 to 0.995 over the first 2 mm of penetration, so a contact takes
# load gradually as it engages. With a narrow ramp (0.98 from the first micrometre) a sole corner
# that crossed the contact threshold took its full share at once, and the planted foot rocked
# from corner to corner (stance skate 2.5 cm/s instead of 1).
_SOLIMP = (0.5, 0.995, 0.002, 0.5, 2.0)
# Iterations of MuJoCo's no-slip pass: the soft friction otherwise lets a loaded sole creep.
_NOSLIP_ITERATIONS = 2
# Contacts with the ground engage this far above it, so that the soft contact's give at a heel
# strike is mostly taken before the sole reaches the floor (4.9 mm of penetration on the walk
# without it, 1.7 with it).
_GROUND_MARGIN_M = 0.002


@dataclass(frozen=True)
class Character:
    """A compiled character and where each bone's pieces are in it.

    Attributes:
        model: the compiled MuJoCo model.
        bones: rig bone names, in rig order (body i + 1 is bone i; body 0 is the world).
        dof_bone: ``(D,)`` index of the bone each hinge DOF belongs to (actuator i drives hinge i).
        dof_axes: ``(D, 3)`` hinge axes in the parent frame, MuJoCo coordinates.
        qpos_adr: ``(D,)`` qpos address of each hinge; the free root is qpos[0:7].
        dof_adr: ``(D,)`` qvel address of each hinge; the root is qvel[0:6].
        kp, kd: ``(D,)`` the servos' nominal gains.
        lower, upper: ``(D,)`` joint limits in radians.
        total_mass_kg: the model's mass.
    """

    model: mujoco.MjModel
    bones: tuple[str, ...]
    dof_bone: np.ndarray
    dof_axes: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    total_mass_kg: float

    def body_id(self, bone: str) -> int:
        if bone not in self.bones:
            raise ConfigError(f"Invalid bone name {bone!r}. Valid names: {list(self.bones)}")
        return self.bones.index(bone) + 1

    def geom_of(self, bone: str) -> int:
        """The id of ``bone``'s collision geom (its first; a foot's is its box sole)."""
        return int(np.flatnonzero(self.model.geom_bodyid == self.body_id(bone))[0])

    def dofs_of(self, bones: tuple[str, ...] | list[str]) -> np.ndarray:
        """Indices of the hinge DOFs of ``bones``."""
        wanted = {self.bones.index(b) for b in bones}
        return np.array([d for d, bone in enumerate(self.dof_bone.tolist()) if bone in wanted], dtype=np.int64)


def as_index(indices: np.ndarray) -> np.ndarray | slice:
    """``indices`` ``(N,)`` as a slice when they run consecutively (the DOFs of a limb, of the
    upper body): indexing by it is a view, several times cheaper per control tick than a copy."""
    n = len(indices)
    if n and np.array_equal(indices, np.arange(indices[0], indices[0] + n)):
        return slice(int(indices[0]), int(indices[0]) + n)
    return indices


def _mj(v: tuple[float, float, float] | np.ndarray) -> list[float]:
    return [float(x) for x in TO_MUJOCO @ np.asarray(v, dtype=np.float64)]


def _capsule_end(rig: Rig, bone: Bone) -> np.ndarray | None:
    children = [b for b in rig.bones if b.parent == bone.name]
    if bone.end_m is not None and not children:
        return np.asarray(bone.end_m)
    ends = [np.asarray(c.offset_m) for c in children if np.linalg.norm(c.offset_m) > 1e-6]
    return max(ends, key=lambda v: float(np.linalg.norm(v))) if ends else None


def _add_geom(rig: Rig, bone: Bone, body: mujoco.MjsBody, rgba: list[float]) -> None:
    shape = bone.shape
    where = f"rig {rig.name}: bones.{bone.name}.shape"
    if shape is None:
        raise ConfigError(f"{where}: every bone of a physical character needs a collision shape")
    common = dict(name=bone.name, mass=bone.mass_kg, friction=list(_FRICTION), rgba=rgba, solref=list(_SOLREF), solimp=list(_SOLIMP))
    if shape.type == "box":
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[abs(x) for x in _mj(shape.half_extents_m)], pos=_mj(shape.center_m), **common)
        return
    if shape.type == "head":
        tip = np.asarray(bone.end_m if bone.end_m is not None else (0.0, bone.length_m, 0.0))
        center = tip + np.array([0.0, 0.9 * shape.radius_m, 0.02])
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[shape.radius_m, 0, 0], pos=_mj(center), **common)
        return
    if bone.parent is None:  # the pelvis: across the two hip joints
        legs = [np.asarray(b.offset_m) for b in rig.bones if b.parent == bone.name and np.linalg.norm(b.offset_m) > 1e-6]
        if len(legs) < 2:
            raise ConfigError(f"{where}: the root capsule runs between the hip joints, but {bone.name} has fewer than two")
        start, end = legs[0] * np.array([1, 0, 0]) + np.array([0, legs[0][1], 0]), legs[1] * np.array([1, 0, 0]) + np.array([0, legs[1][1], 0])
    else:
        end_point = _capsule_end(rig, bone)
        if end_point is None:
            raise ConfigError(f"{where}: a capsule needs a child bone or an end_m tip to run to")
        direction = end_point / np.linalg.norm(end_point)
        start, end = direction * shape.radius_m * 0.5, end_point - direction * shape.radius_m * 0.5
        if np.linalg.norm(end - start) < 1e-3:
            start, end = np.zeros(3), end_point
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=_mj(start) + _mj(end), size=[shape.radius_m, 0, 0], **common)


def build_character(rig: Rig, *, timestep_s: float, ground_friction: float = 1.0,
                    decorate: Callable[[mujoco.MjSpec], None] | None = None) -> Character:
    """Compile ``rig`` into a MuJoCo model (discrete integrator, ground plane, servos).

    ``decorate`` may change the spec before it is compiled: the preview adds its floor texture,
    lights and offscreen buffer size. It must not add bodies or joints.

    Undecorated characters are compiled once per rig, step and friction (a batch's clips share
    them) and each call gets its own copy of the model: a run may change its model's gains and
    friction without touching another's. The index and gain arrays are shared, read-only.
    """
    if decorate is not None:
        return _compile(rig, timestep_s=timestep_s, ground_friction=ground_friction, decorate=decorate)
    compiled = _compiled(rig, timestep_s, ground_friction)
    return dataclasses.replace(compiled, model=copy.copy(compiled.model))


@functools.lru_cache(maxsize=8)
def _compiled(rig: Rig, timestep_s: float, ground_friction: float) -> Character:
    character = _compile(rig, timestep_s=timestep_s, ground_friction=ground_friction, decorate=None)
    for name in ("dof_bone", "dof_axes", "qpos_adr", "dof_adr", "kp", "kd", "lower", "upper"):
        getattr(character, name).setflags(write=False)
    return character


def _compile(rig: Rig, *, timestep_s: float, ground_friction: float, decorate: Callable[[mujoco.MjSpec], None] | None) -> Character:
    spec = mujoco.MjSpec()
    spec.modelname = f"mocap_{rig.name}"
    spec.option.timestep = timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    spec.option.noslip_iterations = _NOSLIP_ITERATIONS
    spec.option.gravity = [0.0, 0.0, -9.81]
    spec.compiler.degree = False
    ground = spec.worldbody.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1],
                                     friction=[ground_friction, 0.005, 0.0001], rgba=[0.6, 0.6, 0.55, 1])
    ground.margin = _GROUND_MARGIN_M
    # The ground's own contact parameters: MuJoCo mixes both geoms' (by default it would average
    # the bodies' with its defaults, a softer 0.02 s and 0.9-0.95).
    ground.solref = list(_SOLREF)
    ground.solimp = list(_SOLIMP)
    del ground
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1])
    bodies: dict[str, mujoco.MjsBody] = {}
    hinge_names: list[str] = []
    hinge_bones: list[int] = []
    axes: list[list[float]] = []
    limits: list[tuple[float, float]] = []
    for index, bone in enumerate(rig.bones):
        parent = spec.worldbody if bone.parent is None else bodies[bone.parent]
        # The root body sits at the world origin: its slides then hold its absolute position.
        body = parent.add_body(name=bone.name, pos=_mj(bone.offset_m) if bone.parent is not None else [0.0, 0.0, 0.0])
        bodies[bone.name] = body
        side = 0.35 if bone.name.startswith("left_") else (0.75 if bone.name.startswith("right_") else 0.55)
        _add_geom(rig, bone, body, [side, 0.55, 0.8, 1.0])
        if bone.joint == "free":
            # The root: three world-axis slides (so the root assist can be an implicit, capped
            # servo on them) and a ball joint. Its qpos is laid out as a free joint's: x y z, quat.
            for axis, letter in zip(np.eye(3), "xyz"):
                body.add_joint(name=f"{bone.name}:{letter}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(axis))
            body.add_joint(name=f"{bone.name}:rot", type=mujoco.mjtJoint.mjJNT_BALL)
            continue
        for i, dof in enumerate(bone.dofs):
            name = f"{bone.name}:{i}"
            body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_HINGE, axis=_mj(dof.axis), range=[dof.lower, dof.upper],
                           limited=mujoco.mjtLimited.mjLIMITED_TRUE, armature=_ARMATURE_MIN, damping=0.5)
            hinge_names.append(name)
            hinge_bones.append(index)
            axes.append(_mj(dof.axis))
            limits.append((dof.lower, dof.upper))
    for name in hinge_names:
        actuator = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_position(kp=1.0, kv=0.1)
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    root = rig.bones[0].name
    for letter in "xyz":  # the root assist: servos on the root slides, after the joint servos
        actuator = spec.add_actuator(name=f"assist:{letter}", target=f"{root}:{letter}", trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.set_to_position(kp=0.0, kv=0.0)
        actuator.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.forcerange = [-1.0, 1.0]
    for a, b in _excluded_pairs(rig):
        spec.add_exclude(bodyname1=a, bodyname2=b)
    if decorate is not None:
        decorate(spec)
    try:
        model = spec.compile()
    except ValueError as exc:
        raise ConfigError(f"rig {rig.name}: MuJoCo rejected the character: {' '.join(str(exc).split())}") from None

    qpos_adr = np.array([model.jnt_qposadr[model.joint(n).id] for n in hinge_names])
    dof_adr = np.array([model.jnt_dofadr[model.joint(n).id] for n in hinge_names])
    # Gains from each joint's effective inertia in the rest pose (diagonal of the mass matrix).
    data = mujoco.MjData(model)
    data.qpos[ROOT_POS] = _mj(rig.bones[0].offset_m)  # the rest pose, standing
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    inertia = np.diag(full)[dof_adr]
    kp = np.empty(len(hinge_names))
    kd = np.empty(len(hinge_names))
    for i, bone_index in enumerate(hinge_bones):
        bone = rig.bones[bone_index]
        if bone.control is None:
            raise ConfigError(f"rig {rig.name}: bones.{bone.name}.control: every jointed bone needs servo settings")
        kp[i] = bone.control.stiffness_nm_per_rad
        # Armature keeps the explicit stiffness stable: sqrt(kp / I) dt <= 1/2 for dt up to 5 ms.
        armature = max(_ARMATURE_MIN, 4.0 * kp[i] * _MAX_TIMESTEP**2 - inertia[i])
        model.dof_armature[dof_adr[i]] = armature
        kd[i] = 2.0 * bone.control.damping_ratio * math.sqrt(kp[i] * (inertia[i] + armature))
        model.actuator_forcelimited[i] = 1
        model.actuator_forcerange[i] = (-bone.control.torque_limit_nm, bone.control.torque_limit_nm)
    set_gains(model, kp, kd)
    return Character(
        model=model,
        bones=tuple(b.name for b in rig.bones),
        dof_bone=np.array(hinge_bones),
        dof_axes=np.array(axes),
        qpos_adr=qpos_adr,
        dof_adr=dof_adr,
        kp=kp,
        kd=kd,
        lower=np.array([lo for lo, _ in limits]),
        upper=np.array([hi for _, hi in limits]),
        total_mass_kg=float(model.body_subtreemass[1]),
    )


def _excluded_pairs(rig: Rig) -> list[tuple[str, str]]:
    """Body pairs that never collide: bones at most two joints apart (the parent filter covers
    one), and the arms against the pelvis and thighs they hang beside."""
    parent = {b.name: b.parent for b in rig.bones}

    def ancestors(name: str) -> list[str]:
        chain = [name]
        while parent[chain[-1]] is not None:
            chain.append(parent[chain[-1]])  # type: ignore[arg-type]
        return chain

    def distance(a: str, b: str) -> int:
        up_a, up_b = ancestors(a), ancestors(b)
        common = next(x for x in up_a if x in up_b)
        return up_a.index(common) + up_b.index(common)

    names = [b.name for b in rig.bones]
    arm = ("shoulder", "upper_arm", "lower_arm", "hand")
    near_arms = ("hip", "hip_to_torso", "torso", "left_upper_leg", "right_upper_leg")
    pairs = []
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            d = distance(a, b)
            if d == 2 or (d > 2 and ((a.endswith(arm) and b in near_arms) or (b.endswith(arm) and a in near_arms))):
                pairs.append((a, b))
    return pairs


def set_gains(model: mujoco.MjModel, kp: np.ndarray, kd: np.ndarray) -> None:
    """Set the joint servos' gains: force = kp (ctrl - q) - kd qdot (the first D actuators)."""
    model.actuator_gainprm[SERVOS, 0] = kp
    model.actuator_biasprm[SERVOS, 1] = -kp
    model.actuator_biasprm[SERVOS, 2] = -kd


def set_assist(model: mujoco.MjModel, kp: float, kd: float, max_horizontal_n: float, max_vertical_n: float) -> None:
    """Set the root assist's servos (the last three actuators: x, y, z), force capped per axis."""
    model.actuator_gainprm[ASSIST, 0] = kp
    model.actuator_biasprm[ASSIST, 1] = -kp
    model.actuator_biasprm[ASSIST, 2] = -kd
    model.actuator_forcerange[ASSIST_HORIZONTAL] = (-max_horizontal_n, max_horizontal_n)
    model.actuator_forcerange[ASSIST_VERTICAL] = (-max_vertical_n, max_vertical_n)
