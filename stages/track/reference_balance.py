"""The reference's own balance: where its motion puts the zero-moment point against its feet.

A body moves as the reference does, with no force but gravity and the floor's, only if the floor
can give the force and moment that motion takes: the point on the floor about which the body's
gravity and inertial forces have no tipping moment (the zero-moment point, ZMP) must lie under
the feet that stand. Mapped onto the rig (its masses, its box soles), real captures often put it
outside them: a capture's foot is longer than the rig's box, its subject's mass is distributed
otherwise, and an authored motion need not be balanced at all. Wherever it is outside, the body
cannot follow the reference exactly by its own forces: it must deviate (a step, a lean), or an
external force must hold it. This module measures that, on the reference alone, so that the
assist a run needed can be read against what the reference itself asked for.

The ZMP is the point masses' (each bone's mass at its centre of mass; the bones' own rotational
inertia left out):

    x_zmp = sum m (x (z'' + g) - z x'') / sum m (z'' + g)   (and the same for y)

with the bodies' accelerations differentiated from the reference, and the sums' inertial parts
low-passed as the reference's velocities are (:func:`.reference.low_passed`). The support is the convex hull of the soles' corners within
:data:`GROUNDED_M` of the floor (the soles as the run has them: fitted, :mod:`.sole_fit`). A
horizontal force ``F`` at the pelvis's height ``h`` moves the ZMP by ``F h / sum m (z'' + g)``, so
``d / h (1 + z''/g)`` of the body weight (``d`` the ZMP's distance outside the support) is the
least such force that lets the body move as the reference does: a lower bound on what a root
assist that follows the reference exactly must give (a torque on the pelvis, as the orientation
assist gives, moves the ZMP too: ``d`` times the weight in N m).

Ticks without a grounded sole or with the floor carrying under a fifth of the body's weight (a
run's or a jump's flight) ask for no support and are left out of the ZMP's figures.

Frames: MuJoCo's (+Z up, the floor at z = 0). Shapes: ``T`` ticks, ``B`` bones.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from mocap.pipeline.kernels import qrot

from .body import Character
from .contacts import FEET
from .reference import Reference, low_passed
from .sole_fit import box_corners

__all__ = ["GROUNDED_M", "OUTSIDE_M", "balance_demand", "zero_moment_points"]

GROUNDED_M = 0.015  #: a sole's corner this close to the floor stands on it
OUTSIDE_M = 0.005  #: a ZMP further than this outside the support counts as outside
_FLIGHT = 0.2  #: the floor carries less than this share of the body weight: in the air


def zero_moment_points(character: Character, reference: Reference) -> tuple[np.ndarray, np.ndarray]:
    """The reference's ZMP ``(T, 2)`` (x, y on the floor) and the vertical force the floor gives
    it ``(T,)`` (N: ``sum m (z'' + g)``)."""
    model = character.model
    mass = np.ascontiguousarray(model.body_mass[1:], dtype=np.float64)
    g = -float(model.opt.gravity[2])
    ticks = reference.ticks
    moments = np.zeros((ticks, 3))  # sum m (x z'' - z x''), sum m (y z'' - z y''), sum m z''
    weighted = np.zeros((ticks, 2))  # sum m x, sum m y
    _inertial(reference.body_pos, reference.body_quat, np.ascontiguousarray(model.body_ipos[1:], dtype=np.float64), mass, reference.dt,
              moments, weighted)
    # The inertial parts low-passed as the reference's velocities are (what gravity adds is not).
    moments = low_passed(moments, 1.0 / reference.dt)
    vertical = mass.sum() * g + moments[:, 2]
    safe = np.where(np.abs(vertical) > 1e-9, vertical, 1.0)
    zmp = (g * weighted + moments[:, :2]) / safe[:, None]
    return zmp, vertical


@njit(cache=True, nogil=True)
def _inertial(body_pos: np.ndarray, body_quat: np.ndarray, ipos: np.ndarray, mass: np.ndarray, dt: float, moments: np.ndarray,
              weighted: np.ndarray) -> None:  # pragma: no cover - compiled
    """Per tick, the bones' centres of mass (``body_pos`` ``(T, B, 3)`` plus ``ipos`` ``(B, 3)``
    turned by ``body_quat`` ``(T, B, 4)``) and their accelerations by central differences: into
    ``moments`` ``(T, 3)`` the sums ``m (x z'' - z x'')``, ``m (y z'' - z y'')`` and ``m z''``
    (the first and last tick's those of their neighbours), into ``weighted`` ``(T, 2)`` ``m x`` and ``m y``."""
    ticks, bones = body_pos.shape[0], body_pos.shape[1]
    centres = np.empty((ticks, bones, 3))
    for t in range(ticks):
        for b in range(bones):
            centre = qrot((body_quat[t, b, 0], body_quat[t, b, 1], body_quat[t, b, 2], body_quat[t, b, 3]), (ipos[b, 0], ipos[b, 1], ipos[b, 2]))
            for i in range(3):
                centres[t, b, i] = body_pos[t, b, i] + centre[i]
            weighted[t, 0] += mass[b] * centres[t, b, 0]
            weighted[t, 1] += mass[b] * centres[t, b, 1]
    for t in range(1, ticks - 1):
        for b in range(bones):
            ax = (centres[t + 1, b, 0] - 2.0 * centres[t, b, 0] + centres[t - 1, b, 0]) / (dt * dt)
            ay = (centres[t + 1, b, 1] - 2.0 * centres[t, b, 1] + centres[t - 1, b, 1]) / (dt * dt)
            az = (centres[t + 1, b, 2] - 2.0 * centres[t, b, 2] + centres[t - 1, b, 2]) / (dt * dt)
            x, y, z = centres[t, b, 0], centres[t, b, 1], centres[t, b, 2]
            moments[t, 0] += mass[b] * (x * az - z * ax)
            moments[t, 1] += mass[b] * (y * az - z * ay)
            moments[t, 2] += mass[b] * az
    if ticks > 2:  # the ends as their neighbours: no difference reaches past the clip
        for i in range(3):
            moments[0, i], moments[ticks - 1, i] = moments[1, i], moments[ticks - 2, i]


@njit(cache=True, nogil=True)
def _placed(body_pos: np.ndarray, body_quat: np.ndarray, feet: np.ndarray, corners: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out`` ``(T, F * C, 3)``: each foot ``feet[f]``'s corners ``corners[f]`` ``(C, 3)`` (in the
    foot's frame) in the world on the reference."""
    count = corners.shape[1]
    for t in range(body_pos.shape[0]):
        for f in range(feet.shape[0]):
            b = feet[f]
            q = (body_quat[t, b, 0], body_quat[t, b, 1], body_quat[t, b, 2], body_quat[t, b, 3])
            for c in range(count):
                p = qrot(q, (corners[f, c, 0], corners[f, c, 1], corners[f, c, 2]))
                for i in range(3):
                    out[t, f * count + c, i] = body_pos[t, b, i] + p[i]


def _sole_corners(character: Character, reference: Reference) -> np.ndarray:
    """The soles' corners in the world on the reference ``(T, 2 * 8, 3)``, left then right."""
    model = character.model
    feet = np.array([character.body_id(name) - 1 for name in FEET], dtype=np.int64)
    corners = np.stack([box_corners(model, character.geom_of(name)) for name in FEET])  # (2, 8, 3), the feet's frames
    out = np.empty((reference.ticks, corners.shape[0] * corners.shape[1], 3))
    _placed(reference.body_pos, reference.body_quat, feet, corners, out)
    return out


@njit(cache=True, nogil=True)
def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:  # pragma: no cover - compiled
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


@njit(cache=True, nogil=True)
def _outside(point: np.ndarray, points: np.ndarray) -> float:  # pragma: no cover - compiled
    """How far ``point`` ``(2,)`` lies outside the convex hull of ``points`` ``(N, 2)`` (0 inside)."""
    n = points.shape[0]
    order = np.argsort(points[:, 0] + 1e-9 * points[:, 1])
    p = points[order]
    hull = np.empty((2 * n, 2))
    k = 0
    for i in range(n):  # the monotone chain: lower hull, then upper
        while k >= 2 and _cross(hull[k - 2], hull[k - 1], p[i]) <= 0.0:
            k -= 1
        hull[k] = p[i]
        k += 1
    top = k + 1
    for i in range(n - 2, -1, -1):
        while k >= top and _cross(hull[k - 2], hull[k - 1], p[i]) <= 0.0:
            k -= 1
        hull[k] = p[i]
        k += 1
    count = max(1, k - 1)
    inside = count >= 3
    best = 1e300
    for i in range(count):
        a, b = hull[i], hull[(i + 1) % count]
        if _cross(a, b, point) < 0.0:
            inside = False
        ex, ey = b[0] - a[0], b[1] - a[1]
        length = ex * ex + ey * ey
        t = 0.0 if length <= 0.0 else max(0.0, min(1.0, ((point[0] - a[0]) * ex + (point[1] - a[1]) * ey) / length))
        best = min(best, math.hypot(point[0] - a[0] - t * ex, point[1] - a[1] - t * ey))
    return 0.0 if inside else best


@njit(cache=True, nogil=True)
def _distances(zmp: np.ndarray, corners: np.ndarray, standing: np.ndarray, grounded: float, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """``out`` ``(T,)``: each standing tick's ZMP distance outside the grounded corners' hull
    (NaN where no corner is grounded or the tick is not ``standing``)."""
    points = np.empty((corners.shape[1], 2))
    for t in range(zmp.shape[0]):
        out[t] = np.nan
        if not standing[t]:
            continue
        n = 0
        for c in range(corners.shape[1]):
            if corners[t, c, 2] < grounded:
                points[n, 0], points[n, 1] = corners[t, c, 0], corners[t, c, 1]
                n += 1
        if n:
            out[t] = _outside(zmp[t], points[:n])


def balance_demand(character: Character, reference: Reference) -> dict[str, Any]:
    """What the reference asks of a body with the rig's masses on its soles (the model's geoms as
    they are now), for ``report.json``: the share of its ticks it stands on the floor, the share
    of those its ZMP is outside the soles, the ZMP's distance outside them (median and 90th
    percentile over the standing ticks, m), and the least force at the pelvis that would let the
    body move so (mean over all ticks and 90th percentile, as fractions of body weight)."""
    zmp, vertical = zero_moment_points(character, reference)
    weight = character.total_mass_kg * -float(character.model.opt.gravity[2])
    distance = np.empty(reference.ticks)
    _distances(np.ascontiguousarray(zmp), _sole_corners(character, reference), vertical > _FLIGHT * weight, GROUNDED_M, distance)
    standing = ~np.isnan(distance)
    height = np.maximum(reference.root_pos[:, 2], 0.1)
    force = np.where(standing, np.nan_to_num(distance) * vertical / weight / height, 0.0)

    def rounded(value: Any) -> float:
        return round(float(value), 4)

    on = distance[standing]
    return {
        "standing_fraction_of_ticks": rounded(standing.mean()) if reference.ticks else 0.0,
        "zmp_outside_fraction_of_standing": rounded(np.mean(on > OUTSIDE_M)) if on.size else 0.0,
        "zmp_outside_median_m": rounded(np.median(on)) if on.size else 0.0,
        "zmp_outside_p90_m": rounded(np.percentile(on, 90)) if on.size else 0.0,
        "implied_force_mean_fraction_of_weight": rounded(force.mean()) if force.size else 0.0,
        "implied_force_p90_fraction_of_weight": rounded(np.percentile(force, 90)) if force.size else 0.0,
    }
