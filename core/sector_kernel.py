"""Compiled (numba) version of the per-target arc classification of :mod:`core.ik`.

For every target and branch: the candidate alpha boundaries (joint-limit roots of spec 8 and
the obstacle sign changes), sorted; each arc between neighbours classified at its middle
(joints in limits, obstacles clear); runs of feasible arcs merged into arcs. The numpy path
in :mod:`core.ik` computes the same thing with whole-array operations and is the reference
(``tests/test_sector_kernel.py`` checks they agree); this one exists because the numpy path
spends most of its time in temporaries. Without numba, :data:`HAVE_NUMBA` is False and
:mod:`core.ik` uses the numpy path.

Coefficient layout: ``coef (N, 2, 6, 3, 3)`` holds P, Q, K, Cw, Aw, Bw (see
:class:`core.redundancy.AffineArm`) for elbow +1 (index 0) and -1 (index 1); ``th6 (N, 2)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

numba: Any
try:  # pragma: no cover - exercised by whichever environment runs the tests
    import numba

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None
    HAVE_NUMBA = False

_F = TypeVar("_F", bound=Callable[..., Any])

__all__ = ["HAVE_NUMBA", "branch_arcs", "forbidden_arcs"]

Array = NDArray[np.float64]
TWO_PI = 2.0 * math.pi
SINGULAR_SIN = 1e-10
LIMIT_TOL = 1e-9
# branch order of core.ik_types.ALL_BRANCHES: (shoulder, elbow, wrist)
_SIGNS = np.array([[s, e, w] for s in (1, -1) for e in (1, -1) for w in (1, -1)], dtype=np.int64)


def _njit(parallel: bool = False) -> Callable[[_F], _F]:
    if numba is None:  # pragma: no cover
        return lambda f: f
    jit: Callable[[_F], _F] = numba.njit(cache=True, fastmath=False, parallel=parallel, nogil=True)
    return jit


_prange: Any = range if numba is None else numba.prange


@_njit()
def _wrap(a: float) -> float:
    w = (a + math.pi) % TWO_PI - math.pi
    if w <= -math.pi:
        w += TWO_PI
    return w


@_njit()
def _wrap_start(a: float) -> float:
    """[-pi, pi) like numpy's mod(a + pi, 2 pi) - pi."""
    return (a + math.pi) % TWO_PI - math.pi


@_njit()
def _inside(th: float, lo: float, hi: float) -> bool:
    for k in (0.0, TWO_PI, -TWO_PI):
        if th + k >= lo - LIMIT_TOL and th + k <= hi + LIMIT_TOL:
            return True
    return False


@_njit()
def _lower_side(x: float, lo: float, hi: float) -> bool:
    return (lo - x) % TWO_PI <= (x - hi) % TWO_PI


@_njit()
def _ent(C: Any, i: int, j: int, M0: int, ca: float, sa: float) -> float:
    return C[M0, i, j] + C[M0 + 1, i, j] * ca + C[M0 + 2, i, j] * sa


@_njit()
def _joints(
    C: Any,
    th6: float,
    sh: int,
    wr: int,
    five: bool,
    roll: float,
    pv3: float,
    pv7: float,
    alpha: float,
    out: Any,
) -> None:
    """th3..th9 at alpha (the non-refined formulas of core.redundancy.joints_at)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    m01 = _ent(C, 0, 1, 0, ca, sa)
    m11 = _ent(C, 1, 1, 0, ca, sa)
    m21 = _ent(C, 2, 1, 0, ca, sa)
    s4 = math.hypot(m01, m21)
    th4 = sh * math.atan2(s4, m11)
    if s4 < SINGULAR_SIN:
        th3 = pv3
        c3, s3, c4, s4s = math.cos(th3), math.sin(th3), math.cos(th4), math.sin(th4)
        a0 = (
            c4 * c3 * _ent(C, 0, 0, 0, ca, sa)
            + s4s * _ent(C, 1, 0, 0, ca, sa)
            - c4 * s3 * _ent(C, 2, 0, 0, ca, sa)
        )
        a2 = (
            c4 * c3 * _ent(C, 0, 2, 0, ca, sa)
            + s4s * _ent(C, 1, 2, 0, ca, sa)
            - c4 * s3 * _ent(C, 2, 2, 0, ca, sa)
        )
        th5 = math.atan2(a2, a0)
    else:
        th3 = math.atan2(sh * m21, -sh * m01)
        th5 = math.atan2(sh * _ent(C, 1, 2, 0, ca, sa), sh * _ent(C, 1, 0, 0, ca, sa))
    w01 = _ent(C, 0, 1, 3, ca, sa)
    w11 = _ent(C, 1, 1, 3, ca, sa)
    w21 = _ent(C, 2, 1, 3, ca, sa)
    s8 = math.hypot(w01, w21)
    th8 = wr * math.atan2(s8, w11)
    if s8 < SINGULAR_SIN:
        th7 = pv7
        c7, s7, c8, s8s = math.cos(th7), math.sin(th7), math.cos(th8), math.sin(th8)
        b0 = (
            c8 * c7 * _ent(C, 0, 0, 3, ca, sa)
            + s8s * _ent(C, 1, 0, 3, ca, sa)
            - c8 * s7 * _ent(C, 2, 0, 3, ca, sa)
        )
        b2 = (
            c8 * c7 * _ent(C, 0, 2, 3, ca, sa)
            + s8s * _ent(C, 1, 2, 3, ca, sa)
            - c8 * s7 * _ent(C, 2, 2, 3, ca, sa)
        )
        th9 = math.atan2(b2, b0)
    else:
        th7 = math.atan2(wr * w21, -wr * w01)
        th9 = math.atan2(wr * _ent(C, 1, 2, 3, ca, sa), wr * _ent(C, 1, 0, 3, ca, sa))
    if five:
        th9 = roll
    out[0] = _wrap(th3)
    out[1] = _wrap(th4)
    out[2] = _wrap(th5)
    out[3] = _wrap(th6)
    out[4] = _wrap(th7)
    out[5] = _wrap(th8)
    out[6] = _wrap(th9)


@_njit()
def _add_roots(a: float, b: float, c: float, buf: Any, m: int) -> int:
    rho = math.hypot(a, b)
    if rho > 1e-14 and abs(c) <= rho * (1 + 1e-12):
        base = math.atan2(b, a)
        x = -c / rho
        x = min(1.0, max(-1.0, x))
        half = math.acos(x)
        buf[m] = _wrap_start(base + half)
        buf[m + 1] = _wrap_start(base - half)
        return m + 2
    return m


@_njit()
def _candidates(C: Any, lim: Any, five: bool, obs_roots: Any, buf: Any) -> int:
    m = 0
    for j in range(2):
        m = _add_roots(C[1, 1, 1], C[2, 1, 1], C[0, 1, 1] - math.cos(lim[1, j]), buf, m)
    for j in range(2):
        m = _add_roots(C[4, 1, 1], C[5, 1, 1], C[3, 1, 1] - math.cos(lim[5, j]), buf, m)
    # tangent joints: (limit row, base matrix, N entry, D entry, dsign)
    for t in range(4):
        if t == 0:
            k, M0, ni, nj, di, dj, ds = 0, 0, 2, 1, 0, 1, -1.0
        elif t == 1:
            k, M0, ni, nj, di, dj, ds = 2, 0, 1, 2, 1, 0, 1.0
        elif t == 2:
            k, M0, ni, nj, di, dj, ds = 4, 3, 2, 1, 0, 1, -1.0
        else:
            k, M0, ni, nj, di, dj, ds = 6, 3, 1, 2, 1, 0, 1.0
        if t == 3 and five:
            continue
        for j in range(2):
            cl, sl = math.cos(lim[k, j]), math.sin(lim[k, j])
            a = C[M0 + 1, ni, nj] * cl - ds * C[M0 + 1, di, dj] * sl
            b = C[M0 + 2, ni, nj] * cl - ds * C[M0 + 2, di, dj] * sl
            c = C[M0, ni, nj] * cl - ds * C[M0, di, dj] * sl
            m = _add_roots(a, b, c, buf, m)
    for o in range(obs_roots.shape[0]):
        for r in range(obs_roots.shape[1]):
            x = obs_roots[o, r]
            if not math.isnan(x):
                buf[m] = _wrap_start(x)
                m += 1
    buf[:m].sort()
    return m


@_njit()
def _blocked(obs_roots: Any, obs_start: Any, alpha: float) -> bool:
    a = _wrap_start(alpha)
    for o in range(obs_roots.shape[0]):
        n = 0
        for r in range(obs_roots.shape[1]):
            x = obs_roots[o, r]
            if not math.isnan(x) and x <= a:
                n += 1
        if obs_start[o] != (n % 2 == 1):
            return True
    return False


@_njit()
def _emit(lo_out: Any, hi_out: Any, cnt: int, lo: float, hi: float) -> int:
    if cnt < lo_out.shape[0]:
        lo_out[cnt] = lo
        hi_out[cnt] = hi
    return cnt + 1


@_njit()
def _runs(starts: Any, widths: Any, state: Any, m: int, lo_out: Any, hi_out: Any) -> int:
    """Merge the feasible arcs of a cyclic partition (zero-width arcs never split a run)."""
    any_real = False
    all_on = True
    for k in range(m):
        if widths[k] > 0:
            any_real = True
            if not state[k]:
                all_on = False
    if not any_real:
        return 0
    if all_on:
        lo_out[0] = -math.pi
        hi_out[0] = math.pi
        return 1
    # start the scan just after an "off" arc so that no run is cut by the scan origin
    first_off = 0
    for k in range(m):
        if widths[k] > 0 and not state[k]:
            first_off = k
            break
    cnt = 0
    run_on = False
    run_lo = 0.0
    run_hi = 0.0
    for step in range(1, m + 1):
        k = (first_off + step) % m
        wrap = 1.0 if first_off + step >= m else 0.0
        if widths[k] <= 0:
            continue
        s = starts[k] + wrap * TWO_PI
        if state[k]:
            if not run_on:
                run_on = True
                run_lo = s
            run_hi = s + widths[k]
        elif run_on:
            cnt = _emit(lo_out, hi_out, cnt, run_lo, run_hi)
            run_on = False
    if run_on:
        cnt = _emit(lo_out, hi_out, cnt, run_lo, run_hi)
    # normalise lo into [-pi, pi) and sort by lo (insertion sort: few arcs)
    n = min(cnt, lo_out.shape[0])
    for i in range(n):
        while lo_out[i] >= math.pi:
            lo_out[i] -= TWO_PI
            hi_out[i] -= TWO_PI
    for i in range(1, n):
        a, b = lo_out[i], hi_out[i]
        j = i - 1
        while j >= 0 and lo_out[j] > a:
            lo_out[j + 1] = lo_out[j]
            hi_out[j + 1] = hi_out[j]
            j -= 1
        lo_out[j + 1] = a
        hi_out[j + 1] = b
    return cnt


@_njit()
def _union_row(lo: Any, hi: Any, cnt: Any, ulo: Any, uhi: Any) -> int:
    """Union of the 8 branches' arcs of one row (touching arcs join)."""
    n = 0
    tl = np.empty(lo.shape[0] * lo.shape[1])
    th = np.empty(lo.shape[0] * lo.shape[1])
    for b in range(lo.shape[0]):
        for k in range(min(cnt[b], lo.shape[1])):
            tl[n] = lo[b, k]
            th[n] = hi[b, k]
            n += 1
    if n == 0:
        return 0
    order = np.argsort(tl[:n])
    out = 0
    cl, ch = tl[order[0]], th[order[0]]
    for k in range(1, n):
        a, b2 = tl[order[k]], th[order[k]]
        if a <= ch + 1e-12:
            ch = max(ch, b2)
        else:
            ulo[out], uhi[out] = cl, ch
            out += 1
            cl, ch = a, b2
    ulo[out], uhi[out] = cl, ch
    out += 1
    # the last arc may reach past pi onto the first ones
    while out > 1 and uhi[out - 1] - TWO_PI >= ulo[0] - 1e-12:
        uhi[out - 1] = max(uhi[out - 1], uhi[0] + TWO_PI)
        for k in range(out - 1):
            ulo[k], uhi[k] = ulo[k + 1], uhi[k + 1]
        out -= 1
    for k in range(out):
        if uhi[k] - ulo[k] >= TWO_PI - 1e-12:
            ulo[0], uhi[0] = -math.pi, math.pi
            return 1
    # keep lo in [-pi, pi) sorted: a wrapped last arc already starts last
    return out


@_njit()
def _feasible_mid(
    C: Any,
    th6: float,
    sh: int,
    wr: int,
    five: bool,
    roll: float,
    pv3: float,
    pv7: float,
    alpha: float,
    lim: Any,
    q: Any,
) -> bool:
    """Whether every arm joint is inside its limits at alpha (early exit)."""
    if not _inside(_wrap(th6), lim[3, 0], lim[3, 1]):
        return False
    ca, sa = math.cos(alpha), math.sin(alpha)
    m01 = _ent(C, 0, 1, 0, ca, sa)
    m11 = _ent(C, 1, 1, 0, ca, sa)
    m21 = _ent(C, 2, 1, 0, ca, sa)
    s4 = math.hypot(m01, m21)
    if not _inside(_wrap(sh * math.atan2(s4, m11)), lim[1, 0], lim[1, 1]):
        return False
    w01 = _ent(C, 0, 1, 3, ca, sa)
    w11 = _ent(C, 1, 1, 3, ca, sa)
    w21 = _ent(C, 2, 1, 3, ca, sa)
    s8 = math.hypot(w01, w21)
    if not _inside(_wrap(wr * math.atan2(s8, w11)), lim[5, 0], lim[5, 1]):
        return False
    _joints(C, th6, sh, wr, five, roll, pv3, pv7, alpha, q)
    for jj in range(7):  # noqa: SIM110 - numba compiles loops, not generators
        if not _inside(q[jj], lim[jj, 0], lim[jj, 1]):
            return False
    return True


@_njit()
def _pair(
    a: float,
    b: float,
    sing: bool,
    prev: float,
    C: Any,
    M0: int,
    ca: float,
    sa: float,
    sign: int,
    s_abs: float,
    c_: float,
    out: Any,
    k0: int,
) -> None:
    """(roll, pitch, roll) of one S-R-S triple for one sign: out[k0], out[k0+1], out[k0+2].

    ``a`` and ``b`` are the base-sign (+1) first and last roll angles; the flip identity
    (th + pi, -pitch, th + pi) gives the other sign; singular triples use prev for the first
    roll and solve the last from (Ry Rz)^T R = Ry.
    """
    pitch = sign * math.atan2(s_abs, c_)
    if sing:
        c1, s1, c2, s2 = math.cos(prev), math.sin(prev), math.cos(pitch), math.sin(pitch)
        x0 = (
            c2 * c1 * _ent(C, 0, 0, M0, ca, sa)
            + s2 * _ent(C, 1, 0, M0, ca, sa)
            - c2 * s1 * _ent(C, 2, 0, M0, ca, sa)
        )
        x2 = (
            c2 * c1 * _ent(C, 0, 2, M0, ca, sa)
            + s2 * _ent(C, 1, 2, M0, ca, sa)
            - c2 * s1 * _ent(C, 2, 2, M0, ca, sa)
        )
        out[k0] = _wrap(prev)
        out[k0 + 2] = _wrap(math.atan2(x2, x0))
    elif sign > 0:
        out[k0] = _wrap(a)
        out[k0 + 2] = _wrap(b)
    else:
        out[k0] = _wrap(a + math.pi)
        out[k0 + 2] = _wrap(b + math.pi)
    out[k0 + 1] = _wrap(pitch)


@_njit(parallel=True)
def _branch_kernel(
    coef: Any,
    th6: Any,
    lim: Any,
    five: Any,
    roll: Any,
    pv3: Any,
    pv7: Any,
    ok_rows: Any,
    obs_roots: Any,
    obs_start: Any,
    R: int,
) -> Any:
    N = coef.shape[0]
    lo = np.full((N, 8, R), np.nan)
    hi = np.full((N, 8, R), np.nan)
    cnt = np.zeros((N, 8), np.int64)
    jlw = np.zeros((N, 8))
    ulo = np.full((N, 8 * R), np.nan)
    uhi = np.full((N, 8 * R), np.nan)
    ucnt = np.zeros(N, np.int64)
    M = 24 + obs_roots.shape[1] * obs_roots.shape[2] + 1
    for i in _prange(N):
        if not ok_rows[i]:
            continue
        buf = np.empty(M)
        widths = np.empty(M)
        state = np.zeros((8, M), np.bool_)
        q = np.empty(7)
        for e in range(2):
            t6 = th6[i, e]
            if not _inside(_wrap(t6), lim[3, 0], lim[3, 1]):
                continue
            C = coef[i, e]
            m = _candidates(C, lim, five[i], obs_roots[i], buf)
            if m == 0:
                buf[0] = -math.pi
                widths[0] = TWO_PI
                m = 1
            else:
                for k in range(m):
                    nxt = buf[k + 1] if k + 1 < m else buf[0] + TWO_PI
                    widths[k] = nxt - buf[k]
            for k in range(m):
                for bb in range(8):
                    state[bb, k] = False
                if widths[k] <= 0:
                    continue
                mid = buf[k] + widths[k] / 2.0
                ca, sa = math.cos(mid), math.sin(mid)
                m01 = _ent(C, 0, 1, 0, ca, sa)
                m11 = _ent(C, 1, 1, 0, ca, sa)
                m21 = _ent(C, 2, 1, 0, ca, sa)
                s4 = math.hypot(m01, m21)
                sing4 = s4 < SINGULAR_SIN
                a3 = math.atan2(m21, -m01)
                a5 = math.atan2(_ent(C, 1, 2, 0, ca, sa), _ent(C, 1, 0, 0, ca, sa))
                w01 = _ent(C, 0, 1, 3, ca, sa)
                w11 = _ent(C, 1, 1, 3, ca, sa)
                w21 = _ent(C, 2, 1, 3, ca, sa)
                s8 = math.hypot(w01, w21)
                sing8 = s8 < SINGULAR_SIN
                a7 = math.atan2(w21, -w01)
                a9 = math.atan2(_ent(C, 1, 2, 3, ca, sa), _ent(C, 1, 0, 3, ca, sa))
                blocked = _blocked(obs_roots[i], obs_start[i], mid)
                q[3] = _wrap(t6)
                for b in range(8):
                    if _SIGNS[b, 1] != (1 if e == 0 else -1):
                        continue
                    _pair(a3, a5, sing4, pv3[i], C, 0, ca, sa, _SIGNS[b, 0], s4, m11, q, 0)
                    _pair(a7, a9, sing8, pv7[i], C, 3, ca, sa, _SIGNS[b, 2], s8, w11, q, 4)
                    if five[i]:
                        q[6] = _wrap(roll[i])
                    jok = True
                    for jj in range(7):
                        if not _inside(q[jj], lim[jj, 0], lim[jj, 1]):
                            jok = False
                            break
                    if jok:
                        jlw[i, b] += widths[k]
                    state[b, k] = jok and not blocked
            for b in range(8):
                if _SIGNS[b, 1] == (1 if e == 0 else -1):
                    cnt[i, b] = _runs(buf, widths, state[b], m, lo[i, b], hi[i, b])
        ucnt[i] = _union_row(lo[i], hi[i], cnt[i], ulo[i], uhi[i])
    return lo, hi, cnt, jlw, ulo, uhi, ucnt


@_njit(parallel=True)
def _forbidden_kernel(
    coef: Any,
    th6: Any,
    lim: Any,
    five: Any,
    roll: Any,
    pv3: Any,
    pv7: Any,
    ok_rows: Any,
    obs_roots: Any,
    branch: Any,
    R: int,
) -> Any:
    N = coef.shape[0]
    lo = np.full((N, 14, R), np.nan)
    hi = np.full((N, 14, R), np.nan)
    cnt = np.zeros((N, 14), np.int64)
    M = 24 + obs_roots.shape[1] * obs_roots.shape[2] + 1
    for i in _prange(N):
        if not ok_rows[i]:
            continue
        buf = np.empty(M)
        widths = np.empty(M)
        state = np.zeros((14, M), np.bool_)
        q = np.empty(7)
        b = branch[i]
        sh, el, wr = _SIGNS[b, 0], _SIGNS[b, 1], _SIGNS[b, 2]
        e = 0 if el > 0 else 1
        C = coef[i, e]
        m = _candidates(C, lim, five[i], obs_roots[i], buf)
        if m == 0:
            buf[0] = -math.pi
            widths[0] = TWO_PI
            m = 1
        else:
            for k in range(m):
                nxt = buf[k + 1] if k + 1 < m else buf[0] + TWO_PI
                widths[k] = nxt - buf[k]
        for k in range(m):
            for s in range(14):
                state[s, k] = False
            if widths[k] <= 0:
                continue
            mid = buf[k] + widths[k] / 2.0
            _joints(C, th6[i, e], sh, wr, five[i], roll[i], pv3[i], pv7[i], mid, q)
            for jj in range(7):
                if not _inside(q[jj], lim[jj, 0], lim[jj, 1]):
                    side = 0 if _lower_side(q[jj], lim[jj, 0], lim[jj, 1]) else 1
                    state[2 * jj + side, k] = True
        for s in range(14):
            cnt[i, s] = _runs(buf, widths, state[s], m, lo[i, s], hi[i, s])
    return lo, hi, cnt


def _pack_obstacles(obs: list[tuple[Array, NDArray[np.bool_]]], N: int) -> tuple[Array, Any]:
    n_obs = len(obs)
    width = max([1] + [r.shape[1] for r, _ in obs])
    roots = np.full((N, max(n_obs, 1), width), np.nan)
    start = np.zeros((N, max(n_obs, 1)), np.bool_)
    for k, (r, s) in enumerate(obs):
        roots[:, k, : r.shape[1]] = r
        start[:, k] = s
    if n_obs == 0:
        roots = roots[:, :0]
        start = start[:, :0]
    return roots, start


def branch_arcs(
    coef: Array,
    th6: Array,
    lim: Array,
    five: NDArray[np.bool_],
    roll: Array,
    prev: Array | None,
    ok_rows: NDArray[np.bool_],
    obs: list[tuple[Array, NDArray[np.bool_]]],
) -> tuple[Array, Array, Any, Array, Array, Array, Any]:
    """Feasible arcs of all 8 branches: ``lo, hi (N, 8, R)``, ``count (N, 8)``, the width
    [rad] in which the joint limits alone are met ``(N, 8)``, and the union over the branches
    ``ulo, uhi (N, 8 R)``, ``ucount (N,)``."""
    N = coef.shape[0]
    roots, start = _pack_obstacles(obs, N)
    R = 13 + roots.shape[1] * roots.shape[2] // 2 + 1
    pv3 = np.zeros(N) if prev is None else np.ascontiguousarray(prev[:, 0])
    pv7 = np.zeros(N) if prev is None else np.ascontiguousarray(prev[:, 4])
    return _branch_kernel(coef, th6, lim, five, roll, pv3, pv7, ok_rows, roots, start, R)


def forbidden_arcs(
    coef: Array,
    th6: Array,
    lim: Array,
    five: NDArray[np.bool_],
    roll: Array,
    prev: Array | None,
    ok_rows: NDArray[np.bool_],
    obs: list[tuple[Array, NDArray[np.bool_]]],
    branch: NDArray[np.intp],
) -> tuple[Array, Array, Any]:
    """Joint-limit forbidden arcs of one branch per target: ``lo, hi (N, 14, R)`` and
    ``count (N, 14)`` with source ``2 k + side`` (joint k of th3..th9, side 0 lower, 1 upper)."""
    N = coef.shape[0]
    roots, _ = _pack_obstacles(obs, N)
    R = 13 + roots.shape[1] * roots.shape[2] // 2 + 1
    pv3 = np.zeros(N) if prev is None else np.ascontiguousarray(prev[:, 0])
    pv7 = np.zeros(N) if prev is None else np.ascontiguousarray(prev[:, 4])
    return _forbidden_kernel(
        coef, th6, lim, five, roll, pv3, pv7, ok_rows, roots, branch.astype(np.int64), R
    )
