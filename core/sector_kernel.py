"""Compiled (numba) version of the per-target arc classification of :mod:`core.ik`.

For every target and branch: the candidate alpha boundaries (joint-limit roots of spec 8 and
the obstacle sign changes), sorted; each arc between neighbours classified at its middle
(joints in limits, obstacles clear); runs of feasible arcs merged into arcs. The numpy path
in :mod:`core.ik` computes the same thing with whole-array operations and is the reference
(``tests/test_sector_kernel.py`` checks they agree); the row functions here
(:func:`_branch_row`, :func:`_forbidden_row`, the obstacle clearance and roots) are what
:mod:`core.ik_kernel` runs per target. Without numba, :data:`HAVE_NUMBA` is False and
:mod:`core.ik` uses the numpy path.

Coefficient layout: ``coef (N, 2, 6, 3, 3)`` holds P, Q, K, Cw, Aw, Bw (see
:class:`core.redundancy.AffineArm`) for elbow +1 (index 0) and -1 (index 1); ``th6 (N, 2)``.
"""

from __future__ import annotations

import hashlib
import importlib
import math
import threading
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray


def _import_numba() -> Any:
    try:
        return importlib.import_module("numba")
    except ImportError:  # pragma: no cover - exercised only where numba is missing
        return None


numba: Any = _import_numba()
HAVE_NUMBA = numba is not None

_F = TypeVar("_F", bound=Callable[..., Any])

__all__ = [
    "FINGERPRINT",
    "HAVE_NUMBA",
    "PARALLEL_LOCK",
    "cache_name",
    "obstacle_roots",
    "obstacle_roots_per_row",
    "run_kernel",
]

Array = NDArray[np.float64]
TWO_PI = 2.0 * math.pi

PARALLEL_LOCK = threading.Lock()
"""Held around every call of a multi-threaded kernel. Numba's fallback threading layer
(workqueue: where neither GNU OpenMP nor TBB loads, as in a slim image without libgomp)
aborts the process when two threads start parallel kernels at once; and as each such
kernel uses every core, taking turns costs nothing."""


def run_kernel(par: Callable[..., Any], ser: Callable[..., Any], parallel: bool, *args: Any) -> Any:
    """``par(*args)`` under :data:`PARALLEL_LOCK` when ``parallel``, else ``ser(*args)``."""
    if parallel:
        with PARALLEL_LOCK:
            return par(*args)
    return ser(*args)


SINGULAR_SIN = 1e-10
LIMIT_TOL = 1e-9
# branch order of core.ik_types.ALL_BRANCHES: (shoulder, elbow, wrist)
_SIGNS = np.array([[s, e, w] for s in (1, -1) for e in (1, -1) for w in (1, -1)], dtype=np.int64)


KERNEL_SOURCES = ("arm.py", "ik_types.py", "sector_kernel.py", "kernels.py", "ik_kernel.py")
"""The modules whose code or constants the compiled kernels are built from."""


def _fingerprint() -> str:
    digest = hashlib.sha256()
    for name in KERNEL_SOURCES:
        path = Path(__file__).with_name(name)
        digest.update(path.read_bytes() if path.exists() else name.encode())
    return digest.hexdigest()[:12]


FINGERPRINT = _fingerprint()
"""A hash of :data:`KERNEL_SOURCES`, part of every cached kernel's name (see
:func:`cache_name`)."""


def cache_name(fn: _F, parallel: bool, fingerprint: str = FINGERPRINT) -> _F:
    """A copy of ``fn`` (same code) whose qualified name carries ``fingerprint`` (by
    default :data:`FINGERPRINT`) and the compile mode, for numba's disk cache.

    numba files a compiled function under its qualified name and first line and keys the
    entries by signature and bytecode only: it neither sees a change in another module
    (a kernel compiled with another module's functions or constants kept running the old
    code) nor the compile flags (the serial and parallel twins of one function shared an
    entry, and the serial one could load the parallel machine code). With the fingerprint
    and the mode in the name, any change to the kernel sources, and each mode, gets its own
    cache files.
    """
    suffix = f"_{'par' if parallel else 'ser'}_{fingerprint}"
    copy = types.FunctionType(
        fn.__code__, fn.__globals__, fn.__name__ + suffix, fn.__defaults__, fn.__closure__
    )
    copy.__qualname__ = fn.__qualname__ + suffix
    copy.__module__ = fn.__module__
    copy.__doc__ = fn.__doc__
    return copy  # type: ignore[return-value]


def _njit(parallel: bool = False) -> Callable[[_F], _F]:
    if numba is None:  # pragma: no cover
        return lambda f: f
    jit: Callable[[_F], _F] = numba.njit(cache=True, fastmath=False, parallel=parallel, nogil=True)

    def wrap(fn: _F) -> _F:
        return jit(cache_name(fn, parallel))

    return wrap


_prange: Any = range if numba is None else numba.prange


@_njit()
def _mod2pi(y: float) -> float:
    """``y % (2 pi)``, bit for bit, without the division when y is already in [0, 2 pi)."""
    if y >= 0.0 and y < TWO_PI:
        return y
    return y % TWO_PI


@_njit()
def _wrap(a: float) -> float:
    w = _mod2pi(a + math.pi) - math.pi
    if w <= -math.pi:
        w += TWO_PI
    return w


@_njit()
def _wrap_start(a: float) -> float:
    """[-pi, pi) like numpy's mod(a + pi, 2 pi) - pi."""
    return _mod2pi(a + math.pi) - math.pi


@_njit()
def _inside(th: float, lo: float, hi: float) -> bool:
    for k in (0.0, TWO_PI, -TWO_PI):
        if th + k >= lo - LIMIT_TOL and th + k <= hi + LIMIT_TOL:
            return True
    return False


@_njit()
def _rint(y: float) -> float:
    """Round half to even, like ``np.rint``, in scalar arithmetic (inf and NaN unchanged)."""
    if not math.isfinite(y):
        return y
    r = float(math.floor(y))
    d = y - r
    if d > 0.5 or (d == 0.5 and r % 2 != 0):
        r += 1.0
    return r


@_njit()
def _lower_side(x: float, lo: float, hi: float) -> bool:
    return _rint(_mod2pi(lo - x) * 1e9) <= _rint(_mod2pi(x - hi) * 1e9)


@_njit()
def _ent(C: Any, i: int, j: int, M0: int, ca: float, sa: float) -> float:
    return C[M0, i, j] + C[M0 + 1, i, j] * ca + C[M0 + 2, i, j] * sa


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
def limit_trig(lim: Any) -> Any:
    """cos and sin of the arm limits ``lim (7, 2)``: ``(7, 2, 2)`` [joint, side, (cos, sin)]."""
    cs = np.empty((lim.shape[0], 2, 2))
    for k in range(lim.shape[0]):
        for j in range(2):
            cs[k, j, 0] = math.cos(lim[k, j])
            cs[k, j, 1] = math.sin(lim[k, j])
    return cs


@_njit()
def gap_trig(lim: Any) -> Any:
    """cos, sin and angle (in [-pi, pi)) of the middle of each arm joint's forbidden gap,
    ``(lo + hi) / 2 + pi``, where a joint past its limits changes from past the upper to
    past the lower one (the nearer around the circle): ``(7, 3)``, NaN for a joint without
    a gap (no root then)."""
    cs = np.empty((lim.shape[0], 3))
    for k in range(lim.shape[0]):
        x = 0.5 * (lim[k, 0] + lim[k, 1]) + math.pi
        gap = lim[k, 1] - lim[k, 0] < TWO_PI - 1e-12
        cs[k, 0] = math.cos(x) if gap else math.nan
        cs[k, 1] = math.sin(x) if gap else math.nan
        cs[k, 2] = _wrap_start(x) if gap else math.nan
    return cs


@_njit()
def _joint_roots(C: Any, k: int, cl: float, sl: float, buf: Any, m: int) -> int:
    """The alphas where arm joint ``k`` (not the elbow, 3) is at the angle of cosine
    ``cl`` and sine ``sl`` (a pitch joint also at minus it, a roll joint also at it plus
    pi), appended to ``buf`` from ``m``; returns the new count."""
    if k == 1 or k == 5:
        M0 = 0 if k == 1 else 3
        return _add_roots(C[M0 + 1, 1, 1], C[M0 + 2, 1, 1], C[M0, 1, 1] - cl, buf, m)
    if k == 0:
        M0, ni, nj, di, dj, ds = 0, 2, 1, 0, 1, -1.0
    elif k == 2:
        M0, ni, nj, di, dj, ds = 0, 1, 2, 1, 0, 1.0
    elif k == 4:
        M0, ni, nj, di, dj, ds = 3, 2, 1, 0, 1, -1.0
    else:
        M0, ni, nj, di, dj, ds = 3, 1, 2, 1, 0, 1.0
    a = C[M0 + 1, ni, nj] * cl - ds * C[M0 + 1, di, dj] * sl
    b = C[M0 + 2, ni, nj] * cl - ds * C[M0 + 2, di, dj] * sl
    c = C[M0, ni, nj] * cl - ds * C[M0, di, dj] * sl
    return _add_roots(a, b, c, buf, m)


@_njit()
def _candidates(C: Any, cs: Any, five: bool, obs_roots: Any, buf: Any) -> int:
    """Sorted alpha roots of every joint limit (``cs`` from :func:`limit_trig`) and the
    obstacle roots into ``buf``; returns their number."""
    m = 0
    for k in range(7):
        if k == 3 or (k == 6 and five):  # the elbow: no alpha root; a 5-D hand roll: fixed
            continue
        for j in range(2):
            m = _joint_roots(C, k, cs[k, j, 0], cs[k, j, 1], buf, m)
    for o in range(obs_roots.shape[0]):
        for r in range(obs_roots.shape[1]):
            x = obs_roots[o, r]
            if not math.isnan(x):
                buf[m] = _wrap_start(x)
                m += 1
    buf[:m].sort()
    return m


@_njit()
def _partition(C: Any, cs: Any, five: bool, obs_roots: Any, buf: Any, widths: Any) -> int:
    """Sorted candidate boundaries into ``buf`` and the widths of the arcs between them
    (cyclically) into ``widths``; returns the number of arcs (one full arc without any)."""
    m = _candidates(C, cs, five, obs_roots, buf)
    if m == 0:
        buf[0] = -math.pi
        widths[0] = TWO_PI
        return 1
    for k in range(m):
        nxt = buf[k + 1] if k + 1 < m else buf[0] + TWO_PI
        widths[k] = nxt - buf[k]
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
            if run_hi > run_lo:  # cells narrower than an ulp of their start add nothing
                cnt = _emit(lo_out, hi_out, cnt, run_lo, run_hi)
            run_on = False
    if run_on and run_hi > run_lo:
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
    """Union of the 8 branches' arcs of one row (touching arcs join); ``ulo, uhi`` hold at
    least half the cells of the two elbow signs' partitions (see ``core.ik_kernel``)."""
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
def _triple_base(C: Any, M0: int, ca: float, sa: float) -> tuple[float, float, float, bool]:
    """Base-sign (+1) first roll, last roll and pitch of the S-R-S triple of matrix
    ``M0`` at (cos, sin) of alpha, and whether it is singular (see :func:`_pair`)."""
    m01 = _ent(C, 0, 1, M0, ca, sa)
    m11 = _ent(C, 1, 1, M0, ca, sa)
    m21 = _ent(C, 2, 1, M0, ca, sa)
    s_abs = math.hypot(m01, m21)
    first = math.atan2(m21, -m01)
    last = math.atan2(_ent(C, 1, 2, M0, ca, sa), _ent(C, 1, 0, M0, ca, sa))
    return first, last, math.atan2(s_abs, m11), s_abs < SINGULAR_SIN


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
    p0: float,
    out: Any,
    k0: int,
) -> None:
    """(roll, pitch, roll) of one S-R-S triple for one sign: out[k0], out[k0+1], out[k0+2].

    ``a`` and ``b`` are the base-sign (+1) first and last roll angles and ``p0`` the base
    pitch ``atan2(s_abs, c)``; the flip identity (th + pi, -pitch, th + pi) gives the other
    sign; singular triples use prev for the first roll and solve the last from
    (Ry Rz)^T R = Ry.
    """
    pitch = sign * p0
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


@_njit()
def _branch_row(
    C2: Any,
    th6: Any,
    lim: Any,
    cs: Any,
    five: bool,
    roll: float,
    pv3: float,
    pv7: float,
    obs_roots: Any,
    obs_start: Any,
    lo: Any,
    hi: Any,
    cnt: Any,
    jlw: Any,
    ulo: Any,
    uhi: Any,
    parts: Any,
    widths_e: Any,
    m_e: Any,
    sides: Any,
) -> int:
    """The 8 branches' feasible arcs of one target into ``lo, hi (8, R)``, ``cnt (8,)``,
    their joint-limit-feasible widths into ``jlw (8,)``; returns the union's arc count
    (arcs in ``ulo, uhi``). ``C2 (2, 6, 3, 3)`` and ``th6 (2,)`` per elbow sign; ``cs`` is
    :func:`limit_trig` of ``lim``.

    Also keeps, per elbow sign whose elbow angle is in its limits, the partition
    (``parts, widths_e (2, M)``, ``m_e (2,)``, M from :func:`partition_size`) and each
    arc's limit sides ``sides (2, M, 2, 2, 3)`` [elbow, arc, triple (shoulder, wrist),
    sign (+1, -1), joint of the triple]: 0 inside, 1 below the lower limit, 2 above the
    upper, which :func:`_forbidden_row` turns into the forbidden arcs of any branch.
    """
    q = np.empty(7)
    sh_ok = np.zeros(2, np.bool_)
    wr_ok = np.zeros(2, np.bool_)
    state = np.zeros((8, parts.shape[1]), np.bool_)
    for e in range(2):
        t6 = th6[e]
        m_e[e] = 0
        if not _inside(_wrap(t6), lim[3, 0], lim[3, 1]):
            continue
        C = C2[e]
        buf = parts[e]
        widths = widths_e[e]
        m = _partition(C, cs, five, obs_roots, buf, widths)
        m_e[e] = m
        side = sides[e]
        for k in range(m):
            for bb in range(8):
                state[bb, k] = False
            for t in range(2):
                for si in range(2):
                    for j in range(3):
                        side[k, t, si, j] = 0
            if widths[k] <= 0:
                continue
            mid = buf[k] + widths[k] / 2.0
            ca, sa = math.cos(mid), math.sin(mid)
            a3, a5, p4, sing4 = _triple_base(C, 0, ca, sa)
            a7, a9, p8, sing8 = _triple_base(C, 3, ca, sa)
            blocked = _blocked(obs_roots, obs_start, mid)
            # the shoulder triple depends on the shoulder sign only, the wrist triple on the
            # wrist sign only (th6 is checked above): 2 + 2 triples serve the 4 branches
            for si in range(2):
                sign = 1 if si == 0 else -1
                _pair(a3, a5, sing4, pv3, C, 0, ca, sa, sign, p4, q, 0)
                _pair(a7, a9, sing8, pv7, C, 3, ca, sa, sign, p8, q, 4)
                if five:
                    q[6] = _wrap(roll)
                sh_ok[si] = True
                wr_ok[si] = True
                for j in range(3):
                    for t in range(2):
                        jj = j + 4 * t
                        if not _inside(q[jj], lim[jj, 0], lim[jj, 1]):
                            low = _lower_side(q[jj], lim[jj, 0], lim[jj, 1])
                            side[k, t, si, j] = 1 if low else 2
                            if t == 0:
                                sh_ok[si] = False
                            else:
                                wr_ok[si] = False
            for b in range(8):
                if _SIGNS[b, 1] != (1 if e == 0 else -1):
                    continue
                jok = sh_ok[0 if _SIGNS[b, 0] > 0 else 1] and wr_ok[0 if _SIGNS[b, 2] > 0 else 1]
                if jok:
                    jlw[b] += widths[k]
                state[b, k] = jok and not blocked
        for b in range(8):
            if _SIGNS[b, 1] == (1 if e == 0 else -1):
                cnt[b] = _runs(buf, widths, state[b], m, lo[b], hi[b])
    return _union_row(lo, hi, cnt, ulo, uhi)


@_njit()
def _sides_at(
    C: Any,
    alpha: float,
    triples: int,
    si: int,
    wi: int,
    five: bool,
    roll: float,
    pv3: float,
    pv7: float,
    lim: Any,
    q: Any,
    out: Any,
) -> None:
    """The limit sides (0 inside, 1 past the lower, 2 past the upper limit, as in
    :func:`_branch_row`) at ``alpha`` of the shoulder triple of sign index ``si`` into
    ``out[0:3]`` (if bit 0 of ``triples``) and of the wrist triple of ``wi`` into
    ``out[3:6]`` (bit 1); ``q``: 7 numbers of room."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    if triples & 1:
        a3, a5, p4, sing4 = _triple_base(C, 0, ca, sa)
        _pair(a3, a5, sing4, pv3, C, 0, ca, sa, 1 if si == 0 else -1, p4, q, 0)
    if triples & 2:
        a7, a9, p8, sing8 = _triple_base(C, 3, ca, sa)
        _pair(a7, a9, sing8, pv7, C, 3, ca, sa, 1 if wi == 0 else -1, p8, q, 4)
        if five:
            q[6] = _wrap(roll)
    for t in range(2):
        if triples & (1 << t):
            for j in range(3):
                jj = j + 4 * t
                c = 0
                if not _inside(q[jj], lim[jj, 0], lim[jj, 1]):
                    c = 1 if _lower_side(q[jj], lim[jj, 0], lim[jj, 1]) else 2
                out[3 * t + j] = c


@_njit()
def _forbidden_row(
    C2: Any,
    th6: Any,
    lim: Any,
    gcs: Any,
    five: bool,
    roll: float,
    pv3: float,
    pv7: float,
    parts: Any,
    widths_e: Any,
    m_e: Any,
    sides: Any,
    b: int,
    lo: Any,
    hi: Any,
    cnt: Any,
    xs: Any,
    xi: Any,
    rsd: Any,
) -> None:
    """Joint-limit forbidden arcs of branch ``b`` of one target into ``lo, hi (14, R)`` and
    ``cnt (14,)`` (source ``2 k + side``), from the partition and limit sides that
    :func:`_branch_row` recorded for that target.

    A joint past its limits changes side where it crosses the middle of its forbidden gap
    (a roll joint limited to +-170 deg crosses 180 deg there, often near the middle of the
    arc), which is no boundary of the partition: an arc where a joint is past a limit is
    cut where that joint crosses the middle (roots from ``gcs``, :func:`gap_trig`; inside
    such an arc every root of the joint is a crossing). The sides of its widest piece are
    evaluated at that piece's middle, and flip at each cut from there. ``xs (4, M + 12)``,
    ``xi (2, 12)`` and ``rsd (M + 13, 6)`` are scratch space."""
    sh, el, wr = _SIGNS[b, 0], _SIGNS[b, 1], _SIGNS[b, 2]
    e = 0 if el > 0 else 1
    t6 = _wrap(th6[e])
    if not _inside(t6, lim[3, 0], lim[3, 1]):
        # the elbow angle is the same for every alpha: the elbow alone forbids the circle
        s6 = 6 if _lower_side(t6, lim[3, 0], lim[3, 1]) else 7
        lo[s6, 0], hi[s6, 0], cnt[s6] = -math.pi, math.pi, 1
        return
    m = m_e[e]
    buf, widths, side = parts[e], widths_e[e], sides[e]
    si = 0 if sh > 0 else 1
    wi = 0 if wr > 0 else 1
    C = C2[e]
    # the joints (bit 3 t + j: triple t, joint j of it) past a limit on some arc
    mask = 0
    for k in range(m):
        if widths[k] > 0:
            for j in range(3):
                if side[k, 0, si, j] > 0:
                    mask |= 1 << j
                if side[k, 1, wi, j] > 0:
                    mask |= 1 << (3 + j)
    # where those joints cross the middle of their gaps, on the partition's turn from
    # buf[0], in order, with their bits
    roots, rst, rwd = xs[0], xs[1], xs[2]
    bits, cuts = xi[0], xi[1]
    ne = 0
    for bit in range(6):
        if not mask & (1 << bit) or (bit == 5 and five):
            continue
        if bit == 1 or bit == 4:
            # a pitch lies in [0, pi] (sign +1) or [-pi, 0]: it crosses a middle outside
            # that range (+-pi for symmetric limits) at no alpha
            xm = gcs[1 if bit == 1 else 5, 2]
            plus = (si if bit == 1 else wi) == 0
            if not (0.0 < xm < math.pi if plus else -math.pi < xm < 0.0):
                continue
        kk = bit if bit < 3 else bit + 1
        n0 = ne
        ne = _joint_roots(C, kk, gcs[kk, 0], gcs[kk, 1], roots, ne)
        for r in range(n0, ne):
            bits[r] = bit
            if roots[r] < buf[0]:
                roots[r] += TWO_PI
    for r in range(1, ne):
        x, jb = roots[r], bits[r]
        q = r - 1
        while q >= 0 and roots[q] > x:
            roots[q + 1], bits[q + 1] = roots[q], bits[q]
            q -= 1
        roots[q + 1], bits[q + 1] = x, jb
    n = 0
    p = 0
    lab, qq = rsd[rsd.shape[0] - 1], xs[3]
    for k in range(m):
        w = widths[k]
        if w <= 0:
            continue
        a0 = buf[k]
        a1 = a0 + w
        while p < ne and roots[p] <= a0:
            p += 1
        for j in range(3):
            lab[j] = side[k, 0, si, j]
            lab[3 + j] = side[k, 1, wi, j]
        nc = 0
        triples = 0  # those with a cut joint
        r = p
        while r < ne and roots[r] < a1:
            if lab[bits[r]] > 0:
                cuts[nc] = r
                nc += 1
                triples |= 1 if bits[r] < 3 else 2
            r += 1
        if nc:
            # the sides of the widest piece, at its middle; then back to the first piece
            best, bw, bx = 0, -1.0, a0
            for c in range(nc + 1):
                x0 = a0 if c == 0 else roots[cuts[c - 1]]
                x1 = a1 if c == nc else roots[cuts[c]]
                if x1 - x0 > bw:
                    best, bw, bx = c, x1 - x0, x0
            _sides_at(C, bx + bw / 2.0, triples, si, wi, five, roll, pv3, pv7, lim, qq, lab)
            for c in range(best):
                jb = bits[cuts[c]]
                if lab[jb] > 0:
                    lab[jb] = 3 - lab[jb]
        start = a0
        for c in range(nc + 1):
            end = a1 if c == nc else roots[cuts[c]]
            rst[n], rwd[n] = start, end - start
            for j in range(6):
                rsd[n, j] = lab[j]
            n += 1
            if c < nc:
                jb = bits[cuts[c]]
                if lab[jb] > 0:
                    lab[jb] = 3 - lab[jb]
                start = end
    state = np.zeros((14, max(n, 1)), np.bool_)
    used = np.zeros(14, np.bool_)
    for k in range(n):
        for t in range(2):
            for j in range(3):
                c = rsd[k, 3 * t + j]
                if c > 0:
                    s = 2 * (j + 4 * t) + c - 1
                    state[s, k] = True
                    used[s] = True
    for s in range(14):
        cnt[s] = _runs(rst, rwd, state[s], n, lo[s], hi[s]) if used[s] else 0


@_njit()
def partition_size(obs_roots: Any) -> int:
    """Room for one elbow sign's partition: 24 joint-limit roots, the obstacle roots
    ``obs_roots (n_obs, width)`` and one spare."""
    return 24 + obs_roots.shape[0] * obs_roots.shape[1] + 1


PARALLEL_MIN_ROWS = 512
"""Batches at least this large use the multi-threaded kernels; smaller ones (and every call
made where threads are unwanted) the serial ones, which have no thread start-up cost."""
ROOTS_PARALLEL_MIN_ROWS = 64
"""The obstacle root search, a heavy kernel per row and obstacle, is multi-threaded from
this many rows when rows x obstacles reach :data:`PARALLEL_MIN_ROWS`."""


def _pack_obstacles(obs: list[tuple[Array, NDArray[np.bool_]]], N: int) -> tuple[Array, Any]:
    """Obstacle sign changes ``(roots, start)`` per obstacle as ``(N, n_obs, M)`` and
    ``(N, n_obs)`` arrays for the kernels."""
    if not obs:
        return np.empty((N, 0, 1)), np.empty((N, 0), np.bool_)
    n_obs = len(obs)
    width = max([1] + [r.shape[1] for r, _ in obs])
    roots = np.full((N, max(n_obs, 1), width), np.nan)
    start = np.zeros((N, max(n_obs, 1)), np.bool_)
    for k, (r, s) in enumerate(obs):
        roots[:, k, : r.shape[1]] = r
        start[:, k] = s
    return roots, start


# -- obstacles: certified root finding of the clearance along the circle ------------------
# kind 0 sphere (centre, radius), 1 capsule (a, b, radius), 2 box (centre, half sizes,
# rotation); packed as ``data (n_obs, 17)``, see :func:`pack_obstacles`.
MAX_OBSTACLE_ROOTS = 32


@_njit()
def _dot3(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float) -> float:
    return a0 * b0 + a1 * b1 + a2 * b2


@_njit()
def _pt_seg(p: Any, a: Any, b: Any) -> float:
    d0, d1, d2 = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    L2 = d0 * d0 + d1 * d1 + d2 * d2
    t = 0.0
    if L2 > 0:
        t = ((p[0] - a[0]) * d0 + (p[1] - a[1]) * d1 + (p[2] - a[2]) * d2) / L2
        t = min(1.0, max(0.0, t))
    x0, x1, x2 = p[0] - a[0] - t * d0, p[1] - a[1] - t * d1, p[2] - a[2] - t * d2
    return math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)


@_njit()
def seg_seg_distance(
    p1x: float,
    p1y: float,
    p1z: float,
    q1x: float,
    q1y: float,
    q1z: float,
    p2x: float,
    p2y: float,
    p2z: float,
    q2x: float,
    q2y: float,
    q2z: float,
) -> float:
    """Distance between segments p1-q1 and p2-q2, in scalars (Ericson, Real-Time Collision
    Detection 5.1.9, the algorithm of core.geometry.closest_segment_points)."""
    d1x, d1y, d1z = q1x - p1x, q1y - p1y, q1z - p1z
    d2x, d2y, d2z = q2x - p2x, q2y - p2y, q2z - p2z
    rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-300
    if a <= eps and e <= eps:
        s = 0.0
        t = 0.0
    elif a <= eps:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= eps:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            if denom <= 1e-14 * max(a * e, eps):
                s = 0.0
            else:
                s = min(max((b * f - c * e) / denom, 0.0), 1.0)
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    dx = (p1x + s * d1x) - (p2x + t * d2x)
    dy = (p1y + s * d1y) - (p2y + t * d2y)
    dz = (p1z + s * d1z) - (p2z + t * d2z)
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@_njit()
def _seg_seg(p1: Any, q1: Any, p2: Any, q2: Any) -> float:
    """:func:`seg_seg_distance` of points given as arrays (3,)."""
    return seg_seg_distance(
        p1[0], p1[1], p1[2], q1[0], q1[1], q1[2], p2[0], p2[1], p2[2], q2[0], q2[1], q2[2]
    )


@_njit()
def _box_sq(x: Any, d: Any) -> float:
    """Squared distance of a box-local point to the box with half sizes d[3:6]."""
    s = 0.0
    for k in range(3):
        o = abs(x[k]) - d[3 + k]
        if o > 0:
            s += o * o
    return s


@_njit()
def _seg_box(a: Any, b: Any, d: Any, tmp: Any) -> float:
    """Segment-box distance: golden-section search of the convex squared distance.

    ``tmp`` is scratch space of 9 numbers.
    """
    la = tmp[3:6]
    lb = tmp[6:9]
    for k in range(3):
        la[k] = 0.0
        lb[k] = 0.0
        for j in range(3):
            # local = R^T (p - centre); R stored row-major at d[6:15]
            la[k] += d[6 + 3 * j + k] * (a[j] - d[j])
            lb[k] += d[6 + 3 * j + k] * (b[j] - d[j])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    lo, hi = 0.0, 1.0
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    for k in range(3):
        tmp[k] = la[k] + x1 * (lb[k] - la[k])
    f1 = _box_sq(tmp, d)
    for k in range(3):
        tmp[k] = la[k] + x2 * (lb[k] - la[k])
    f2 = _box_sq(tmp, d)
    for _ in range(60):
        if f1 <= f2:
            hi = x2
            x2, f2 = x1, f1
            x1 = hi - g * (hi - lo)
            for k in range(3):
                tmp[k] = la[k] + x1 * (lb[k] - la[k])
            f1 = _box_sq(tmp, d)
        else:
            lo = x1
            x1, f1 = x2, f2
            x2 = lo + g * (hi - lo)
            for k in range(3):
                tmp[k] = la[k] + x2 * (lb[k] - la[k])
            f2 = _box_sq(tmp, d)
    best = min(f1, f2, _box_sq(la, d), _box_sq(lb, d))
    for t in (lo, hi):
        for k in range(3):
            tmp[k] = la[k] + t * (lb[k] - la[k])
        best = min(best, _box_sq(tmp, d))
    return math.sqrt(best)


@_njit()
def _clear(
    kind: int,
    d: Any,
    S: Any,
    E: Any,
    W: Any,
    ru: float,
    re: float,
    rf: float,
    margin: float,
    tmp: Any,
) -> float:
    if kind == 0:
        c = d[0:3]
        du = _pt_seg(c, S, E) - ru
        x0, x1, x2 = E[0] - c[0], E[1] - c[1], E[2] - c[2]
        de = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2) - re
        df = _pt_seg(c, E, W) - rf
        return min(du, de, df) - d[3] - margin
    if kind == 1:
        a, b = d[0:3], d[3:6]
        du = _seg_seg(S, E, a, b) - ru
        de = _pt_seg(E, a, b) - re
        df = _seg_seg(E, W, a, b) - rf
        return min(du, de, df) - d[6] - margin
    du = _seg_box(S, E, d, tmp) - ru
    de = _seg_box(E, E, d, tmp) - re
    df = _seg_box(E, W, d, tmp) - rf
    return min(du, de, df) - margin


@_njit()
def _clear_at(
    kind: int,
    d: Any,
    geo: Any,
    alpha: float,
    ru: float,
    re: float,
    rf: float,
    margin: float,
    S: Any,
    E: Any,
    W: Any,
    tmp: Any,
) -> float:
    """Clearance at alpha; geo = a_c, r, n(3), u(3), v(3), R_sh(9 row-major), p_sh(3), W'(3)."""
    _arm_points(geo, alpha, S, E, W)
    return _clear(kind, d, S, E, W, ru, re, rf, margin, tmp)


@_njit()
def _arm_points(geo: Any, alpha: float, S: Any, E: Any, W: Any) -> None:
    """Shoulder S, elbow E at alpha and wrist W of the circle ``geo`` (see :func:`_clear_at`)."""
    ca, sa = math.cos(alpha), math.sin(alpha)
    a_c, r = geo[0], geo[1]
    e0 = a_c * geo[2] + r * (ca * geo[5] + sa * geo[8])
    e1 = a_c * geo[3] + r * (ca * geo[6] + sa * geo[9])
    e2 = a_c * geo[4] + r * (ca * geo[7] + sa * geo[10])
    for k in range(3):
        row = 11 + 3 * k
        S[k] = geo[20 + k]
        E[k] = geo[20 + k] + geo[row] * e0 + geo[row + 1] * e1 + geo[row + 2] * e2
        W[k] = geo[20 + k] + geo[row] * geo[23] + geo[row + 1] * geo[24] + geo[row + 2] * geo[25]


@_njit()
def _arm_reach(geo: Any, S: Any, E: Any, W: Any) -> tuple[float, float]:
    """S and W of the circle ``geo`` into ``S, W`` (E scratch), and the lengths Lu = |E - S|
    and |W - E|, the same for every alpha: what :func:`_far_from_arm` needs of a target."""
    _arm_points(geo, 0.0, S, E, W)
    lu = math.sqrt(geo[0] ** 2 + geo[1] ** 2)
    lf = math.sqrt((E[0] - W[0]) ** 2 + (E[1] - W[1]) ** 2 + (E[2] - W[2]) ** 2)
    return lu, lf


ISOLATE_WIDTH = 1e-3
"""Cells with a sign change narrower than this [rad] are solved by regula falsi (roots closer
together than this may merge into one)."""
DIP_WIDTH = 1e-7
"""Cells without a sign change are not refined below this width [rad] (a dip into
collision narrower than this is not resolved)."""


@_njit()
def _illinois(
    kind: int,
    d: Any,
    geo: Any,
    a: float,
    w: float,
    fa: float,
    fb: float,
    ru: float,
    re: float,
    rf: float,
    margin: float,
    S: Any,
    E: Any,
    W: Any,
    tmp: Any,
    tol: float,
) -> float:
    lo, hi = a, a + w
    side = 0
    x = 0.5 * (lo + hi)
    for _ in range(100):
        if hi - lo < tol:
            break
        x = (lo * fb - hi * fa) / (fb - fa) if fb != fa else 0.5 * (lo + hi)
        if not (lo < x < hi):
            x = 0.5 * (lo + hi)
        fx = _clear_at(kind, d, geo, x, ru, re, rf, margin, S, E, W, tmp)
        if (fx < 0) == (fb < 0):
            hi, fb = x, fx
            if side == -1:
                fa *= 0.5
            side = -1
        else:
            lo, fa = x, fx
            if side == 1:
                fb *= 0.5
            side = 1
        if fx == 0.0:
            return x
    return 0.5 * (lo + hi) if hi - lo < tol else x


@_njit()
def _far_from_arm(
    kind: int, d: Any, S: Any, W: Any, lu: float, lf: float, rmax: float, margin: float
) -> bool:
    """Whether obstacle ``(kind, d)`` is clear of the moving arm (:func:`_clear`, largest
    radius ``rmax``) at every alpha of a circle (S, W, Lu, |W - E| of :func:`_arm_reach`),
    by a bound: every moving point is within Lu of S or within |W - E| of W, so an obstacle
    farther than that from both, plus the radii, never touches it (a sphere by its centre,
    a capsule by its segment, a box by its bounding sphere)."""
    if kind == 1:
        ds = _pt_seg(S, d[0:3], d[3:6])
        dw = _pt_seg(W, d[0:3], d[3:6])
        rad = d[6]
    else:
        ds = math.sqrt((d[0] - S[0]) ** 2 + (d[1] - S[1]) ** 2 + (d[2] - S[2]) ** 2)
        dw = math.sqrt((d[0] - W[0]) ** 2 + (d[1] - W[1]) ** 2 + (d[2] - W[2]) ** 2)
        rad = d[3] if kind == 0 else math.sqrt(d[3] ** 2 + d[4] ** 2 + d[5] ** 2)
    # a box's rotation may be 1e-6 from orthonormal (core.obstacles.Box), which scales the
    # box and the distances to it by up to that: a slack of 1e-5 of every length involved
    slack = 1e-5 * (ds + dw + rad) + 1e-9
    return min(ds - lu, dw - lf) - rmax - rad - margin > slack


def _obstacle_rows(
    kinds: Any,
    data: Any,
    geo: Any,
    ok_rows: Any,
    ru: float,
    re: float,
    rf: float,
    margin: float,
    grid: int,
    tol: float,
) -> Any:
    N = geo.shape[0]
    n_obs = kinds.shape[1]
    roots = np.full((N, n_obs, MAX_OBSTACLE_ROOTS), np.nan)
    start = np.zeros((N, n_obs), np.bool_)
    h0 = TWO_PI / grid
    for i in _prange(N):
        if not ok_rows[i]:
            continue
        S = np.empty(3)
        E = np.empty(3)
        W = np.empty(3)
        tmp = np.empty(9)
        vals = np.empty(grid + 1)
        # explicit stack of cells (a0, width, c0, c1)
        st_a = np.empty(4096)
        st_w = np.empty(4096)
        st_c0 = np.empty(4096)
        st_c1 = np.empty(4096)
        found = np.empty(MAX_OBSTACLE_ROOTS * 4)
        lip = geo[i, 1] * (1.0 + 1e-9) + 1e-15
        S0, E0, W0 = np.empty(3), np.empty(3), np.empty(3)
        lu, lf = _arm_reach(geo[i], S0, E0, W0)
        rmax = max(ru, re, rf)
        for o in range(n_obs):
            kind, d = kinds[i, o], data[i, o]
            if kind < 0:
                continue
            if _far_from_arm(kind, d, S0, W0, lu, lf, rmax, margin):
                continue
            for k in range(grid + 1):
                vals[k] = _clear_at(
                    kind, d, geo[i], -math.pi + k * h0, ru, re, rf, margin, S, E, W, tmp
                )
            start[i, o] = vals[0] < 0
            top = 0
            for k in range(grid - 1, -1, -1):
                st_a[top] = -math.pi + k * h0
                st_w[top] = h0
                st_c0[top] = vals[k]
                st_c1[top] = vals[k + 1]
                top += 1
            nf = 0
            while top > 0:
                top -= 1
                a0, w, c0, c1 = st_a[top], st_w[top], st_c0[top], st_c1[top]
                if c0 + c1 > lip * w or c0 + c1 < -lip * w:
                    continue
                change = (c0 < 0) != (c1 < 0)
                if change and (w < ISOLATE_WIDTH or w < tol):
                    # one crossing isolated to a small cell: Illinois regula falsi to tol
                    if nf < found.shape[0]:
                        found[nf] = _illinois(
                            kind, d, geo[i], a0, w, c0, c1, ru, re, rf, margin, S, E, W, tmp, tol
                        )
                        nf += 1
                    continue
                if not change and w < DIP_WIDTH:
                    continue
                if top + 2 > st_a.shape[0]:
                    continue
                mid = a0 + w / 2.0
                cm = _clear_at(kind, d, geo[i], mid, ru, re, rf, margin, S, E, W, tmp)
                # push the right half first so the left one is processed first (sorted roots)
                st_a[top], st_w[top], st_c0[top], st_c1[top] = mid, w / 2.0, cm, c1
                top += 1
                st_a[top], st_w[top], st_c0[top], st_c1[top] = a0, w / 2.0, c0, cm
                top += 1
            for k in range(min(nf, MAX_OBSTACLE_ROOTS)):
                roots[i, o, k] = found[k]
    return roots, start


_obstacles_par = _njit(parallel=True)(_obstacle_rows)
_obstacles_ser = _njit()(_obstacle_rows)


def pack_obstacles(obstacles: Any) -> tuple[Any, Array]:
    """Obstacles as ``kinds (n,)`` and ``data (n, 17)`` for :func:`obstacle_roots`."""
    from core.obstacles import Box, Capsule, Sphere

    kinds = np.zeros(len(obstacles), np.int64)
    data = np.zeros((len(obstacles), 17))
    for k, ob in enumerate(obstacles):
        if isinstance(ob, Sphere):
            kinds[k] = 0
            data[k, :3], data[k, 3] = ob.center, ob.radius
        elif isinstance(ob, Capsule):
            kinds[k] = 1
            data[k, :3], data[k, 3:6], data[k, 6] = ob.a, ob.b, ob.radius
        elif isinstance(ob, Box):
            kinds[k] = 2
            data[k, :3], data[k, 3:6] = ob.center, ob.size / 2.0
            data[k, 6:15] = np.asarray(ob.rotation).ravel()
        else:
            raise TypeError(f"unknown obstacle type {type(ob).__name__}")
    return kinds, data


def obstacle_roots(
    obstacles: Any,
    geo: Array,
    ok_rows: Any,
    radii: tuple[float, float, float],
    margin: float,
    *,
    grid: int = 16,
    tol: float = 1e-11,
) -> list[tuple[Array, Any]]:
    """Sign changes of each obstacle's clearance on each target's circle (compiled version
    of :func:`core.redundancy.obstacle_boundaries`): one ``(roots (N, M), start (N,))`` per
    obstacle. ``geo (N, 26)``: a_c, r, n, u, v, R_sh (row-major), p_sh, W' per target."""
    N = geo.shape[0]
    k1, d1 = pack_obstacles(obstacles)
    kinds = np.ascontiguousarray(np.broadcast_to(k1, (N, k1.shape[0])))
    data = np.ascontiguousarray(np.broadcast_to(d1, (N, *d1.shape)))
    return _roots_of(kinds, data, geo, ok_rows, radii, margin, grid, tol)


def obstacle_roots_per_row(
    obstacles: Any,
    geo: Array,
    ok_rows: Any,
    radii: tuple[float, float, float],
    margin: float,
    *,
    grid: int = 16,
    tol: float = 1e-11,
) -> list[tuple[Array, Any]]:
    """As :func:`obstacle_roots`, with each target's own obstacles (``obstacles[i]`` is a
    sequence for row i); one ``(roots, start)`` per obstacle slot (rows with fewer obstacles
    have no roots and a clear start in the slots they lack)."""
    N = geo.shape[0]
    width = max([0] + [len(o) for o in obstacles])
    kinds = np.full((N, width), -1, np.int64)
    data = np.zeros((N, width, 17))
    for i, obs in enumerate(obstacles):
        if len(obs):
            k, d = pack_obstacles(obs)
            kinds[i, : len(obs)] = k
            data[i, : len(obs)] = d
    return _roots_of(kinds, data, geo, ok_rows, radii, margin, grid, tol)


def _roots_of(
    kinds: Any,
    data: Array,
    geo: Array,
    ok_rows: Any,
    radii: tuple[float, float, float],
    margin: float,
    grid: int,
    tol: float,
) -> list[tuple[Array, Any]]:
    N = geo.shape[0]
    roots, start = run_kernel(
        _obstacles_par,
        _obstacles_ser,
        # a root search per row and obstacle; small batches (the fast path's, on the event
        # loop) never wait for PARALLEL_LOCK
        N >= ROOTS_PARALLEL_MIN_ROWS and N * kinds.shape[1] >= PARALLEL_MIN_ROWS,
        kinds,
        data,
        np.ascontiguousarray(geo),
        ok_rows,
        radii[0],
        radii[1],
        radii[2],
        margin,
        grid,
        tol,
    )
    out = []
    for o in range(kinds.shape[1]):
        r = roots[:, o]
        used = int(np.max(np.sum(~np.isnan(r), axis=1))) if N else 0
        out.append((r[:, : max(used, 1)].copy(), start[:, o].copy()))
    return out
