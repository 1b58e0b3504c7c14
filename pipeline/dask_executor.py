"""The Dask executor: a client on an existing cluster (``--scheduler tcp://HOST:PORT``), or on a
local cluster of ``-j`` single-threaded worker processes started for the run and stopped after it.

Workers import mocap themselves (it must be installed where they run, with the same version and
plug-ins); tasks carry only paths, config file names and overrides, and return JSON text.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from .errors import ConfigError, InfrastructureError

__all__ = ["dask_client"]

_INSTALL_HINT = "pip install distributed"


@contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A ``distributed.Client`` on ``scheduler``, or on a local cluster of ``workers`` processes."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(f"--executor dask needs the distributed package; install it with `{_INSTALL_HINT}`") from None
    if scheduler:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise InfrastructureError(f"--scheduler {scheduler}: cannot reach the Dask scheduler ({exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    with LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with Client(cluster) as client:
            yield client
