"""Results worked out once per object: caches keyed by the object's identity.

``functools.lru_cache`` keys on the argument's hash; for the frozen dataclasses here (a
:class:`~mocap.pipeline.rig.Rig` of nested tuples, a mapping) hashing walks the whole object on
every call, which costs more than the cached work on short clips. :func:`per_object` keys on
``id()`` instead and holds the object itself beside its result, so an id is never reused while its
entry lives; the cache keeps the ``maxsize`` objects used last.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def per_object(maxsize: int = 32) -> Callable[[Callable[[T], R]], Callable[[T], R]]:
    """Decorate a one-argument function so that its result is worked out once per argument object
    (by identity, not equality); results must be treated as read-only."""

    def decorate(function: Callable[[T], R]) -> Callable[[T], R]:
        entries: OrderedDict[int, tuple[Any, R]] = OrderedDict()

        @functools.wraps(function)
        def cached(obj: T) -> R:
            key = id(obj)
            entry = entries.get(key)
            if entry is not None and entry[0] is obj:
                entries.move_to_end(key)
                return entry[1]
            result = function(obj)
            entries[key] = (obj, result)
            if len(entries) > maxsize:
                entries.popitem(last=False)
            return result

        cached.cache_clear = entries.clear  # type: ignore[attr-defined]
        return cached

    return decorate
