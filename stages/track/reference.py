"""Reference trajectories: a rig motion as MuJoCo joint targets at the control rate.

Each bone's local rotation is expressed in MuJoCo's frame and split into the angles of its hinges:
a ball joint by an Euler decomposition in its axes' order (signs of "-x" axes folded in), a
universal joint the same with its missing axis dropped, a hinge by the twist about its axis.
Angles are clamped to the joint limits. Velocities and accelerations use the paper's finite
differences: qdot[n] = (q[n] - q[n-1]) / dt, qddot[n] = (q[n+1] - 2 q[n] + q[n-1]) / dt^2.

The velocities (the hinges' and the root's) are then low-passed at :data:`VELOCITY_CUTOFF_HZ`
(a second-order Butterworth run forward and backward: no lag). Differentiated, a capture's
marker jitter and the resampling to the control rate are velocities that no body has (0.12 m/s
of jitter at the pelvis of the CMU 02_01 walk); fed to the servos' velocity targets and to the
root assist's damping they shook the simulated body, whose pelvis followed them (the assist's
mean force on that walk: 0.43 of body weight with them, 0.35 without). The angles themselves
are not filtered: the servos still track every pose.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from mocap.pipeline import rotations as rot
from mocap.pipeline.errors import StageError
from mocap.pipeline.joints import split_angles
from mocap.pipeline.motion import Motion

from .body import ROOT_POS, ROOT_QUAT, TO_MUJOCO, Character, rotations_to_mujoco
from .kinematics import frames

#: Joint speed (rad/s) above which a reference's hinge is taken to jump rather than move: faster
#: than a boxer's elbow (about 25 rad/s) with room to spare.
MAX_JOINT_SPEED_RAD_S = 40.0
#: Cutoff (Hz) of the low-pass on the reference's velocities: the cutoff gait analysis uses for
#: marker data (4 to 6 Hz). Over the corpus, 3 to 6 Hz tracked better than 8 to 16 Hz; at 4 and
#: 6 Hz the demo walk took 40 N s pushes less well.
VELOCITY_CUTOFF_HZ = 5.0

__all__ = ["MAX_JOINT_SPEED_RAD_S", "VELOCITY_CUTOFF_HZ", "Reference", "body_positions", "build_reference", "frame_targets", "joint_angles", "model_states"]


@dataclass(frozen=True)
class Reference:
    """Targets at the control rate, ``T`` ticks of ``dt`` seconds.

    Attributes:
        dt: control period in seconds.
        q: ``(T, D)`` hinge angles (radians), clamped to the limits.
        qdot: ``(T, D)`` finite-difference velocities, low-passed.
        qddot: ``(T, D)`` finite-difference accelerations.
        root_pos: ``(T, 3)`` root position, MuJoCo frame.
        root_quat: ``(T, 4)`` root orientation (w, x, y, z), MuJoCo frame.
        root_vel: ``(T, 3)`` root linear velocity, low-passed.
        clamped: ``(D,)`` number of ticks each hinge's reference was outside its limits.
        jumps: ``(D,)`` number of ticks each hinge's reference turned faster than
            :data:`MAX_JOINT_SPEED_RAD_S` (a jump in the motion); its ``qdot`` is capped there.
        body_pos: ``(T, B, 3)`` world positions of the bone bodies' origins on the reference.
        com_acc: ``(T, 3)`` the acceleration of the reference's centre of mass (m/s^2), from
            second differences low-passed like the velocities.
        body_quat: ``(T, B, 4)`` world orientations of the bone bodies on the reference (w, x, y, z).
    """

    dt: float
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    root_pos: np.ndarray
    root_quat: np.ndarray
    root_vel: np.ndarray
    clamped: np.ndarray
    jumps: np.ndarray
    body_pos: np.ndarray
    com_acc: np.ndarray
    body_quat: np.ndarray

    @property
    def ticks(self) -> int:
        return int(self.q.shape[0])

    @functools.cached_property
    def root_pos_rows(self) -> list[list[float]]:
        """:attr:`root_pos` as Python floats, a row per tick: what the control loop's per-tick
        arithmetic reads (a NumPy row costs more to take than its three numbers to use)."""
        return list(self.root_pos.tolist())

    @functools.cached_property
    def root_vel_rows(self) -> list[list[float]]:
        """:attr:`root_vel` as Python floats, a row per tick."""
        return list(self.root_vel.tolist())


def low_passed(values: np.ndarray, rate_hz: float, cutoff_hz: float = VELOCITY_CUTOFF_HZ) -> np.ndarray:
    """``values`` ``(T, ...)`` sampled at ``rate_hz`` without their content above ``cutoff_hz``
    (zero phase); unchanged when too short to filter or when the cutoff is above Nyquist."""
    if cutoff_hz >= 0.5 * rate_hz or len(values) <= 12:
        return values
    b, a = _butterworth(cutoff_hz / (0.5 * rate_hz))
    return np.asarray(filtfilt(b, a, values, axis=0))


@functools.lru_cache(maxsize=8)
def _butterworth(cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """The second-order low-pass's coefficients for ``cutoff`` (a fraction of Nyquist)."""
    b, a = butter(2, cutoff)
    return np.asarray(b), np.asarray(a)


def model_states(character: Character, root_pos: np.ndarray, root_quat: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``(T, nq)`` states of ``character`` from root positions ``(T, 3)``, root orientations
    ``(T, 4)`` and hinge angles ``(T, D)`` (MuJoCo frame; the root's qpos is laid out as a free
    joint's)."""
    qpos = np.zeros((np.shape(angles)[0], character.model.nq))
    qpos[:, ROOT_POS], qpos[:, ROOT_QUAT], qpos[:, character.qpos_adr] = root_pos, root_quat, angles
    return qpos


def body_positions(character: Character, qpos: np.ndarray) -> np.ndarray:
    """World positions ``(T, B, 3)`` of the bone bodies' origins (MuJoCo frame) for states ``qpos``."""
    return _positions(character, qpos)[0]


def _positions(character: Character, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The bone bodies' origins ``(T, B, 3)``, the centre of mass ``(T, 3)`` and the bodies'
    orientations ``(T, B, 4)`` for states ``qpos``."""
    model = character.model
    origins, centres, rotations = frames(model, qpos)
    mass = model.body_mass[1:]
    return origins, np.einsum("tbk,b->tk", centres, mass / float(mass.sum())), rotations


def joint_angles(character: Character, local_quat_mj: np.ndarray) -> np.ndarray:
    """Hinge angles ``(F, D)`` from MuJoCo-frame local rotations ``(F, B, 4)`` of the bones."""
    return split_angles(local_quat_mj, character.dof_bone, character.dof_axes)


def frame_targets(motion: Motion, character: Character) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``motion``'s frames in the model's terms, not resampled nor clamped: hinge angles
    ``(F, D)``, root positions ``(F, 3)`` and root orientations ``(F, 4)`` (MuJoCo frame)."""
    local = rotations_to_mujoco(motion.local_rotations_quat_wxyz)
    return joint_angles(character, local), motion.root_translation_m @ TO_MUJOCO.T, local[:, 0]


def build_reference(motion: Motion, character: Character, control_rate_hz: float) -> Reference:
    """Targets for ``motion`` (on the rig skeleton) at ``control_rate_hz``."""
    if tuple(motion.skeleton.names) != character.bones:
        raise StageError(
            f"track: expected a motion on the 18-bone rig (bones {list(character.bones)[:3]}...), got joints "
            f"{list(motion.skeleton.names)[:3]}...; put a map stage before track"
        )
    angles, root_pos, root_quat = frame_targets(motion, character)
    # Resample to the control rate: linear in angles and position, normalised lerp in orientation.
    frame_dt = float(motion.frame_time_s)
    times = np.arange(motion.num_frames) * frame_dt
    dt = 1.0 / control_rate_hz
    ticks = int(np.floor(times[-1] / dt + 1e-9)) + 1
    t = np.arange(ticks) * dt
    index = np.clip(np.searchsorted(times, t, side="right") - 1, 0, motion.num_frames - 2) if motion.num_frames > 1 else np.zeros(ticks, dtype=int)
    if motion.num_frames > 1:
        u = ((t - times[index]) / frame_dt)[:, None]
        q = angles[index] * (1 - u) + angles[index + 1] * u
        pos = root_pos[index] * (1 - u) + root_pos[index + 1] * u
        a, b = root_quat[index], root_quat[index + 1]
        b = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
        quat = rot.normalize(a * (1 - u) + b * u)
    else:
        q, pos, quat = angles[index], root_pos[index], root_quat[index]
    slack = 1e-6  # a reference already clamped (by the map stage) sits on its limits up to rounding
    clamped = np.sum((q < character.lower - slack) | (q > character.upper + slack), axis=0)
    q = np.clip(q, character.lower, character.upper)
    qdot = np.zeros_like(q)
    qdot[1:] = (q[1:] - q[:-1]) / dt
    # A jump in the motion (a joint that turns half a turn in a frame) is not a movement to play
    # back at its speed: the servos' velocity targets and the level-1 playback, whose momentum the
    # root takes up, would throw the body. Its speed is capped; the pose still follows.
    jumps = np.sum(np.abs(qdot) > MAX_JOINT_SPEED_RAD_S, axis=0)
    np.clip(qdot, -MAX_JOINT_SPEED_RAD_S, MAX_JOINT_SPEED_RAD_S, out=qdot)
    qddot = np.zeros_like(q)
    qddot[1:-1] = (q[2:] - 2 * q[1:-1] + q[:-2]) / (dt * dt)
    vel = np.zeros_like(pos)
    vel[1:] = (pos[1:] - pos[:-1]) / dt
    if ticks > 1:
        qdot[0], vel[0] = qdot[1], vel[1]
    body_pos, com, body_quat = _positions(character, model_states(character, pos, quat, q))
    com_acc = np.zeros_like(com)
    if ticks > 2:  # the centre of mass's acceleration, low-passed as the velocities are
        com_acc[1:-1] = (com[2:] - 2 * com[1:-1] + com[:-2]) / (dt * dt)
    # One filter over the columns of all three: each column is filtered on its own either way.
    filtered = low_passed(np.concatenate([qdot, vel, com_acc], axis=1), control_rate_hz)
    joints = q.shape[1]
    qdot = np.clip(filtered[:, :joints], -MAX_JOINT_SPEED_RAD_S, MAX_JOINT_SPEED_RAD_S)
    vel, com_acc = np.ascontiguousarray(filtered[:, joints:joints + 3]), np.ascontiguousarray(filtered[:, joints + 3:])
    return Reference(dt=dt, q=q, qdot=qdot, qddot=qddot, root_pos=pos, root_quat=quat, root_vel=vel, clamped=clamped, jumps=jumps,
                     body_pos=body_pos, body_quat=body_quat, com_acc=com_acc)
