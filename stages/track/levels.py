"""The paper's levels 1 and 2: which segments are taken physically, and the servos' gains for it.

Level 1: the upper body plays the reference, its servos ``upper_stiffness`` times stiffer. Level 2:
a perturbation hits a segment; while it or its aftermath makes the segment's joint velocities
deviate (v_d = |v_r - v_f| above ``settle_threshold``), that segment is PD-tracked with its
nominal gains, and the torso too when v_d exceeds ``torso_threshold``; after ``settle_s`` below the
settle threshold the segment returns to level 1. Level 3 (a fall) is :mod:`.falls`'.

Shapes: ``D`` hinge DOFs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Levels", "LevelState", "react"]


@dataclass(frozen=True, kw_only=True)
class Levels:
    torso_threshold: float = 2.0  # rad/s, v_d = |v_r - v_f| over the hit segment's joints
    settle_threshold: float = 0.4  # rad/s
    settle_s: float = 0.3
    upper_stiffness: float = 4.0  # gain multiplier of the level-1 upper body
    playback: bool = True  # set the level-1 upper body to the reference pose before each tick
    fall_stiffness: float = 0.5  # gain multiplier while tracking a falling reference
    rebrace_deg: float = 15.0  # trunk lean toward another direction that braces for it (0: never)
    fall_relax_after_s: float = 2.0  # time into a tracked fall after which the servos relax...
    fall_relax_to: float = 0.2  # ...over a second, to this multiple of the fall's gains


def react(active: dict[str, float], hit_now: set[str], torso_on: bool, qdot_ref: np.ndarray, qvel: np.ndarray, vadr: np.ndarray,
          segment_dofs: dict[str, np.ndarray], levels: Levels, t: float, peaks: dict[str, float]) -> bool:
    """Level 2 at time ``t``: update ``active`` (segment -> the time its deviation settled, -1
    while unsettled) from the segments ``hit_now`` and each active segment's joint-velocity
    deviation v_d = |v_r - v_f| (``qdot_ref`` ``(D,)``, ``qvel`` the state's); record each
    segment's largest v_d in ``peaks``. Returns whether the torso is tracked physically too (a
    v_d above the torso threshold, until every segment has settled)."""
    for name in hit_now:
        active[name] = -1.0
    for name in list(active):
        dofs = segment_dofs[name]
        v_d = float(np.linalg.norm(qdot_ref[dofs] - qvel[vadr[dofs]]))
        peaks[name] = max(peaks.get(name, 0.0), v_d)
        if v_d > levels.torso_threshold:
            torso_on = True
        if v_d > levels.settle_threshold or name in hit_now:
            active[name] = -1.0
        elif active[name] < 0:
            active[name] = t
        elif t - active[name] >= levels.settle_s:
            del active[name]
    return torso_on if active else False


class LevelState:
    """The level of one run, the segments level 2 takes physically, and the gains that go with them.

    ``upper``: the upper body's hinge DOFs (played back at level 1); ``segment_dofs``: each
    segment's hinge DOFs."""

    def __init__(self, levels: Levels, upper: np.ndarray, segment_dofs: dict[str, np.ndarray]) -> None:
        self.levels = levels
        self.upper = upper
        self.segment_dofs = segment_dofs
        self.level = 1
        self.active: dict[str, float] = {}  # segment -> time its deviation settled (-1 while unsettled)
        self.torso_on = False
        self.following = upper  # the upper body's DOFs that play the reference
        self._last: tuple[int, str | None, bool] | None = None

    def react(self, hit_now: set[str], qdot_ref: np.ndarray, qvel: np.ndarray, vadr: np.ndarray, t: float, peaks: dict[str, float]) -> None:
        """Levels 1 and 2 at time ``t``, from the segments ``hit_now`` and the deviations."""
        if hit_now or self.active:
            self.torso_on = react(self.active, hit_now, self.torso_on, qdot_ref, qvel, vadr, self.segment_dofs, self.levels, t, peaks)
        self.level = 2 if self.active else 1

    def changed(self) -> tuple[int, str | None, bool] | None:
        """The state (level, the active segments, the torso taken too) when it changed since the
        last call, else None: gains and playback change only then."""
        state = (self.level, ",".join(sorted(self.active)) if self.active else None, self.torso_on)
        if state == self._last:
            return None
        self._last = state
        return state

    def upper_gains(self, kp: np.ndarray, kd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gains ``(D,)`` for levels 1 and 2: the upper body's DOFs that follow the reference (not
        compliant, :attr:`following`) stiffer."""
        compliant: set[int] = set()
        for name in self.active:
            compliant.update(self.segment_dofs[name].tolist())
        if self.torso_on:
            compliant.update(self.segment_dofs["torso"].tolist())
        self.following = np.array([d for d in self.upper if d not in compliant], dtype=int)
        gain_kp, gain_kd = kp.copy(), kd.copy()
        gain_kp[self.following] *= self.levels.upper_stiffness
        gain_kd[self.following] *= self.levels.upper_stiffness
        return gain_kp, gain_kd
