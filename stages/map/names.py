"""Bone-name normalisation: the many spellings of one joint reduced to one key.

``key("mixamorig:LeftUpLeg") == key("LeftUpLeg") == "L:upleg"``; ``key("thigh_l") == "L:thigh"``;
``key("DEF-upper_arm.L") == "L:upperarm"``; ``key("Character1_Spine") == "spine"``;
``key("左ひじ") == "L:ひじ"`` (MMD).

Rules, in order: drop everything up to the last ``:`` or ``|`` (namespaces, paths); drop a known
rig prefix (``Character1_``, ``mixamorig``, ``Bip01``, ``DEF-``, ``ORG-``, ``MCH-``, ``b_``, Character
Creator's ``CC_Base_`` and ``RL_``, VRoid's ``J_Bip_C_`` and ``J_Bip_``, OptiTrack's ``Skeleton001_``);
find the side (``左``/``右`` anywhere, ``Left``/``Right`` or ``L``/``R`` at either end, as a word of its own or as a
CamelCase initial such as ``LHipJoint`` or Daz's ``lShldrBend``; ``.L``, ``_l``, ``-L``); lower-case and
drop separators; a twist, roll or share helper's number loses its leading zeros (``ThighTwist01``,
``thigh_twist_01`` and ``ThighTwist1`` are one key). The side is a word, never a letter inside one:
``LowerBack`` has no side.

:func:`is_helper` tells the helper joints riggers add beside a limb's bones (twist, roll, share,
corrective joints, breasts, ribs): never a bone's start or end, though a preset may fold them in.
"""

from __future__ import annotations

import functools
import re

__all__ = ["key", "side_of", "is_helper", "is_thumb"]

_PREFIX = re.compile(
    r"^(?:character\d*_|mixamorig\d*_?|bip\d*[_ ]?|def[-_]|org[-_]|mch[-_]|cc_base_|rl_|j_bip_c_|j_bip_|skeleton\d*_|b_)", re.IGNORECASE
)
_SEPARATORS = re.compile(r"[\s_.\-]+")
_HELPER_NUMBER = re.compile(r"(twist|roll|share|sharebone)0*(\d+)$")
_HELPER = re.compile(r"twist|roll|share|corrective|helper|breast|ribs|pectoral|bulge", re.IGNORECASE)
_THUMB = re.compile(r"thumb|親指|finger0", re.IGNORECASE)  # 3ds Max Biped's Finger0 is the thumb


def _split_side(name: str) -> tuple[str | None, str]:
    for mark, side in (("左", "L"), ("右", "R")):  # Japanese (MMD) and Chinese rigs
        if mark in name:
            return side, name.replace(mark, "", 1)
    lowered = name.lower()
    for word, side in (("left", "L"), ("right", "R")):
        if lowered.startswith(word):
            return side, name[len(word) :]
        if lowered.endswith(word) and len(name) > len(word):
            return side, name[: -len(word)]
    match = re.match(r"^([LlRr])(?:[_.\- ]+|(?=[A-Z]))", name)  # "L_Hip", "LHipJoint", "lShldrBend"
    if match:
        return match.group(1).upper(), name[match.end() :]
    match = re.search(r"(?:[_.\- ]+)([LlRr])$", name)  # "thigh_l", "hand.L", "Arm-R"
    if match:
        return match.group(1).upper(), name[: match.start()]
    return None, name


@functools.lru_cache(maxsize=8192)
def key(name: str) -> str:
    """The normalised key of a joint name: ``"<side>:<core>"`` or ``"<core>"``."""
    base = re.split(r"[:|]", name)[-1]
    base = _PREFIX.sub("", base.strip())
    side, core = _split_side(base.strip("_.- "))
    core = _HELPER_NUMBER.sub(r"\1\2", _SEPARATORS.sub("", core).lower())
    return f"{side}:{core}" if side else core


def is_helper(name: str) -> bool:
    """Whether a joint is a helper beside a limb's bones (twist, roll, share, corrective...)."""
    return bool(_HELPER.search(key(name)))


def is_thumb(name: str) -> bool:
    """Whether a joint is a thumb's (``Thumb1``, ``thumb_01_l``, Biped's ``Finger0``, ``左親指０``...)."""
    return bool(_THUMB.search(key(name)))


def side_of(name: str) -> str | None:
    """``"L"``, ``"R"`` or ``None`` for a joint name."""
    k = key(name)
    return k[0] if len(k) > 1 and k[1] == ":" else None
