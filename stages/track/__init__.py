"""The ``track`` stage: physics retargeting of a rig motion in MuJoCo (three-level tracking method).

Modules: :mod:`.body` (the MuJoCo character from the rig preset, and the named index sets of its
root and assist), :mod:`.reference` (joint targets at the control rate), :mod:`.simulate` (the
control loop and its levels), :mod:`.assist` (the capped root assist), :mod:`.support` (the
stance legs' support through the floor), :mod:`.balance` (balance loss), :mod:`.output` (states
back to a rig Motion). The stage consumes the rig motion (``rig`` from a map stage, or the imported
``source`` when it already is on the 18-bone rig) and produces the simulated motion as ``rig``, a
``tracking`` report that lands in report.json, a ``trace`` (per control tick: the tracking level,
the root assist's force and which bones touch the ground) and the tracked motion as ``reference``
(both for the ``preview`` stage).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import metadata, resources
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mocap.pipeline import contact
from mocap.pipeline import rotations as rot
from mocap.pipeline.artifacts import Report, Trace
from mocap.pipeline.assets import Asset, asset_digest, packaged
from mocap.pipeline.conventions import RIG_BONES, SEGMENTS
from mocap.pipeline.errors import ConfigError, StageError
from mocap.pipeline.kinds import REFERENCE, RIG, SIMULATED, SOURCE, TRACE, TRACKING
from mocap.pipeline.motion import Motion
from mocap.pipeline.reporting import ClipFiles, Headline, ReportPart
from mocap.pipeline.rig import load_rig, rig_assets
from mocap.pipeline.stage import Stage, StageContext

from . import reporting

# The MuJoCo modules (.body, .reference, .simulate, .assist, .support, .balance, .output) are imported when the stage
# runs, so that listing plug-ins or running pipelines without track does not load MuJoCo.

FALL_DIRECTIONS = ("front", "back", "left", "right")

__all__ = ["TrackStage", "TrackConfig", "Perturbation"]

_LOWER = ("hip", "left_upper_leg", "left_lower_leg", "left_foot", "right_upper_leg", "right_lower_leg", "right_foot")


@dataclass(frozen=True, kw_only=True)
class Perturbation:
    """A push or pull: ``force`` in newtons in the character's frame (+X its left, +Y up, +Z its
    forward), on rig bone ``body``, from ``time`` seconds after the clip start for ``duration``."""

    time: float = 0.0
    body: str = "torso"
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration: float = 0.2

    def __post_init__(self) -> None:
        if self.body not in RIG_BONES:
            raise ConfigError(f"stages.track.perturbations: invalid body {self.body!r}. Valid bodies: {list(RIG_BONES)}")
        if self.time < 0 or self.duration <= 0:
            raise ConfigError(f"stages.track.perturbations: expected time >= 0 and duration > 0, got {self.time}, {self.duration}")


@dataclass(frozen=True, kw_only=True)
class RandomPushes:
    """``count`` pushes with impulses drawn from ``impulse_range`` (N s, over 0.2 s each), at random
    times, on random upper-body bones, in random horizontal directions; ``seed`` makes them repeat."""

    count: int = 0
    impulse_range: tuple[float, float] = (20.0, 60.0)
    seed: int = 0

    def __post_init__(self) -> None:
        low, high = self.impulse_range
        if self.count < 0 or not 0 <= low <= high:
            raise ConfigError(f"stages.track.random_pushes: expected count >= 0 and 0 <= low <= high, got {self.count}, {list(self.impulse_range)}")


@dataclass(frozen=True, kw_only=True)
class TrackConfig:
    """``[stages.track]``.

    Attributes:
        rig: rig preset (``configs/rig/<rig>.toml``) the character is built from.
        timestep: physics step in seconds (at most 0.005).
        control_rate: control ticks per second; the physics runs timestep-sized steps in between.
        kp_scale, kd_scale: multipliers of every servo's stiffness and damping.
        root_assist: cap of the root assist's vertical force, as a fraction of body weight (0 turns
            the assist off).
        root_assist_horizontal: cap of its horizontal force, as a fraction of body weight: pushes
            beyond it move the body, and a strong one makes it fall.
        torso_threshold: mean joint-velocity deviation (rad/s) of a hit segment above which the torso
            is tracked physically too (level 2).
        settle_threshold, settle_time: a segment returns to level 1 after its deviation stayed below
            settle_threshold (rad/s) for settle_time seconds.
        leg_support: the fraction of body weight the stance legs carry by their own joint torques
            (``.support``: through the feet's contacts, not from outside); 0 leaves it all to the
            servos and the root assist.
        leg_balance: the share of the root assist's pull toward the reference root that the
            stance legs give through the floor, within friction.
        leg_feed_forward: the share of the body's mass times the reference centre of mass's
            acceleration that the stance legs ask of the floor (a walker's braking and push-off).
        stance_ik: the share of the change of the stance legs' setpoints that puts the pelvis on its
            reference over the feet where they stand (``.stance_legs``); 0 tracks the reference's
            leg angles as they are.
        fit_soles: turn each foot's box sole, for the run, to lie flat where the reference's
            planted foot stands (``.sole_fit``): a capture's foot bone is rarely along its sole,
            and the simulated foot, flat on the floor, otherwise stood lower than the
            reference's, its pelvis sagging onto the root assist.
        swing_friction: friction of a foot whose reference is swinging (the planted foot's is 1):
            a swinging foot that scuffs the ground slides on instead of tripping the body. 1 makes
            every foot grip alike.
        fall_style: when balance is lost, "tracked" blends into the falling reference for the fall's
            direction and tracks it; "ragdoll" goes limp (the paper's comparison).
        fall_blend: seconds over which the current pose blends into the falling reference.
        falls: a folder of falling references of your own, ``fall_front.bvh``, ``fall_back.bvh``,
            ``fall_left.bvh`` and ``fall_right.bvh`` on the rig's skeleton; "" takes the authored
            ones (``configs/motions``).
        perturbations: pushes and pulls.
        random_pushes: extra pushes for robustness sweeps, ``{count, impulse_range, seed}``.
    """

    rig: str = "paper18"
    timestep: float = 0.005
    control_rate: float = 100.0
    kp_scale: float = 1.0
    kd_scale: float = 1.0
    root_assist: float = 1.0
    root_assist_horizontal: float = 0.45
    torso_threshold: float = 1.5
    settle_threshold: float = 0.7
    settle_time: float = 0.3
    swing_friction: float = 0.2
    leg_support: float = 1.0
    leg_balance: float = 1.0
    leg_feed_forward: float = 1.0
    stance_ik: float = 0.7
    fit_soles: bool = True
    fall_style: Literal["tracked", "ragdoll"] = "tracked"
    fall_blend: float = 0.3
    falls: str = ""
    perturbations: tuple[Perturbation, ...] = ()
    random_pushes: RandomPushes = RandomPushes()

    def __post_init__(self) -> None:
        if not 0 < self.timestep <= 0.005:
            raise ConfigError(f"stages.track.timestep: expected a step in (0, 0.005] seconds, got {self.timestep}")
        if not 10 <= self.control_rate <= 1.0 / self.timestep:
            raise ConfigError(f"stages.track.control_rate: expected 10 to {1.0 / self.timestep:g} Hz (1 / timestep), got {self.control_rate}")
        for key in ("kp_scale", "kd_scale"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"stages.track.{key}: expected a positive multiplier, got {getattr(self, key)}")
        if not 0 < self.swing_friction <= 1:
            raise ConfigError(f"stages.track.swing_friction: expected a friction in (0, 1], got {self.swing_friction}")
        for key in ("leg_support", "leg_balance", "leg_feed_forward", "stance_ik"):
            if getattr(self, key) < 0:
                raise ConfigError(f"stages.track.{key}: expected 0 (off) or a positive share, got {getattr(self, key)}")
        if self.root_assist < 0:
            raise ConfigError(f"stages.track.root_assist: expected 0 (off) or a positive fraction of body weight, got {self.root_assist}")


def _segment_of(bone: str) -> str:
    return next(name for name, bones in SEGMENTS.items() if bone in bones)


def _random_perturbations(config: TrackConfig, motion: Motion) -> list[Perturbation]:
    """The random pushes of ``config.random_pushes``, drawn from their own seeded generator."""
    spec = config.random_pushes
    rng = np.random.default_rng(spec.seed)
    bodies = ("torso", "hip_to_torso", "neck", "left_upper_arm", "right_upper_arm", "left_lower_arm", "right_lower_arm")
    out = []
    for _ in range(spec.count):
        impulse = float(rng.uniform(*spec.impulse_range))
        angle = float(rng.uniform(0.0, 2.0 * math.pi))
        duration = 0.2
        magnitude = impulse / duration
        start = float(rng.uniform(0.5, max(0.6, motion.duration_s - 1.0)))
        out.append(Perturbation(time=round(start, 3), body=str(rng.choice(bodies)), duration=duration,
                                force=(magnitude * math.sin(angle), 0.0, magnitude * math.cos(angle))))
    return out


def _pushes(perturbations: list[Perturbation], motion: Motion) -> list[Any]:
    """Perturbations in MuJoCo's world frame, turned by the character's heading at their start."""
    from .body import TO_MUJOCO
    from .simulate import Push

    out = []
    for p in perturbations:
        frame = min(motion.num_frames - 1, int(round(p.time / float(motion.frame_time_s))))
        root = motion.local_rotations_quat_wxyz[frame, 0]
        forward = rot.rotate(root, np.array([0.0, 0.0, 1.0]))
        yaw = math.atan2(forward[0], forward[2])  # heading about +Y in mocap's frame
        c, s = math.cos(yaw), math.sin(yaw)
        fx, fy, fz = p.force
        world = np.array([c * fx + s * fz, fy, -s * fx + c * fz])  # character frame -> mocap world
        out.append(Push(start=p.time, duration=p.duration, body=p.body, force_world=TO_MUJOCO @ world, segment=_segment_of(p.body)))
    return out


_FALL_TARGETS: dict[tuple[Any, ...], np.ndarray] = {}


def fall_assets(folder: str) -> dict[str, Asset]:
    """The falling reference of each direction: ``fall_<direction>.bvh`` in ``folder``, or the
    authored ones in ``configs/motions`` for ``""``."""
    if folder:
        return {f"stages.track.falls.{d}": Path(folder) / f"fall_{d}.bvh" for d in FALL_DIRECTIONS}
    return {f"stages.track.falls.{d}": packaged(f"motions/fall_{d}.bvh") for d in FALL_DIRECTIONS}


def _fall_reference(direction: str, source: Asset, character: Any, control_rate: float) -> np.ndarray:
    """Joint targets ``(T, D)`` of the falling reference read from ``source`` (read-only), computed
    once per process for each file content, rate and set of joints."""
    from .reference import build_reference

    digest = asset_digest(source, setting=f"stages.track.falls.{direction}")
    key = (digest, control_rate, character.bones, *(a.tobytes() for a in (character.dof_bone, character.dof_axes, character.lower, character.upper)))
    if key not in _FALL_TARGETS:
        targets = build_reference(_fall_motion(source, digest), character, control_rate).q  # type: ignore[arg-type]  # paths and resources hash
        targets.flags.writeable = False
        _FALL_TARGETS[key] = targets
    return _FALL_TARGETS[key]


@functools.lru_cache(maxsize=16)
def _fall_motion(source: Asset, digest: str) -> Motion:
    """A falling reference, read once per process and content (every track run needs all four)."""
    from mocap.converters.bvh import read_bvh

    with resources.as_file(source) as path:
        (fall,) = read_bvh(path)
    if tuple(fall.skeleton.names) != RIG_BONES:
        raise ConfigError(f"{source}: a falling reference must be on the 18-bone rig (joints {list(RIG_BONES)[:3]}...), "
                          f"got {list(fall.skeleton.names)[:3]}...")
    return fall


@functools.cache
def mujoco_version() -> str:
    """The installed MuJoCo's version (part of the cache key; reading package metadata takes 10 ms)."""
    return metadata.version("mujoco")


#: A simulation that blows up is run again with half the step, down to this one (s).
_MIN_RETRY_TIMESTEP = 0.001


class TrackStage(Stage[TrackConfig]):
    """Re-simulate a rig motion in MuJoCo with PD tracking, a root assist and perturbations."""

    name = "track"
    version = "8"  # 2: also the trace and the tracked reference; 3: discrete integration, grip, re-bracing; 4: the shared planted-foot definition in the skate measure; 5: stance-leg support, thrown bodies, capped jumps, assist parts; 6: the assist torque, velocity signal at 0.9 m/s; 7: the simulated motion is the artifact "simulated", no longer a second "rig"; 8: the assist's force as the body got it, the reference's balance
    consumes = (RIG.name, SOURCE.name)
    produces = (SIMULATED.name, TRACKING.name, TRACE.name, REFERENCE.name)
    Config = TrackConfig
    columns = reporting.COLUMNS

    def headline(self, reports: Mapping[str, Any]) -> Headline:
        return reporting.headline(reports)

    def report_part(self, reports: Mapping[str, Any], clip: ClipFiles) -> ReportPart:
        return reporting.report_part(reports)

    def inputs_for(self, config: TrackConfig, available: Mapping[str, Any]) -> tuple[str, ...]:
        return (RIG.name,) if RIG.name in available else (SOURCE.name,)

    def assets(self, config: TrackConfig) -> Mapping[str, Asset]:
        """The rig and the four falling references."""
        return {**rig_assets(config.rig, "stages.track.rig"), **fall_assets(config.falls)}

    def fingerprint(self, config: TrackConfig, context: StageContext) -> Mapping[str, str]:
        return {"mujoco": mujoco_version()}

    def run(self, inputs: Mapping[str, Any], config: TrackConfig, context: StageContext) -> Mapping[str, Any]:
        from .balance import BalanceMonitor
        from .body import build_character
        from .output import to_motion
        from .reference import MAX_JOINT_SPEED_RAD_S, build_reference
        from .simulate import Assist, Grip, Levels, Thrown, Unstable, simulate

        motion = RIG.get(inputs) or SOURCE.of(inputs)
        rig = load_rig(config.rig)
        falls = fall_assets(config.falls)
        perturbations = [*config.perturbations, *_random_perturbations(config, motion)]
        nstep = max(1, int(round(1.0 / (config.control_rate * config.timestep))))
        started = time.perf_counter()
        while True:
            timestep = 1.0 / (config.control_rate * nstep)  # steps that fill each control period exactly
            character = build_character(rig, timestep_s=timestep)
            reference = build_reference(motion, character, config.control_rate)
            try:
                result = simulate(
                    character,
                    reference,
                    nstep=nstep,
                    segments=SEGMENTS,
                    pushes=_pushes(perturbations, motion),
                    assist=Assist(max_force_fraction=config.root_assist, horizontal_fraction=config.root_assist_horizontal,
                                  leg_support=config.leg_support, leg_balance=config.leg_balance, leg_feed_forward=config.leg_feed_forward,
                                  stance_ik=config.stance_ik),
                    levels=Levels(torso_threshold=config.torso_threshold, settle_threshold=config.settle_threshold, settle_s=config.settle_time),
                    grip=Grip(swing_friction=config.swing_friction),
                    kp_scale=config.kp_scale,
                    kd_scale=config.kd_scale,
                    balance=BalanceMonitor(
                        character,
                        reference,
                        max_force_n=config.root_assist * character.total_mass_kg * 9.81,
                        pushed=tuple((p.time, p.time + p.duration) for p in perturbations),
                    ),
                    falls={d: _fall_reference(d, falls[f"stages.track.falls.{d}"], character, config.control_rate) for d in FALL_DIRECTIONS},
                    fall_style=config.fall_style,
                    fall_blend_s=config.fall_blend,
                    fit_soles=config.fit_soles,
                    progress=context.progress,
                )
                break
            except Unstable as exc:
                if timestep <= _MIN_RETRY_TIMESTEP:
                    if isinstance(exc, Thrown):  # a thrown body is never a result: no motion is written
                        raise StageError(str(exc)) from None
                    raise StageError(f"{exc}; lower stages.track.timestep, the perturbations' forces or stages.track.kp_scale") from None
                context.warn(f"{exc} with a {timestep * 1000:g} ms step; simulated again with {timestep * 500:g} ms")
                nstep *= 2
        wall = time.perf_counter() - started
        simulated = to_motion(character, result.qpos, reference.dt, motion)
        report = _tracking_report(character, reference, result, timestep, config, wall)
        report["perturbations"] = [
            {"time": p.time, "body": p.body, "force": list(p.force), "duration": p.duration} for p in perturbations
        ]
        for bone, count in zip(character.bones, np.bincount(character.dof_bone, weights=reference.clamped, minlength=len(character.bones))):
            if count:
                context.warn(f"track: the reference of {bone} left its joint limits on {int(count)} control ticks (clamped)")
        for bone, count in zip(character.bones, np.bincount(character.dof_bone, weights=reference.jumps, minlength=len(character.bones))):
            if count:
                context.warn(f"track: the reference of {bone} jumps (turns faster than {MAX_JOINT_SPEED_RAD_S:g} rad/s) on {int(count)} "
                             "control ticks; played back at that speed")
        trace = Trace(
            dt_s=reference.dt,
            series={"level": result.level_per_tick.astype(np.int8), "assist_force_n": result.assist_force_n,
                    "assist_vertical_n": result.assist_vertical_n, "assist_horizontal_n": result.assist_horizontal_n,
                    "ground_contact": result.ground_contact},
            columns={"ground_contact": character.bones},
        )
        # The motion that was tracked, kept for the preview's ghost and plots (without its mesh).
        return {SIMULATED.name: simulated, TRACKING.name: Report(report), TRACE.name: trace, REFERENCE.name: dataclasses.replace(motion, mesh=None)}


def _tracking_report(character: Any, reference: Any, result: Any, timestep: float, config: TrackConfig, wall: float) -> dict[str, Any]:
    from .output import body_positions

    sim = body_positions(character, result.qpos)
    ref = reference.body_pos
    level1 = result.level_per_tick == 1
    # MPJPE on level-1 ticks, root-relative (joint positions relative to the pelvis).
    error = np.linalg.norm((sim - sim[:, :1]) - (ref - ref[:, :1]), axis=-1)
    lower = [character.bones.index(b) for b in _LOWER]
    upper = [i for i in range(len(character.bones)) if i not in lower]

    def mean(values: np.ndarray) -> float | None:
        return round(float(values.mean()), 6) if values.size else None

    # Stance foot skate: the simulated foot's horizontal speed on level-1 ticks where it is on the
    # ground and its reference foot is planted (mocap.pipeline.contact: the definition the map
    # stage and its report use too).
    skate = []
    for bone in ("left_foot", "right_foot"):
        j = character.bones.index(bone)
        speed = np.linalg.norm(np.diff(sim[:, j, :2], axis=0), axis=1) / reference.dt
        planted = contact.planted(ref[:, j], reference.dt, up_axis=2)
        planted_ref = planted[1:] & planted[:-1]
        on_ground = result.ground_contact[:, j]
        stance = planted_ref & on_ground[1:] & on_ground[:-1] & level1[1:] & level1[:-1]
        skate.extend(speed[stance].tolist())
    weight = character.total_mass_kg * 9.81
    duration = reference.ticks * reference.dt
    return {
        "engine": "mujoco",
        "mujoco_version": mujoco_version(),
        "rig": config.rig,
        "timestep": timestep,
        "control_rate": config.control_rate,
        "realtime_factor": round(duration / wall, 3) if wall > 0 else None,
        "levels": result.levels,
        "peak_velocity_deviation": {k: round(v, 4) for k, v in sorted(result.peak_deviation.items())},
        "fall": result.fall,
        "first_ground_contact": dict(sorted(result.first_contact.items(), key=lambda kv: kv[1])),
        "head_impact_speed": result.head_impact_speed,
        "mpjpe_m": {"all": mean(error[level1]), "lower_body": mean(error[level1][:, lower]), "upper_body": mean(error[level1][:, upper])},
        "foot_skate_cm_s": round(100.0 * float(np.mean(skate)), 3) if skate else None,
        "foot_skate_ticks": len(skate),
        "max_penetration_m": round(result.max_penetration_m, 6),
        "hip_height_ratio_min": round(float(np.min(sim[:, 0, 2] / np.maximum(ref[:, 0, 2], 1e-6))), 4),
        "body_weight_n": round(weight, 3),
        "root_assist": _assist_report(result, weight),
        "soles": result.soles,
        "reference_balance": result.reference_balance,
    }


#: The assist acts on a tick when its force is above this fraction of body weight.
ASSIST_ACTING_FRACTION = 0.01


def _assist_report(result: Any, weight: float) -> dict[str, Any]:
    """The root assist as fractions of body weight: mean and peak of its force (the peak outside
    falls: at level 3 it lets go), the means of its vertical and horizontal parts, the share of
    the ticks it acts on; and the mean and peak of its orientation torque (N m)."""
    force = np.asarray(result.assist_force_n) / weight
    upright = force[np.asarray(result.level_per_tick) < 3]
    return {
        "impulse_Ns": round(result.assist_impulse_ns, 3),
        "mean_fraction_of_weight": round(float(np.mean(force)), 4) if force.size else 0.0,
        "peak_fraction_of_weight": round(float(upright.max()), 4) if upright.size else 0.0,
        "vertical_mean_fraction_of_weight": round(float(np.mean(result.assist_vertical_n)) / weight, 4) if force.size else 0.0,
        "horizontal_mean_fraction_of_weight": round(float(np.mean(result.assist_horizontal_n)) / weight, 4) if force.size else 0.0,
        "acting_fraction_of_ticks": round(float(np.mean(force > ASSIST_ACTING_FRACTION)), 4) if force.size else 0.0,
        "torque_mean_nm": round(float(np.mean(result.assist_torque_nm)), 3) if force.size else 0.0,
        "torque_peak_nm": round(float(np.max(result.assist_torque_nm)), 3) if force.size else 0.0,
    }
