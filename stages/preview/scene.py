"""Offscreen rendering of the rig character with MuJoCo's renderer.

The character is the track stage's MuJoCo body (the same capsules, the same frame: +Z up, facing +X),
decorated for looking at: a checkered floor, a key light that casts shadows, a sky. Poses come from
rig motions (mocap's frame, +Y up) turned into the model's joint angles. The camera is a free
camera that follows the hip, smoothed over about a second so it does not shake with each step.

The OpenGL context is made here rather than through ``mujoco.Renderer``, which picks its backend
from ``MUJOCO_GL`` when mujoco is first imported (the track stage may have imported it already):
``egl`` runs headless on Mesa's software rasteriser (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri),
``osmesa`` on libosmesa6, ``glfw`` needs a display.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.errors import StageError
from mocap.pipeline.motion import Motion
from mocap.pipeline.rig import Rig

from .skin import Skin, add_skin

__all__ = ["Camera", "Scene", "open_scene", "motion_qpos"]

_BACKENDS = ("egl", "osmesa", "glfw")
_GHOST_RGBA = (0.95, 0.55, 0.2, 0.3)
#: The geom group the rig's capsules go to when a skin is drawn instead (not rendered).
_HIDDEN_GROUP = 5


@dataclass(frozen=True, kw_only=True)
class Camera:
    """Where the camera sits, relative to the hip it follows.

    ``angle_deg`` is around the character from its front, toward its left (0: in front, 90: at its
    left side, 180: behind), taken from its mean heading over the clip; ``elevation_deg`` is
    negative looking down; ``distance_m`` from the point it looks at.
    """

    angle_deg: float = 60.0
    elevation_deg: float = -12.0
    distance_m: float = 3.6
    smoothing_s: float = 1.0


def _decorate(spec: mujoco.MjSpec, width: int, height: int, shadow_size: int, samples: int) -> None:
    spec.visual.global_.offwidth = max(width, 64)
    spec.visual.global_.offheight = max(height, 64)
    spec.visual.quality.shadowsize = shadow_size
    spec.visual.quality.offsamples = samples
    # Fewer facets per capsule than MuJoCo's default (28 x 16): a fifth less time per frame in
    # the software rasteriser, and the silhouettes still read round at preview sizes.
    spec.visual.quality.numslices = 16
    spec.visual.quality.numstacks = 8
    spec.visual.map.shadowclip = 4.0  # the directional shadow's reach (times the model's extent): no acne near the character
    spec.visual.headlight.ambient = [0.3, 0.3, 0.3]
    spec.visual.headlight.diffuse = [0.35, 0.35, 0.35]
    spec.add_texture(name="floor", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.78, 0.78, 0.75], rgb2=[0.64, 0.64, 0.61], width=256, height=256)
    spec.add_material(name="floor", textures=["", "floor"], texrepeat=[1, 1], texuniform=True)
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.72, 0.8, 0.9], rgb2=[0.3, 0.35, 0.42], width=64, height=64)
    for geom in spec.geoms:
        if geom.name == "ground":
            geom.material = "floor"
            geom.size = [40.0, 40.0, 0.1]
    for light in spec.lights:
        light.castshadow = False
        light.diffuse = [0.25, 0.25, 0.25]
    # The key light rides with the character (its position tracks the hip), so its shadow follows.
    hip = next(body for body in spec.bodies if body.name and body.parent is not None and body.parent.name == "world")
    hip.add_light(name="key", pos=[1.5, -1.5, 5.0], dir=[-0.3, 0.3, -1.0], castshadow=True, type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
                  mode=mujoco.mjtCamLight.mjCAMLIGHT_TRACKCOM, diffuse=[0.7, 0.7, 0.65], specular=[0.15, 0.15, 0.15])


def _context(backend: str, width: int, height: int) -> Any:
    if backend not in _BACKENDS:
        raise StageError(f"preview: invalid gl backend {backend!r}. Valid backends: {list(_BACKENDS)}")
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.glfw import GLContext
        return GLContext(width, height)
    except Exception as exc:  # a missing system library surfaces as ImportError, OSError or RuntimeError
        hint = {"egl": "install Debian's libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "install Debian's libosmesa6",
                "glfw": "it needs a display"}[backend]
        raise StageError(f"preview: cannot open an OpenGL context with {backend} ({' '.join(str(exc).split())}); {hint}") from None


def motion_qpos(character: Any, motion: Motion) -> np.ndarray:
    """``(F, nq)`` states of ``character`` that put it in ``motion``'s pose at each frame."""
    from mocap.stages.track.reference import frame_targets, model_states

    angles, root_pos, root_quat = frame_targets(motion, character)
    return model_states(character, root_pos, root_quat, np.clip(angles, character.lower, character.upper))


def _smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 0, the ends padded with their edge values."""
    if window <= 1 or values.shape[0] < 2:
        return values.copy()
    pad = window // 2
    padded = np.concatenate([np.repeat(values[:1], pad, axis=0), values, np.repeat(values[-1:], pad, axis=0)])
    kernel = np.ones(window) / window
    return np.stack([np.convolve(padded[:, k], kernel, mode="valid")[: values.shape[0]] for k in range(values.shape[1])], axis=1)


class Scene:
    """An offscreen renderer of one character. Use as a context manager; ``render`` gives
    ``(height, width, 3)`` uint8 frames, top row first. With a ``skin`` (:mod:`.skin`), the
    character drawn is that skin, posed by ``render``'s ``bones``; the rig's capsules are hidden."""

    def __init__(self, character: Any, width: int, height: int, backend: str, skin: Skin | None = None) -> None:
        self.character = character
        self.model = character.model
        self.width, self.height = width, height
        self._gl = _context(backend, width, height)
        self._gl.make_current()
        self.data = mujoco.MjData(self.model)
        self._ghost = mujoco.MjData(self.model)
        self.scene = mujoco.MjvScene(self.model, maxgeom=4 * self.model.ngeom + 100)
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.option = mujoco.MjvOption()
        self._perturb = mujoco.MjvPerturb()
        self._context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._viewport = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)
        self._bodies = np.flatnonzero(self.model.geom_bodyid > 0)  # the character's geoms, not the floor
        self._skin_bodies = np.zeros(0, dtype=np.int64)
        if skin is not None:
            self.model.geom_group[self._bodies] = _HIDDEN_GROUP
            self.option.geomgroup[_HIDDEN_GROUP] = 0
            ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"skin_bone_{k}") for k in range(len(skin.joints))]
            self._skin_bodies = self.model.body_mocapid[ids]

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._gl is not None:
            self._context.free()
            self._gl.free()
            self._gl = None

    def render(self, qpos: np.ndarray, lookat: np.ndarray, azimuth_deg: float, camera: Camera, ghost_qpos: np.ndarray | None = None,
               bones: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """One frame: the rig at ``qpos`` (hidden under a skin), the skin's mocap bodies at ``bones``
        (positions ``(K, 3)``, orientations ``(K, 4)``), the ghost at ``ghost_qpos``."""
        self.data.qpos[:] = qpos
        if bones is not None:
            self.data.mocap_pos[self._skin_bodies] = bones[0]
            self.data.mocap_quat[self._skin_bodies] = bones[1]
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)  # the centre of mass the key light tracks
        mujoco.mj_camlight(self.model, self.data)  # lights and cameras are placed here, not in mj_kinematics
        self.camera.lookat[:] = lookat
        self.camera.azimuth = azimuth_deg
        self.camera.elevation = camera.elevation_deg
        self.camera.distance = camera.distance_m
        mujoco.mjv_updateScene(self.model, self.data, self.option, self._perturb, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        if ghost_qpos is not None:
            self._add_ghost(ghost_qpos)
        mujoco.mjr_render(self._viewport, self.scene, self._context)
        mujoco.mjr_readPixels(self._pixels, None, self._viewport, self._context)
        return np.flipud(self._pixels).copy()

    def _add_ghost(self, qpos: np.ndarray) -> None:
        """The reference pose drawn see-through beside the simulated one (no shadow, no contact)."""
        self._ghost.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self._ghost)
        for g in self._bodies:
            if self.scene.ngeom >= self.scene.maxgeom:
                break
            geom = self.scene.geoms[self.scene.ngeom]
            mujoco.mjv_initGeom(geom, int(self.model.geom_type[g]), self.model.geom_size[g], self._ghost.geom_xpos[g],
                                self._ghost.geom_xmat[g], np.asarray(_GHOST_RGBA, dtype=np.float32))
            geom.category = mujoco.mjtCatBit.mjCAT_DECOR
            self.scene.ngeom += 1


def open_scene(rig: Rig, width: int, height: int, *, backend: str, shadow_size: int = 1024, samples: int = 0, skin: Skin | None = None) -> Scene:
    """A :class:`Scene` of ``rig``'s character, ``width`` x ``height`` pixels; with ``skin``, that
    skin drawn in its place."""
    from mocap.stages.track.body import build_character

    def decorate(spec: mujoco.MjSpec) -> None:
        _decorate(spec, width, height, shadow_size, samples)
        if skin is not None:
            add_skin(spec, skin)

    character = build_character(rig, timestep_s=0.005, decorate=decorate)
    return Scene(character, width, height, backend, skin)


def camera_path(qpos: np.ndarray, fps: float, camera: Camera, heading_from: np.ndarray | None = None, size: float = 1.0) -> tuple[np.ndarray, float]:
    """Points to look at ``(F, 3)`` (the hip of ``qpos``, smoothed; its height held near standing)
    and the camera's azimuth in degrees, from the mean heading of ``heading_from`` (default
    ``qpos``: the reference's walk, not the way a fallen body lies). ``size``: the character's
    height over the rig's."""
    hip = qpos[:, :3]
    window = max(1, int(round(camera.smoothing_s * fps)) | 1)
    lookat = _smooth(hip, window)
    lookat[:, 2] = np.clip(lookat[:, 2], 0.35 * size, 1.2 * size) * 0.85
    forward = rot.rotate((qpos if heading_from is None else heading_from)[:, 3:7], np.array([1.0, 0.0, 0.0]))
    heading = math.degrees(math.atan2(float(forward[:, 1].mean()), float(forward[:, 0].mean())))
    # The camera sits at angle_deg from the front toward the left; it looks back at the character.
    sits = math.radians(heading + camera.angle_deg)
    return lookat, math.degrees(math.atan2(-math.sin(sits), -math.cos(sits)))
