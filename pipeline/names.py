"""Output names from names found inside files.

Take names (FBX animation stacks, glTF animations), clip names and input stems come from a file's
author, not from the user, so each is made a safe single path component before it names a folder
or a file under OUT: no separator (``/`` or ``\\``), no ``..``, no control character, none of the
characters or names Windows refuses (``<>:"|?*``, ``CON``, ``NUL``, ``COM1``...), not hidden (no
leading dot), no trailing dot or space, and at most :data:`MAX_BYTES` bytes of UTF-8 (a longer
name keeps its start and gets a short hash of the whole, so two long names stay apart). Reports
show the name as it was in the file beside the folder it got.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence

__all__ = ["MAX_BYTES", "safe_component", "unique_components"]

#: The longest component made, in bytes of UTF-8 (file systems allow 255; room is left for the
#: writers' suffixes such as ``_contact_sheet.png``).
MAX_BYTES = 120

_UNSAFE = re.compile(r'[\x00-\x1f\x7f/\\<>:"|?*]')
_RESERVED = {"CON", "PRN", "AUX", "NUL", *(f"COM{i}" for i in range(1, 10)), *(f"LPT{i}" for i in range(1, 10))}


def _digest(name: str) -> str:
    return hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]


def safe_component(name: str, *, max_bytes: int = MAX_BYTES) -> str:
    """``name`` as a safe single path component (see the module docstring); unchanged when it is one."""
    text = _UNSAFE.sub("_", name)
    text = text.rstrip(" .")
    if text.startswith("."):
        text = "_" + text[1:]
    if not text:
        text = "_" * max(1, min(len(name), 8)) if name else "clip"
    if text.split(".")[0].upper() in _RESERVED:
        text = "_" + text
    encoded = text.encode("utf-8", "surrogatepass")
    if len(encoded) > max_bytes:
        head = encoded[: max_bytes - 9].decode("utf-8", "ignore").rstrip(" .")
        text = f"{head}~{_digest(name)}"
    return text


def unique_components(names: Sequence[str]) -> list[str]:
    """:func:`safe_component` of each name, with ``-2``, ``-3``... after a name already taken (compared
    without case, as case-insensitive file systems would)."""
    taken: set[str] = set()
    out = []
    for name in names:
        base = safe_component(name)
        candidate, count = base, 1
        while candidate.casefold() in taken:
            count += 1
            candidate = safe_component(f"{base}-{count}")
        taken.add(candidate.casefold())
        out.append(candidate)
    return out
