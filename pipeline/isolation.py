"""Work in a child process, so that native code that dies (SIGSEGV, SIGABRT, the kernel's OOM
killer) or hangs takes down only the work it was doing.

A :class:`Child` runs ``work(send)`` in a forked copy of this process (no new interpreter, no
imports again: a fork costs milliseconds). ``send(message)`` passes a JSON-serialisable dict back
to the parent, one line of JSON on a pipe (nothing is pickled either way). When the child ends,
:attr:`Child.death` says how if it did not end well: the signal that killed it, its exit status,
or that it ran past its time limit and was killed. :class:`ChildPool` keeps up to N children
running at once and hands their messages to the parent as they come.

Where ``os.fork`` is missing (Windows), the work runs in this process instead, with the same
messages: nothing is isolated there.

The forked child gets stdout and stderr of its own (the parent's stream objects may hold locks
that a thread of the parent held at the fork), never runs the parent's exit handlers, and leaves
with ``os._exit``.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["Death", "Child", "ChildPool", "run_child", "can_fork"]

Send = Callable[[dict[str, Any]], None]
Work = Callable[[Send], None]

#: Exit status of a child whose work raised (the message before it says what).
_FAILED = 70


def can_fork() -> bool:
    return hasattr(os, "fork")


def signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


@dataclass(frozen=True)
class Death:
    """How a child ended when it did not end well.

    Attributes:
        signal: the number of the signal that killed it, if one did.
        status: its exit status otherwise.
        timed_out: it ran past its time limit and was killed for it.
        limit_s: that limit.
    """

    signal: int | None = None
    status: int | None = None
    timed_out: bool = False
    limit_s: float | None = None

    def describe(self) -> str:
        """``crashed (SIGSEGV)``, ``was killed (SIGKILL; out of memory?)``, ``ran past ...``."""
        if self.timed_out:
            return f"ran past the time limit of {self.limit_s:g} s (--clip-timeout) and was stopped"
        if self.signal is not None:
            if self.signal == signal.SIGKILL:
                return "was killed (SIGKILL; out of memory?)"
            return f"crashed ({signal_name(self.signal)})"
        return f"exited unexpectedly (status {self.status})"


def _child_streams() -> None:
    """Fresh stdout and stderr objects on the same descriptors (see the module docstring)."""
    sys.stdout = open(os.dup(1), "w", encoding="utf-8", errors="replace", closefd=True)  # noqa: SIM115
    sys.stderr = open(os.dup(2), "w", encoding="utf-8", errors="replace", closefd=True)  # noqa: SIM115


def _writer(fd: int) -> Send:
    def send(message: dict[str, Any]) -> None:
        data = (json.dumps(message, separators=(",", ":")) + "\n").encode("utf-8")
        view = memoryview(data)
        while view:
            written = os.write(fd, view)
            view = view[written:]

    return send


def _run_work(work: Work, send: Send) -> int:
    """The child's whole life; returns its exit status."""
    try:
        work(send)
        return 0
    except KeyboardInterrupt:
        return 130
    except BaseException as exc:  # reported to the parent, which decides what it means
        try:
            send({"kind": "error", "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()})
        except OSError:
            pass
        return _FAILED
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):
                pass


class Child:
    """``work(send)`` running in a child process (see the module docstring)."""

    def __init__(self, work: Work, *, timeout_s: float | None = None, tag: Any = None) -> None:
        self.tag = tag
        self.timeout_s = timeout_s
        self.death: Death | None = None
        self.done = False
        self._buffer = b""
        self._started = time.monotonic()
        self._status: int | None = None
        self._pending: list[dict[str, Any]] = []
        read_fd, write_fd = os.pipe()
        if can_fork():
            pid = os.fork()
            if pid == 0:  # the child
                status = _FAILED
                try:
                    os.close(read_fd)
                    _child_streams()
                    status = _run_work(work, _writer(write_fd))
                finally:
                    os._exit(status)
            self.pid = pid
        else:  # no isolation: the work runs here (see the module docstring)
            self.pid = 0
            self._status = _run_work(work, self._pending.append)
        os.close(write_fd)  # without fork, the pipe is only there to be selected as closed
        self.fd = read_fd
        os.set_blocking(read_fd, False)

    def restart_clock(self) -> None:
        """Start the time limit again (a new clip began)."""
        self._started = time.monotonic()

    @property
    def overdue(self) -> bool:
        return self.timeout_s is not None and time.monotonic() - self._started > self.timeout_s

    def read(self) -> tuple[list[dict[str, Any]], bool]:
        """The messages that arrived since the last call, and whether the pipe has closed."""
        closed = False
        chunks = []
        while True:
            try:
                chunk = os.read(self.fd, 1 << 16)
            except BlockingIOError:
                break
            if not chunk:
                closed = True
                break
            chunks.append(chunk)
        data = self._buffer + b"".join(chunks)
        *lines, self._buffer = data.split(b"\n")
        messages, self._pending = self._pending, []
        for line in lines:
            try:
                messages.append(json.loads(line))
            except ValueError:
                pass  # a child killed mid-line: its last message is lost, its death says the rest
        return messages, closed

    def kill(self) -> None:
        if not self.pid:
            return
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

    def reap(self, *, timed_out: bool = False) -> Death | None:
        """Wait for the child to end; its :class:`Death`, or ``None`` when it ended well."""
        os.close(self.fd)
        self.done = True
        if not self.pid:  # ran in this process
            signum, status = None, self._status
        else:
            _, raw = os.waitpid(self.pid, 0)
            signum = os.WTERMSIG(raw) if os.WIFSIGNALED(raw) else None
            status = os.WEXITSTATUS(raw) if os.WIFEXITED(raw) else None
        if timed_out:
            self.death = Death(timed_out=True, limit_s=self.timeout_s)
        elif signum is not None:
            self.death = Death(signal=signum)
        elif status not in (0, _FAILED):
            self.death = Death(status=status)
        return self.death


class ChildPool:
    """Up to ``size`` children at once; :meth:`events` yields ``(child, message)`` as messages
    arrive and ``(child, None)`` when a child has ended (``child.death`` says how)."""

    def __init__(self, size: int) -> None:
        self.size = max(1, size)
        self.running: list[Child] = []
        self._selector = selectors.DefaultSelector()

    @property
    def full(self) -> bool:
        return len(self.running) >= self.size

    def start(self, work: Work, *, timeout_s: float | None = None, tag: Any = None) -> Child:
        child = Child(work, timeout_s=timeout_s, tag=tag)
        self.running.append(child)
        self._selector.register(child.fd, selectors.EVENT_READ, child)
        return child

    def _end(self, child: Child, *, timed_out: bool = False) -> None:
        self._selector.unregister(child.fd)
        self.running.remove(child)
        child.reap(timed_out=timed_out)

    def events(self, *, wait_s: float = 0.5) -> Iterator[tuple[Child, dict[str, Any] | None]]:
        """What happened in the next ``wait_s`` seconds (or sooner)."""
        if not self.running:
            return
        for key, _ in self._selector.select(timeout=wait_s):
            child: Child = key.data
            messages, closed = child.read()
            for message in messages:
                yield child, message
            if closed:
                self._end(child)
                yield child, None
        for child in [c for c in self.running if c.overdue]:
            child.kill()
            messages, _ = child.read()
            for message in messages:
                yield child, message
            self._end(child, timed_out=True)
            yield child, None

    def stop(self) -> None:
        """Kill every running child (an interrupted run)."""
        for child in list(self.running):
            child.kill()
            self._end(child)
        self._selector.close()


def run_child(work: Work, *, timeout_s: float | None = None, on_message: Callable[[Child, dict[str, Any]], None]) -> Child:
    """Run one child to its end, passing its messages to ``on_message``; the ended child."""
    pool = ChildPool(1)
    child = pool.start(work, timeout_s=timeout_s)
    try:
        while pool.running:
            for who, message in pool.events():
                if message is not None:
                    on_message(who, message)
    except BaseException:
        pool.stop()
        raise
    return child
