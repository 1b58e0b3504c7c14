"""The ``preview`` stage: the simulated character rendered with MuJoCo, written with OpenImageIO.

It consumes the rig motion (``rig``; after ``track``, the simulated one; or the imported ``source``
when that is on the rig already) and, when the stages
before it made them, the tracked ``reference`` (drawn as a see-through ghost), the track stage's
``trace`` and ``tracking`` report (the level burnt into each frame, and the report's plots) and
the exported ``files``, to which it adds, in the clip's output folder::

    <clip>_contact_sheet.png          N evenly spaced frames with their frame numbers
    <clip>_preview.gif                the rendered frames, looping, at the clip's speed
    <clip>_thumbnail.jpg              one small frame for the batch's index.html
    preview/<clip>.<frame>.<png|jpg|exr>   the frame sequence (frame = the clip's frame number)
    preview/timeline.json             the series report.html plots (see :mod:`.timeline`)

Every frame carries the clip name, frame number, time and tracking level. Rendering is offscreen
through EGL by default (Mesa's software rasteriser on a machine without a GPU; see :mod:`.scene`).
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, replace
from importlib import metadata
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mocap.pipeline.artifacts import FileSet
from mocap.pipeline.assets import Asset
from mocap.pipeline.conventions import RIG_BONES
from mocap.pipeline.errors import ConfigError, MocapError, StageError
from mocap.pipeline.kinds import FILES, REFERENCE, RIG, SIMULATED, SOURCE, TRACE, TRACKING
from mocap.pipeline.reporting import ClipFiles, ReportPart
from mocap.pipeline.rig import load_rig, rig_assets
from mocap.pipeline.stage import Stage, StageContext

__all__ = ["PreviewConfig", "PreviewStage"]


@dataclass(frozen=True, kw_only=True)
class PreviewConfig:
    """``[stages.preview]``: what to render and write.

    Attributes:
        width, height: pixels of each frame.
        step: render every Nth frame of the clip.
        format: the frame sequence's format: ``png``, ``jpg`` or ``exr`` (linear, half float).
        frames: write the frame sequence (the sheet, GIF and thumbnail are written regardless).
        contact_sheet: frames on the contact sheet; ``contact_columns`` of them per row.
        gif_width: pixels across the GIF (its frames are the rendered ones, scaled).
        gif_max_frames: at most this many GIF frames (a long clip's GIF skips rendered frames evenly).
        ghost: draw the tracked reference see-through beside the simulated character (with
            ``body = "rig"``).
        camera_angle: degrees around the character from its front toward its left (90: its left side).
        camera_elevation: degrees, negative looking down. ``camera_distance``: meters.
        shadow_size: the key light's shadow map in pixels (0: no shadows). ``samples``: multisampling.
        gl: the OpenGL backend: ``egl`` (headless), ``osmesa`` or ``glfw`` (needs a display);
            empty takes ``MUJOCO_GL`` and else ``egl``.
        rig: the rig preset whose character is drawn.
        body: "rig" (the rig's capsules) or "target" (the character of ``target``, its skinned
            mesh, or a capsule body on its skeleton when it has none, in the motion put on it as
            ``[stages.export] skeleton = "target"`` puts it).
        target: with ``body = "target"``, the character file (``--target`` sets it with
            ``stages.export.target``).
    """

    width: int = 640
    height: int = 360
    step: int = 4
    format: Literal["png", "jpg", "exr"] = "png"
    frames: bool = True
    contact_sheet: int = 12
    contact_columns: int = 4
    gif_width: int = 320
    gif_max_frames: int = 600
    ghost: bool = True
    camera_angle: float = 60.0
    camera_elevation: float = -12.0
    camera_distance: float = 3.6
    shadow_size: int = 1024
    samples: int = 0
    gl: str = ""
    rig: str = "paper18"
    body: Literal["rig", "target"] = "rig"
    target: str = ""

    def __post_init__(self) -> None:
        if self.body == "target" and not self.target:
            raise ConfigError('stages.preview.body: "target" needs stages.preview.target, the character file to draw')
        for name, low, high in (("width", 16, 8192), ("height", 16, 8192), ("step", 1, 100000), ("contact_sheet", 1, 400),
                                ("contact_columns", 1, 40), ("gif_width", 16, 4096), ("gif_max_frames", 2, 100000), ("shadow_size", 0, 16384), ("samples", 0, 16)):
            value = getattr(self, name)
            if not low <= value <= high:
                raise ConfigError(f"stages.preview.{name}: expected {low} to {high}, got {value}")
        if self.format not in ("png", "jpg", "exr"):
            raise ConfigError(f"stages.preview.format: expected 'png', 'jpg' or 'exr', got {self.format!r}")
        if not 0.3 <= self.camera_distance <= 100:
            raise ConfigError(f"stages.preview.camera_distance: expected 0.3 to 100 m, got {self.camera_distance}")
        if not -89 <= self.camera_elevation <= 89:
            raise ConfigError(f"stages.preview.camera_elevation: expected -89 to 89 degrees, got {self.camera_elevation}")
        if self.gl not in ("", "egl", "osmesa", "glfw"):
            raise ConfigError(f"stages.preview.gl: expected '', 'egl', 'osmesa' or 'glfw', got {self.gl!r}")


@functools.lru_cache(maxsize=1)
def _versions() -> str:
    """The renderer's and the image writer's versions (the cache key), from package metadata:
    importing them for a cache hit would cost more than the hit."""
    from mocap.stages.track import mujoco_version

    try:
        oiio = metadata.version("OpenImageIO")
    except metadata.PackageNotFoundError:
        raise StageError("preview: OpenImageIO is not installed; pip install OpenImageIO") from None
    return f"mujoco {mujoco_version()}, OpenImageIO {oiio}"


#: About how tall the rig stands: the camera's distance is set for it.
_RIG_HEIGHT_M = 1.8


def _evenly(count: int, total: int) -> list[int]:
    return sorted({int(round(x)) for x in np.linspace(0, total - 1, min(count, total))})


class PreviewStage(Stage[PreviewConfig]):
    """Render the rig character's motion: frames, a contact sheet, a GIF and the report's series."""

    name = "preview"
    version = "2"  # 2: the simulated motion is read as "simulated", the mapped one as "rig"
    consumes = (SIMULATED.name, RIG.name, SOURCE.name, REFERENCE.name, TRACE.name, TRACKING.name, FILES.name)
    produces = (FILES.name,)
    Config = PreviewConfig

    def report_part(self, reports: Mapping[str, Any], clip: ClipFiles) -> ReportPart:
        from .reporting import report_part

        return report_part(clip)

    def inputs_for(self, config: PreviewConfig, available: Mapping[str, Any]) -> tuple[str, ...]:
        # The simulated motion, else the mapped one, else the clip as read (the demo walk is on the rig already).
        motion = next((k.name for k in (SIMULATED, RIG) if k.name in available), SOURCE.name)
        extras = [k.name for k in (REFERENCE, TRACE, TRACKING, FILES)
                  if k.name in available and (k is not REFERENCE or (config.ghost and config.body == "rig"))]
        return (motion, *extras) if motion in available else ()

    def assets(self, config: PreviewConfig) -> Mapping[str, Asset]:
        """The rig whose character is drawn, and the user's character when it is drawn instead."""
        found: dict[str, Asset] = dict(rig_assets(config.rig, "stages.preview.rig"))
        if config.body == "target":
            found["stages.preview.target"] = Path(config.target)
        return found

    def prepare(self, config: PreviewConfig) -> None:
        """Read and map the character to draw, once per process (shared with export's)."""
        if config.body == "target":
            from mocap.stages.map import load_character

            try:
                load_character(Path(config.target), config.rig)
            except MocapError as exc:
                raise ConfigError(f"stages.preview.target: {' '.join(str(exc).split())}") from None

    def fingerprint(self, config: PreviewConfig, context: StageContext) -> Mapping[str, str]:
        return {"clip": context.clip, "renderer": _versions()}

    def run(self, inputs: Mapping[str, Any], config: PreviewConfig, context: StageContext) -> Mapping[str, Any]:
        from .images import caption, contact_sheet, encode, gif, gif_frame, scaled
        from .scene import Camera, camera_path, motion_qpos, open_scene
        from .timeline import level_at, timeline

        motion = SIMULATED.get(inputs) or RIG.get(inputs) or SOURCE.of(inputs)
        if tuple(motion.skeleton.names) != RIG_BONES:
            raise StageError(f"preview: expected a motion on the 18-bone rig (bones {list(RIG_BONES)[:3]}...), got joints "
                             f"{list(motion.skeleton.names)[:3]}...; put a map stage before preview")
        reference = REFERENCE.get(inputs)
        if reference is not None and reference.num_frames != motion.num_frames:
            reference = None
        trace = TRACE.get(inputs)
        tracked = TRACKING.get(inputs)
        tracking = tracked.data if tracked is not None else None
        clip = context.clip
        fps = 1.0 / float(motion.frame_time_s)
        rows = list(range(0, motion.num_frames, config.step))
        levels = level_at(trace, np.asarray(rows) * float(motion.frame_time_s))
        camera = Camera(angle_deg=config.camera_angle, elevation_deg=config.camera_elevation, distance_m=config.camera_distance)
        backend = config.gl or os.environ.get("MUJOCO_GL", "").lower() or "egl"
        rig = load_rig(config.rig)
        skin, dressed, hips, size = None, None, None, 1.0
        if config.body == "target":
            from mocap.stages.map import load_character, onto_character

            from .skin import bone_poses, joint_path, skin_of

            character = load_character(Path(config.target), config.rig)
            skin = skin_of(character.bind)
            on_character = onto_character(motion, character)
            dressed, hips = bone_poses(skin, on_character), joint_path(on_character, character.pelvis)
            size = max(1.0, float(np.ptp(skin.vertices[:, 2])) / _RIG_HEIGHT_M)  # a taller character: the camera steps back
            camera = replace(camera, distance_m=camera.distance_m * size)
        written = FILES.get(inputs)
        files: dict[str, bytes] = dict(written.files) if written is not None else {}
        picks = [rows[i] for i in _evenly(config.contact_sheet, len(rows))]
        gif_stride = max(1, -(-len(rows) // config.gif_max_frames))  # rendered frames per GIF frame
        gif_rows = set(rows[::gif_stride])
        # The thumbnail shows the moment that matters most: a second into the fall when there is one.
        focus = rows[len(rows) // 2]
        if levels is not None and levels.max() > 1:
            first = int(np.argmax(levels))
            focus = rows[min(len(rows) - 1, first + (int(round(fps / config.step)) if levels.max() == 3 else 0))]
        kept: dict[int, np.ndarray] = {}
        gif_frames: dict[int, Future[Any]] = {}
        encoded: dict[str, Future[bytes]] = {}
        # Encoding runs beside the rendering (both release the GIL): one worker keeps the order simple.
        with tempfile.TemporaryDirectory(prefix="mocap-preview-") as tmp, ThreadPoolExecutor(max_workers=1) as encoder, open_scene(
                rig, config.width, config.height, backend=backend, shadow_size=config.shadow_size, samples=config.samples, skin=skin) as scene:
            scratch = Path(tmp)  # OpenImageIO writes each frame here before its bytes are read
            qpos = motion_qpos(scene.character, motion)
            if hips is not None:  # the hidden rig goes where the character's hips go: the camera and the key light follow them
                qpos[:, :3] = hips
            ghost = motion_qpos(scene.character, reference) if reference is not None else None
            lookat, azimuth = camera_path(qpos, fps, camera, heading_from=ghost, size=size)
            if skin is not None:  # a character's proportions are its own (a cartoon's head): look at its middle
                lookat[:, 2] += 0.45 * float(np.ptp(skin.vertices[:, 2])) - float(np.median(lookat[:, 2]))  # the simulated hip: the camera stays with a fall
            for k, row in enumerate(rows):
                bones = None if dressed is None else (dressed[0][row], dressed[1][row])
                pixels = scene.render(qpos[row], lookat[row], azimuth, camera, None if ghost is None else ghost[row], bones)
                level = None if levels is None else int(levels[k])
                pixels = caption(pixels, f"{clip}   frame {row:04d}   {row / fps:6.2f} s", level)
                if config.frames:
                    encoded[f"preview/{clip}.{row:04d}.{config.format}"] = encoder.submit(encode, pixels, config.format, scratch=scratch)
                if row in gif_rows:
                    gif_frames[row] = encoder.submit(gif_frame, pixels, config.gif_width)
                if row in picks or row == focus:
                    kept[row] = pixels
                context.progress(k + 1, len(rows))
            files.update({name: future.result() for name, future in encoded.items()})
            frames_for_gif = [gif_frames[row].result() for row in sorted(gif_frames)]
        sheet = contact_sheet([kept[row] for row in picks], [f"frame {row}   {row / fps:.2f} s" for row in picks],
                              columns=config.contact_columns, tile_width=min(config.width, 320),
                              title=f"{clip}   {motion.num_frames} frames at {fps:.4g} fps   every {config.step}")
        files[f"{clip}_contact_sheet.png"] = encode(sheet, "png")
        files[f"{clip}_preview.gif"] = gif(frames_for_gif, frame_ms=1000.0 * gif_stride * config.step / fps)
        files[f"{clip}_thumbnail.jpg"] = encode(scaled(kept[focus], 240), "jpg", quality=85)
        series = timeline(motion, reference, trace, tracking)
        series["rendered_frames"] = rows
        files["preview/timeline.json"] = json.dumps(series, separators=(",", ":")).encode("utf-8")
        return {FILES.name: FileSet(files)}

