"""Bulk checks of numeric arrays decoded from JSON, without one pydantic model per row.

Each function answers ``None`` when the data is not clean; the caller then validates the
whole request with its pydantic model, which names the exact field path. The bulk path
therefore accepts exactly what the model accepts.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import orjson
from numpy.typing import NDArray

__all__ = ["numeric_array", "small_rows_ok"]

_NUMERIC_KINDS = frozenset("iuf")


def numeric_array(raw: Any, tail: tuple[int, ...], bound: float) -> NDArray[np.float64] | None:
    """``raw`` as a float64 array of shape ``(N, *tail)`` with N >= 1, or ``None``.

    ``None`` when ``raw`` is not a non-empty nested list of that shape, holds anything but
    JSON numbers (strings, booleans, nulls), or a value outside ``[-bound, bound]``.
    """
    if not isinstance(raw, list) or not raw:
        return None
    if len(raw) <= _SMALL and len(tail) == 1:
        return _small_rows(raw, tail[0], bound)
    try:
        a = np.array(raw)
    except (ValueError, TypeError):
        return None
    if a.dtype.kind not in _NUMERIC_KINDS or a.shape[1:] != tail or a.ndim != 1 + len(tail):
        return None
    if a.dtype.kind != "f":
        if np.abs(a).max() > bound:
            return None
        a = a.astype(np.float64)
    elif not (np.abs(a) <= bound).all():
        return None
    dumped = orjson.dumps(raw)
    if b"t" in dumped or b"f" in dumped:
        return None
    return a


_SMALL = 16
"""Up to this many rows, :func:`numeric_array` checks them in Python (cheaper than numpy)."""


def small_rows_ok(raw: list[Any], width: int, bound: float) -> bool:
    """The checks of :func:`numeric_array` for a few rows of ``width`` numbers, in Python."""
    for row in raw:
        if not isinstance(row, list) or len(row) != width:
            return False
        for v in row:
            # bool is an int subclass: JSON true/false are not numbers here
            if type(v) is bool or not isinstance(v, (int, float)) or not -bound <= v <= bound:
                return False
    return True


def _small_rows(raw: list[Any], width: int, bound: float) -> NDArray[np.float64] | None:
    return np.array(raw, dtype=np.float64) if small_rows_ok(raw, width, bound) else None
