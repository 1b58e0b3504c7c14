"""The level-1 upper body's kinematic playback, which conserves the body's momentum.

The upper body's joints that follow the reference are set to its pose and velocity before each
tick. Setting joint velocities directly would push the body along (on the 09_11 run the arms'
playback braked the whole body from 3.5 to 0.7 m/s in mid-air), so the root's linear velocity
takes up the change of the centre of mass's velocity the playback makes (``mj_jacSubtreeCom``).
Only the linear part: the orientation assist already steers the pelvis, and taking up the angular
part too made the pelvis track worse on real walks.

Shapes: ``T`` control ticks, ``P`` the DOFs played back.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

from .body import Character
from .reference import Reference

__all__ = ["Playback"]


@njit(cache=True, nogil=True)
def _play(jac_com: np.ndarray, q_adr: np.ndarray, v_adr: np.ndarray, q: np.ndarray, qdot: np.ndarray, qpos: np.ndarray, qvel: np.ndarray) -> None:  # pragma: no cover - compiled
    """Set ``qpos[q_adr]`` to ``q`` and ``qvel[v_adr]`` to ``qdot`` ``(P,)``, the root's linear
    velocity ``qvel[0:3]`` taking up the change of the centre of mass's velocity (``jac_com``
    ``(3, nv)``, whose root-slide block is the identity)."""
    for j in range(v_adr.shape[0]):
        v = v_adr[j]
        change = qdot[j] - qvel[v]
        for i in range(3):
            qvel[i] -= jac_com[i, v] * change
        qvel[v] = qdot[j]
        qpos[q_adr[j]] = q[j]


class Playback:
    """The playback of one run; :meth:`follow` chooses the DOFs, :meth:`apply` sets them."""

    def __init__(self, character: Character, reference: Reference) -> None:
        self._character, self._reference = character, reference
        self._hip = character.body_id("hip")
        self._jac_com = np.zeros((3, character.model.nv))  # d(centre of mass)/d(qvel); its root-slide block is the identity
        self._q_adr = self._v_adr = np.zeros(0, dtype=np.int64)
        self._q = self._qdot = np.zeros((reference.ticks, 0))

    def follow(self, dofs: np.ndarray) -> None:
        """Play back the hinge DOFs ``dofs`` from now on."""
        c, r = self._character, self._reference
        self._q_adr = np.ascontiguousarray(c.qpos_adr[dofs], dtype=np.int64)
        self._v_adr = np.ascontiguousarray(c.dof_adr[dofs], dtype=np.int64)
        self._q, self._qdot = np.ascontiguousarray(r.q[:, dofs]), np.ascontiguousarray(r.qdot[:, dofs])

    def apply(self, model: mujoco.MjModel, data: mujoco.MjData, tick: int) -> None:
        """Set the followed joints to the reference's pose and velocity at ``tick``."""
        mujoco.mj_jacSubtreeCom(model, data, self._jac_com, self._hip)
        _play(self._jac_com, self._q_adr, self._v_adr, self._q[tick], self._qdot[tick], data.qpos, data.qvel)
