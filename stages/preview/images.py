"""Frames to files with OpenImageIO: burnt-in captions, the contact sheet, encoded bytes.

Frames are ``(H, W, 3)`` uint8 arrays, top row first, in sRGB (what the renderer draws). An EXR
frame is written linear (the sRGB transfer function undone), half float. The animated GIF is
encoded with Pillow: OpenImageIO reads GIF but its wheels cannot write one.
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mocap.pipeline.errors import StageError

__all__ = ["FORMATS", "LEVEL_COLOURS", "caption", "encode", "contact_sheet", "gif", "gif_frame", "scaled"]

FORMATS = ("png", "jpg", "exr")
#: Caption colours of the tracking levels (RGB 0-1): 1 tracking, 2 reacting, 3 falling.
LEVEL_COLOURS = {1: (0.45, 0.85, 0.45), 2: (1.0, 0.75, 0.25), 3: (1.0, 0.4, 0.35)}
_LEVEL_NAMES = {1: "L1 tracking", 2: "L2 reacting", 3: "L3 falling"}


def _oiio():  # type: ignore[no-untyped-def]
    try:
        import OpenImageIO
    except ImportError:
        raise StageError("preview: OpenImageIO is not installed; pip install OpenImageIO") from None
    return OpenImageIO


def _buffer(pixels: np.ndarray):  # type: ignore[no-untyped-def]
    oiio = _oiio()
    height, width = pixels.shape[:2]
    buf = oiio.ImageBuf(oiio.ImageSpec(width, height, pixels.shape[2], oiio.UINT8))
    buf.set_pixels(oiio.ROI(0, width, 0, height, 0, 1, 0, pixels.shape[2]), np.ascontiguousarray(pixels))
    return buf


def _pixels(buf) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.asarray(buf.get_pixels(_oiio().UINT8), dtype=np.uint8)


def _text(buf, x: int, y: int, text: str, size: int, colour: tuple[float, float, float]) -> None:  # type: ignore[no-untyped-def]
    oiio = _oiio()
    if not oiio.ImageBufAlgo.render_text(buf, x, y, text, size, "", colour):
        raise StageError(f"preview: OpenImageIO could not draw text ({oiio.geterror() or buf.geterror()})")


def caption(pixels: np.ndarray, text: str, level: int | None) -> np.ndarray:
    """``pixels`` with a darkened band at the top: ``text`` (clip name, frame, time) in white at
    the left and, given a ``level``, the tracking level in its colour at the right."""
    height, width = pixels.shape[:2]
    size = max(10, height // 22)
    band = min(height, int(size * 1.6))
    out = pixels.copy()
    strip = (out[:band].astype(np.uint16) * 2 // 5).astype(np.uint8)
    buf = _buffer(strip)  # the text is drawn on the band alone: a fraction of the frame to copy
    baseline = int(size * 1.15)
    _text(buf, size // 2, baseline, text, size, (1.0, 1.0, 1.0))
    if level is not None:
        label = _LEVEL_NAMES.get(level, f"L{level}")
        _text(buf, width - int(size * 0.55 * len(label)) - size // 2, baseline, label, size, LEVEL_COLOURS.get(level, (1.0, 1.0, 1.0)))
    out[:band] = _pixels(buf)
    return out


def _srgb_to_linear(pixels: np.ndarray) -> np.ndarray:
    c = pixels.astype(np.float32) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).astype(np.float32)


def encode(pixels: np.ndarray, fmt: str, *, quality: int = 90, scratch: Path | None = None) -> bytes:
    """The file bytes of one frame as ``fmt`` (png, jpg or exr). OpenImageIO writes to a file:
    it goes in ``scratch`` (a folder the caller keeps for a whole sequence) or a folder of its own."""
    if fmt not in FORMATS:
        raise StageError(f"preview: invalid image format {fmt!r}. Valid formats: {list(FORMATS)}")
    oiio = _oiio()
    height, width = pixels.shape[:2]
    if fmt == "exr":
        spec = oiio.ImageSpec(width, height, 3, oiio.HALF)
        spec.attribute("oiio:ColorSpace", "lin_rec709")
        spec.attribute("compression", "zip")
        data = _srgb_to_linear(pixels)
    else:
        spec = oiio.ImageSpec(width, height, 3, oiio.UINT8)
        spec.attribute("oiio:ColorSpace", "sRGB")
        if fmt == "jpg":
            spec.attribute("Compression", f"jpeg:{quality}")
        else:
            spec.attribute("png:compressionLevel", 3)
        data = np.ascontiguousarray(pixels)
    with _scratch_file(fmt, scratch) as path:
        out = oiio.ImageOutput.create(path)
        if out is None or not out.open(path, spec) or not out.write_image(data) or not out.close():
            raise StageError(f"preview: OpenImageIO could not write a {fmt} frame ({oiio.geterror()})")
        return Path(path).read_bytes()


@contextlib.contextmanager
def _scratch_file(fmt: str, scratch: Path | None) -> Iterator[str]:
    if scratch is None:
        with tempfile.TemporaryDirectory(prefix="mocap-preview-") as tmp:
            yield str(Path(tmp) / f"frame.{fmt}")
        return
    fd, path = tempfile.mkstemp(suffix=f".{fmt}", dir=scratch)
    os.close(fd)
    try:
        yield path
    finally:
        os.unlink(path)


def contact_sheet(frames: list[np.ndarray], labels: list[str], *, columns: int, tile_width: int, title: str) -> np.ndarray:
    """The frames scaled to ``tile_width`` and laid out left to right, top to bottom, each with its
    label under it, below a title line."""
    oiio = _oiio()
    if not frames:
        raise StageError("preview: a contact sheet needs at least one frame")
    height, width = frames[0].shape[:2]
    tile_h = max(1, round(height * tile_width / width))
    label_h = max(14, tile_h // 9)
    title_h = label_h * 2
    rows = -(-len(frames) // columns)
    gap = 6
    sheet_w = columns * tile_width + (columns + 1) * gap
    sheet_h = title_h + rows * (tile_h + label_h + gap) + gap
    sheet = oiio.ImageBuf(oiio.ImageSpec(sheet_w, sheet_h, 3, oiio.UINT8))
    oiio.ImageBufAlgo.fill(sheet, (0.12, 0.12, 0.13))
    _text(sheet, gap * 2, int(title_h * 0.7), title, int(label_h * 1.2), (1.0, 1.0, 1.0))
    for k, (frame, label) in enumerate(zip(frames, labels)):
        small = oiio.ImageBufAlgo.resize(_buffer(frame), roi=oiio.ROI(0, tile_width, 0, tile_h, 0, 1, 0, 3))
        x = gap + (k % columns) * (tile_width + gap)
        y = title_h + (k // columns) * (tile_h + label_h + gap)
        oiio.ImageBufAlgo.paste(sheet, x, y, 0, 0, small)
        _text(sheet, x + 2, y + tile_h + int(label_h * 0.85), label, int(label_h * 0.8), (0.85, 0.85, 0.85))
    return _pixels(sheet)


def scaled(pixels: np.ndarray, width: int) -> np.ndarray:
    """``pixels`` resized to ``width`` across, keeping the aspect."""
    oiio = _oiio()
    height = max(1, round(pixels.shape[0] * width / pixels.shape[1]))
    return _pixels(oiio.ImageBufAlgo.resize(_buffer(pixels), roi=oiio.ROI(0, width, 0, height, 0, 1, 0, 3)))


def gif_frame(pixels: np.ndarray, width: int) -> Any:
    """One frame for :func:`gif`: scaled to ``width`` and reduced to a 128-colour palette (a
    Pillow image, a tenth of the frame's size, so a long clip's frames can wait in memory)."""
    try:
        from PIL import Image
    except ImportError:
        raise StageError("preview: Pillow is not installed (it encodes the GIF); pip install Pillow") from None
    height, source_width = pixels.shape[:2]
    size = (width, max(1, round(height * width / source_width)))
    return Image.fromarray(pixels).resize(size, Image.Resampling.BILINEAR).quantize(colors=128, method=Image.Quantize.MEDIANCUT)


def gif(frames: list[Any], *, frame_ms: float) -> bytes:
    """An animated GIF of :func:`gif_frame` frames, looping, ``frame_ms`` per frame."""
    out = io.BytesIO()
    # GIF delays are in hundredths of a second; Pillow rounds the milliseconds it is given.
    frames[0].save(out, format="GIF", save_all=True, append_images=frames[1:], duration=max(20, int(round(frame_ms / 10.0)) * 10), loop=0, disposal=1)
    return out.getvalue()
