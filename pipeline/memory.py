"""How mocap's processes reuse freed memory.

A stage allocates and frees arrays of a few hundred kilobytes to a few megabytes clip after clip
(a 927-frame clip of 100 joints: 3 MB of world positions, 3 MB of world rotations). By default
glibc serves such blocks with ``mmap`` and hands them back to the system when they are freed (or
trims its heap once 128 kB at its top are free), so the next clip touches fresh pages again, and
each first touch is a page fault. On virtual machines a fault is dear: 4.5 us per 4 kB page was
measured on a two-core cloud VM, 1490 faults (6.7 ms) for one forward-kinematics pass over that
clip, more than the pass's own arithmetic (2.2 ms).

:func:`keep_freed_memory` asks glibc to serve blocks under :data:`MMAP_THRESHOLD_BYTES` from its
heap and to keep up to :data:`TRIM_THRESHOLD_BYTES` of freed heap for reuse; the map stage then
runs without page faults from its second clip on. The peak memory a clip needs is unchanged; a
process holds on to at most that much more between clips. The command line calls it when it
starts and passes the same settings to the processes it starts (Dask workers, isolated stages)
through glibc's environment variables; a program that runs stages itself may call it too. On
other C libraries (musl, macOS, Windows) it does nothing.
"""

from __future__ import annotations

import ctypes
import os

__all__ = ["keep_freed_memory", "MMAP_THRESHOLD_BYTES", "TRIM_THRESHOLD_BYTES"]

#: Blocks under this size come from the heap, not from ``mmap`` (glibc's largest, 32 MB).
MMAP_THRESHOLD_BYTES = 32 * 1024 * 1024
#: Freed heap kept for reuse before glibc gives any back to the system.
TRIM_THRESHOLD_BYTES = 256 * 1024 * 1024

# mallopt's parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_ENVIRONMENT = {"MALLOC_MMAP_THRESHOLD_": MMAP_THRESHOLD_BYTES, "MALLOC_TRIM_THRESHOLD_": TRIM_THRESHOLD_BYTES}


def keep_freed_memory() -> bool:
    """Keep freed memory for reuse in this process and the ones it starts (see the module
    docstring). Settings the user gave through glibc's environment variables stand. Returns
    whether this process's C library took the settings (False on anything but glibc)."""
    for name, value in _ENVIRONMENT.items():
        os.environ.setdefault(name, str(value))
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
        libc.gnu_get_libc_version  # noqa: B018 - only glibc has it; mallopt's parameters are glibc's
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    taken = True
    for parameter, name in ((_M_MMAP_THRESHOLD, "MALLOC_MMAP_THRESHOLD_"), (_M_TRIM_THRESHOLD, "MALLOC_TRIM_THRESHOLD_")):
        try:
            value = int(os.environ[name])
        except ValueError:
            continue  # glibc ignores a setting it cannot read, and so does this
        taken = bool(mallopt(parameter, value)) and taken
    return taken
