"""Atomic files on the shared data dir: replace (tmp + ``os.replace``) and publish-once
(tmp + ``os.link``, which fails if the target exists, so the first writer wins)."""

from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import Any

import orjson

__all__ = ["dump", "publish_once", "read_json", "replace_atomic"]

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_SORT_KEYS


def dump(content: Any) -> bytes:
    """JSON bytes with sorted keys (equal content gives equal bytes)."""
    return orjson.dumps(content, option=_OPTIONS)


def _tmp_for(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


def _write_tmp(path: Path, data: bytes, *, durable: bool = True) -> Path:
    tmp = _tmp_for(path)
    with open(tmp, "wb") as fh:
        fh.write(data)
        if durable:
            fh.flush()
            os.fsync(fh.fileno())
    return tmp


def replace_atomic(path: Path, data: bytes, *, durable: bool = True) -> None:
    """Write ``data`` to ``path`` so that readers see the old or the new file, never a part
    (``durable=False`` skips the fsync, for heartbeats)."""
    tmp = _write_tmp(path, data, durable=durable)
    try:
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def publish_once(path: Path, data: bytes | None = None, *, source: Path | None = None) -> bool:
    """Publish ``data`` (or the finished file ``source``) at ``path`` unless it exists.

    Returns:
        True if this call published the file, False if it was already there (then the
        existing file is left untouched and ``source`` is removed).
    """
    tmp = source if source is not None else _write_tmp(path, data or b"")
    try:
        os.link(tmp, path)
    except FileExistsError:
        return False
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    return True


def read_json(path: Path) -> Any:
    """The decoded JSON file, or ``None`` if it does not exist."""
    try:
        return orjson.loads(path.read_bytes())
    except FileNotFoundError:
        return None
