"""Readiness checks run by ``GET /readyz``: the data dir, the compiled kernels, and the job
queue backend."""

from __future__ import annotations

import os
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from service.settings import Settings

__all__ = [
    "KERNELS_READY",
    "Check",
    "ReadinessCheck",
    "data_dir_writable",
    "default_checks",
    "kernels_compiled",
    "queue_reachable",
]


@dataclass(frozen=True)
class Check:
    """Outcome of one readiness check."""

    name: str
    ok: bool
    detail: str = ""


ReadinessCheck = Callable[[Settings], Check]


def write_probe(path: Path, prefix: str) -> None:
    """Create ``path`` if missing and write (then remove) a file in it; raises OSError."""
    path.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=prefix, dir=path)
    os.close(fd)
    os.unlink(name)


def data_dir_writable(settings: Settings) -> Check:
    """The data dir exists (it is created if missing) and a file can be written in it."""
    path = settings.data_dir
    try:
        write_probe(path, ".readyz-")
    except OSError as exc:
        return Check("data_dir", False, f"{path}: {exc.strerror or exc}")
    return Check("data_dir", True, str(path))


class QueueProbe(Protocol):
    """Something that can tell whether the job queue answers."""

    def queue_check(self) -> tuple[bool, str]:
        """``(ok, detail)``."""
        ...


def queue_reachable(probe: QueueProbe) -> ReadinessCheck:
    """A check that the job queue backend (Redis, or the SQLite file) answers."""

    def check(settings: Settings) -> Check:
        ok, detail = probe.queue_check()
        return Check("queue", ok, detail)

    return check


KERNELS_READY = threading.Event()
"""Set once :func:`service.warmup.warm_kernels` has run in this process (compiled code is
per process). Here, not in :mod:`service.warmup`, so that importing the checks (as
``mrobot worker`` does) imports no kinematics."""


def kernels_compiled(settings: Settings) -> Check:
    """The FK and IK kernels are compiled (:mod:`service.warmup`); until then requests are
    answered, more slowly, and the first ones wait for the compiler."""
    if KERNELS_READY.is_set():
        return Check("kernels", True, "compiled")
    return Check("kernels", False, "compiling (requests are answered, more slowly)")


def default_checks() -> list[ReadinessCheck]:
    """The checks that need nothing but the settings: the data dir and the kernels
    (``create_app`` adds the queue's)."""
    return [data_dir_writable, kernels_compiled]
