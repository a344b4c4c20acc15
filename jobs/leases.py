"""Leases: the heartbeat file of a running task, rewritten every few seconds by a thread.

A lease ``<job>/leases/<name>.json`` exists while a worker runs chunk ``<name>`` (or the
finalisation, ``final``). Its content names the worker (host, pid), the attempt and the
runs done so far; its modification time moves at every beat. The reaper calls a lease
stale when it has not changed for ``stale_s`` of the reaper's own clock (so clocks of
other machines do not matter), or at once when it names a dead process on this host.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import orjson

from jobs.files import dump, publish_once, replace_atomic

__all__ = ["Lease", "LeaseInfo", "host_identity", "read_lease"]


def host_identity() -> str:
    """This host as leases name it: the host name and the pid namespace (so containers
    sharing a host name but not their pids do not judge each other's processes)."""
    try:
        namespace = os.stat("/proc/self/ns/pid").st_ino
    except OSError:
        return socket.gethostname()
    return f"{socket.gethostname()}/pidns:{namespace}"


@dataclass(frozen=True)
class LeaseInfo:
    """A lease as seen by a reader.

    Attributes:
        name: chunk number as a string, or ``"final"``.
        signature: (mtime in ns, size); it changes at every heartbeat.
        data: the decoded content (``{}`` if it was being replaced while read).
    """

    name: str
    signature: tuple[int, int]
    data: dict[str, Any]

    @property
    def attempt(self) -> int:
        """The attempt number of the task that holds the lease (1 = first)."""
        value = self.data.get("attempt", 1)
        return value if isinstance(value, int) else 1

    @property
    def done(self) -> int:
        """Runs finished so far by the holder."""
        value = self.data.get("done", 0)
        return value if isinstance(value, int) else 0

    def holder_is_dead_here(self) -> bool:
        """True if the holder ran on this host and its process no longer exists."""
        if self.data.get("host") != host_identity():
            return False
        pid = self.data.get("pid")
        if not isinstance(pid, int) or pid <= 0:
            return False
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        except PermissionError:
            return False
        return False


def read_lease(path: Path) -> LeaseInfo | None:
    """The lease at ``path``, or ``None`` if there is none."""
    try:
        st = path.stat()
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    try:
        data = orjson.loads(raw)
    except orjson.JSONDecodeError:
        data = {}
    return LeaseInfo(
        path.stem, (st.st_mtime_ns, st.st_size), data if isinstance(data, dict) else {}
    )


class Lease:
    """The lease of one running task, with a heartbeat thread while it is held.

    Args:
        path: the lease file.
        attempt: attempt number of the task.
        heartbeat_s: interval of the beats [s].
    """

    def __init__(self, path: Path, *, attempt: int, heartbeat_s: float) -> None:
        self.path = path
        self.attempt = attempt
        self.heartbeat_s = heartbeat_s
        self.token = secrets.token_hex(8)
        self.done = 0
        self._beats = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = time.time()

    def _content(self) -> bytes:
        self._beats += 1
        return dump(
            {
                "token": self.token,
                "host": host_identity(),
                "pid": os.getpid(),
                "attempt": self.attempt,
                "done": self.done,
                "beat": self._beats,
                "started": self._started,
            }
        )

    def acquire(self, *, exclusive: bool = False) -> bool:
        """Write the lease and start beating; with ``exclusive``, only if none exists."""
        if exclusive:
            if not publish_once(self.path, self._content()):
                return False
        else:
            replace_atomic(self.path, self._content(), durable=False)
        self._thread = threading.Thread(target=self._beat, name=f"lease-{self.path.stem}")
        self._thread.daemon = True
        self._thread.start()
        return True

    def progress(self, done: int) -> None:
        """Record ``done`` finished runs (written at the next beat)."""
        self.done = done

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            with contextlib.suppress(OSError):
                replace_atomic(self.path, self._content(), durable=False)

    def release(self) -> None:
        """Stop beating and remove the lease if it is still ours."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        current = read_lease(self.path)
        if current is not None and current.data.get("token") == self.token:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
