"""A ufbx scene opened for reading, with the reference counting the ufbx 0.0.5 bindings get wrong.

What goes wrong in the bindings (``ufbx`` 0.0.5, measured with ``sys.getrefcount``)
    Each scene element (node, mesh, skin cluster...) is wrapped in one Python object, cached per
    element in the scene's context object, which the garbage collector walks.

    * The cache holds every wrapper it creates without a reference of its own.
    * An item of an element list (``scene.nodes[i]``, ``for child in node.children``) comes back
      without a new reference when its wrapper already exists.
    * An element-valued field (``node.parent``, ``cluster.bone_node``, ``connection.src``) is kept
      in a slot of the object it was read from; its first read stores it there without a reference.
    * Releasing the scene (``Scene.free()``, or its context's deallocation) leaves the context with
      a dangling pointer to its freed cache, which the next collection walks; and a context
      collected as part of a reference cycle (it and its wrappers form one) is released after the
      collector cleared its name, which its deallocation then releases again.

    Any of these kills the interpreter with SIGSEGV inside a later garbage collection, far from
    the line that caused it. A plain ``load_file`` then ``del`` is fine: it makes no wrapper.

The rule kept here
    Every element the reader touches goes through :meth:`FbxScene.items` or :meth:`FbxScene.get`,
    which add the missing reference (one per list item received; one per field slot, on its first
    read) and hold each wrapper. :meth:`FbxScene.close` then frees the scene explicitly (its cache
    releases the references it now owns), takes the context out of the collector's sight, and
    drops the wrappers, so the context goes by reference counting and is never walked again.
    Fields that are not elements (numbers, names, matrices, enums, lists of keys, baked
    animation) are plain copies and are read directly.
"""

from __future__ import annotations

import ctypes
import gc
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

__all__ = ["FbxScene"]

_incref = ctypes.pythonapi.Py_IncRef
_incref.argtypes = [ctypes.py_object]
_incref.restype = None
_untrack = ctypes.pythonapi.PyObject_GC_UnTrack
_untrack.argtypes = [ctypes.py_object]
_untrack.restype = None


class FbxScene:
    """One ufbx scene (loaded, or evaluated at a time) and every element wrapper read from it.

    A context manager: the scene is freed on exit. Read elements with :meth:`items` and
    :meth:`get` only; nothing read from it may be used after :meth:`close`.
    """

    def __init__(self, ufbx: Any, scene: Any) -> None:
        self.ufbx = ufbx
        self.scene = scene
        self._held: list[Any] = []
        self._read_slots: set[tuple[int, str]] = set()

    @classmethod
    def load(cls, ufbx: Any, path: Path, **options: Any) -> FbxScene:
        """``ufbx.load_file(path, **options)`` (raises ufbx's errors)."""
        return cls(ufbx, ufbx.load_file(str(path), **options))

    def evaluate(self, anim: Any, time_s: float) -> FbxScene:
        """The scene evaluated at ``time_s`` (a scene of its own: close it when read)."""
        return FbxScene(self.ufbx, self.ufbx.evaluate_scene(self.scene, anim, time_s))

    def items(self, elements: Any) -> list[Any]:
        """The elements of a ufbx element list (``scene.nodes``, ``node.children``, ...)."""
        out = []
        for index in range(len(elements)):
            element = elements[index]
            if element is None:
                continue
            _incref(element)  # the reference the bindings did not add for this item
            self._held.append(element)
            out.append(element)
        return out

    def get(self, holder: Any, name: str) -> Any:
        """The element-valued field ``name`` of ``holder`` (``None`` when it is empty)."""
        value = getattr(holder, name)
        slot = (id(holder), name)
        if slot not in self._read_slots:
            self._read_slots.add(slot)
            self._held.append(holder)  # keeps id(holder) from naming another object later
            if value is not None:
                _incref(value)  # the reference the bindings did not add for the slot
        if value is not None:
            self._held.append(value)
        return value

    def walk(self) -> Iterator[tuple[Any, Any]]:
        """Every node from the scene root down, with its parent node (``None`` for the root),
        depth first, parents before children."""
        stack: list[tuple[Any, Any]] = [(self.get(self.scene, "root_node"), None)]
        while stack:
            node, parent = stack.pop()
            yield node, parent
            stack.extend((child, node) for child in reversed(self.items(node.children)))

    def close(self) -> None:
        """Free the scene and drop every wrapper read from it (see the module docstring)."""
        scene, self.scene = self.scene, None
        if scene is None:
            return
        contexts = [o for o in gc.get_referents(scene) if type(o).__name__ == "Context"]
        enabled = gc.isenabled()
        gc.disable()  # no collection may walk a context between its release and its untracking
        try:
            scene.free()
            for context in contexts:
                _untrack(context)
            self._held.clear()
            self._read_slots.clear()
            del scene, contexts
        finally:
            if enabled:
                gc.enable()

    def __enter__(self) -> FbxScene:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, tb: TracebackType | None) -> None:
        self.close()
