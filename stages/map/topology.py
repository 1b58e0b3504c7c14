"""Mapping by shape when no preset names the joints (unnamed glTF joints, unknown conventions).

From one standing pose of the clip (:func:`~.reference.standing_frame`; the zero pose only when
there is no motion to take one from): the hips are the joint where one chain goes up and two go
down (the legs may hang from a pelvis joint below it: Character Creator's do); the up chain (the
spine) ends where it splits into a neck going up and two arms going sideways; a leg's thigh starts
where its chain turns downward, the knee sits about half-way down and the ankle near the floor; an
arm's clavicle is a short first link, the elbow 40 % and the wrist 78 % along it. Helper joints
(twist, roll, share, corrective: :func:`~.names.is_helper`) are never a chain's line, a knee, an
elbow, an ankle or a wrist. Left and right come from the side each chain lies on relative to the
way the character faces (its knees, else its toes), never from the names.

Anything else is refused as not a humanoid, naming every part that is missing (no knee, one arm,
a spine that runs forward ...).
"""

from __future__ import annotations

import numpy as np

from mocap.pipeline.errors import StageError
from mocap.pipeline.kinematics import end_site_positions, rest_pose
from mocap.pipeline.skeleton import Skeleton

from .mapping import Mapping, finish
from .names import is_helper

__all__ = ["map_by_topology", "rest_points", "NotHumanoid"]


class NotHumanoid(StageError):
    """A skeleton that is not a humanoid; ``problems`` lists what is missing or wrong."""

    def __init__(self, problems: list[str], hint: str = "") -> None:
        self.problems = problems
        self.hint = hint
        super().__init__(f"map: not a humanoid skeleton: {'; '.join(problems)}{hint}; set stages.map.mapping_file to map it by hand")

    def with_hint(self, hint: str) -> NotHumanoid:
        return NotHumanoid(self.problems, hint)


def rest_points(skeleton: Skeleton) -> np.ndarray:
    """Rest-pose world positions ``(J + E, 3)`` of the joints then the end sites."""
    pos, rot = rest_pose(skeleton)
    return np.concatenate((pos, end_site_positions(skeleton, pos, rot)), axis=0)


class _Shape:
    """The skeleton's tree in one pose, with helpers set aside."""

    def __init__(self, skeleton: Skeleton, points: np.ndarray) -> None:
        self.skeleton = skeleton
        self.points = points
        self.height = float(np.ptp(points[:, 1]))
        self.helper = [is_helper(n) for n in skeleton.names]

    def children(self, joint: int) -> list[int]:
        """The joint's children that carry the body on (helpers left out, unless all are)."""
        kids = self.skeleton.children(joint)
        real = [c for c in kids if not self.helper[c]]
        return real or list(kids)

    def subtree(self, joint: int) -> list[int]:
        out, stack = [], [joint]
        while stack:
            j = stack.pop()
            out.append(j)
            stack.extend(self.skeleton.children(j))
        return out

    def tip(self, joint: int) -> int:
        """The point a chain ends at: the joint's end site, or the joint."""
        sites = [self.skeleton.num_joints + i for i, p in enumerate(self.skeleton.end_site_parents) if p == joint]
        return sites[0] if sites else joint

    def line(self, joint: int) -> list[int]:
        """The longest path of joints from ``joint`` down its subtree, helpers left out."""
        best: tuple[float, list[int]] = (0.0, [joint])
        points = self.points

        def walk(j: int, path: list[int], length: float) -> None:
            nonlocal best
            kids = self.children(j)
            if not kids:
                total = length + float(np.linalg.norm(points[self.tip(j)] - points[j]))
                if total > best[0]:
                    best = (total, path)
            for c in kids:
                walk(c, path + [c], length + float(np.linalg.norm(points[c] - points[j])))

        walk(joint, [joint], 0.0)
        return best[1]

    def length(self, line: list[int]) -> float:
        return sum(float(np.linalg.norm(self.points[b] - self.points[a])) for a, b in zip(line, line[1:]))

    def reach_down(self, joint: int, below: float) -> float:
        """How far below height ``below`` the joint's subtree reaches."""
        sub = self.subtree(joint)
        return below - float(self.points[sub + [self.tip(j) for j in sub], 1].min())

    def reach_up(self, joint: int, above: float) -> float:
        sub = self.subtree(joint)
        return float(self.points[sub + [self.tip(j) for j in sub], 1].max()) - above


def _heading(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] >= 0 else "-") + "XYZ"[k]


def _find_hips(shape: _Shape) -> tuple[int, list[int], int, list[int]] | None:
    """The hips, their two leg roots, the spine's root, and the joints between the hips and the
    legs (a pelvis); None when no joint has two legs going down and a chain going up."""
    h = shape.height
    for j in range(shape.skeleton.num_joints):
        y0 = float(shape.points[j, 1])

        def down(c: int, y0: float = y0) -> bool:
            return shape.reach_down(c, y0) > 0.3 * h and shape.reach_up(c, y0) < 0.1 * h

        branches: list[tuple[int, int | None]] = [(c, None) for c in shape.children(j)]
        for c, _ in list(branches):  # legs that hang from a pelvis joint below the hips
            legs = [k for k in shape.children(c) if down(k)]
            if len(legs) >= 2 and shape.reach_up(c, y0) < 0.1 * h:
                branches.remove((c, None))
                branches.extend((k, c) for k in legs)
        downs = [(c, via) for c, via in branches if down(c)]
        ups = [c for c, _ in branches if shape.reach_up(c, y0) > 0.15 * h]
        if len(downs) >= 2 and ups:
            downs.sort(key=lambda b: float(shape.points[shape.line(b[0]), 1].min()))
            pair = downs[:2]
            spine = max(ups, key=lambda c: shape.reach_up(c, y0))
            return j, [c for c, _ in pair], spine, sorted({via for _, via in pair if via is not None})
    return None


def map_by_topology(skeleton: Skeleton, points: np.ndarray | None = None, frames: np.ndarray | None = None) -> Mapping:
    """A mapping from the skeleton's shape in a standing pose ``points`` ``(P, 3)`` (joints then end
    sites; default: the zero pose), or :class:`NotHumanoid` saying what is missing. ``frames``
    ``(F, P, 3)``: the whole clip, from which the way the knees bend (the facing, and so the sides)
    is taken over every frame rather than one."""
    points = rest_points(skeleton) if points is None else points
    frames = points[None] if frames is None else frames
    shape = _Shape(skeleton, points)
    if skeleton.num_joints < 10 or shape.height <= 0:
        raise NotHumanoid([f"{skeleton.num_joints} joints; a humanoid needs at least 10 (hips, spine, head, two arms, two legs)"])
    found = _find_hips(shape)
    if found is None:
        raise NotHumanoid(["no joint has a spine going up and two legs going down"])
    hip, leg_roots, spine_root, pelvis = found
    problems: list[str] = []

    # The spine: up from the hips to where it splits into a neck and two arms.
    chest, spine, at = None, [spine_root], spine_root
    while True:
        kids = shape.children(at)
        if len(kids) >= 3:
            chest = at
            break
        if not kids:
            break
        at = max(kids, key=lambda c: shape.reach_up(c, float(points[at, 1])))
        spine.append(at)
    if chest is None:  # a neck and one arm only?
        chest = next((j for j in reversed(spine) if len(shape.children(j)) == 2), None)
        spine = spine if chest is None else spine[: spine.index(chest) + 1]
    rise = points[chest if chest is not None else spine[-1]] - points[hip]
    if rise[1] < 0.05 * shape.height or rise[1] < 0.7 * float(np.linalg.norm(rise)):
        raise NotHumanoid([f"the spine runs {_heading(rise)} from the hips, not up (a four-legged animal?)"])
    arms: list[list[int]] = []
    neck: list[int] = []
    if chest is None:
        problems.append("the chain above the hips never splits into a neck and two arms")
    else:
        branch = [shape.line(c) for c in shape.children(chest)]
        neck = max(branch, key=lambda line: shape.reach_up(line[0], float(points[chest, 1])))
        others = sorted((b for b in branch if b is not neck), key=lambda line: -shape.length(line) - float(np.linalg.norm(points[shape.tip(line[-1])] - points[line[-1]])))
        arms = [a for a in others if shape.length(a) + float(np.linalg.norm(points[shape.tip(a[-1])] - points[a[-1]])) >= 0.2 * shape.height][:2]
        if len(arms) < 2:
            problems.append("one arm chain only (a chain of at least a fifth of the height beside the neck)" if arms else "no arm chains beside the neck")

    legs = [_leg(shape, shape.line(root)) for root in leg_roots]
    problems.extend(sorted({p for leg in legs for p in leg[1]}))
    arm_parts = [_arm(shape, line) for line in arms]
    problems.extend(sorted({p for arm in arm_parts for p in arm[1]}))
    if problems:
        raise NotHumanoid(problems)
    leg_parts = [leg[0] for leg in legs]
    arm_chains = [arm[0] for arm in arm_parts]
    assert chest is not None  # problems would say otherwise

    # Sides from where the chains start: the two thighs' roots lie either side of the hips whatever
    # the legs do (a walk's stride spreads the rest of them front to back). Facing, over the whole
    # clip: the way the knees bend (a knee comes forward of the line from its hip to its ankle;
    # knees never bend backwards), else the way the toes point (CesiumMan's toe joints point
    # backwards through most of its walk); left = up x forward.
    up = np.array([0.0, 1.0, 0.0])
    starts = [p[0][0] for p in leg_parts]
    flat = np.array([1.0, 0.0, 1.0])
    across = (frames[:, starts[0]] - frames[:, starts[1]]) * flat  # (F, 3)
    knees = sum(frames[:, p[1][0]] - 0.5 * (frames[:, p[0][0]] + frames[:, p[2][0]]) for p in leg_parts) * flat
    votes = np.sum(np.cross(up, knees) * across, axis=-1)  # > 0: the first leg is on the left
    if np.abs(votes).sum() < 1e-6 * len(frames):  # straight legs throughout: the toes
        toes = sum(frames[:, shape.tip(p[2][-1])] - frames[:, p[2][0]] for p in leg_parts) * flat
        votes = np.sum(np.cross(up, toes) * across, axis=-1)
    first_left = float(votes.sum()) >= 0.0 if np.abs(votes).sum() > 1e-9 else bool(points[starts[0], 0] >= points[starts[1], 0])
    leg_order = [0, 1] if first_left else [1, 0]
    # The arm whose joints lie on the first leg's side is on its side too (an arm's first joint may
    # sit on the chest itself: CMU's shoulders do).
    side_line = points[starts[0]] - points[starts[1]]
    arm_order = sorted(range(2), key=lambda i: -float((points[arms[i]].mean(axis=0) - points[chest]) @ side_line) * (1 if first_left else -1))

    chains: dict[str, tuple[int, ...]] = {"hip": (hip,)}
    above = [j for j in spine if j != chest] + [chest]
    y0, y1 = points[hip, 1], points[chest, 1]
    split = [j for j in above if points[j, 1] - y0 >= 0.2 * (y1 - y0)]
    torso_start = split[0] if split else chest
    chains["hip_to_torso"] = tuple(j for j in above if j != torso_start and above.index(j) < above.index(torso_start))
    chains["torso"] = tuple(above[above.index(torso_start) :])
    chains["neck"] = tuple(neck)
    for side, i in zip(("left", "right"), arm_order):
        clav, upper, lower, hand = arm_chains[i]
        chains[f"{side}_shoulder"], chains[f"{side}_upper_arm"], chains[f"{side}_lower_arm"], chains[f"{side}_hand"] = clav, upper, lower, hand
    passing: set[int] = set(pelvis)
    for side, i in zip(("left", "right"), leg_order):
        thigh, shin, foot, skipped = leg_parts[i]
        chains[f"{side}_upper_leg"], chains[f"{side}_lower_leg"], chains[f"{side}_foot"] = thigh, shin, foot
        passing.update(skipped)
    sides_found = 14 + sum(1 for b in ("left_shoulder", "right_shoulder") if chains[b])
    return finish("topology", 0.6 * sides_found / 16, chains, skeleton, passing=passing)


_Leg = tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...], list[int]]
_Arm = tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...], tuple[int, ...]]


def _leg(shape: _Shape, line: list[int]) -> tuple[_Leg, list[str]]:
    """A leg's thigh, shin and foot chains and the joints above its thigh, from its line; or the
    problems that make it no leg. The thigh starts where the line turns down, the knee is the joint
    nearest half-way to the floor, the ankle the first below it near the floor."""
    points, h = shape.points, shape.height
    floor = float(points[:, 1].min())

    def turns_down(k: int) -> bool:
        d = points[line[k + 1]] - points[line[k]]
        n = float(np.linalg.norm(d))
        return n > 0.15 * h and d[1] < -0.5 * n

    top = next((k for k in range(len(line) - 1) if turns_down(k)), 0)
    thigh = line[top]
    y_hip = points[thigh, 1]
    drop = max(y_hip - floor, 1e-9)
    below = [j for j in line[top + 1 :] if not shape.helper[j]]
    ground = next((i for i, j in enumerate(below) if points[j, 1] < floor + 0.3 * drop), len(below) - 1)
    # A knee is a joint between a quarter and three quarters of the way down to the floor.
    knees = [j for j in below[:ground] if 0.25 < (y_hip - points[j, 1]) / drop < 0.75]
    if not knees or ground >= len(below):
        joints = 1 + min(ground + 1, len(below))
        return ((), (), (), []), [f"legs have {joints} joint{'s' if joints > 1 else ''} from hip to foot (no knee)"]
    knee = min(knees, key=lambda j: abs(points[j, 1] - 0.5 * (y_hip + floor)))
    after = below[below.index(knee) + 1 :]
    ankle = next((j for j in after if points[j, 1] < floor + 0.3 * drop), after[0])
    i_k, i_a = line.index(knee), line.index(ankle)
    return (tuple(line[top:i_k]), tuple(line[i_k:i_a]), tuple(line[i_a:]), line[:top]), []


def _arm(shape: _Shape, line: list[int]) -> tuple[_Arm, list[str]]:
    """An arm's clavicle, upper arm, forearm and hand chains from its line, or the problems that
    make it no arm: a clavicle is a short first link (under 40 % of the rest), the elbow the joint
    nearest 40 % along, the wrist the one nearest 78 %."""
    points = shape.points
    reach = [0.0]
    for a, b in zip(line, line[1:]):
        reach.append(reach[-1] + float(np.linalg.norm(points[b] - points[a])))
    total = reach[-1] + float(np.linalg.norm(points[shape.tip(line[-1])] - points[line[-1]]))
    clavicle = len(line) > 2 and reach[1] < 0.4 * (total - reach[1])
    s = 1 if clavicle else 0
    base = reach[s]
    span = max(total - base, 1e-9)
    joints = [k for k in range(s + 1, len(line)) if not shape.helper[line[k]]]
    # An elbow is a joint between a fifth and two thirds of the way along, with a joint after it.
    elbows = [k for k in joints[:-1] if 0.2 < (reach[k] - base) / span < 0.67]
    if not elbows:
        count = 1 + (len(joints) if len(joints) < 2 else 1)
        return ((), (), (), ()), [f"arms have {count} joint{'s' if count > 1 else ''} from shoulder to hand (no elbow)"]
    elbow = min(elbows, key=lambda k: abs(reach[k] - base - 0.40 * span))
    wrist = min((k for k in joints if k > elbow), key=lambda k: abs(reach[k] - base - 0.78 * span))
    return (tuple(line[:s]), tuple(line[s:elbow]), tuple(line[elbow:wrist]), (line[wrist],)), []
