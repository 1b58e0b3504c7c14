"""The preview stage: real renders (the character is in the frame, moves, falls when pushed), the
burnt-in captions, the contact sheet, the GIF and the EXR frames, read back with OpenImageIO.

The character is told from its surroundings by colour: its capsules are blue-violet (blue well
above green), the floor is grey-olive and the sky a pale grey-blue whose blue is only a little above
its green.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from ..conftest import CMU_WALK, WALK, run_cli

# A light pull on the right arm (level 2), then a strong push from behind (level 3, a front fall).
PULL_THEN_PUSH = ('stages.track.perturbations=[{time=0.8, body="right_lower_arm", force=[-50.0, 0.0, 0.0], duration=0.2}, '
                  '{time=2.5, body="torso", force=[0.0, 0.0, 600.0], duration=0.2}]')


def read_image(path: Path, subimage: int = 0) -> np.ndarray:
    buf = oiio.ImageBuf(str(path), subimage, 0)
    pixels = buf.get_pixels(oiio.FLOAT)
    assert pixels is not None and pixels.size, f"{path}: OpenImageIO could not read it ({buf.geterror()})"
    return np.asarray(pixels)[..., :3]


def gif_frames(path: Path) -> list[np.ndarray]:
    """The GIF's frames, decoded by Pillow (OpenImageIO's wheels read no GIF; Chromium decodes it
    too, in the HTML test)."""
    from PIL import Image, ImageSequence

    with Image.open(path) as image:
        assert image.format == "GIF" and image.info.get("loop") == 0
        return [np.asarray(frame.convert("RGB"), dtype=np.float32) / 255.0 for frame in ImageSequence.Iterator(image)]


def character_mask(rgb: np.ndarray) -> np.ndarray:
    """Pixels of the character's capsules (below the caption band): bluish where the light is
    cool, orange where it is warm. The floor and the sky are nearly grey; a walk seen from the
    side shows mostly its warm side, a fifth of it blue or less."""
    mask = ((rgb[..., 2] - rgb[..., 1] > 0.11) & (rgb[..., 2] > 0.2)) | (rgb[..., 0] - rgb[..., 2] > 0.15)
    band = max(10, rgb.shape[0] // 22) * 2
    mask[:band] = False
    return mask


def runs(flags: np.ndarray, bridge: int = 12) -> int:
    """How many runs of True, ignoring runs under 4 pixels (specks) and joining runs less than
    ``bridge`` pixels apart (a thin neck or wrist the colour test misses); the gaps between the
    contact sheet's tiles are wider."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(np.int8), [0]])))
    spans = [(a, b) for a, b in zip(edges[::2], edges[1::2]) if b - a >= 4]
    merged: list[list[int]] = []
    for a, b in spans:
        if merged and a - merged[-1][1] < bridge:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return len(merged)


def bbox_height(mask: np.ndarray) -> int:
    rows = np.flatnonzero(mask.any(axis=1))
    return int(rows[-1] - rows[0] + 1) if rows.size else 0


@pytest.fixture(scope="module")
def walks(preview_batch: Path) -> Path:
    return preview_batch


@pytest.fixture(scope="module")
def pushed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("preview_push") / "out"
    done = run_cli("run", WALK, "-o", out, "--no-cache", "--preview", "--set", PULL_THEN_PUSH, "--set", "stages.preview.step=6")
    assert done.returncode == 0, done.stderr
    return out


def frames_of(folder: Path, clip: str) -> list[Path]:
    return sorted((folder / clip / "preview").glob(f"{clip}.*.png"))


@pytest.mark.parametrize("clip", ["walk", "cmu_cgspeed_02_01_walk"])
def test_frames_show_the_character_in_the_middle_of_the_frame_and_moving(walks: Path, clip: str) -> None:
    frames = frames_of(walks, clip)
    report = json.loads((walks / clip / "report.json").read_text())
    expected = -(-report["motion"]["frames"] // 4)  # every 4th frame, the first included
    assert len(frames) == expected
    masks = []
    for path in frames[:: max(1, len(frames) // 6)]:
        rgb = read_image(path)
        assert rgb.shape == (360, 640, 3)
        assert rgb.std() > 0.05, f"{path.name} is nearly uniform"
        mask = character_mask(rgb)
        fraction = mask.mean()
        assert 0.005 < fraction < 0.25, f"{path.name}: the character covers {fraction:.3%} of the frame"
        columns = np.flatnonzero(mask.any(axis=0))
        centre = (columns[0] + columns[-1]) / 2 / rgb.shape[1]
        assert 0.2 < centre < 0.8, f"{path.name}: the character is off to a side ({centre:.2f})"
        assert 0.25 * rgb.shape[0] < bbox_height(mask) < 0.95 * rgb.shape[0]  # standing, in full
        masks.append(mask)
    # The limbs move: the silhouettes of frames a while apart overlap only in part.
    changes = [np.logical_xor(a, b).sum() / np.logical_or(a, b).sum() for a, b in zip(masks, masks[1:])]
    assert min(changes) > 0.1, changes


def test_captions_carry_clip_frame_and_the_tracking_level(pushed: Path) -> None:
    """The caption says level 1 (green) at the start and level 2 (amber) just after the arm pull,
    as report.json's levels say."""
    report = json.loads((pushed / "walk" / "report.json").read_text())
    levels = report["tracking"]["levels"]
    reacting = next(e["t"] for e in levels if e["level"] == 2)
    frames = sorted((pushed / "walk" / "preview").glob("walk.*.png"))
    first = read_image(frames[0])
    during = read_image(frames[int(round((reacting + 0.1) * 50 / 6))])
    band = max(10, first.shape[0] // 22) * 3 // 2

    def coloured(rgb: np.ndarray, colour: str) -> int:
        right = rgb[:band, rgb.shape[1] * 2 // 3:]
        r, g, b = right[..., 0], right[..., 1], right[..., 2]
        if colour == "green":
            return int(((g > 0.6) & (r < 0.6) & (b < 0.6)).sum())
        return int(((r > 0.8) & (g > 0.5) & (g < 0.85) & (b < 0.4)).sum())  # amber

    assert coloured(first, "green") > 20 and coloured(first, "amber") == 0
    assert coloured(during, "amber") > 20 and coloured(during, "green") == 0
    # The band is darkened and holds white text; the frame number changes the text.
    assert first[:band].mean() < first[band:].mean()
    assert ((first[:band] > 0.9).all(axis=-1)).sum() > 50
    assert np.abs(first[:band, :300] - read_image(frames[1])[:band, :300]).max() > 0.5


def test_contact_sheet_and_gif(walks: Path) -> None:
    sheet_path = walks / "walk" / "walk_contact_sheet.png"
    sheet = read_image(sheet_path)
    assert sheet.shape[1] > 1000 and sheet.std() > 0.1
    # Twelve little walkers, four to a row: the character's pixels fall in four bands of columns
    # and three bands of rows.
    mask = character_mask(sheet)
    assert (runs(mask.any(axis=0)), runs(mask.any(axis=1))) == (4, 3)
    frames = gif_frames(walks / "walk" / "walk_preview.gif")
    assert len(frames) == len(frames_of(walks, "walk"))
    assert frames[0].shape[:2] == (180, 320)
    assert np.abs(frames[0] - frames[len(frames) // 2]).mean() > 0.01
    html = (walks / "walk" / "report.html").read_text()
    assert 'src="walk_contact_sheet.png"' in html and 'src="walk_preview.gif"' in html


def test_strong_push_preview_shows_the_fall(pushed: Path) -> None:
    report = json.loads((pushed / "walk" / "report.json").read_text())
    assert report["tracking"]["fall"]["direction"] == "front"
    frames = sorted((pushed / "walk" / "preview").glob("walk.*.png"))
    standing = bbox_height(character_mask(read_image(frames[0])))
    lying = bbox_height(character_mask(read_image(frames[-1])))
    assert lying < 0.6 * standing, (standing, lying)
    gif = gif_frames(pushed / "walk" / "walk_preview.gif")
    assert bbox_height(character_mask(gif[-1])) < 0.6 * bbox_height(character_mask(gif[0]))
    # The last frame's caption says level 3, in red.
    last = read_image(frames[-1])
    band = max(10, last.shape[0] // 22) * 3 // 2
    right = last[:band, last.shape[1] * 2 // 3:]
    assert ((right[..., 0] > 0.85) & (right[..., 1] < 0.55) & (right[..., 2] < 0.5)).sum() > 20


def test_exr_frames_are_linear_and_match_the_png_ones(tmp_path: Path) -> None:
    outs = {}
    for fmt in ("png", "exr"):
        out = tmp_path / fmt
        done = run_cli("run", WALK, "-o", out, "--cache-dir", tmp_path / "cache", "--set", 'pipeline.stages=["import","preview"]',
                       "--set", f'stages.preview.format="{fmt}"', "--set", "stages.preview.step=100")
        assert done.returncode == 0, done.stderr
        outs[fmt] = sorted((out / "walk" / "preview").glob(f"walk.*.{fmt}"))
    assert [p.stem for p in outs["png"]] == [p.stem for p in outs["exr"]] and len(outs["png"]) == 5
    srgb, linear = read_image(outs["png"][2]), read_image(outs["exr"][2])
    spec = oiio.ImageInput.open(str(outs["exr"][2])).spec()
    assert spec.format == oiio.HALF
    expected = np.where(srgb <= 0.04045, srgb / 12.92, ((srgb + 0.055) / 1.055) ** 2.4)
    assert np.abs(linear - expected).max() < 2e-3
    assert linear.mean() < srgb.mean() - 0.05  # linear, not the display values again


def test_bad_preview_settings_and_inputs_get_one_line_errors(tmp_path: Path) -> None:
    bad = run_cli("run", WALK, "-o", tmp_path / "a", "--no-cache", "--set", 'stages.preview.format="tiff"', "--preview")
    assert bad.returncode == 2
    assert "stages.preview.format" in bad.stderr and "tiff" in bad.stderr and "Traceback" not in bad.stderr
    unmapped = run_cli("run", CMU_WALK, "-o", tmp_path / "b", "--no-cache", "--set", 'pipeline.stages=["import","preview"]')
    assert unmapped.returncode == 1
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["failures"][0]["stage"] == "preview"
    assert "put a map stage before preview" in summary["failures"][0]["reason"]
    assert (tmp_path / "b" / "cmu_cgspeed_02_01_walk" / "report.html").is_file()
