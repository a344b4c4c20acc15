"""Arcs on the circle of the redundancy angle alpha.

A set of arcs is a list of ``(lo, hi)`` [rad] with ``-pi <= lo < pi``, ``lo < hi`` and
``hi - lo <= 2 pi`` (an arc that wraps past pi ends above pi). The full circle is
``(-pi, pi)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

__all__ = ["FULL", "member", "merge", "partition", "runs", "union"]

TWO_PI = 2.0 * math.pi
FULL = (-math.pi, math.pi)


def _norm(a: float) -> float:
    w = math.fmod(a + math.pi, TWO_PI)
    if w < 0:
        w += TWO_PI
    return w - math.pi


def merge(arcs: Sequence[tuple[float, float]], *, gap: float = 1e-12) -> list[tuple[float, float]]:
    """Union of arcs as disjoint sorted arcs; arcs closer than ``gap`` [rad] are joined."""
    items: list[tuple[float, float]] = []
    for lo, hi in arcs:
        w = hi - lo
        if w <= 0:
            continue
        if w >= TWO_PI - gap:
            return [FULL]
        s = _norm(lo)
        items.append((s, s + w))
    if not items:
        return []
    items.sort()
    out: list[list[float]] = []
    for lo, hi in items:
        if out and lo <= out[-1][1] + gap:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    # an arc reaching past pi may swallow arcs at the start
    while len(out) > 1 and out[-1][1] - TWO_PI >= out[0][0] - gap:
        first = out.pop(0)
        out[-1][1] = max(out[-1][1], first[1] + TWO_PI)
    if out[-1][1] - out[-1][0] >= TWO_PI - gap:
        return [FULL]
    return [(lo, hi) for lo, hi in out]


# -- batched arcs ------------------------------------------------------------------------
# A batched set of arcs is ``(lo, hi, count)``: ``lo, hi (N, R)`` padded with NaN past
# ``count (N,)``; every row is merged and sorted by ``lo`` in [-pi, pi).

import numpy as _np  # noqa: E402
from numpy.typing import NDArray as _NDArray  # noqa: E402

_A = _np.ndarray


def partition(cands: _A) -> tuple[_A, _A, _A]:
    """Sort candidate boundaries ``(N, M)`` [rad] (NaN = none) into the arcs between them.

    Returns:
        ``start, width, mid`` ``(N, M)``: arc j runs from ``start[:, j]`` over ``width[:, j]``;
        trailing padding arcs have width 0; a row with no candidate is one full arc.
    """
    w = _np.mod(cands + _np.pi, 2 * _np.pi) - _np.pi
    S = _np.sort(w, axis=1)
    if S.shape[1] == 0:
        S = _np.full((S.shape[0], 1), _np.nan)
    none = _np.isnan(S[:, 0])
    S[none, 0] = -_np.pi
    first = S[:, :1]
    S = _np.where(_np.isnan(S), first + 2 * _np.pi, S)
    nxt = _np.concatenate([S[:, 1:], first + 2 * _np.pi], axis=1)
    width = nxt - S
    width[none, 0] = 2 * _np.pi
    return S, width, S + width / 2.0


def runs(start: _A, width: _A, state: _NDArray[_np.bool_]) -> tuple[_A, _A, _A]:
    """Merge the arcs of a partition where ``state`` is True into batched arcs.

    Args:
        start, width: a partition from :func:`partition` ``(N, M)``.
        state: ``(N, M)`` verdict per arc (ignored on zero-width arcs).

    Returns:
        ``(lo, hi, count)`` batched arcs (see the section comment).
    """
    N, M = start.shape
    st = state.copy()
    # zero-width arcs take the state of the arc before them so they do not split runs
    real = width > 0
    last = (M - 1 - _np.argmax(real[:, ::-1], axis=1))[:, None]
    idx = _np.maximum.accumulate(_np.where(real, _np.arange(M), -1), axis=1)
    idx = _np.where(idx < 0, last, idx)
    st = _np.take_along_axis(st, idx, axis=1)
    full = _np.all(st | ~real, axis=1) & _np.any(real & st, axis=1)
    prev = _np.roll(st, 1, axis=1)
    prev[:, 0] = _np.take_along_axis(st, last, 1)[:, 0]
    begin = st & ~prev & real
    S2 = _np.concatenate([start, start + 2 * _np.pi], axis=1)
    off2 = _np.concatenate([~st, ~st], axis=1) & _np.concatenate([real, real], axis=1)
    pos = _np.where(off2, _np.arange(2 * M), 2 * M)
    nxt_off = _np.minimum.accumulate(pos[:, ::-1], axis=1)[:, ::-1]
    count = begin.sum(axis=1)
    R = max(int(count.max()) if N else 0, 1)
    order = _np.argsort(~begin, axis=1, kind="stable")[:, :R]
    valid = _np.arange(R)[None, :] < count[:, None]
    j = order
    k = _np.take_along_axis(nxt_off, j, axis=1)
    k = _np.minimum(k, 2 * M - 1)
    lo = _np.take_along_axis(start, j, axis=1)
    hi = _np.take_along_axis(S2, k, axis=1)
    lo = _np.where(valid, lo, _np.nan)
    hi = _np.where(valid, hi, _np.nan)
    lo[full, 0], hi[full, 0] = -_np.pi, _np.pi
    count = _np.where(full, 1, count)
    lo[full, 1:], hi[full, 1:] = _np.nan, _np.nan
    # normalise: lo in [-pi, pi), sorted
    shift = _np.where(lo >= _np.pi, -2 * _np.pi, 0.0)
    lo, hi = lo + shift, hi + shift
    key = _np.where(valid | full[:, None], lo, _np.inf)
    o = _np.argsort(key, axis=1)
    return _np.take_along_axis(lo, o, 1), _np.take_along_axis(hi, o, 1), count


def member(lo: _A, hi: _A, x: _A) -> _NDArray[_np.bool_]:
    """Whether angles ``x (N, K)`` lie in batched arcs ``lo, hi (N, R)`` (NaN padded)."""
    off = _np.mod(x[:, :, None] - lo[:, None, :], 2 * _np.pi)
    return _np.any(off <= (hi - lo)[:, None, :], axis=2)


def union(lo: _A, hi: _A) -> tuple[_A, _A, _A]:
    """Merge several arc sets concatenated along axis 1 (NaN padded) into one.

    A coverage sweep: +1 at every start, -1 at every end (arcs past pi are split at pi),
    sorted per row; the elementary arcs with positive coverage are the union.
    """
    N = lo.shape[0]
    ok = ~_np.isnan(lo)
    wraps = ok & (hi > _np.pi)
    lo_a = _np.where(ok, lo, _np.nan)
    hi_a = _np.where(wraps, _np.pi, _np.where(ok, hi, _np.nan))
    lo_b = _np.where(wraps, -_np.pi, _np.nan)
    hi_b = _np.where(wraps, hi - 2 * _np.pi, _np.nan)
    pos = _np.concatenate([lo_a, lo_b, hi_a, hi_b], axis=1)
    A = lo.shape[1]
    delta = _np.concatenate([_np.ones((N, 2 * A)), -_np.ones((N, 2 * A))], axis=1)
    delta = _np.where(_np.isnan(pos), 0.0, delta)
    # stable sort by position: at equal positions the starts (first half) come before the
    # ends, so touching arcs join
    key = _np.where(_np.isnan(pos), _np.inf, pos)
    order = _np.argsort(key, axis=1, kind="stable")
    P = _np.take_along_axis(key, order, 1)
    D = _np.take_along_axis(delta, order, 1)
    cov = _np.cumsum(D, axis=1)
    finite = _np.isfinite(P)
    P = _np.where(finite, P, _np.pi)
    start = _np.concatenate([_np.full((N, 1), -_np.pi), P], axis=1)
    end = _np.concatenate([P, _np.full((N, 1), _np.pi)], axis=1)
    state = _np.concatenate([_np.zeros((N, 1)), cov], axis=1) > 0.5
    width = _np.maximum(end - start, 0.0)
    return runs(start, width, state)
