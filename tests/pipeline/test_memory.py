"""The process memory policy: freed blocks of a few megabytes are reused, not faulted in again."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

_PROBE = textwrap.dedent(
    """
    import resource, sys
    import numpy as np
    if sys.argv[1] == "kept":
        from mocap.pipeline.memory import keep_freed_memory
        assert keep_freed_memory()
    def clip():  # a stage's arrays for a clip of 927 frames, 100 joints: alive together, then freed
        return [np.ones((927, 100, n)) for n in (3, 4, 3, 4, 9, 1, 3)]
    clip()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(10):
        clip()
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    """
)


def _faults(mode: str) -> int:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    # NumPy asks for transparent huge pages for its large arrays: whether the kernel has them free
    # at the moment changes the count of page faults (21,900 instead of 27,000 by default, on a
    # loaded machine), not the allocator's reuse that is measured here. Ordinary pages only.
    env["NUMPY_MADVISE_HUGEPAGE"] = "0"
    done = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, env=env, check=True)
    return int(done.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator only")
def test_kept_memory_is_reused_without_page_faults() -> None:
    # by default glibc gives most of the freed 20 MB (4900 pages) back to the system, and the
    # next clip faults over half of its pages in again
    assert _faults("default") > 10 * 2500
    assert _faults("kept") < 50


def test_settings_reach_child_processes_and_user_settings_stand(monkeypatch: pytest.MonkeyPatch) -> None:
    from mocap.pipeline.memory import MMAP_THRESHOLD_BYTES, keep_freed_memory

    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "1048576")
    keep_freed_memory()
    assert os.environ["MALLOC_MMAP_THRESHOLD_"] == str(MMAP_THRESHOLD_BYTES)
    assert os.environ["MALLOC_TRIM_THRESHOLD_"] == "1048576"
