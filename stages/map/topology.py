"""Mapping by shape when no preset names the joints (unnamed glTF joints, unknown conventions).

From the rest pose alone: the hips are the joint where one chain goes up and two go down; the up
chain (the spine) ends where it splits into a neck going up and two arms going sideways; a leg's
thigh starts where its chain turns downward, the knee sits about half-way down and the ankle near
the floor; an arm's clavicle is a short first link. Left and right come from the side each chain
lies on relative to the way the character faces (its toes, else +Z), never from the names.
Anything else is refused as not a humanoid, with the reason.
"""

from __future__ import annotations

import numpy as np

from mocap.pipeline.errors import StageError
from mocap.pipeline.kinematics import end_site_positions, rest_pose
from mocap.pipeline.skeleton import Skeleton

from .mapping import Mapping, finish

__all__ = ["map_by_topology", "rest_points"]


def rest_points(skeleton: Skeleton) -> np.ndarray:
    """Rest-pose world positions ``(J + E, 3)`` of the joints then the end sites."""
    pos, rot = rest_pose(skeleton)
    return np.concatenate((pos, end_site_positions(skeleton, pos, rot)), axis=0)


def _subtree(skeleton: Skeleton, joint: int) -> list[int]:
    out, stack = [], [joint]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(skeleton.children(j))
    return out


def _line(skeleton: Skeleton, points: np.ndarray, joint: int) -> list[int]:
    """The longest path of joints from ``joint`` down its subtree (by rest length)."""
    best: tuple[float, list[int]] = (0.0, [joint])

    def walk(j: int, path: list[int], length: float) -> None:
        nonlocal best
        kids = skeleton.children(j)
        if not kids:
            tip = [skeleton.num_joints + i for i, p in enumerate(skeleton.end_site_parents) if p == j]
            extra = float(np.linalg.norm(points[tip[0]] - points[j])) if tip else 0.0
            if length + extra > best[0]:
                best = (length + extra, path)
        for c in kids:
            walk(c, path + [c], length + float(np.linalg.norm(points[c] - points[j])))

    walk(joint, [joint], 0.0)
    return best[1]


def _tip_point(skeleton: Skeleton, points: np.ndarray, joint: int) -> np.ndarray:
    tip = [skeleton.num_joints + i for i, p in enumerate(skeleton.end_site_parents) if p == joint]
    return points[tip[0]] if tip else points[joint]


def _heading(v: np.ndarray) -> str:
    k = int(np.argmax(np.abs(v)))
    return ("+" if v[k] >= 0 else "-") + "XYZ"[k]


def _refuse(why: str) -> StageError:
    return StageError(f"map: not a humanoid skeleton: {why}; set stages.map.mapping_file to map it by hand")


def map_by_topology(skeleton: Skeleton) -> Mapping:
    """A mapping from the skeleton's shape, or a :class:`StageError` saying why it is not a humanoid."""
    points = rest_points(skeleton)
    height = float(np.ptp(points[:, 1]))
    if skeleton.num_joints < 10 or height <= 0:
        raise _refuse(f"{skeleton.num_joints} joints; a humanoid needs at least 10 (hips, spine, head, two arms, two legs)")
    up = np.array([0.0, 1.0, 0.0])

    def direction(a: int, b_point: np.ndarray) -> np.ndarray:
        d = b_point - points[a]
        n = float(np.linalg.norm(d))
        return d / n if n > 1e-9 else d

    def extent(joint: int) -> tuple[float, float, float]:
        """How far the subtree of ``joint`` reaches above and below it, and its path length."""
        sub = _subtree(skeleton, joint)
        tips = [skeleton.num_joints + i for i, p in enumerate(skeleton.end_site_parents) if p in sub]
        ys = points[sub + tips, 1] - points[joint, 1]
        line = _line(skeleton, points, joint)
        length = sum(float(np.linalg.norm(points[b] - points[a])) for a, b in zip(line, line[1:]))
        return float(ys.max()), float(-ys.min()), length

    hips = None
    for j in range(skeleton.num_joints):
        kids = skeleton.children(j)
        if len(kids) < 3:
            continue
        reach = [extent(c) for c in kids]
        y0 = points[j, 1]
        downs = [i for i, c in enumerate(kids) if y0 - points[_subtree(skeleton, c), 1].min() > 0.3 * height and reach[i][0] + points[c, 1] - y0 < 0.1 * height]
        ups = [i for i, c in enumerate(kids) if points[_subtree(skeleton, c), 1].max() - y0 > 0.15 * height]
        if len(downs) >= 2 and ups:
            hips = (j, kids, downs, ups)
            break
    if hips is None:
        raise _refuse("no joint has a spine going up and two legs going down")
    hip, kids, downs, ups = hips
    lines = {i: _line(skeleton, points, kids[i]) for i in downs}
    legs = sorted(downs, key=lambda i: float(points[lines[i], 1].min()))[:2]
    spine_root = kids[max(ups, key=lambda i: float(points[_subtree(skeleton, kids[i]), 1].max()))]

    # Follow the spine up to where it splits into a neck and two arms.
    chest, spine = None, [spine_root]
    at = spine_root
    while True:
        kids_at = skeleton.children(at)
        if len(kids_at) >= 3:
            chest = at
            break
        if not kids_at:
            break
        at = max(kids_at, key=lambda c: len(_subtree(skeleton, c)))
        spine.append(at)
    if chest is None:
        raise _refuse("the chain above the hips never splits into a neck and two arms")
    rise = points[chest] - points[hip]
    if rise[1] < 0.05 * height or rise[1] < 0.7 * float(np.linalg.norm(rise)):
        raise _refuse(f"the spine runs {_heading(rise)} from the hips, not up (a four-legged animal?)")
    branch = [(c, _line(skeleton, points, c)) for c in skeleton.children(chest)]
    neck = max(branch, key=lambda b: float(points[_subtree(skeleton, b[0]), 1].max()))
    others = [b for b in branch if b is not neck]
    arms = sorted(others, key=lambda b: -extent(b[0])[2])[:2]
    if len(arms) < 2 or min(extent(a[0])[2] for a in arms) < 0.2 * height:
        raise _refuse("the chest has no two arms (chains of at least a fifth of the height) beside the neck")

    # Legs: thigh where the chain turns down, knee half-way, ankle near the floor.
    floor = float(points[:, 1].min())

    def leg(line: list[int]) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...], list[int]]:
        top = next(
            (
                k
                for k in range(len(line) - 1)
                if direction(line[k], points[line[k + 1]])[1] < -0.5 and np.linalg.norm(points[line[k + 1]] - points[line[k]]) > 0.15 * height
            ),
            0,
        )
        thigh = line[top]
        rest = line[top + 1 :]
        if len(rest) < 2:
            raise _refuse("a leg has no knee and ankle")
        y_hip = points[thigh, 1]
        knee = min(rest, key=lambda j: abs(points[j, 1] - 0.5 * (y_hip + floor)))
        below = rest[rest.index(knee) + 1 :]
        if not below:
            raise _refuse("a leg has no ankle below its knee")
        ankle = next((j for j in below if points[j, 1] < floor + 0.3 * (y_hip - floor)), below[0])
        i_k, i_a = line.index(knee), line.index(ankle)
        return tuple(line[top:i_k]), tuple(line[i_k:i_a]), tuple(line[i_a:]), line[:top]

    leg_parts = [leg(lines[i]) for i in legs]
    # Facing: the toes point forward; left = up x forward.
    toes = [_tip_point(skeleton, points, p[2][-1]) - points[p[2][0]] for p in leg_parts]
    forward = np.sum([t * np.array([1.0, 0.0, 1.0]) for t in toes], axis=0)
    if np.linalg.norm(forward) < 0.02 * height:
        forward = np.array([0.0, 0.0, 1.0])
    forward /= np.linalg.norm(forward)
    left = np.cross(up, forward)
    # Sides from where each chain lies (its mean point), relative to the hips.
    leg_order = sorted(range(2), key=lambda i: -float((points[lines[legs[i]]].mean(axis=0) - points[hip]) @ left))
    arm_order = sorted(range(2), key=lambda i: -float((points[arms[i][1]].mean(axis=0) - points[hip]) @ left))

    def arm(line: list[int]) -> tuple[tuple[int, ...], ...]:
        reach = [0.0]
        for a, b in zip(line, line[1:]):
            reach.append(reach[-1] + float(np.linalg.norm(points[b] - points[a])))
        tip = _tip_point(skeleton, points, line[-1])
        total = reach[-1] + float(np.linalg.norm(tip - points[line[-1]]))
        clavicle = len(line) > 3 and reach[1] < 0.4 * (total - reach[1])
        s = 1 if clavicle else 0
        base = reach[s]
        span = total - base
        elbow = min(range(s + 1, len(line)), key=lambda k: abs(reach[k] - base - 0.40 * span))
        wrist = min(range(elbow + 1, len(line)), key=lambda k: abs(reach[k] - base - 0.78 * span)) if elbow + 1 < len(line) else None
        if wrist is None:
            raise _refuse("an arm has no wrist below its elbow")
        return (tuple(line[:s]), tuple(line[s:elbow]), tuple(line[elbow:wrist]), (line[wrist],))

    chains: dict[str, tuple[int, ...]] = {"hip": (hip,)}
    above = [j for j in spine if j != chest] + [chest]
    y0, y1 = points[hip, 1], points[chest, 1]
    split = [j for j in above if points[j, 1] - y0 >= 0.2 * (y1 - y0)]
    torso_start = split[0] if split else chest
    chains["hip_to_torso"] = tuple(j for j in above if j != torso_start and above.index(j) < above.index(torso_start))
    chains["torso"] = tuple(above[above.index(torso_start) :])
    chains["neck"] = tuple(neck[1])
    for side, i in zip(("left", "right"), arm_order):
        clav, upper, lower, hand = arm(arms[i][1])
        chains[f"{side}_shoulder"], chains[f"{side}_upper_arm"], chains[f"{side}_lower_arm"], chains[f"{side}_hand"] = clav, upper, lower, hand
    passing: set[int] = set()
    for side, i in zip(("left", "right"), leg_order):
        thigh, shin, foot, skipped = leg_parts[i]
        chains[f"{side}_upper_leg"], chains[f"{side}_lower_leg"], chains[f"{side}_foot"] = thigh, shin, foot
        passing.update(skipped)
    sides_found = 14 + sum(1 for b in ("left_shoulder", "right_shoulder") if chains[b])
    return finish("topology", 0.6 * sides_found / 16, chains, skeleton, passing=passing)
