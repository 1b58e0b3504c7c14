"""Biovision BVH: read and write.

Reading accepts every channel order, mixed orders in one skeleton, position channels on any joint,
End Sites, CRLF/LF/CR/mixed line endings, tabs, unindented lines, exponents such as ``e-007``, and a
``Frames:`` count that disagrees with the data (the data wins, with a warning). Lengths are converted
to meters (units detected from the rest height, or declared) and a Z-up file is turned to +Y up.

Semantics: a joint's position channels replace its OFFSET (as Blender and MotionBuilder read them);
rotation channels are intrinsic Euler angles in the order listed (``Zrotation Xrotation Yrotation``
is ``Rz @ Rx @ Ry``).

Writing keeps joint names, channel layouts, end sites and the exact frame time of a BVH source, and
uses the source's units and up axis by default, so read -> write -> read is lossless (world joint
positions agree to well under 1e-6 m). Motions from other sources get ``Xposition Yposition
Zposition Zrotation Xrotation Yrotation`` on the root and ``Zrotation Xrotation Yrotation`` below.
"""

from __future__ import annotations

import math
import mmap
import os
import re
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from mocap.pipeline import rotations as rot
from mocap.pipeline.boundary import Z_UP_TO_Y_UP, change_basis, detect_up_axis, resolve_units, unit_for_writing
from mocap.pipeline.errors import InputError, MocapError
from mocap.pipeline.formats import Format, ReadOptions, Warn, WriteOptions
from mocap.pipeline.motion import MAX_FRAME_TIME_S, MIN_FRAME_TIME_S, Motion, SourceInfo
from mocap.pipeline.skeleton import Skeleton

from . import _bvhscan_numpy

try:  # the optional C scanner, built by `pip install`; the numpy one is the fallback
    from . import _bvhscan as _scanner  # type: ignore[attr-defined]

    SCANNER = "c"
except ImportError:  # pragma: no cover - depends on the build
    _scanner = _bvhscan_numpy
    SCANNER = "numpy"

__all__ = ["BVH", "read_bvh", "write_bvh", "SCANNER"]

_CHANNEL_NAMES = {
    "xposition": "Xposition",
    "yposition": "Yposition",
    "zposition": "Zposition",
    "xrotation": "Xrotation",
    "yrotation": "Yrotation",
    "zrotation": "Zrotation",
}
_MAX_ABS_VALUE = 1e7  # in file units: larger values are corruption, not motion
_MOTION_RE = re.compile(rb"^[ \t]*MOTION[ \t\r]*$", re.MULTILINE)
_FRAMES_RE = re.compile(rb"[ \t]*Frames[ \t]*:?[ \t]*([^\s]*)[ \t\r]*(?:\n|$)")
_FRAME_TIME_RE = re.compile(rb"[ \t]*Frame[ \t]+Time[ \t]*:?[ \t]*([^\s]*)[ \t\r]*(?:\n|$)")


@dataclass
class _Node:
    """One joint of the header while parsing (per joint, never per frame)."""

    name: str
    parent: int
    line: int
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    channels: tuple[str, ...] = ()
    end_sites: list[tuple[float, float, float]] = field(default_factory=list)


class _Header:
    """Recursive-descent parser over the header's tokens, each with its line number."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines = text.split("\n")
        self.tokens: list[tuple[str, int, int]] = []  # (token, line number, index within its line)
        for number, line in enumerate(self.lines, start=1):
            self.tokens.extend((part, number, i) for i, part in enumerate(line.split()))
        self.pos = 0
        self.nodes: list[_Node] = []
        self.last_line = text.count("\n") + 1

    def error(self, message: str, line: int | None = None) -> InputError:
        return InputError(self.path, message, line=line if line is not None else self._line())

    def _line(self) -> int:
        if self.pos < len(self.tokens):
            return self.tokens[self.pos][1]
        return self.tokens[-1][1] if self.tokens else self.last_line  # the end: the last line with text

    def rest_of_line(self, line: int, index: int) -> str:
        """The text after token ``index`` of line ``line``."""
        return " ".join(self.lines[line - 1].split()[index + 1 :])

    def next(self, what: str) -> tuple[str, int, int]:
        if self.pos >= len(self.tokens):
            raise self.error(f"unexpected end of the hierarchy, expected {what}")
        token = self.tokens[self.pos]
        self.pos += 1
        return token

    def expect(self, keyword: str) -> int:
        token, line, _ = self.next(f"'{keyword}'")
        if token.upper() != keyword.upper():
            raise self.error(f"expected '{keyword}', got {token[:40]!r}", line)
        return line

    def number(self, what: str) -> float:
        token, line, _ = self.next(what)
        try:
            value = float(token)
        except ValueError:
            raise self.error(f"expected a number for {what}, got {token[:40]!r}", line) from None
        if not math.isfinite(value) or abs(value) > _MAX_ABS_VALUE:
            raise self.error(f"{what} is {token[:40]!r}, expected a finite value", line)
        return value

    def parse(self) -> list[_Node]:
        token, line, _ = self.next("'HIERARCHY'")
        if token.upper() != "HIERARCHY":
            raise self.error(f"not a BVH file: expected 'HIERARCHY', got {token[:40]!r}", line)
        token, line, index = self.next("'ROOT'")
        if token.upper() != "ROOT":
            raise self.error(f"expected 'ROOT', got {token[:40]!r}", line)
        self._joint(-1, self.rest_of_line(line, index), line)
        if self.pos < len(self.tokens):
            token, line, _ = self.tokens[self.pos]
            if token.upper() == "ROOT":
                raise self.error("a second ROOT: skeletons with several roots are not supported", line)
            raise self.error(f"unexpected {token[:40]!r} after the hierarchy, expected 'MOTION'", line)
        return self.nodes

    def _joint(self, parent: int, rest: str, line: int) -> None:
        name = rest.split("{")[0].strip()
        if not name:
            raise self.error("joint has no name", line)
        node = _Node(name=name, parent=parent, line=line)
        index = len(self.nodes)
        self.nodes.append(node)
        # The name took the rest of its line: skip those tokens.
        while self.pos < len(self.tokens) and self.tokens[self.pos][1] == line and self.tokens[self.pos][0] != "{":
            self.pos += 1
        self.expect("{")
        while True:
            token, tline, tindex = self.next("'}'")
            word = token.upper()
            if word == "}":
                return
            if word == "OFFSET":
                node.offset = (self.number("OFFSET x"), self.number("OFFSET y"), self.number("OFFSET z"))
            elif word == "CHANNELS":
                count_token, cline, _ = self.next("a channel count")
                if not count_token.isdigit() or int(count_token) > 6:
                    raise self.error(f"expected a channel count from 0 to 6, got {count_token[:40]!r}", cline)
                channels = []
                for _ in range(int(count_token)):
                    ctoken, ctline, _ = self.next("a channel name")
                    canonical = _CHANNEL_NAMES.get(ctoken.lower())
                    if canonical is None:
                        raise self.error(
                            f"unknown channel {ctoken[:40]!r}; expected one of {sorted(_CHANNEL_NAMES.values())}", ctline
                        )
                    if canonical in channels:
                        raise self.error(f"channel {canonical} is listed twice for joint {name!r}", ctline)
                    channels.append(canonical)
                node.channels = tuple(channels)
            elif word == "JOINT":
                self._joint(index, self.rest_of_line(tline, tindex), tline)
            elif word == "END":
                while self.pos < len(self.tokens) and self.tokens[self.pos][1] == tline and self.tokens[self.pos][0] != "{":
                    self.pos += 1
                self.expect("{")
                offset = (0.0, 0.0, 0.0)
                while True:
                    etoken, eline, _ = self.next("'}'")
                    if etoken == "}":
                        break
                    if etoken.upper() != "OFFSET":
                        raise self.error(f"expected 'OFFSET' or '}}' in End Site, got {etoken[:40]!r}", eline)
                    offset = (self.number("OFFSET x"), self.number("OFFSET y"), self.number("OFFSET z"))
                node.end_sites.append(offset)
            else:
                raise self.error(f"expected OFFSET, CHANNELS, JOINT, End Site or '}}', got {token[:40]!r}", tline)


def _check_bytes(path: Path, data: bytes | mmap.mmap) -> bytes | mmap.mmap:
    head = data[:4096]
    if not head.strip() and not bytes(data).strip():
        raise InputError(path, "file is empty", line=1)
    if b"\x00" in head:
        raise InputError(path, "not a BVH file: binary data (NUL bytes)", line=1)
    if data.find(b"\n") < 0 and data.find(b"\r") >= 0:
        return bytes(data).replace(b"\r", b"\n")  # classic Mac line endings
    return data


def _decode(data: bytes) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _frame_time(path: Path, token: str, line: int) -> Fraction:
    try:
        value = Fraction(token)
    except (ValueError, ZeroDivisionError, OverflowError):
        raise InputError(path, f"Frame Time: expected a number of seconds, got {token[:40]!r}", line=line) from None
    if not MIN_FRAME_TIME_S <= value <= MAX_FRAME_TIME_S:
        raise InputError(path, f"Frame Time: expected {float(MIN_FRAME_TIME_S):g} to {float(MAX_FRAME_TIME_S):g} seconds, got {token[:40]!r}", line=line)
    return value


def read_bvh(path: Path, options: ReadOptions = ReadOptions(), warn: Warn = lambda _: None) -> list[Motion]:
    """Read a BVH file into one clip in meters, +Y up. Raises InputError naming file and line."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            size = os.fstat(handle.fileno()).st_size
            # Large files are mapped rather than copied; the scanner reads the pages in place.
            mapped = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) if size > (1 << 20) else None
            data: bytes | mmap.mmap = mapped if mapped is not None else handle.read()
    except OSError as exc:
        raise InputError(path, f"cannot read: {exc.strerror or exc}") from None
    try:
        return _read_data(path, data, options, warn)
    finally:
        if mapped is not None:
            mapped.close()


def _read_data(path: Path, data: bytes | mmap.mmap, options: ReadOptions, warn: Warn) -> list[Motion]:
    data = _check_bytes(path, data)
    match = _MOTION_RE.search(data)
    nodes = _Header(path, _decode(bytes(data[: match.start()] if match else data))).parse()
    if match is None:
        raise InputError(path, "no MOTION section after the hierarchy", line=bytes(data).count(b"\n") + 1)
    line = data[: match.start()].count(b"\n") + 2  # the line after MOTION
    pos = data.find(b"\n", match.end())
    pos = len(data) if pos < 0 else pos + 1
    while pos < len(data) and data[pos] in b" \t\r\n":  # blank lines before Frames:
        line += data[pos] == 10
        pos += 1
    frames_match = _FRAMES_RE.match(data, pos)
    if frames_match is None:
        raise InputError(path, "expected 'Frames: <count>' after MOTION", line=line)
    declared_token = frames_match.group(1).decode("latin-1")
    if not declared_token.isdigit():
        raise InputError(path, f"Frames: expected a whole number, got {declared_token[:40]!r}", line=line)
    declared = int(declared_token)
    pos, line = frames_match.end(), line + 1
    time_match = _FRAME_TIME_RE.match(data, pos)
    if time_match is None:
        raise InputError(path, "expected 'Frame Time: <seconds>' after Frames", line=line)
    frame_time = _frame_time(path, time_match.group(1).decode("latin-1"), line)
    data_line = line + 1

    channel_count = sum(len(n.channels) for n in nodes)
    if channel_count == 0:
        raise InputError(path, "the hierarchy declares no channels", line=nodes[0].line)
    plan = _ChannelPlan(nodes)
    with memoryview(data) as view:
        block = view[time_match.end() :]
        try:
            values_bytes, rows_bytes, quats_bytes, error, bad_line, where, peak = _scanner.scan(
                block, channel_count, plan.rot_columns, plan.rot_axes
            )
            bad_token = bytes(block[where : where + 40]) if error == 2 else b""
        finally:
            block.release()
    if error == 1:
        raise InputError(
            path, f"expected {channel_count} values on this frame line (one per channel), got {where}", line=data_line + bad_line
        )
    if error == 2:
        token = bad_token.split()[0].decode("latin-1")
        raise InputError(path, f"expected a number, got {token!r}", line=data_line + bad_line)
    values = np.frombuffer(values_bytes, dtype=np.float64).reshape(-1, channel_count)
    if values.shape[0] == 0:
        raise InputError(path, "MOTION has no frame data", line=data_line)
    if not peak <= _MAX_ABS_VALUE:  # NaN fails too
        row, col = (int(x) for x in np.argwhere(~(np.abs(values) <= _MAX_ABS_VALUE))[0])
        row_line = int(np.frombuffer(rows_bytes, dtype=np.int32)[row])
        raise InputError(path, f"value {values[row, col]!r} in channel {col + 1} is not a usable number", line=data_line + row_line)
    if declared != values.shape[0]:
        warn(f"{path.name}: header says Frames: {declared} but the file has {values.shape[0]} frame lines; using the data")
    quats = np.frombuffer(quats_bytes, dtype=np.float64).reshape(values.shape[0], len(nodes), 4)
    return [_build_motion(path, nodes, plan, values, quats, frame_time, options, warn, declared)]


class _ChannelPlan:
    """Where each joint's channels sit in a frame line (per joint, computed once)."""

    def __init__(self, nodes: list[_Node]) -> None:
        count = len(nodes)
        self.rot_columns = np.full((count, 3), -1, dtype=np.int32)
        self.rot_axes = np.zeros((count, 3), dtype=np.int32)
        self.position_columns: list[tuple[int, int, int]] = []  # (joint, axis, column)
        self.orders: list[str] = []
        column = 0
        for j, node in enumerate(nodes):
            order = ""
            for name in node.channels:
                axis = "XYZ".index(name[0])
                if name.endswith("position"):
                    self.position_columns.append((j, axis, column))
                else:
                    self.rot_columns[j, len(order)] = column
                    order += name[0]
                column += 1
            self.orders.append(order)
            full = order + "".join(a for a in "XYZ" if a not in order)
            self.rot_axes[j] = ["XYZ".index(a) for a in full]


def _build_motion(
    path: Path,
    nodes: list[_Node],
    plan: _ChannelPlan,
    values: np.ndarray,
    quats: np.ndarray,
    frame_time: Fraction,
    options: ReadOptions,
    warn: Warn,
    declared: int,
) -> Motion:
    frames, count = values.shape[0], len(nodes)
    offsets = np.array([n.offset for n in nodes])
    position_columns = plan.position_columns
    root = np.broadcast_to(offsets[0], (frames, 3)).copy()
    joint_translations = None
    if any(j > 0 for j, _, _ in position_columns):
        joint_translations = np.broadcast_to(offsets, (frames, count, 3)).copy()
    for j, axis, col in position_columns:
        if j == 0:
            root[:, axis] = values[:, col]
        if joint_translations is not None:
            joint_translations[:, j, axis] = values[:, col]

    site_parents = [j for j, n in enumerate(nodes) for _ in n.end_sites]
    site_offsets = np.array([s for n in nodes for s in n.end_sites]).reshape(-1, 3)
    up_axis = detect_up_axis(offsets, [n.parent for n in nodes], site_parents, site_offsets, options.up_axis, path, warn)
    units, scale = resolve_units(
        offsets, [n.parent for n in nodes], site_parents, site_offsets, up_axis, options.units, path, warn
    )
    root = root * scale
    if joint_translations is not None:
        joint_translations = joint_translations * scale
    offsets_m = offsets * scale
    site_offsets_m = site_offsets * scale
    if up_axis == "z":
        (offsets_m, site_offsets_m, root, joint_translations), (quats,) = change_basis(
            Z_UP_TO_Y_UP, positions=(offsets_m, site_offsets_m, root, joint_translations), rotations=(quats,)
        )
    skeleton = Skeleton(
        names=tuple(n.name for n in nodes),
        parents=tuple(n.parent for n in nodes),
        offsets_m=offsets_m,
        end_site_parents=tuple(site_parents),
        end_site_offsets_m=site_offsets_m,
    )
    source = SourceInfo(
        path=path.name,
        format="bvh",
        units=units,
        meters_per_unit=scale,
        up_axis=up_axis,
        rotation_orders=tuple(plan.orders),
        channels=tuple(n.channels for n in nodes),
        extras={"declared_frames": declared},
    )
    try:
        return Motion(
            name=path.stem,
            skeleton=skeleton,
            frame_time_s=frame_time,
            root_translation_m=root,
            local_rotations_quat_wxyz=quats,
            local_translations_m=joint_translations,
            source=source,
        )
    except MocapError as exc:
        raise InputError(path, str(exc)) from None


# ----------------------------------------------------------------------------------------- writing


def _format_frame_time(value: Fraction) -> str:
    """The exact decimal of ``value`` when it has one of at most 15 digits, else 12 significant digits."""
    den = value.denominator
    twos = fives = 0
    while den % 2 == 0:
        den //= 2
        twos += 1
    while den % 5 == 0:
        den //= 5
        fives += 1
    places = max(twos, fives)
    if den == 1 and places <= 15:
        scaled = value * 10**places
        text = f"{int(scaled) // 10**places}.{int(scaled) % 10**places:0{places}d}" if places else f"{int(scaled)}.0"
        return text
    return f"{float(value):.12g}"


def _channel_layout(motion: Motion) -> list[tuple[str, ...]]:
    skel = motion.skeleton
    src = motion.source
    if src.format == "bvh" and len(src.channels) == skel.num_joints:
        layout = [tuple(c) for c in src.channels]
        # A joint whose translation is animated needs position channels to carry it.
        if motion.local_translations_m is not None:
            moving = np.ptp(motion.local_translations_m, axis=0).max(axis=-1) > 0
            for j in range(1, skel.num_joints):
                if moving[j] and not any(c.endswith("position") for c in layout[j]):
                    layout[j] = ("Xposition", "Yposition", "Zposition") + layout[j]
        return layout
    root = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
    layout = [root]
    moving = (
        np.ptp(motion.local_translations_m, axis=0).max(axis=-1) > 0
        if motion.local_translations_m is not None
        else np.zeros(skel.num_joints, dtype=bool)
    )
    for j in range(1, skel.num_joints):
        layout.append(root if moving[j] else root[3:])
    return layout


def write_bvh(motion: Motion, path: Path, options: WriteOptions = WriteOptions(), warn: Warn = lambda _: None) -> list[Path]:
    """Write ``motion`` as a BVH file at ``path``; returns ``[path]``."""
    path = Path(path)
    skel = motion.skeleton
    _, scale = unit_for_writing(motion.source, options.units)
    up_axis = motion.source.up_axis if options.up_axis == "source" else options.up_axis
    offsets = np.array(skel.offsets_m)
    sites = np.array(skel.end_site_offsets_m)
    translations = motion.joint_translations_m()
    quats = np.array(motion.local_rotations_quat_wxyz)
    # Rest rotations do not exist in BVH: full local rotations carry them, offsets stay as they are.
    if up_axis == "z":
        (offsets, sites, translations), (quats,) = change_basis(
            rot.conjugate(Z_UP_TO_Y_UP), positions=(offsets, sites, translations), rotations=(quats,)
        )
    translations = translations / scale
    offsets = offsets / scale
    sites = sites / scale
    decimals = max(6, min(12, math.ceil(-math.log10(1e-9 / scale))))
    layout = _channel_layout(motion)

    frames = motion.num_frames
    columns: list[np.ndarray] = []
    formats: list[str] = []
    for j, channels in enumerate(layout):
        order = "".join(c[0] for c in channels if c.endswith("rotation"))
        if order:
            full = order + "".join(a for a in "XYZ" if a not in order)
            angles = np.rad2deg(rot.to_euler(quats[:, j], full))
            if len(order) < 3:
                dropped = np.abs(angles[:, len(order) :]).max()
                if dropped > 1e-6:
                    warn(f"joint {skel.names[j]!r}: rotation about {full[len(order):]} dropped (up to {dropped:.3g} deg): its BVH channels do not carry it")
        for c in channels:
            if c.endswith("position"):
                columns.append(translations[:, j, "XYZ".index(c[0])])
                formats.append(f"%.{decimals}f")
            else:
                columns.append(angles[:, order.index(c[0])])
                formats.append("%.6f")
    table = np.stack(columns, axis=1) if columns else np.zeros((frames, 0))
    table = np.where(np.abs(table) < 0.5 * 10.0 ** -max(decimals, 6), 0.0, table)  # no "-0.000000"

    out: list[str] = ["HIERARCHY"]

    def number(v: float) -> str:
        text = f"{v:.{decimals}f}".rstrip("0").rstrip(".")
        return "0" if text in ("", "-0") else text

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        out.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {skel.names[j]}")
        out.append(f"{pad}{{")
        out.append(f"{pad}\tOFFSET {' '.join(number(v) for v in offsets[j])}")
        out.append(f"{pad}\tCHANNELS {len(layout[j])}{''.join(' ' + c for c in layout[j])}")
        for child in skel.children(j):
            emit(child, depth + 1)
        for s in skel.end_sites_of(j):
            out.append(f"{pad}\tEnd Site")
            out.append(f"{pad}\t{{")
            out.append(f"{pad}\t\tOFFSET {' '.join(number(v) for v in sites[s])}")
            out.append(f"{pad}\t}}")
        out.append(f"{pad}}}")

    emit(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {frames}")
    out.append(f"Frame Time: {_format_frame_time(motion.frame_time_s)}")
    line_format = " ".join(formats)
    body = "\n".join(line_format % tuple(row) for row in table.tolist())
    text = "\n".join(out) + "\n" + body + "\n"
    path.write_text(text, encoding="utf-8", newline="\n")
    return [path]


BVH = Format(
    name="bvh",
    extensions=(".bvh",),
    description="Biovision hierarchy (read and write)",
    read=read_bvh,
    write=write_bvh,
)
