"""Readiness checks run by ``GET /readyz``; the jobs issue appends the queue backend's."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass

from service.settings import Settings

__all__ = ["Check", "ReadinessCheck", "data_dir_writable", "default_checks"]


@dataclass(frozen=True)
class Check:
    """Outcome of one readiness check."""

    name: str
    ok: bool
    detail: str = ""


ReadinessCheck = Callable[[Settings], Check]


def data_dir_writable(settings: Settings) -> Check:
    """The data dir exists (it is created if missing) and a file can be written in it."""
    path = settings.data_dir
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, name = tempfile.mkstemp(prefix=".readyz-", dir=path)
        os.close(fd)
        os.unlink(name)
    except OSError as exc:
        return Check("data_dir", False, f"{path}: {exc.strerror or exc}")
    return Check("data_dir", True, str(path))


def default_checks() -> list[ReadinessCheck]:
    """The checks of this release: the data dir (the queue check arrives with the jobs)."""
    return [data_dir_writable]
