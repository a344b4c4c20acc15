"""Inverse kinematics with explicit redundancy: the entry point of :mod:`core`.

:func:`solve` takes a chain, a batch of targets and the redundancy choices, and returns one
:class:`~core.ik_types.IKResult` per target. Chains of the S-R-S template
(:func:`core.arm.arm_geometry`) get the closed form of spec sections 5-8: body angles
(trunk beta, shoulder gamma) fixed or chosen by :func:`body_policy`, the elbow angle alpha
fixed or chosen by a policy inside the exact feasible arcs, and all 8 branches. Other
chains get numerical IK (:mod:`core.ik_numeric`). Every returned solution is verified by
forward kinematics and meets every constraint.

Policies (documented choices):

* trunk (beta), when not given: ``atan2(W_y, W_x)`` of the target wrist centre in S, so the
  shoulder line is orthogonal to the target direction (spec 9.6, the author's
  ``CalcTrunkAng``), clipped to the trunk limits.
* shoulder (gamma), when not given: the centre of the shoulder joint's range (0 for mrobot9,
  30 deg for justin9).
* with a ``seed``, a free trunk or shoulder angle starts at the seed's instead (clipped to
  its range), for continuity.
* if the target is unreachable or infeasible at those body angles, it is tried first at
  the nearest body angles (one free angle moved, :func:`reach_body`) from which its wrist
  centre is in reach with a margin of :data:`REACH_MARGIN`; then the free angles are
  searched on a grid over their ranges (at most :data:`BODY_RETRIES` tries: the
  :data:`BODY_NEAREST` points nearest to the policy, then points spread over the rest of
  the grid; grid points out of reach skipped) and the first feasible result is taken.
  When every try fails, the answer is the first try's (if there was one: the wrist centre
  can be put in reach), else the nearest grid point's where the policy's is out of reach
  and that point is not (the target is then ``infeasible``, not ``unreachable``), else the
  policy's. Batches of :data:`REACH_FIRST_MIN_ROWS` or
  more solve the first try of a wrist centre clearly out of reach at the policy in their
  first pass; the answers are the same.
* alpha: ``max_margin`` (default) is the centre of the widest arc in which one branch meets
  every constraint (alpha = 0, elbow down, when a whole circle is free); ``nearest`` the
  feasible alpha nearest to the seed's alpha; ``preferred`` the feasible alpha nearest to
  ``preferred_alpha``. A chosen alpha lies at least 1e-7 rad inside its arc.
* branches: ``best`` returns one solution: the one nearest the seed (L-infinity) when a seed
  is given, otherwise the one with the largest alpha margin at the chosen alpha; ``all``
  returns every branch that is feasible at that same alpha, best first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from core import ik_kernel, sector_kernel
from core.arm import (
    REACH_TOL,
    ArmGeometry,
    Circle,
    alpha_of,
    arm_fk,
    arm_geometry,
    circle,
    geometry_vector,
    shoulder_frame,
    solve_arm,
)
from core.chain import Chain
from core.errors import InputError
from core.fk import fk
from core.ik_types import ALL_BRANCHES, Branch, IKResult, IKSolution, IKStatus, Sector, Targets
from core.intervals import member, partition, runs, union
from core.kernels import position_tolerance
from core.obstacles import Obstacle
from core.presets import DEFAULT_WRIST_BEND
from core.redundancy import (
    AffineArm,
    ArmBodies,
    aff_rows,
    affine_arm,
    joints_at,
    limit_candidates,
    obstacle_boundaries,
    obstacle_clearance,
)
from core.se3 import rotation_angle, row_norms

__all__ = [
    "TOLERANCES",
    "AlphaPolicy",
    "ArcSet",
    "BranchStep",
    "IKBatch",
    "KernelRows",
    "body_policy",
    "position_tolerance",
    "solve",
    "solve_batch",
    "solve_batch_rows",
    "solve_branch",
    "tolerances",
]

AlphaPolicy = Literal["max_margin", "nearest", "preferred"]
Array = NDArray[np.float64]
TWO_PI = 2.0 * np.pi

TOLERANCES: dict[str, float] = {
    "verify_position_m": 1e-9,
    "verify_orientation_rad": 1e-9,
    "reach_m": 1e-12,
    "alpha_inset_rad": 1e-7,
    "limit_rad": 1e-9,
    "obstacle_boundary_rad": 1e-11,
}
"""Tolerances of the closed-form solver (reported as provenance). The FK check's position
tolerance grows with arms longer than 1 m (:func:`position_tolerance`)."""


def fold_wrist_bend(lo: float, hi: float, bend: float) -> tuple[float, float]:
    """The wrist-pitch limits ``[lo, hi]`` [rad] with the wrist bend ``|th8| <= bend``
    folded in: their overlap with ``[-bend, bend]``, or, where they do not overlap it, with
    the shift of it by a multiple of 2 pi that overlaps them most (limits given as
    ``[-100, 100]`` deg + 2 pi bound the same joint). Empty (lo > hi) when none overlaps;
    unchanged for a bend of pi or more, which bounds nothing. Limits that overlap two
    shifts keep one part (one interval per joint), the unshifted one where it overlaps."""
    if bend >= math.pi:
        return lo, hi
    a, b = max(lo, -bend), min(hi, bend)
    if b >= a:
        return a, b
    best = (a, b)
    for k in range(math.floor((lo - bend) / TWO_PI), math.ceil((hi + bend) / TWO_PI) + 1):
        a, b = max(lo, k * TWO_PI - bend), min(hi, k * TWO_PI + bend)
        if b >= a and (best[1] < best[0] or b - a > best[1] - best[0]):
            best = (a, b)
    return best


def tolerances(chain: Chain) -> dict[str, float]:
    """:data:`TOLERANCES` as they apply to ``chain`` (its position tolerance for a closed-form
    arm), for provenance: a new dict on every call, from one cached on the chain."""
    got = chain.memo.get("ik_tolerances")
    if not isinstance(got, dict):
        got = dict(TOLERANCES)
        g = arm_geometry(chain)
        if g is not None:
            got["verify_position_m"] = position_tolerance(g)
        chain.memo["ik_tolerances"] = got
    return dict(got)


COMPILED = True
"""Use the compiled arc classification (:mod:`core.sector_kernel`) when numba is installed;
the numpy path gives the same arcs and is the reference in the tests."""

OBSTACLE_MARGIN = 0.0
"""Extra clearance [m] required between arm bodies and obstacles in :func:`solve`."""


STATUS_CODES = (IKStatus.OK, IKStatus.UNREACHABLE, IKStatus.INFEASIBLE)

BRANCH_SIGNS = np.array([[b.shoulder, b.elbow, b.wrist] for b in ALL_BRANCHES], dtype=np.int8)


@dataclass(frozen=True, init=False)
class ArcSet:
    """Batched arcs: ``lo, hi (..., R)`` [rad] padded with NaN past ``count (...)``."""

    lo: Array
    hi: Array
    count: NDArray[np.int64]

    def __init__(self, lo: Array, hi: Array, count: NDArray[np.int64]) -> None:
        # the fields written straight into the instance dict: half the cost of the frozen
        # dataclass __init__'s object.__setattr__ calls (a request builds a dozen)
        d = self.__dict__
        d["lo"], d["hi"], d["count"] = lo, hi, count

    def take(self, idx: NDArray[np.intp]) -> ArcSet:
        """Rows ``idx`` (first axis)."""
        return ArcSet(self.lo[idx], self.hi[idx], self.count[idx])

    def trimmed(self) -> ArcSet:
        """The same arcs in views cut to the most arcs of any row (at least one): the
        compiled passes size their arrays for the most a row could hold."""
        w = max(1, int(self.count.max(initial=0)))
        if self.lo.shape[-1] <= w:
            return self
        return ArcSet(self.lo[..., :w], self.hi[..., :w], self.count)

    def row(self, *idx: int) -> tuple[tuple[float, float], ...]:
        """The arcs of one row as ``((lo, hi), ...)``."""
        c = int(self.count[idx])
        return tuple(zip(self.lo[idx][:c].tolist(), self.hi[idx][:c].tolist(), strict=True))


@dataclass(frozen=True)
class IKBatch:
    """IK results for N targets as arrays (the fast form of ``list[IKResult]``).

    Attributes:
        status: ``(N,)`` index into :data:`STATUS_CODES` (0 ok, 1 unreachable, 2 infeasible).
        message: ``N`` reasons ("" when ok).
        trunk, shoulder: body angles used ``(N,)`` [rad] (NaN for a chain without them).
        joints: ``(N, S, n)`` solutions [rad], best first, valid up to ``count``.
        alpha: ``(N, S)`` [rad] (NaN where undefined).
        branch: ``(N, S, 3)`` signs (shoulder, elbow, wrist).
        position_error, orientation_error: ``(N, S)`` FK check [m], [rad].
        count: ``(N,)`` number of solutions.
        solution_feasible: each solution's branch feasible arcs ``(N, S, R)``.
        feasible: union over the branches ``(N, R)``.
        forbidden: ``(source, arcs (N, R))`` per source; sources with no arc in a row are
            simply empty there.
        solver: ``"closed_form"``.
    """

    status: NDArray[np.int8]
    message: list[str]
    trunk: Array
    shoulder: Array
    joints: Array
    alpha: Array
    branch: NDArray[np.int8]
    position_error: Array
    orientation_error: Array
    count: NDArray[np.int64]
    solution_feasible: ArcSet
    feasible: ArcSet
    forbidden: list[tuple[str, ArcSet]]
    solver: str = "closed_form"

    def __len__(self) -> int:
        return int(self.status.shape[0])

    def result(self, i: int) -> IKResult:
        """The :class:`IKResult` of target i."""
        sols = []
        for k in range(int(self.count[i])):
            b = self.branch[i, k]
            sols.append(
                IKSolution(
                    self.joints[i, k].copy(),
                    float(self.alpha[i, k]),
                    Branch(int(b[0]), int(b[1]), int(b[2])),
                    float(self.position_error[i, k]),
                    float(self.orientation_error[i, k]),
                    self.solution_feasible.row(i, k),
                )
            )
        forb = tuple(Sector(src, lo, hi) for src, arcs in self.forbidden for lo, hi in arcs.row(i))
        return IKResult(
            STATUS_CODES[int(self.status[i])],
            tuple(sols),
            self.feasible.row(i),
            forb,
            self.message[i],
            self.solver,
            float(self.trunk[i]),
            float(self.shoulder[i]),
        )

    def results(self) -> list[IKResult]:
        """Every target's :class:`IKResult`."""
        return [self.result(i) for i in range(len(self))]

    def take(self, idx: NDArray[np.intp]) -> IKBatch:
        """The rows ``idx`` as a new batch (arc arrays as wide as this batch's rows need)."""
        return IKBatch(
            self.status[idx],
            [self.message[i] for i in idx.tolist()],
            self.trunk[idx],
            self.shoulder[idx],
            self.joints[idx],
            self.alpha[idx],
            self.branch[idx],
            self.position_error[idx],
            self.orientation_error[idx],
            self.count[idx],
            self.solution_feasible.trimmed().take(idx),
            self.feasible.trimmed().take(idx),
            [(src, a.trimmed().take(idx)) for src, a in self.forbidden],
            self.solver,
        )

    def replace_rows(
        self, parts: Sequence[tuple[NDArray[np.intp], IKBatch]], *, in_place: bool = False
    ) -> IKBatch:
        """A batch with the rows ``idx`` of each part replaced by that part's rows.

        With ``in_place``, the solution and arc arrays of this batch are written where the
        parts fit in them (for a batch that no one else holds: it changes); otherwise, and
        for the per-target vectors, copies."""
        if not parts:
            return self
        if len(parts) == 1:
            return _replace(self, *parts[0], in_place)
        idx = np.concatenate([i for i, _ in parts])
        return _replace(self, idx, _concat([p for _, p in parts]), in_place)


@dataclass(frozen=True)
class KernelRows:
    """A closed-form batch as the compiled passes leave it (before :class:`IKBatch`).

    Made by :func:`solve_batch_rows`; the compiled writer of ``api_schemas.ik_json``
    trusts its invariants (counts within the arrays' widths), so build none by hand.
    :meth:`batch` gives views of ``out``: copy before changing one in place.

    Attributes:
        out: the compiled passes' outputs by name (a :class:`core.ik_kernel.KernelOutputs`
            of :data:`core.ik_kernel.PACKED_OUTPUTS`, packed in four buffers):
            ``joints (N, S, n)``, ``alpha, ep, er (N, S)``, ``branch (N, S, 3)``, the
            solutions' arcs ``sol_lo, sol_hi (N, S, R)`` with ``sol_cnt (N, S)``, their
            union ``ulo, uhi (N, U)`` with ``ucnt (N,)`` and the joint-limit forbidden arcs
            ``flo, fhi (N, 14, R)`` with ``fcnt (N, 14)`` (source ``2 k + side`` of arm
            joint k, as ``joint_sources``), ``status, count (N,)``.
        message, trunk, shoulder: as in :class:`IKBatch`.
        body_sources: the body joints' limit sources (none for a 7-DoF arm).
        joint_sources: the 14 arm-joint limit sources.
        obstacle: ``(source, arcs)`` per obstacle, in request order.
        solver: ``"closed_form"``.
    """

    out: ik_kernel.KernelOutputs
    message: list[str]
    trunk: Array
    shoulder: Array
    body_sources: list[str]
    joint_sources: list[str]
    obstacle: list[tuple[str, ArcSet]]
    solver: str = "closed_form"

    def __len__(self) -> int:
        return self.out.N

    @property
    def body_on(self) -> NDArray[np.bool_] | None:
        """``(N, len(body_sources))`` where a body-joint limit forbids the whole circle, or
        None where it forbids nothing (:meth:`core.ik_kernel.KernelOutputs.body_on`)."""
        return self.out.body_on()

    def batch(self) -> IKBatch:
        """The same rows as an :class:`IKBatch` (the sources that forbid nothing left out)."""
        out = self.out
        N = len(self)
        sol_feas = ArcSet(out["sol_lo"], out["sol_hi"], out["sol_cnt"])
        ucnt = out["ucnt"]
        umax = max(1, int(np.maximum.reduce(ucnt))) if N else 1
        feas = ArcSet(out["ulo"][:, :umax], out["uhi"][:, :umax], ucnt)
        forbidden: list[tuple[str, ArcSet]] = []
        body_on = self.body_on
        if body_on is not None:
            for name, m in zip(self.body_sources, body_on.T, strict=True):
                if np.any(m):
                    forbidden.append((name, _whole_circle(m)))
        # per source first: one integer index per used source, not three slices
        flo, fhi, fcnt = (out[k].swapaxes(0, 1) for k in ("flo", "fhi", "fcnt"))
        used: list[bool] = np.any(fcnt, axis=1).tolist()
        for s_, key in enumerate(self.joint_sources):
            if used[s_]:
                forbidden.append((key, ArcSet(flo[s_], fhi[s_], fcnt[s_])))
        forbidden += self.obstacle
        return IKBatch(
            out["status"],
            self.message,
            self.trunk,
            self.shoulder,
            out["joints"],
            out["alpha"],
            out["branch"],
            out["ep"],
            out["er"],
            out["count"],
            sol_feas,
            feas,
            forbidden,
        )


def _concat(batches: Sequence[IKBatch]) -> IKBatch:
    """The rows of ``batches`` one after the other (solution and arc axes padded)."""
    S = max(b.joints.shape[1] for b in batches)

    def cat(get: Any, fill: float) -> NDArray[Any]:
        arrs = [get(b) for b in batches]
        return np.concatenate([_pad_axis(a, S, 1, fill) for a in arrs])

    def arcs(sets: list[ArcSet], sol: bool) -> ArcSet:
        # each arc set as wide as its rows need (a source's widths, not the widest
        # source's: 64 obstacles make the compiled passes' arrays 100 and more wide)
        sets = [a.trimmed() for a in sets]
        size = max(a.lo.shape[-1] for a in sets)
        lo = [_pad_last(a.lo, size, np.nan) for a in sets]
        hi = [_pad_last(a.hi, size, np.nan) for a in sets]
        cnt = [a.count for a in sets]
        if sol:
            lo = [_pad_axis(x, S, 1, np.nan) for x in lo]
            hi = [_pad_axis(x, S, 1, np.nan) for x in hi]
            cnt = [_pad_axis(x, S, 1, 0) for x in cnt]
        return ArcSet(np.concatenate(lo), np.concatenate(hi), np.concatenate(cnt))

    keys = list(dict.fromkeys(k for b in batches for k, _ in b.forbidden))
    forbidden = []
    for k in keys:
        sets = []
        for b in batches:
            a = dict(b.forbidden).get(k)
            n = len(b)
            sets.append(a if a is not None else _no_arcs(n, 1))
        forbidden.append((k, arcs(sets, False)))
    return IKBatch(
        np.concatenate([b.status for b in batches]),
        [m for b in batches for m in b.message],
        np.concatenate([b.trunk for b in batches]),
        np.concatenate([b.shoulder for b in batches]),
        cat(lambda b: b.joints, np.nan),
        cat(lambda b: b.alpha, np.nan),
        cat(lambda b: b.branch, 0),
        cat(lambda b: b.position_error, np.nan),
        cat(lambda b: b.orientation_error, np.nan),
        np.concatenate([b.count for b in batches]),
        arcs([b.solution_feasible for b in batches], True),
        arcs([b.feasible for b in batches], False),
        forbidden,
        batches[0].solver,
    )


def _pad_axis(a: NDArray[Any], size: int, axis: int, fill: float) -> NDArray[Any]:
    if a.shape[axis] >= size:
        return a
    shape = list(a.shape)
    shape[axis] = size - a.shape[axis]
    return np.concatenate([a, np.full(shape, fill, dtype=a.dtype)], axis=axis)


def _pad_last(a: Array, size: int, fill: float) -> Array:
    if a.shape[-1] >= size:
        return a
    pad = np.full((*a.shape[:-1], size - a.shape[-1]), fill, dtype=a.dtype)
    return np.concatenate([a, pad], axis=-1)


def _put_arcs(dst: ArcSet, idx: NDArray[np.intp], src: ArcSet, in_place: bool = False) -> ArcSet:
    src = src.trimmed()
    if in_place and dst.lo.shape[-1] >= src.lo.shape[-1]:
        R = dst.lo.shape[-1]
        lo, hi, cnt = dst.lo, dst.hi, dst.count
    else:
        dst = dst.trimmed()
        R = max(dst.lo.shape[-1], src.lo.shape[-1])
        lo, hi = _pad_last(dst.lo, R, np.nan), _pad_last(dst.hi, R, np.nan)
        lo = lo.copy() if lo is dst.lo else lo  # a padded array is a new one already
        hi = hi.copy() if hi is dst.hi else hi
        cnt = dst.count.copy()
    lo[idx] = _pad_last(src.lo, R, np.nan)
    hi[idx] = _pad_last(src.hi, R, np.nan)
    cnt[idx] = src.count
    return ArcSet(lo, hi, cnt)


def _replace(b: IKBatch, idx: NDArray[np.intp], p: IKBatch, in_place: bool = False) -> IKBatch:
    S = max(b.joints.shape[1], p.joints.shape[1])

    def put(dst: NDArray[Any], src: NDArray[Any], fill: float, axis_len: int = S) -> NDArray[Any]:
        if in_place and dst.shape[1] == axis_len:
            out = dst
        else:
            out = np.full((dst.shape[0], axis_len, *dst.shape[2:]), fill, dtype=dst.dtype)
            out[:, : dst.shape[1]] = dst
        out[idx] = fill
        out[idx, : src.shape[1]] = src
        return out

    msg = list(b.message)
    for i, m in zip(idx.tolist(), p.message, strict=True):
        msg[i] = m
    status = b.status.copy()
    status[idx] = p.status
    trunk, shoulder = b.trunk.copy(), b.shoulder.copy()
    trunk[idx], shoulder[idx] = p.trunk, p.shoulder
    count = b.count.copy()
    count[idx] = p.count
    sf = _put_arcs(
        _pad_solution_arcs(b.solution_feasible, S),
        idx,
        _pad_solution_arcs(p.solution_feasible, S),
        in_place,
    )
    forb = dict(b.forbidden)
    keys = list(forb) + [k for k, _ in p.forbidden if k not in forb]
    new_forb = []
    pf = dict(p.forbidden)
    for k in keys:
        base = forb[k] if k in forb else _no_arcs(len(b), 1)
        part = pf[k] if k in pf else _no_arcs(idx.size, 1)
        new_forb.append((k, _put_arcs(base, idx, part, in_place)))
    return IKBatch(
        status,
        msg,
        trunk,
        shoulder,
        put(b.joints, p.joints, np.nan),
        put(b.alpha, p.alpha, np.nan),
        put(b.branch, p.branch, 0),
        put(b.position_error, p.position_error, np.nan),
        put(b.orientation_error, p.orientation_error, np.nan),
        count,
        sf,
        _put_arcs(b.feasible, idx, p.feasible, in_place),
        new_forb,
        b.solver,
    )


def _no_arcs(N: int, R: int) -> ArcSet:
    """An arc set of N empty rows of width R."""
    return ArcSet(np.full((N, R), np.nan), np.full((N, R), np.nan), np.zeros(N, np.int64))


def _pad_solution_arcs(a: ArcSet, S: int) -> ArcSet:
    """Pad a per-solution arc set ``(N, S', R)`` to S solutions."""
    if a.lo.shape[1] >= S:
        return a
    N, s0, R = a.lo.shape
    lo = np.full((N, S, R), np.nan)
    hi = np.full((N, S, R), np.nan)
    cnt = np.zeros((N, S), np.int64)
    lo[:, :s0], hi[:, :s0], cnt[:, :s0] = a.lo, a.hi, a.count
    return ArcSet(lo, hi, cnt)


def _inside(th: Array, lo: Array | float, hi: Array | float, tol: float) -> NDArray[np.bool_]:
    r = np.zeros(np.shape(th), bool)
    for k in (0.0, TWO_PI, -TWO_PI):
        r |= (th + k >= lo - tol) & (th + k <= hi + tol)
    return r


def _fit(th: Array, lo: Array, hi: Array, tol: float) -> Array:
    """Shift wrapped joint values by 2 pi where that puts them inside their limits."""
    out = th.copy()
    for k in (TWO_PI, -TWO_PI):
        bad = ~((out >= lo - tol) & (out <= hi + tol))
        good = (th + k >= lo - tol) & (th + k <= hi + tol)
        out = np.where(bad & good, th + k, out)
    return out


def _lower_side(x: Array, lo: Array | float, hi: Array | float) -> NDArray[np.bool_]:
    """Whether an out-of-range value is nearer (cyclically) to the lower limit (ties to
    rounding, e.g. at pi between symmetric limits, go to the lower one on either path)."""
    return np.round(np.mod(lo - x, TWO_PI), 9) <= np.round(np.mod(x - hi, TWO_PI), 9)


def _obstacle_blocked(
    roots: Array, start_blocked: NDArray[np.bool_], alpha: Array
) -> NDArray[np.bool_]:
    """Whether alphas ``(N, K)`` are forbidden by an obstacle with sign changes ``roots``."""
    a = np.mod(alpha + np.pi, TWO_PI) - np.pi
    crossed = np.sum(roots[:, None, :] <= a[:, :, None], axis=2)
    return start_blocked[:, None] ^ (crossed % 2 == 1)


def body_policy(
    g: ArmGeometry,
    chain: Chain,
    targets: Targets,
    trunk: Array | None,
    shoulder: Array | None,
    seeds: Array | None = None,
) -> tuple[Array, Array]:
    """Trunk and shoulder angles ``(N,)`` [rad] for the targets (see the module docstring).

    With ``seeds (N, n)``, a free body angle starts at the seed's (clipped to its range), so
    that a seeded request continues smoothly."""
    N = len(targets)
    if not g.body:
        return np.zeros(N), np.zeros(N)
    lim = chain.limits
    if seeds is not None:
        beta = np.clip(seeds[:, 0], lim[0, 0], lim[0, 1]) if trunk is None else trunk
        gamma = np.clip(seeds[:, 1], lim[1, 0], lim[1, 1]) if shoulder is None else shoulder
        return beta, gamma
    (t_lo, t_hi), (s_lo, s_hi) = lim[:2].tolist()  # Python floats: cheaper scalar arithmetic
    if shoulder is None:
        gamma = np.empty(N)
        gamma.fill(0.5 * (s_lo + s_hi))  # np.full's work without its Python overhead
    else:
        gamma = shoulder
    if trunk is not None:
        return trunk, gamma
    wrist = targets.position - g.lh * targets.hand
    # np.minimum(np.maximum()) is np.clip, without its overhead on small arrays
    beta = np.minimum(np.maximum(np.arctan2(wrist[:, 1], wrist[:, 0]), t_lo), t_hi)
    return beta, gamma


def _per_target(x: float | ArrayLike | None, N: int, name: str) -> Array | None:
    if x is None:
        return None
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(N, float(a))
    if a.shape != (N,):
        raise InputError(
            f"{name} must be a number or have one value per target ({N}), got shape {a.shape}",
            field=name,
        )
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise InputError(f"{name}[{bad[0]}] is not finite", field=name, index=int(bad[0]))
    return a


def _arm_bodies(chain: Chain, g: ArmGeometry) -> ArmBodies:
    o = g.arm_offset
    return ArmBodies(
        chain.links[o + 2].radius, chain.links[o + 3].radius, chain.links[o + 4].radius
    )


def _check_options(
    chain: Chain,
    N: int,
    *,
    alpha_policy: str,
    branches: str,
    seed: ArrayLike | None,
    max_joint_step: float | None,
    wrist_bend: float | None,
    preferred_alpha: float,
) -> Array | None:
    n = chain.dof
    if alpha_policy not in ("max_margin", "nearest", "preferred"):
        raise InputError(
            f"unknown alpha_policy {alpha_policy!r}; valid: max_margin, nearest, preferred",
            field="alpha_policy",
            value=alpha_policy,
        )
    if branches not in ("best", "all"):
        raise InputError(
            f"unknown branches {branches!r}; valid: best, all", field="branches", value=branches
        )
    # math.isfinite: a Python scalar check (np.isfinite costs ~1 us per call on a float)
    if max_joint_step is not None and not (math.isfinite(max_joint_step) and max_joint_step > 0):
        raise InputError("max_joint_step must be > 0", field="max_joint_step", value=max_joint_step)
    if wrist_bend is not None and not (math.isfinite(wrist_bend) and wrist_bend > 0):
        raise InputError("wrist_bend must be > 0", field="wrist_bend", value=wrist_bend)
    if not math.isfinite(preferred_alpha):
        raise InputError(
            "preferred_alpha must be finite", field="preferred_alpha", value=preferred_alpha
        )
    if seed is None:
        return None
    s = np.asarray(seed, dtype=np.float64)
    if s.shape == (n,):
        s = np.broadcast_to(s, (N, n))
    if s.shape != (N, n):
        raise InputError(
            f"seed must have shape ({n},) or ({N}, {n}), got {s.shape}",
            field="seed",
            value=list(s.shape),
        )
    bad = np.argwhere(~np.isfinite(s))
    if bad.size:
        raise InputError(
            f"seed{list(bad[0])} is not finite", field="seed", index=tuple(int(x) for x in bad[0])
        )
    return s


def solve(
    chain: Chain,
    targets: Targets,
    *,
    trunk: float | ArrayLike | None = None,
    shoulder: float | ArrayLike | None = None,
    alpha: float | ArrayLike | None = None,
    alpha_policy: AlphaPolicy = "max_margin",
    preferred_alpha: float = 0.0,
    seed: ArrayLike | None = None,
    max_joint_step: float | None = None,
    obstacles: Sequence[Obstacle] = (),
    branches: Literal["best", "all"] = "best",
    wrist_bend: float | None = DEFAULT_WRIST_BEND,
    rng: np.random.Generator | None = None,
) -> list[IKResult]:
    """Solve IK for a batch of targets; one :class:`IKResult` per target.

    Args:
        chain: the robot.
        targets: N tool targets (6-D poses and/or 5-D targets) in the base frame.
        trunk, shoulder: body angles [rad] (a number, one per target, or None = policy).
        alpha: elbow redundancy angle [rad] (a number, one per target, or None = policy).
        alpha_policy: how alpha is chosen when not given.
        preferred_alpha: target alpha [rad] of the ``preferred`` policy.
        seed: joint vector ``(n,)`` or ``(N, n)``: solutions are ordered by L-infinity distance
            to it; it also gives the alpha of the ``nearest`` policy and the joint values
            used at singularities.
        max_joint_step: drop solutions farther than this from the seed (L-infinity, [rad]).
        obstacles: obstacles near the arm; they forbid alpha sectors.
        branches: ``best`` (one solution) or ``all`` (every valid branch at the alpha).
        wrist_bend: bound on |th8| [rad] (paper eq. 6), or None for the joint limits only.
        rng: generator for the restarts of numerical IK.

    Raises:
        InputError: malformed input (shapes, non-finite numbers, unknown options).
    """
    g = arm_geometry(chain)
    if g is None:
        N = len(targets)
        seeds = _check_options(
            chain,
            N,
            alpha_policy=alpha_policy,
            branches=branches,
            seed=seed,
            max_joint_step=max_joint_step,
            wrist_bend=wrist_bend,
            preferred_alpha=preferred_alpha,
        )
        if trunk is not None or shoulder is not None or alpha is not None:
            raise InputError(
                f"robot '{chain.name}' has no closed form (it is not of the "
                "mrobot S-R-S type): trunk, shoulder and alpha cannot be set",
                field="alpha" if alpha is not None else "trunk",
            )
        return _numeric(
            chain, targets, seeds=seeds, max_step=max_joint_step, rng=rng, obstacles=obstacles
        )
    return solve_batch(
        chain,
        targets,
        trunk=trunk,
        shoulder=shoulder,
        alpha=alpha,
        alpha_policy=alpha_policy,
        preferred_alpha=preferred_alpha,
        seed=seed,
        max_joint_step=max_joint_step,
        obstacles=obstacles,
        branches=branches,
        wrist_bend=wrist_bend,
    ).results()


def solve_batch(
    chain: Chain,
    targets: Targets,
    *,
    trunk: float | ArrayLike | None = None,
    shoulder: float | ArrayLike | None = None,
    alpha: float | ArrayLike | None = None,
    alpha_policy: AlphaPolicy = "max_margin",
    preferred_alpha: float = 0.0,
    seed: ArrayLike | None = None,
    max_joint_step: float | None = None,
    obstacles: Sequence[Obstacle] = (),
    branches: Literal["best", "all"] = "best",
    wrist_bend: float | None = DEFAULT_WRIST_BEND,
) -> IKBatch:
    """Closed-form IK as arrays (see :func:`solve` for the arguments).

    When the body angles are left to the policy and a target is unreachable or infeasible
    there, other body angles are tried, nearest to the policy first (a grid of the trunk
    range and, for the 9-DoF arm, the shoulder range).

    Raises:
        InputError: malformed input, or a chain without the closed form.
    """
    got = solve_batch_rows(
        chain,
        targets,
        trunk=trunk,
        shoulder=shoulder,
        alpha=alpha,
        alpha_policy=alpha_policy,
        preferred_alpha=preferred_alpha,
        seed=seed,
        max_joint_step=max_joint_step,
        obstacles=obstacles,
        branches=branches,
        wrist_bend=wrist_bend,
        rows=False,
    )
    return got.batch() if isinstance(got, KernelRows) else got


def solve_batch_rows(
    chain: Chain,
    targets: Targets,
    *,
    trunk: float | ArrayLike | None = None,
    shoulder: float | ArrayLike | None = None,
    alpha: float | ArrayLike | None = None,
    alpha_policy: AlphaPolicy = "max_margin",
    preferred_alpha: float = 0.0,
    seed: ArrayLike | None = None,
    max_joint_step: float | None = None,
    obstacles: Sequence[Obstacle] = (),
    branches: Literal["best", "all"] = "best",
    wrist_bend: float | None = DEFAULT_WRIST_BEND,
    rows: bool = True,
) -> IKBatch | KernelRows:
    """:func:`solve_batch`, but a batch that the compiled first pass answers whole (no
    body retry) comes back as its :class:`KernelRows` (with ``rows``), which a writer can
    read without the :class:`IKBatch` objects; ``.batch()`` gives the same batch."""
    g = arm_geometry(chain)
    if g is None:
        raise InputError(
            f"robot '{chain.name}' is not of the mrobot S-R-S type; use solve()", field="robot"
        )
    N = len(targets)
    obstacles = tuple(obstacles)
    seeds = _check_options(
        chain,
        N,
        alpha_policy=alpha_policy,
        branches=branches,
        seed=seed,
        max_joint_step=max_joint_step,
        wrist_bend=wrist_bend,
        preferred_alpha=preferred_alpha,
    )
    if alpha_policy == "nearest" and seeds is None and alpha is None:
        raise InputError("alpha_policy 'nearest' needs a seed", field="seed")
    tr = _per_target(trunk, N, "trunk")
    sh = _per_target(shoulder, N, "shoulder")
    al = _per_target(alpha, N, "alpha")
    if not g.body and (tr is not None or sh is not None):
        raise InputError(
            f"robot '{chain.name}' has no trunk or shoulder joint; omit trunk/shoulder",
            field="trunk" if tr is not None else "shoulder",
        )
    if N > OBSTACLE_CHUNK_ROWS and len({ob.id for ob in obstacles}) == len(obstacles) > 0:
        # every row's answer is its own: solved in chunks, the arrays sized by the obstacle
        # roots (the roots (N, obstacles, 32), each row's arcs room for all of them) stay
        # bounded, whatever the batch (the chunks' sources are merged by name: obstacles
        # that share an id, which the API refuses, stay in one piece)
        parts = []
        for a in range(0, N, OBSTACLE_CHUNK_ROWS):
            sl = slice(a, min(N, a + OBSTACLE_CHUNK_ROWS))
            got = solve_batch_rows(
                chain,
                targets.rows(np.arange(sl.start, sl.stop)),
                trunk=None if tr is None else tr[sl],
                shoulder=None if sh is None else sh[sl],
                alpha=None if al is None else al[sl],
                alpha_policy=alpha_policy,
                preferred_alpha=preferred_alpha,
                seed=None if seeds is None else seeds[sl],
                max_joint_step=max_joint_step,
                obstacles=obstacles,
                branches=branches,
                wrist_bend=wrist_bend,
                rows=False,
            )
            assert isinstance(got, IKBatch)
            parts.append(got)
        return _canonical_sources(chain, obstacles, _concat(parts))
    opts = _Options(
        al,
        alpha_policy,
        preferred_alpha,
        seeds,
        max_joint_step,
        tuple(obstacles),
        branches,
        wrist_bend,
    )
    beta, gamma = body_policy(g, chain, targets, tr, sh, seeds)
    free = g.body and (tr is None or sh is None)
    b_run, g_run, moved = beta, gamma, None
    if free and N >= REACH_FIRST_MIN_ROWS:
        # a wrist centre out of reach at the policy's angles would fail there and go to the
        # retry, whose first try is reach_body: solve it there at once (the same answer)
        wrist = targets.position - g.lh * targets.hand
        out = _out_of_reach(g, wrist, beta, gamma)
        if out.any():
            i = np.flatnonzero(out)
            b1, g1, found = reach_body(
                g, chain.limits, wrist[i], beta[i], gamma[i], tr is None, sh is None
            )
            moved = np.zeros(N, dtype=bool)
            moved[i] = found
            b_run, g_run = beta.copy(), gamma.copy()
            b_run[i], g_run[i] = b1, g1
    cf = _ClosedForm(chain, g, targets, b_run, g_run, opts)
    smooth = (
        seeds is not None
        and max_joint_step is not None
        and al is None
        and alpha_policy == "nearest"
    )
    if rows and cf.kernels:
        first = cf.kernel_rows()
        if not first.out.n_bad or not (free or (smooth and STEP_MESSAGE in first.message)):
            return first
        batch = first.batch()
    else:
        batch = cf.run()
    if free and np.count_nonzero(batch.status):
        batch = _retry_body(
            chain, g, targets, beta, gamma, tr is None, sh is None, opts, batch, moved
        )
    if smooth:
        batch = _continue_smoothly(
            chain, g, targets, opts, batch, free and tr is None, free and sh is None
        )
    return batch


STEP_MESSAGE = "no solution within max_joint_step of the seed: cannot continue smoothly"
"""The message of a target whose only fault is that every solution at the chosen alpha is
farther from the seed than ``max_joint_step``."""

SMOOTH_OFFSETS = np.unique(
    np.concatenate(
        [
            np.linspace(-np.pi, np.pi, 97)[:-1],
            np.geomspace(1e-7, 0.5, 25),
            -np.geomspace(1e-7, 0.5, 25),
            [0.0],
        ]
    )
)
"""Offsets [rad] (146) from the seed's alpha at which :func:`_continue_smoothly` first
evaluates the joints: dense next to it (the alpha of a small step is close to the
seed's), a grid over the rest of the circle."""

SMOOTH_REFINE = 48
"""Golden-section steps about the nearest of those samples (the bracket shrinks by 0.618
each: from the samples' spacing to below 1e-9 rad)."""


def _continue_smoothly(
    chain: Chain,
    g: ArmGeometry,
    targets: Targets,
    opts: _Options,
    batch: IKBatch,
    free_trunk: bool,
    free_shoulder: bool,
) -> IKBatch:
    """The targets that failed only by ``max_joint_step`` (:data:`STEP_MESSAGE`), solved at
    the alpha (and free body angles) whose solution is nearest the seed, when that one is
    within the step.

    The chosen alpha (the policy's: the seed's alpha for ``nearest``) can be far from the
    seed in joint space although a small step reaches the target: next to a singularity
    (shoulder or wrist pitch near 0, a nearly straight elbow) the joints turn fast with
    alpha; and with free body angles held at the seed's, the arm alone may need a large
    step where a small turn of the trunk or shoulder would do. Per branch, the L-infinity
    distance to the seed is sampled over the branch's feasible arcs
    (:data:`SMOOTH_OFFSETS`) and refined about the nearest sample, at the answer's body
    angles and, where they are free, at those of a numerical solution from the seed. The
    nearest is solved again with its alpha and body angles fixed (every check: FK, limits,
    obstacles, the step) and kept where that solve is ok. An empty answer still means that
    no solution within the step was found.
    """
    bad = np.flatnonzero([m == STEP_MESSAGE for m in batch.message])
    if not bad.size or opts.seeds is None or opts.max_step is None:
        return batch
    step = opts.max_step
    bad = bad[_within_a_step(chain, targets.rows(bad), opts.seeds[bad], step)]
    if not bad.size:
        return batch
    if g.body:
        beta, gamma = batch.trunk[bad], batch.shoulder[bad]
    else:
        beta = gamma = np.zeros(bad.size)
    C = 1
    if g.body and (free_trunk or free_shoulder):
        from core.ik_numeric import NumericIKOptions, solve_numeric

        # more tries per target: the free body angles of the solution that damped least
        # squares finds from the seed (one of the whole chain, near the seed), and with a
        # body angle fixed, of one that holds it there
        holds: list[Array | None] = [None]  # with one body angle fixed, a second holds it
        if not (free_trunk and free_shoulder):
            held = np.full((bad.size, chain.dof), np.nan)
            held[:, 0 if not free_trunk else 1] = beta if not free_trunk else gamma
            holds.append(held)
        bs, gs = [beta], [gamma]
        for hold in holds:
            num = solve_numeric(
                chain,
                targets.rows(bad),
                seed=opts.seeds[bad],
                options=NumericIKOptions(restarts=0, max_iter=SMOOTH_NUMERIC_ITER),
                hold=hold,
            )
            # the free angles of its solution; a fixed one stays as given
            bs.append(np.where(num.success & free_trunk, num.q[:, 0], beta))
            gs.append(np.where(num.success & free_shoulder, num.q[:, 1], gamma))
        C = len(bs)
        beta, gamma = np.stack(bs, 1).ravel(), np.stack(gs, 1).ravel()
    rows = np.repeat(bad, C)
    best_d = np.full(rows.size, np.inf)
    best_a = np.zeros(rows.size)
    for c0 in range(0, rows.size, SMOOTH_CHUNK_ROWS):
        sl = slice(c0, min(rows.size, c0 + SMOOTH_CHUNK_ROWS))
        best_d[sl], best_a[sl] = _nearest_alpha(
            chain, g, targets.rows(rows[sl]), opts.rows(rows[sl]), beta[sl], gamma[sl]
        )
    if g.body:
        seeds = opts.seeds[rows]
        gap = _linf(np.stack([beta, gamma], 1), seeds[:, :2])
        best_d = np.maximum(best_d, gap)
    pick = np.argmin(best_d.reshape(bad.size, C), axis=1) + C * np.arange(bad.size)
    near = best_d[pick] <= step
    if not np.any(near):
        return batch
    pick, idx = pick[near], bad[near]
    sub = solve_batch_rows(
        chain,
        targets.rows(idx),
        trunk=beta[pick] if g.body else None,
        shoulder=gamma[pick] if g.body else None,
        alpha=np.mod(best_a[pick] + np.pi, TWO_PI) - np.pi,
        seed=opts.seeds[idx],
        max_joint_step=step,
        obstacles=opts.obstacles,
        branches="all" if opts.branches == "all" else "best",
        wrist_bend=opts.wrist_bend,
        rows=False,
    )
    assert isinstance(sub, IKBatch)
    good = np.flatnonzero(sub.status == 0)
    if not good.size:
        return batch
    merged = batch.replace_rows([(idx[good], sub.take(good))])
    return _canonical_sources(chain, opts.obstacles, merged)


def _within_a_step(chain: Chain, targets: Targets, seeds: Array, step: float) -> NDArray[np.bool_]:
    """Whether each target may lie within ``step`` (L-infinity, every joint revolute) of the
    seed's tool pose: turning joint k by at most ``step`` moves the tool by at most ``step``
    times its largest distance from the joint (the sum of the fixed distances from joint k's
    point through the later joints' points to the tool) and turns it by at most ``step``. A
    target farther than the sum over the joints cannot be reached within the step."""
    pts = [j.point for j in chain.joints] + [chain.home[:3, 3]]
    gaps = np.linalg.norm(np.diff(np.array(pts), axis=0), axis=1)
    lever = float(np.sum(np.cumsum(gaps[::-1])))  # sum over k of gaps[k:].sum()
    T = fk(chain, seeds)
    slack = 1e-6  # [m], [rad]: above the tolerances an answer is verified to
    near = row_norms(T[:, :3, 3] - targets.position) <= step * lever + slack
    turn = np.where(
        targets.five_d,
        np.arccos(np.clip(np.einsum("ni,ni->n", T[:, :3, 1], targets.hand), -1.0, 1.0)),
        rotation_angle(np.einsum("nji,njk->nik", T[:, :3, :3], targets.rotation)),
    )
    return near & (turn <= step * chain.dof + slack)


SMOOTH_NUMERIC_ITER = 50
"""Iterations of the damped least squares from the seed in :func:`_continue_smoothly`."""

SMOOTH_CHUNK_ROWS = 512
"""Rows per search of :func:`_nearest_alpha` (its samples are (rows, 146, 7) joints)."""


def _nearest_alpha(
    chain: Chain, g: ArmGeometry, targets: Targets, opts: _Options, beta: Array, gamma: Array
) -> tuple[Array, Array]:
    """Per target, the smallest L-infinity distance of the arm joints to the seed's over
    every branch's feasible alphas at the body angles ``beta``, ``gamma`` (inf where no
    alpha is feasible), and that alpha [rad] (see :func:`_continue_smoothly`)."""
    assert opts.seeds is not None
    M = len(targets)
    cf = _ClosedForm(chain, g, targets, beta, gamma, opts)
    cf.prepare()
    seeds = opts.seeds
    b0, g0 = (seeds[:, 0], seeds[:, 1]) if g.body else (beta, gamma)
    a_seed, _ = alpha_of(g, b0, g0, seeds[:, g.arm_offset :])  # the seed's own alpha
    a_seed = np.where(np.isnan(a_seed), 0.0, a_seed)
    arm_seed = seeds[:, g.arm_offset :]
    best_d = np.full(M, np.inf)
    best_a = np.zeros(M)

    def dist(br: Branch, arcs: ArcSet, A: Array) -> Array:
        J = cf._joints(br, A)  # (M, K, 7)
        d = _linf(J, arm_seed[:, None, :])  # the distance of max_joint_step
        d = np.where(np.isnan(d), np.inf, d)
        return np.where(member(arcs.lo, arcs.hi, A), d, np.inf)

    off = SMOOTH_OFFSETS
    r = (math.sqrt(5.0) - 1.0) / 2.0
    for br in ALL_BRANCHES:
        _, arcs, _ = cf.branch_arcs(br)
        if not np.any(arcs.count):
            continue
        d = dist(br, arcs, a_seed[:, None] + off[None, :])
        k = np.argmin(d, axis=1)
        # golden section between the nearest sample's neighbours
        lo = a_seed + off[np.maximum(k - 1, 0)]
        hi = a_seed + off[np.minimum(k + 1, off.size - 1)]
        x = a_seed + off[k]
        fx = d[np.arange(M), k]
        for _ in range(SMOOTH_REFINE):
            left = (x - lo) > (hi - x)
            t = np.where(left, x - (1.0 - r) * (x - lo), x + (1.0 - r) * (hi - x))
            ft = dist(br, arcs, t[:, None])[:, 0]
            better = ft < fx
            # the bracket keeps the better point inside
            lo = np.where(better, np.where(left, lo, x), np.where(left, t, lo))
            hi = np.where(better, np.where(left, x, hi), np.where(left, hi, t))
            x = np.where(better, t, x)
            fx = np.where(better, ft, fx)
        take = fx < best_d
        best_d = np.where(take, fx, best_d)
        best_a = np.where(take, x, best_a)
    return best_d, best_a


@dataclass(frozen=True)
class BranchStep:
    """IK on one fixed branch per target, with that branch's feasible alpha arcs.

    The building block of trajectories (spec 9.5): the branch is kept, alpha is given,
    and the arcs feed the alpha dynamics.

    Attributes:
        joints: ``(N, n)`` [rad] at the given alpha (NaN where unreachable).
        reach: ``(N,)`` the wrist centre is within reach.
        feasible_here: ``(N,)`` the given alpha is inside a feasible arc of the branch.
        feasible: the branch's feasible arcs ``(N, R)``.
        position_error, orientation_error: FK check of ``joints`` ``(N,)`` [m], [rad].
        reference_margin: ``|g - (g.n) n|`` ``(N,)``: small next to the alpha reference
            singularity (spec 6.4).
    """

    joints: Array
    reach: NDArray[np.bool_]
    feasible_here: NDArray[np.bool_]
    feasible: ArcSet
    position_error: Array
    orientation_error: Array
    reference_margin: Array


def solve_branch(
    chain: Chain,
    targets: Targets,
    *,
    trunk: float | ArrayLike,
    shoulder: float | ArrayLike,
    alpha: float | ArrayLike,
    branch: ArrayLike,
    prev: ArrayLike | None = None,
    obstacles: Sequence[Obstacle] = (),
    row_obstacles: Sequence[Sequence[Obstacle]] | None = None,
    wrist_bend: float | None = DEFAULT_WRIST_BEND,
    joints: bool = True,
) -> BranchStep:
    """Closed-form IK on a given branch at a given alpha, with the branch's feasible arcs.

    Args:
        chain: an S-R-S template chain.
        targets: N targets.
        trunk, shoulder: body angles [rad] (ignored for 7-DoF arms).
        alpha: ``(N,)`` or a number [rad].
        branch: signs ``(N, 3)`` or ``(3,)`` of (shoulder, elbow, wrist).
        prev: previous joint vectors ``(N, n)``: used at singularities (continuity).
        obstacles, wrist_bend: constraints, as in :func:`solve`.
        row_obstacles: instead of ``obstacles``, one obstacle list per target (each run of a
            batch of trajectories has its own scene).
        joints: False for the arcs only: ``joints`` and the FK errors are then NaN (the
            joints at alpha and their check are skipped).
    """
    g = arm_geometry(chain)
    if g is None:
        raise InputError(f"robot '{chain.name}' is not of the mrobot S-R-S type", field="robot")
    N = len(targets)
    br = np.broadcast_to(np.asarray(branch, dtype=np.int64), (N, 3))
    if not np.all(np.abs(br) == 1):
        raise InputError("branch signs must be +1 or -1", field="branch")
    seeds = _check_options(
        chain,
        N,
        alpha_policy="max_margin",
        branches="best",
        seed=prev,
        max_joint_step=None,
        wrist_bend=wrist_bend,
        preferred_alpha=0.0,
    )
    al = _per_target(alpha, N, "alpha")
    assert al is not None
    if g.body:
        beta = _per_target(trunk, N, "trunk")
        gamma = _per_target(shoulder, N, "shoulder")
        assert beta is not None and gamma is not None
    else:
        beta, gamma = np.zeros(N), np.zeros(N)
    rows_obs = None
    if row_obstacles is not None:
        if len(row_obstacles) != N:
            raise InputError(
                f"row_obstacles must have one list per target ({N})", field="row_obstacles"
            )
        if obstacles:
            raise InputError("give obstacles or row_obstacles, not both", field="obstacles")
        rows_obs = tuple(tuple(r) for r in row_obstacles)
    opts = _Options(
        al, "max_margin", 0.0, seeds, None, tuple(obstacles), "best", wrist_bend, rows_obs
    )
    cf = _ClosedForm(chain, g, targets, beta, gamma, opts)
    cf.prepare()
    J = np.full((N, chain.dof), np.nan)
    here = np.zeros(N, bool)
    R = 1
    pieces: list[tuple[NDArray[np.intp], ArcSet]] = []
    for b, brn in enumerate(ALL_BRANCHES):
        rows = np.flatnonzero(np.all(br == BRANCH_SIGNS[b], axis=1))
        if not rows.size:
            continue
        _, arcs, _ = cf.branch_arcs(brn, rows)
        pieces.append((rows, arcs))
        R = max(R, arcs.lo.shape[1])
        if joints:
            J[rows] = cf._full(brn, al[rows], rows)
        here[rows] = member(arcs.lo, arcs.hi, al[rows, None])[:, 0]
    feas = (
        _scatter(N, pieces)
        if pieces
        else ArcSet(np.full((N, 1), np.nan), np.full((N, 1), np.nan), np.zeros(N, np.int64))
    )
    reach = cf.c.reach
    if not joints:
        nan = np.full(N, np.nan)
        return BranchStep(J, reach, here & reach, feas, nan, nan.copy(), cf.c.reference_margin)
    J[~reach] = np.nan
    ep, er = _verify_batch(g, J[:, None, :], targets)
    return BranchStep(J, reach, here & reach, feas, ep[:, 0], er[:, 0], cf.c.reference_margin)


@dataclass(frozen=True)
class _Options:
    alpha: Array | None
    policy: str
    preferred: float
    seeds: Array | None
    max_step: float | None
    obstacles: tuple[Obstacle, ...]
    branches: str
    wrist_bend: float | None
    row_obstacles: tuple[tuple[Obstacle, ...], ...] | None = None

    def rows(self, idx: NDArray[np.intp]) -> _Options:
        return _Options(
            None if self.alpha is None else self.alpha[idx],
            self.policy,
            self.preferred,
            None if self.seeds is None else self.seeds[idx],
            self.max_step,
            self.obstacles,
            self.branches,
            self.wrist_bend,
            None if self.row_obstacles is None else tuple(self.row_obstacles[i] for i in idx),
        )


OBSTACLE_CHUNK_ROWS = 2048
"""Batches with obstacles are solved this many targets at a time (see
:func:`solve_batch_rows`), so that the memory of a batch with many obstacles stays bounded."""

BODY_RETRIES = 40
"""How many other (trunk, shoulder) grid points a failed target is tried with at most."""
BODY_NEAREST = 20
"""Of these, how many are the nearest to the policy; the others are spread evenly (in that
order) over the rest of the grid points in reach, so that a target feasible only far from
the policy's body angles is found too."""
BODY_GRID = (19, 7)
"""Trunk x shoulder grid of the body retry (over each joint's range)."""
REACH_MARGIN = 0.02
"""Fraction of the reach range ``lu + lf - |lu - lf|`` that the first body retry keeps the
wrist centre inside each of its reach bounds."""
MID_REACH_STEPS = 16
"""Steps of :func:`mid_reach_path`, the body retry's last tries."""
MID_REACH_TRIES = 6
"""How many body angles of that path a target tries (in reach, nearest the policy first)."""
REACH_FIRST_MIN_ROWS = 64
"""Batches from this size solve the first body retry of the rows out of reach at the
policy in the first pass (one kernel run fewer); smaller ones leave it to the retry, where
it costs less than the check. Either way gives the same answer."""


def reach_angle(
    g: ArmGeometry, lim: Array, wrist: Array, beta: Array, gamma: Array, joint: int
) -> tuple[Array, NDArray[np.bool_]]:
    """The trunk (``joint`` 0) or shoulder (1) angle ``(N,)`` [rad] nearest the given one,
    the other body angle held, from which the wrist centre ``wrist (N, 3)`` [m, in S] is in
    reach with margin; and per row whether such an angle exists in the joint's limits
    ``lim[joint]`` and differs from the given one (rows already in reach with margin get
    ``False``).

    Along either angle the squared shoulder-to-wrist distance is a sinusoid
    ``A + P cos t + Q sin t`` (the shoulder centre moves on a circle), identified here from
    three angles, so the angles at which the distance lies in ``[|lu-lf| + m, lu+lf - m]``
    (``m`` is :data:`REACH_MARGIN` of that range) are two arcs in closed form.
    """
    t0 = beta if joint == 0 else gamma
    A, R, phi = _line_sinusoid(g, wrist, beta, gamma, joint)
    r_hi, r_lo = g.lu + g.lf, abs(g.lu - g.lf)
    m = REACH_MARGIN * (r_hi - r_lo)
    lo2, hi2 = (r_lo + m) ** 2, (r_hi - m) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        a_far = np.arccos(np.clip((lo2 - A) / R, -1.0, 1.0))  # cos(t - phi) >= (lo2 - A) / R
        a_near = np.arccos(np.clip((hi2 - A) / R, -1.0, 1.0))  # cos(t - phi) <= (hi2 - A) / R
    # the band is phi + [a_near, a_far] and phi - [a_far, a_near]; its point nearest t0
    # inside [L, U] is an arc end (some 2 pi copy of it) or a range bound
    L, U = lim[joint]
    ends = phi[:, None] + np.stack([a_near, a_far, -a_near, -a_far], axis=1)
    ends = t0[:, None] + np.mod(ends - t0[:, None] + np.pi, TWO_PI) - np.pi
    bounds = np.broadcast_to(np.array([L, U]), (len(t0), 2))
    cand = np.concatenate([ends, ends - TWO_PI, ends + TWO_PI, bounds], axis=1)
    f = A[:, None] + R[:, None] * np.cos(cand - phi[:, None])
    slack = 1e-9 * hi2
    ok = (cand >= L) & (cand <= U) & (f >= lo2 - slack) & (f <= hi2 + slack)
    cost = np.where(ok, np.abs(cand - t0[:, None]), np.inf)
    k = np.argmin(cost, axis=1)
    rows = np.arange(len(t0))
    f_t0 = A + R * np.cos(t0 - phi)
    found = np.isfinite(cost[rows, k]) & ~((f_t0 >= lo2) & (f_t0 <= hi2))
    return np.where(found, cand[rows, k], t0), found


def reach_body(
    g: ArmGeometry,
    lim: Array,
    wrist: Array,
    beta: Array,
    gamma: Array,
    free_trunk: bool,
    free_shoulder: bool,
) -> tuple[Array, Array, NDArray[np.bool_]]:
    """The first body retry: per row, the cheaper of :func:`reach_angle` for each free body
    angle (cost ``|change| / range``, as on the grid). Returns ``(beta, gamma, found)``
    ``(N,)``, the angles unchanged where nothing was found."""
    b1, g1 = beta.copy(), gamma.copy()
    best = np.full(len(beta), np.inf)
    for joint, free in ((0, free_trunk), (1, free_shoulder)):
        if not free:
            continue
        t, found = reach_angle(g, lim, wrist, beta, gamma, joint)
        span = max(lim[joint, 1] - lim[joint, 0], 1e-9)
        cost = np.where(found, np.abs(t - (beta, gamma)[joint]) / span, np.inf)
        take = cost < best
        best = np.where(take, cost, best)
        if joint == 0:
            b1 = np.where(take, t, b1)
        else:
            g1 = np.where(take, t, g1)
    return b1, g1, np.isfinite(best)


def _line_sinusoid(
    g: ArmGeometry, wrist: Array, beta: Array, gamma: Array, joint: int
) -> tuple[Array, Array, Array]:
    """Along the trunk (``joint`` 0) or the shoulder (1), the other body angle held, the
    squared shoulder-to-wrist distance is ``A + R cos(t - phi)``: ``(A, R, phi) (N,)``."""

    def dist2(t: float) -> Array:
        tt = np.full_like(beta, t)
        p = shoulder_frame(g, tt, gamma)[1] if joint == 0 else shoulder_frame(g, beta, tt)[1]
        return np.einsum("ij,ij->i", wrist - p, wrist - p)

    f0, f1, f2 = dist2(0.0), dist2(0.5 * np.pi), dist2(np.pi)
    A, P = 0.5 * (f0 + f2), 0.5 * (f0 - f2)
    return A, np.hypot(P, f1 - A), np.arctan2(f1 - A, P)


def mid_reach_path(
    g: ArmGeometry,
    lim: Array,
    wrist: Array,
    beta: Array,
    gamma: Array,
    free_trunk: bool,
    free_shoulder: bool,
) -> tuple[Array, Array, Array]:
    """The body retry's last tries: body angles that bring the wrist centre
    ``wrist (N, 3)`` [m, in S] towards the middle of the arm's reach, from the given ones.

    Each of :data:`MID_REACH_STEPS` steps moves one free body angle (in turn) to the angle
    of its range whose shoulder-to-wrist distance is nearest ``(lu + lf + |lu - lf|) / 2``
    (in closed form: along a body angle the squared distance is a sinusoid, see
    :func:`reach_angle`). A target that only a nearly straight (or folded) arm reaches is
    in reach from a small island of body angles around those that bring the wrist nearest
    (farthest): the grid's points and :func:`reach_angle`'s single moves miss it, this path
    enters it. Returns the angles after each step, ``(beta, gamma, cost) (N, steps)``,
    cost ``|change| / range`` summed as on the grid, inf where the wrist centre is out of
    reach."""
    L = lim[:2]
    span = np.maximum(L[:, 1] - L[:, 0], 1e-9)
    r_hi, r_lo = g.lu + g.lf, abs(g.lu - g.lf)
    mid2 = (0.5 * (r_hi + r_lo)) ** 2
    b, c = beta.copy(), gamma.copy()
    joints = [j for j, free in ((0, free_trunk), (1, free_shoulder)) if free]
    out_b, out_c, out_cost = [], [], []
    # one free angle reaches its best in one step; two alternate (a step that moves
    # nothing adds no try)
    for step in range(MID_REACH_STEPS if len(joints) == 2 else len(joints)):
        joint = joints[step % len(joints)]
        A, R, phi = _line_sinusoid(g, wrist, b, c, joint)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = np.arccos(np.clip((mid2 - A) / R, -1.0, 1.0))
        cur = b if joint == 0 else c
        prev = cur.copy()
        ends = phi[:, None] + np.stack([x, -x, np.zeros_like(x), np.full_like(x, np.pi)], 1)
        ends = cur[:, None] + np.mod(ends - cur[:, None] + np.pi, TWO_PI) - np.pi
        lo, hi = L[joint]
        cand = np.concatenate(
            [ends, ends - TWO_PI, ends + TWO_PI, np.broadcast_to([lo, hi], (len(b), 2))], 1
        )
        f = A[:, None] + R[:, None] * np.cos(cand - phi[:, None])
        bad = np.where((cand >= lo) & (cand <= hi), np.abs(f - mid2), np.inf)
        # of the best (to rounding), the nearest: the path stays short
        best = bad.min(axis=1, keepdims=True)
        near = np.where(bad <= best * (1 + 1e-9) + 1e-15, np.abs(cand - cur[:, None]), np.inf)
        t = cand[np.arange(len(b)), np.argmin(near, axis=1)]
        if joint == 0:
            b = t
        else:
            c = t
        d = np.linalg.norm(wrist - shoulder_frame(g, b, c)[1], axis=1)
        inside = (d <= r_hi) & (d >= r_lo) & (d > 1e-9) & (t != prev)
        cost = np.abs(b - beta) / span[0] + np.abs(c - gamma) / span[1]
        out_b.append(b)
        out_c.append(c)
        out_cost.append(np.where(inside, cost, np.inf))
    if not out_b:
        z = np.zeros((len(beta), 0))
        return z, z, z
    return np.stack(out_b, 1), np.stack(out_c, 1), np.stack(out_cost, 1)


def _spread_order(order: NDArray[np.intp], ncand: NDArray[np.int64]) -> NDArray[np.intp]:
    """The body retry's grid order ``(P, K)``: the :data:`BODY_NEAREST` nearest of the
    ``ncand (P,)`` reachable points first, then the rest of the :data:`BODY_RETRIES` tries
    evenly spread over the other reachable points, nearest first (rows with at most
    ``BODY_RETRIES`` reachable points keep their order)."""
    wide = np.flatnonzero(ncand > BODY_RETRIES)
    if not wide.size:
        return order
    m = BODY_RETRIES - BODY_NEAREST
    rest = ncand[wide, None] - BODY_NEAREST
    pick = BODY_NEAREST + (np.arange(m)[None, :] * rest) // m
    order = order.copy()
    order[wide, BODY_NEAREST:BODY_RETRIES] = np.take_along_axis(order[wide], pick, axis=1)
    return order


def _out_of_reach(g: ArmGeometry, wrist: Array, beta: Array, gamma: Array) -> NDArray[np.bool_]:
    """Rows ``(N,)`` whose wrist centre is clearly out of reach at these body angles: past
    the closed form's reach bounds (:data:`core.arm.REACH_TOL`) by more than 1e-9 of the
    arm's reach, so that no row the closed form would reach is counted."""
    d = row_norms(wrist - shoulder_frame(g, beta, gamma)[1])
    r_hi, r_lo = g.lu + g.lf, abs(g.lu - g.lf)
    slack = REACH_TOL + 1e-9 * r_hi
    return (d > r_hi + slack) | (d < r_lo - slack)


def _limit_sources(names: Sequence[str]) -> list[str]:
    """The forbidden-source names of the joints ``names``' limits: lower, then upper."""
    return [f"joint:{n}:{side}" for n in names for side in ("lower", "upper")]


def _canonical_sources(chain: Chain, obstacles: Sequence[Obstacle], b: IKBatch) -> IKBatch:
    """``b`` with its forbidden sources in the order a first pass lists them: the chain's
    joints in order, lower before upper, then the obstacles in request order. A merge of
    retried rows appends the sources new to the batch; sorted, a target's sectors come in
    the same order whatever its batch."""
    keys = _limit_sources(chain.joint_names)
    keys += [f"obstacle:{ob.id}" for ob in obstacles]
    rank = {k: i for i, k in reversed(list(enumerate(keys)))}
    forbidden = sorted(b.forbidden, key=lambda kv: rank.get(kv[0], len(keys)))
    return replace(b, forbidden=forbidden)


def _retry_body(
    chain: Chain,
    g: ArmGeometry,
    targets: Targets,
    beta: Array,
    gamma: Array,
    free_trunk: bool,
    free_shoulder: bool,
    opts: _Options,
    batch: IKBatch,
    moved: NDArray[np.bool_] | None = None,
) -> IKBatch:
    """Re-solve failed rows with other body angles, nearest to the policy first.

    The grid spans the trunk and shoulder ranges (:data:`BODY_GRID`); grid points from which
    the wrist centre is out of reach are skipped without solving, and each failed target
    tries at most :data:`BODY_RETRIES` of the others, then at most :data:`MID_REACH_TRIES`
    of :func:`mid_reach_path`.
    """
    pending = np.flatnonzero(batch.status != 0)
    if not pending.size:
        return batch
    lim = chain.limits
    tb = np.linspace(lim[0, 0], lim[0, 1], BODY_GRID[0]) if free_trunk else np.array([np.nan])
    tg = np.linspace(lim[1, 0], lim[1, 1], BODY_GRID[1]) if free_shoulder else np.array([np.nan])
    bb, gg = (a.ravel() for a in np.meshgrid(tb, tg, indexing="ij"))
    P = pending.size
    B = np.where(np.isnan(bb)[None, :], beta[pending, None], bb[None, :])
    G = np.where(np.isnan(gg)[None, :], gamma[pending, None], gg[None, :])
    span_t = max(lim[0, 1] - lim[0, 0], 1e-9)
    span_s = max(lim[1, 1] - lim[1, 0], 1e-9)
    wrist = targets.position[pending] - g.lh * targets.hand[pending]
    if free_trunk and free_shoulder:
        # the grid is the same for every row: one shoulder frame per grid point
        p_sh = shoulder_frame(g, bb, gg)[1][None]
    else:
        p_sh = shoulder_frame(g, B, G)[1]
    r_hi, r_lo = g.lu + g.lf, abs(g.lu - g.lf)
    if sector_kernel.HAVE_NUMBA and COMPILED:
        order, ncand = ik_kernel.retry_order(
            wrist,
            p_sh,
            B,
            G,
            beta[pending],
            gamma[pending],
            free_trunk=free_trunk,
            free_shoulder=free_shoulder,
            span_t=span_t,
            span_s=span_s,
            r_hi=r_hi,
            r_lo=r_lo,
        )
    else:
        cost = np.zeros((P, bb.size))
        if free_trunk:
            cost += np.abs(B - beta[pending, None]) / span_t
        if free_shoulder:
            cost += np.abs(G - gamma[pending, None]) / span_s
        d = np.linalg.norm(wrist[:, None, :] - p_sh, axis=2)
        reachable = (d <= r_hi) & (d >= r_lo) & (d > 1e-9)
        cost = np.where(reachable, cost, np.inf)
        order = np.argsort(cost, axis=1, kind="stable")
        ncand = np.sum(reachable, axis=1)
    order = _spread_order(order, ncand)
    parts: list[tuple[NDArray[np.intp], IKBatch]] = []
    # first the nearest body angles (one of them moved) with the wrist centre well in reach,
    # unless the first pass ran there already; then the grid
    rows = np.arange(P) if moved is None else np.flatnonzero(~moved[pending])
    idx = pending[rows]
    b1, g1, first = reach_body(
        g, lim, wrist[rows], beta[idx], gamma[idx], free_trunk, free_shoulder
    )
    rows, b1, g1 = rows[first], b1[first], g1[first]
    solved = np.zeros(P, dtype=bool)
    first_try: tuple[NDArray[np.intp], IKBatch] | None = None
    if rows.size:
        idx = pending[rows]
        sub = _ClosedForm(chain, g, targets.rows(idx), b1, g1, opts.rows(idx)).run()
        good = sub.status == 0
        if np.any(good):
            parts.append((idx[good], sub.take(np.flatnonzero(good))))
        solved[rows[good]] = True
        first_try = (rows, sub)
    rows = np.flatnonzero(~solved)
    nearest: tuple[NDArray[np.intp], IKBatch] | None = None
    for rank in range(min(BODY_RETRIES, bb.size)):
        rows = rows[ncand[rows] > rank]
        if not rows.size:
            break
        k = order[rows, rank]
        idx = pending[rows]
        # of a rank's run only the ok rows are kept (no messages needed), but of the
        # nearest grid point's (rank 0) the others may be kept too (see below)
        cf = _ClosedForm(chain, g, targets.rows(idx), B[rows, k], G[rows, k], opts.rows(idx))
        sub = cf.run(explain=rank == 0)
        if rank == 0:
            nearest = (rows, sub)
        good = sub.status == 0
        if np.any(good):
            parts.append((idx[good], sub.take(np.flatnonzero(good))))
        solved[rows[good]] = True
        rows = rows[~good]
    rows = np.flatnonzero(~solved)
    if rows.size:
        # last, body angles on the way to the middle of the reach (see mid_reach_path)
        idx = pending[rows]
        bl, gl, cost = mid_reach_path(
            g, lim, wrist[rows], beta[idx], gamma[idx], free_trunk, free_shoulder
        )
        pick = np.argsort(cost, axis=1, kind="stable")[:, :MID_REACH_TRIES]
        nline = np.isfinite(cost).sum(axis=1)
        live = np.arange(rows.size)
        for rank in range(pick.shape[1]):
            live = live[nline[live] > rank]
            if not live.size:
                break
            k = pick[live, rank]
            idx = pending[rows[live]]
            sub = _ClosedForm(
                chain, g, targets.rows(idx), bl[live, k], gl[live, k], opts.rows(idx)
            ).run(explain=False)
            good = sub.status == 0
            if np.any(good):
                parts.append((idx[good], sub.take(np.flatnonzero(good))))
            solved[rows[live[good]]] = True
            live = live[~good]
    if first_try is not None:
        # where every try fails, the answer is the first try's, as when the first pass
        # made it (see solve_batch)
        tried, sub = first_try
        failed = np.flatnonzero(~solved[tried])
        if failed.size:
            parts.append((pending[tried[failed]], sub.take(failed)))
    if nearest is not None:
        # without a first try, a target out of reach at the policy's body angles but in
        # reach at the nearest grid point is answered there: "infeasible" and why, not
        # "unreachable" (which says that no body angle the service may choose reaches it)
        tried, sub = nearest
        had_first = np.zeros(P, dtype=bool)
        if first_try is not None:
            had_first[first_try[0]] = True
        keep = ~solved[tried] & ~had_first[tried] & (sub.status != 1)
        keep &= batch.status[pending[tried]] == 1
        if np.any(keep):
            parts.append((pending[tried[keep]], sub.take(np.flatnonzero(keep))))
    # the batch is the first pass's, which only solve_batch holds
    return _canonical_sources(chain, opts.obstacles, batch.replace_rows(parts, in_place=True))


class _ClosedForm:
    """One batch through the closed-form pipeline: arrays in, :class:`IKBatch` out."""

    def __init__(
        self,
        chain: Chain,
        g: ArmGeometry,
        targets: Targets,
        beta: Array,
        gamma: Array,
        opts: _Options,
    ) -> None:
        self.chain, self.g, self.t, self.o = chain, g, targets, opts
        self.N = len(targets)
        self.beta, self.gamma = beta, gamma
        self.lim = _arm_limits(chain, g, opts.wrist_bend)
        self.prev = None if opts.seeds is None else opts.seeds[:, g.arm_offset :]
        self.compiled = sector_kernel.HAVE_NUMBA and COMPILED
        self.kernels = self.compiled and opts.row_obstacles is None
        """Whether :meth:`run` takes the compiled passes (:meth:`kernel_rows`)."""

    @cached_property
    def names(self) -> list[str]:
        """The arm's joint names (the sources' names; only the numpy path reads them)."""
        return self.chain.joint_names[self.g.arm_offset :]

    def _joints(
        self,
        br: Branch,
        alpha: Array,
        rows: slice | NDArray[np.intp] = slice(None),
        *,
        refine: bool = False,
    ) -> Array:
        t = self.t
        return joints_at(
            aff_rows(self.affs[br.elbow], rows),
            alpha,
            shoulder=br.shoulder,
            wrist=br.wrist,
            five_d=t.five_d[rows],
            hand_roll=t.hand_roll[rows],
            prev=None if self.prev is None else self.prev[rows],
            refine=refine,
        )

    def prepare(self) -> None:
        """Circle, affine forms, body-limit and obstacle verdicts shared by every branch."""
        g, t, N, o = self.g, self.t, self.N, self.o
        R_sh, p_sh = shoulder_frame(g, self.beta, self.gamma)
        c = circle(g, R_sh, p_sh, t.position, t.hand)
        self.c, self.R_sh, self.p_sh = c, R_sh, p_sh
        reach = c.reach
        R_t = _target_rotation(R_sh, t)
        zero = np.zeros(N)
        self.affs: dict[int, AffineArm] = {}
        for e in (1, -1):
            s0 = solve_arm(
                g,
                c,
                zero,
                R_sh,
                t.rotation,
                t.five_d,
                t.hand_roll,
                shoulder=1,
                elbow=e,
                wrist=1,
                prev=self.prev,
            )
            self.affs[e] = affine_arm(c, s0.R05, s0.q[:, 3], R_t)
        body_src, body_bad = self._body_sources()
        # obstacles: sign changes of the clearance, shared by every branch
        self.bodies = _arm_bodies(self.chain, g)
        self.obs: list[tuple[Array, NDArray[np.bool_]]] = []
        idx = np.flatnonzero(reach)
        if o.row_obstacles is not None:
            self.obs = self._row_obstacle_roots(o.row_obstacles, reach)
        elif self.compiled and o.obstacles:
            b = self.bodies
            self.obs = sector_kernel.obstacle_roots(
                o.obstacles,
                self._geo(),
                reach,
                (b.r_upper, b.r_elbow, b.r_fore),
                OBSTACLE_MARGIN,
                tol=TOLERANCES["obstacle_boundary_rad"],
            )
        for ob in () if self.compiled or o.row_obstacles is not None else o.obstacles:
            roots = np.full((N, 1), np.nan)
            blocked = np.zeros(N, bool)
            if idx.size:
                rr, bb = obstacle_boundaries(
                    ob,
                    self.bodies,
                    _sub_circle(c, idx),
                    R_sh[idx],
                    p_sh[idx],
                    OBSTACLE_MARGIN,
                    tol=TOLERANCES["obstacle_boundary_rad"],
                )
                roots = np.full((N, rr.shape[1]), np.nan)
                roots[idx], blocked[idx] = rr, bb
            self.obs.append((roots, blocked))
        self.obs_c = np.concatenate([r for r, _ in self.obs], 1) if self.obs else np.zeros((N, 0))
        self.body_src, self.body_bad = body_src, body_bad

    def _body_sources(self) -> tuple[list[tuple[str, NDArray[np.bool_]]], NDArray[np.bool_]]:
        """Body joints outside their limits forbid everything: per source the rows, and
        the rows with any."""
        tol = TOLERANCES["limit_rad"]
        body_src: list[tuple[str, NDArray[np.bool_]]] = []
        if not self.g.body:
            return body_src, np.zeros(self.N, bool)
        L = self.chain.limits[:2, :, None]
        val = np.stack([self.beta, self.gamma])
        # as numbers, not modulo 2 pi: the body angles are returned as they are
        out = ~((val >= L[:, 0] - tol) & (val <= L[:, 1] + tol))
        low = val < L[:, 0]
        masks = [m for k in range(2) for m in (out[k] & low[k], out[k] & ~low[k])]
        body_src = list(zip(_limit_sources(self.chain.joint_names[:2]), masks, strict=True))
        return body_src, out[0] | out[1]

    def kernel_rows(self, explain: bool = True) -> KernelRows:
        """The compiled passes of :mod:`core.ik_kernel`, their outputs as they come
        (``explain`` as in :meth:`run`)."""
        g, t, N, o = self.g, self.t, self.N, self.o
        const = _compiled_constants(self.chain, g)
        zeros = np.zeros(N)
        prev = self.prev
        if prev is None:
            pv = [zeros, zeros, zeros]
        else:
            pv = [np.ascontiguousarray(prev[:, k]) for k in (0, 2, 4)]
        f64 = np.float64
        target = self._target_alpha()
        if o.alpha is not None:
            mode = ik_kernel.MODE_FIXED
        elif target is not None:
            mode = ik_kernel.MODE_TARGET
        else:
            mode = ik_kernel.MODE_MARGIN
        kw = {
            "geom": const["geom"],
            "body": g.body,
            "lim": np.ascontiguousarray(self.lim),
            "chain_lim": const["chain_lim"],
            "pos": np.ascontiguousarray(t.position, dtype=f64),
            "rot": np.ascontiguousarray(t.rotation, dtype=f64),
            "five": np.ascontiguousarray(t.five_d, dtype=np.bool_),
            "hand": np.ascontiguousarray(t.hand, dtype=f64),
            "roll": np.ascontiguousarray(t.hand_roll, dtype=f64),
            "beta": np.ascontiguousarray(self.beta, dtype=f64),
            "gamma": np.ascontiguousarray(self.gamma, dtype=f64),
            "prev3": pv[0],
            "prev5": pv[1],
            "prev7": pv[2],
            "mode": mode,
            "ta": zeros if target is None else np.ascontiguousarray(target, dtype=f64),
            "inset": TOLERANCES["alpha_inset_rad"],
            "seeds": const["no_seeds"] if o.seeds is None else np.ascontiguousarray(o.seeds, f64),
            "max_step": np.inf if o.max_step is None else float(o.max_step),
            "all_branches": o.branches == "all",
            "body_limits": const["body_limits"],
            "radii": const["radii"],
            "pos_tol": const["pos_tol"],
            "rot_tol": TOLERANCES["verify_orientation_rad"],
        }
        self.obs = []
        if not o.obstacles and N < ik_kernel.FINISH_PARALLEL_MIN_ROWS:
            out = ik_kernel.solve_serial(**kw)
        else:
            coef, th6, geo, circ, reach, bflags = ik_kernel.prepare(
                kw["geom"],
                kw["pos"],
                kw["rot"],
                kw["five"],
                kw["hand"],
                kw["beta"],
                kw["gamma"],
                kw["prev3"],
                kw["prev5"],
                kw["body_limits"],
            )
            body_bad = np.logical_or.reduce(bflags, axis=1)  # (N, 0) flags: all False
            kinds, data = const["no_kinds"], const["no_data"]
            if o.obstacles:
                self.obs = sector_kernel.obstacle_roots(
                    o.obstacles,
                    geo,
                    reach,
                    const["radii_t"],
                    OBSTACLE_MARGIN,
                    tol=TOLERANCES["obstacle_boundary_rad"],
                )
                kinds, data = sector_kernel.pack_obstacles(o.obstacles)
            roots, start = sector_kernel._pack_obstacles(self.obs, N)
            out = ik_kernel.finish(
                bflags,
                coef=coef,
                th6=th6,
                geo=geo,
                circ=circ,
                reach=reach,
                body_bad=body_bad,
                obs_roots=roots,
                obs_start=start,
                obs_kind=np.ascontiguousarray(kinds, dtype=np.int64),
                obs_data=np.ascontiguousarray(data, dtype=f64),
                obs_margin=float(OBSTACLE_MARGIN),
                **kw,
            )
        # the arrays by name only where needed: a batch of ok rows leaves them packed
        body_on = out.body_on()
        obstacle = (
            [(f"obstacle:{ob.id}", arcs) for ob, arcs in self._obstacle_arcs(out["reach"])]
            if o.obstacles
            else []
        )
        msg = [""] * N
        body_src = const["body_sources"]
        if out.n_bad and explain:
            used = [] if body_on is None else list(zip(body_src, body_on.T, strict=True))
            used += zip(const["joint_sources"], out["fcnt"].T, strict=True)
            used += [(src, arcs.count) for src, arcs in obstacle]
            msg = _messages(
                g, out["circ"][:, 0], o.alpha, out["status"], out["any_ok"], out["step_any"], used
            )
        return KernelRows(
            out,
            msg,
            self.beta if g.body else np.full(N, np.nan),
            self.gamma if g.body else np.full(N, np.nan),
            body_src,
            const["joint_sources"],
            obstacle,
        )

    def branch_arcs(
        self, br: Branch, rows: NDArray[np.intp] | slice = slice(None)
    ) -> tuple[tuple[Array, Array, Array, Array], ArcSet, Array]:
        """Partition ``(start, width, mid, joints)``, feasible arcs and joint-limit-feasible
        width of one branch for the targets ``rows``."""
        t, tol = self.t, TOLERANCES["limit_rad"]
        aff = aff_rows(self.affs[br.elbow], rows)
        reach = self.c.reach[rows]
        n = reach.shape[0]
        if not np.any(_inside(aff.th6, self.lim[3, 0], self.lim[3, 1], tol)):
            # the elbow angle is the same for every alpha: this branch is out everywhere
            J = np.where(np.arange(7) == 3, aff.th6[:, None], self.lim.mean(1))[:, None, :]
            part = (np.full((n, 1), -np.pi), np.full((n, 1), TWO_PI), np.zeros((n, 1)), J)
            empty = ArcSet(np.full((n, 1), np.nan), np.full((n, 1), np.nan), np.zeros(n, np.int64))
            return part, empty, np.zeros(n)
        cands = np.concatenate(
            [limit_candidates(aff, self.lim, five_d=t.five_d[rows]), self.obs_c[rows]], 1
        )
        S, W, M = partition(cands)
        J = self._joints(br, M, rows)
        out6 = ~_inside(aff.th6, self.lim[3, 0], self.lim[3, 1], tol)
        if np.any(out6):
            # rows whose elbow angle is out: one whole arc, explained by the elbow alone
            S, W, M, J = S.copy(), W.copy(), M.copy(), J.copy()
            S[out6, 0], W[out6, 0], M[out6, 0] = -np.pi, TWO_PI, 0.0
            W[out6, 1:] = 0.0
            J[out6, 0] = np.where(np.arange(7) == 3, aff.th6[out6, None], self.lim.mean(1))
        jok = np.all(_inside(J, self.lim[:, 0], self.lim[:, 1], tol), axis=-1)
        ok = jok & (W > 0) & reach[:, None] & ~self.body_bad[rows, None]
        for roots, blocked in self.obs:
            ok &= ~_obstacle_blocked(roots[rows], blocked[rows], M)
        return (S, W, M, J), ArcSet(*runs(S, W, ok)), np.sum(W * jok, axis=1)

    def run(self, explain: bool = True) -> IKBatch:
        """All branches, the policy, the solutions and their explanations (without
        ``explain``, the rows that are not ok get no message: for callers that keep only
        the ok rows)."""
        if self.kernels:
            return self.kernel_rows(explain).batch()
        self.prepare()
        g, t, N, o = self.g, self.t, self.N, self.o
        tol = TOLERANCES["limit_rad"]
        c, reach, body_src = self.c, self.c.reach, self.body_src
        parts: list[tuple[Array, Array, Array, Array]] = []
        arcs_b: list[ArcSet] = []
        jl_width = np.zeros((8, N))
        for b, br in enumerate(ALL_BRANCHES):
            part, arcs, jw = self.branch_arcs(br)
            parts.append(part)
            arcs_b.append(arcs)
            jl_width[b] = jw
        self.arcs_b = arcs_b
        R = max(a.lo.shape[1] for a in arcs_b)
        feas = ArcSet(
            *union(
                np.concatenate([_pad_last(a.lo, R, np.nan) for a in arcs_b], 1),
                np.concatenate([_pad_last(a.hi, R, np.nan) for a in arcs_b], 1),
            )
        )
        # alpha and branch
        cand_alpha, score = self._policy()
        any_ok = np.asarray(np.isfinite(score).any(axis=0), dtype=bool)
        rows = np.arange(N)
        if o.seeds is not None:
            Jb = np.stack([self._full(br, cand_alpha[b]) for b, br in enumerate(ALL_BRANCHES)])
            key = np.where(np.isfinite(score), _linf(Jb, o.seeds[None]), np.inf)
            best = np.argmin(np.round(key, 9), axis=0)
        else:
            # scores equal to rounding (mirror branches) go to the first branch on either path
            best = np.argmax(np.round(score, 9), axis=0)
        alpha_best = cand_alpha[best, rows]
        # candidate solutions
        if o.branches == "all":
            slots = np.stack(
                [
                    np.where(member(a.lo, a.hi, alpha_best[:, None])[:, 0], b, -1)
                    for b, a in enumerate(arcs_b)
                ],
                axis=1,
            )
            slots[rows, best] = best
            slots = np.where(any_ok[:, None], slots, -1)
            sol_alpha = np.broadcast_to(alpha_best[:, None], slots.shape).copy()
        else:
            slots = np.where(any_ok, best, -1)[:, None]
            sol_alpha = alpha_best[:, None].copy()
        S_ = slots.shape[1]
        Jall = np.zeros((N, S_, self.chain.dof))
        for b, br in enumerate(ALL_BRANCHES):
            m = slots == b
            if np.any(m):
                r_, k_ = np.nonzero(m)
                Jall[r_, k_] = self._full(br, sol_alpha[r_, k_], rows=r_)
        valid = slots >= 0
        ep, er = _verify_batch(g, Jall, t)
        valid &= ep <= position_tolerance(g)
        valid &= er <= TOLERANCES["verify_orientation_rad"]
        valid &= self.chain.within_limits(Jall, tol=tol)
        valid &= _inside(Jall[..., g.arm_offset + 5], self.lim[5, 0], self.lim[5, 1], tol)
        valid &= self._clear(sol_alpha, valid)
        # order and filter
        step_fail = np.zeros_like(valid)
        if o.seeds is not None:
            dist = _linf(Jall, o.seeds[:, None, :])
            if o.max_step is not None:
                step_fail = valid & (dist > o.max_step)
                valid &= dist <= o.max_step
            key2 = np.where(valid, np.round(dist, 9), np.inf)
        else:
            sc = np.take_along_axis(score.T, np.maximum(slots, 0), 1)
            # ties to rounding (mirror branches) keep the branch order on either path
            key2 = np.where(valid, -np.round(sc, 9), np.inf)
            key2 = np.where(valid & (slots == best[:, None]), -np.inf, key2)
        # the valid slots first, by key2 (a valid slot's key may be inf: its branch's
        # policy score, at an arc's end, can round to no arc while the slot's test found one)
        order = np.lexsort((key2, ~valid), axis=1)
        valid = np.take_along_axis(valid, order, 1)
        slots = np.take_along_axis(slots, order, 1)
        Jall = np.take_along_axis(Jall, order[..., None], 1)
        sol_alpha = np.take_along_axis(sol_alpha, order, 1)
        ep, er = np.take_along_axis(ep, order, 1), np.take_along_axis(er, order, 1)
        count = valid.sum(axis=1)
        defined = c.r > 1e-9
        sol_alpha = np.where(valid & defined[:, None], sol_alpha, np.nan)
        sl = np.maximum(slots, 0)
        branch = np.where(valid[..., None], BRANCH_SIGNS[sl], 0).astype(np.int8)
        nan = np.where(valid, 0.0, np.nan)
        lo_b = np.stack([_pad_last(a.lo, R, np.nan) for a in arcs_b], 1)
        hi_b = np.stack([_pad_last(a.hi, R, np.nan) for a in arcs_b], 1)
        cnt_b = np.stack([a.count for a in arcs_b], 1)
        sol_feas = ArcSet(
            lo_b[rows[:, None], sl],
            hi_b[rows[:, None], sl],
            np.where(valid, cnt_b[rows[:, None], sl], 0),
        )
        # forbidden sectors of the reported branch
        # ties to rounding (equal widths) go to the first branch on either path
        report = np.where(any_ok, best, np.argmax(np.round(jl_width, 9), axis=0))
        forbidden = self._forbidden(report, parts, body_src)
        status = np.where(~reach, 1, np.where(count > 0, 0, 2)).astype(np.int8)
        step_any = np.asarray(step_fail.any(axis=1), dtype=bool)
        counts = [(src, arcs.count) for src, arcs in forbidden]
        msg = _messages(g, c.d, o.alpha, status, any_ok, step_any, counts) if explain else [""] * N
        trunk = self.beta if g.body else np.full(N, np.nan)
        shoulder = self.gamma if g.body else np.full(N, np.nan)
        return IKBatch(
            status,
            msg,
            trunk,
            shoulder,
            Jall + nan[..., None],
            sol_alpha,
            branch,
            ep + nan,
            er + nan,
            count,
            sol_feas,
            feas,
            forbidden,
        )

    def _policy(self) -> tuple[Array, Array]:
        """Per branch: the alpha the policy picks ``(8, N)`` and its score (higher is better,
        -inf when the branch has no feasible alpha)."""
        o, N = self.o, self.N
        inset = TOLERANCES["alpha_inset_rad"]
        target = self._target_alpha()
        cand = np.zeros((8, N))
        score = np.full((8, N), -np.inf)
        r = np.arange(N)
        for b, A in enumerate(self.arcs_b):
            lo, hi = A.lo, A.hi
            w = np.where(np.isnan(lo), -1.0, hi - lo)
            full = w >= TWO_PI - 1e-12
            if target is None:
                # widths equal to rounding (mirror arcs) go to the first arc on either path
                k = np.argmax(np.round(w, 9), axis=1)
                wk = w[r, k]
                mid = np.where(full[r, k], 0.0, lo[r, k] + wk / 2.0)
                cand[b] = np.mod(mid + np.pi, TWO_PI) - np.pi
                score[b] = np.where(wk > 0, wk, -np.inf)
                continue
            ta = target[:, None]
            e = np.minimum(inset, w / 2.0)
            off = np.mod(ta - lo, TWO_PI)
            if o.alpha is not None:
                inside = (w > 0) & ((off <= w) | full)
                dist = np.where(inside, 0.0, np.inf)
                near = np.broadcast_to(ta, w.shape)
            else:
                inside = (w > 0) & (((off >= e) & (off <= w - e)) | full)
                d_lo = np.abs(np.mod(ta - (lo + e) + np.pi, TWO_PI) - np.pi)
                d_hi = np.abs(np.mod(ta - (hi - e) + np.pi, TWO_PI) - np.pi)
                near = np.where(d_lo <= d_hi, lo + e, hi - e)
                dist = np.where(inside, 0.0, np.minimum(d_lo, d_hi))
            dist = np.where(w > 0, dist, np.inf)
            k = np.argmin(np.round(dist, 9), axis=1)
            chosen = np.where(dist[r, k] == 0, target, near[r, k])
            cand[b] = np.mod(chosen + np.pi, TWO_PI) - np.pi
            margin = np.minimum(
                np.mod(cand[b] - lo[r, k], TWO_PI), np.mod(hi[r, k] - cand[b], TWO_PI)
            )
            margin = np.where(full[r, k], np.pi, margin)
            score[b] = np.where(np.isfinite(dist[r, k]), -dist[r, k] * 1e3 + margin, -np.inf)
        return cand, score

    def _target_alpha(self) -> Array | None:
        o, g, N = self.o, self.g, self.N
        if o.alpha is not None:
            return o.alpha
        if o.policy == "preferred":
            return np.full(N, o.preferred)
        if o.policy == "nearest" and o.seeds is not None:
            s = o.seeds
            b = s[:, 0] if g.body else np.zeros(N)
            gm = s[:, 1] if g.body else np.zeros(N)
            a, _ = alpha_of(g, b, gm, s[:, g.arm_offset :])
            return np.where(np.isnan(a), 0.0, a)
        return None

    def _full(
        self, br: Branch, alpha: Array, rows: NDArray[np.intp] | slice = slice(None)
    ) -> Array:
        J = self._joints(br, alpha[:, None], rows, refine=True)[:, 0]
        J = _fit(J, self.lim[:, 0], self.lim[:, 1], TOLERANCES["limit_rad"])
        if self.g.body:
            return np.concatenate([self.beta[rows, None], self.gamma[rows, None], J], axis=1)
        return J

    def _clear(self, alpha: Array, valid: NDArray[np.bool_]) -> NDArray[np.bool_]:
        ok = np.ones(alpha.shape, bool)
        if not self.o.obstacles:
            return ok
        r_, k_ = np.nonzero(valid)
        if not r_.size:
            return ok
        sub = _sub_circle(self.c, r_)
        for ob in self.o.obstacles:
            cl = obstacle_clearance(
                ob,
                self.bodies,
                sub,
                self.R_sh[r_],
                self.p_sh[r_],
                alpha[r_, k_][:, None],
                OBSTACLE_MARGIN,
            )[:, 0]
            ok[r_, k_] &= cl >= -1e-12
        return ok

    def _row_obstacle_roots(
        self, row_obstacles: tuple[tuple[Obstacle, ...], ...], reach: NDArray[np.bool_]
    ) -> list[tuple[Array, NDArray[np.bool_]]]:
        """Obstacle sign changes when every target has its own obstacles (one entry per
        obstacle slot; rows without an obstacle in a slot have no roots there)."""
        b = self.bodies
        radii = (b.r_upper, b.r_elbow, b.r_fore)
        tol = TOLERANCES["obstacle_boundary_rad"]
        if self.compiled:
            return sector_kernel.obstacle_roots_per_row(
                row_obstacles, self._geo(), reach, radii, OBSTACLE_MARGIN, tol=tol
            )
        N = self.N
        width = max([0] + [len(r) for r in row_obstacles])
        out: list[tuple[Array, NDArray[np.bool_]]] = []
        for k in range(width):
            found: list[tuple[int, Array, bool]] = []
            for i in range(N):
                if k < len(row_obstacles[i]) and reach[i]:
                    sel = np.array([i])
                    rr, bb = obstacle_boundaries(
                        row_obstacles[i][k],
                        b,
                        _sub_circle(self.c, sel),
                        self.R_sh[sel],
                        self.p_sh[sel],
                        OBSTACLE_MARGIN,
                        tol=tol,
                    )
                    found.append((i, rr[0], bool(bb[0])))
            M = max([1] + [r.shape[0] for _, r, _ in found])
            roots = np.full((N, M), np.nan)
            start = np.zeros(N, bool)
            for i, r, st in found:
                roots[i, : r.shape[0]] = r
                start[i] = st
            out.append((roots, start))
        return out

    def _geo(self) -> Array:
        """Circle and shoulder frame per target ``(N, 26)`` for the compiled obstacle kernel."""
        c = self.c
        return np.concatenate(
            [
                c.a_c[:, None],
                c.r[:, None],
                c.n,
                c.u,
                c.v,
                self.R_sh.reshape(-1, 9),
                self.p_sh,
                c.wrist,
            ],
            axis=1,
        )

    def _forbidden(
        self,
        report: NDArray[np.intp],
        parts: list[tuple[Array, Array, Array, Array]],
        body_src: list[tuple[str, NDArray[np.bool_]]],
    ) -> list[tuple[str, ArcSet]]:
        N, tol = self.N, TOLERANCES["limit_rad"]
        reach = self.c.reach
        out = _body_arcs(body_src, reach)
        joint_sets: dict[str, list[tuple[NDArray[np.intp], ArcSet]]] = {}
        keys = _limit_sources(self.names)  # joint k's lower and upper at 2 k, 2 k + 1
        # a joint past its limits changes side where it crosses the middle of its gap
        mid = self.lim.mean(axis=1) + np.pi
        gap = np.where(self.lim[:, 1] - self.lim[:, 0] < TWO_PI - 1e-12, mid, np.nan)[:, None]
        for b in range(8):
            rows = np.flatnonzero((report == b) & reach)
            if not rows.size:
                continue
            S, W, _, J = parts[b]
            S, W, J = S[rows], W[rows], J[rows]
            br = ALL_BRANCHES[b]
            aff = aff_rows(self.affs[br.elbow], rows)
            cut = _inside(aff.th6, self.lim[3, 0], self.lim[3, 1], tol)
            if np.any(cut):
                # the partition cut there too, its arcs classified at their middles (the
                # rows whose elbow is out keep their one arc, the elbow's)
                extra = limit_candidates(aff, gap, five_d=self.t.five_d[rows])
                cands = np.concatenate([np.where(W > 0, S, np.nan), extra], axis=1)
                S2, W2, M2 = partition(cands)
                J2 = self._joints(br, M2, rows)
                width = S2.shape[1]
                # the old partition padded as partition() pads: zero-width arcs at the end
                S = np.concatenate(
                    [S, np.repeat(S[:, :1] + TWO_PI, width - S.shape[1], axis=1)], axis=1
                )
                W, J = _pad_axis(W, width, 1, 0.0), _pad_axis(J, width, 1, 0.0)
                S = np.where(cut[:, None], S2, S)
                W = np.where(cut[:, None], W2, W)
                J = np.where(cut[:, None, None], J2, J)
            for k in range(7):
                lo_k, hi_k = self.lim[k]
                inside = _inside(J[..., k], lo_k, hi_k, tol)
                low = _lower_side(J[..., k], lo_k, hi_k)
                masks = (~inside & low, ~inside & ~low)
                for key, m in zip(keys[2 * k : 2 * k + 2], masks, strict=True):
                    if np.any(m):
                        joint_sets.setdefault(key, []).append((rows, ArcSet(*runs(S, W, m))))
        for key in keys:
            if key in joint_sets:
                out.append((key, _scatter(N, joint_sets[key])))
        self._obstacle_sources(out, reach)
        return out

    def _obstacle_sources(self, out: list[tuple[str, ArcSet]], reach: NDArray[np.bool_]) -> None:
        out.extend((f"obstacle:{ob.id}", arcs) for ob, arcs in self._obstacle_arcs(reach))

    def _obstacle_arcs(self, reach: NDArray[np.bool_]) -> list[tuple[Obstacle, ArcSet]]:
        """The arcs that each obstacle forbids, in request order."""
        out = []
        for ob, (roots, blocked) in zip(self.o.obstacles, self.obs, strict=True):
            S, W, M = partition(roots)
            m = _obstacle_blocked(roots, blocked, M) & (W > 0) & reach[:, None]
            out.append((ob, ArcSet(*runs(S, W, m))))
        return out


def _messages(
    g: ArmGeometry,
    d: Array,
    alpha: Array | None,
    status: NDArray[np.int8],
    any_ok: NDArray[np.bool_],
    step_fail: NDArray[np.bool_],
    forbidden: Sequence[tuple[str, NDArray[Any]]],
) -> list[str]:
    """The reason of every target that is not ok ("" for the others); ``forbidden`` holds
    each source's arc count (or flag) per target."""
    lo, hi = abs(g.lu - g.lf), g.lu + g.lf
    msg = [""] * status.shape[0]
    if not np.count_nonzero(status):
        return msg
    rows = np.flatnonzero(status)
    # Python lists of the rows read: scalar reads of numpy arrays cost more than the strings
    code = status[rows].tolist()
    dist = d[rows].tolist()
    ok_any = any_ok[rows].tolist()
    step = step_fail[rows].tolist()
    used = [(src, (c[rows] > 0).tolist()) for src, c in forbidden]
    for j, i in enumerate(rows.tolist()):
        di = dist[j]
        if code[j] == 1:
            if di <= 1e-12:
                msg[i] = "wrist centre at the shoulder centre: the elbow is free on a sphere"
            elif di > hi:
                msg[i] = (
                    f"target too far: the wrist centre is {di:.6f} m from the "
                    f"shoulder, the reach is {hi:.6f} m"
                )
            else:
                msg[i] = (
                    f"target too close: the wrist centre is {di:.6f} m from the "
                    f"shoulder, the inner reach is {lo:.6f} m"
                )
            continue
        srcs = sorted({src for src, on in used if on[j]})
        by = f" (forbidden by {', '.join(srcs)})" if srcs else ""
        if not ok_any[j]:
            if alpha is not None:
                msg[i] = f"alpha {alpha[i]:.6f} rad is outside every feasible interval{by}"
            else:
                msg[i] = f"every alpha is forbidden{by}"
        elif step[j]:
            msg[i] = STEP_MESSAGE
        else:
            msg[i] = "no solution passed the forward-kinematics check"
    return msg


def _body_arcs(
    body_src: list[tuple[str, NDArray[np.bool_]]], reach: NDArray[np.bool_]
) -> list[tuple[str, ArcSet]]:
    """The whole circle forbidden by each body-joint source where the target is in reach."""
    out: list[tuple[str, ArcSet]] = []
    for name, m in body_src:
        m = m & reach
        if np.any(m):
            out.append((name, _whole_circle(m)))
    return out


def _whole_circle(m: NDArray[np.bool_]) -> ArcSet:
    """The arc [-pi, pi] in the rows ``m``, none elsewhere."""
    return ArcSet(
        np.where(m, -np.pi, np.nan)[:, None],
        np.where(m, np.pi, np.nan)[:, None],
        m.astype(np.int64),
    )


def _compiled_constants(chain: Chain, g: ArmGeometry) -> dict[str, Any]:
    """Per-chain arrays and names of the compiled path (cached on the chain; nothing that
    depends on a request, so the cache holds one entry per chain)."""
    key = "ik_kernel"
    got = chain.memo.get(key)
    if isinstance(got, dict):
        return got
    o = g.arm_offset
    b = _arm_bodies(chain, g)
    radii = (b.r_upper, b.r_elbow, b.r_fore)
    names = chain.joint_names
    const = {
        "geom": geometry_vector(g),
        "chain_lim": np.ascontiguousarray(chain.limits),
        "body_limits": np.ascontiguousarray(chain.limits[:2] if g.body else np.zeros((0, 2))),
        "radii": np.array(radii, dtype=np.float64),
        "radii_t": radii,
        "no_kinds": np.zeros(0, np.int64),
        "no_data": np.zeros((0, 17)),
        "no_seeds": np.zeros((0, chain.dof)),
        "body_sources": _limit_sources(names[:o]),
        "joint_sources": _limit_sources(names[o : o + 7]),
        "pos_tol": position_tolerance(g),
    }
    chain.memo[key] = const
    return const


def _arm_limits(chain: Chain, g: ArmGeometry, wrist_bend: float | None) -> Array:
    """The arm's joint limits ``(7, 2)`` [rad] with the wrist bend folded in
    (:func:`fold_wrist_bend`): a new array, from one cached on the chain per bend."""
    bend = None if wrist_bend is None else float(wrist_bend)
    key = f"arm_limits:{bend!r}"  # a float's repr is exact (a 0-d array's is rounded)
    got = chain.memo.get(key)
    if not isinstance(got, np.ndarray):
        got = chain.limits[g.arm_offset :].copy()
        if bend is not None:
            got[5] = fold_wrist_bend(got[5, 0], got[5, 1], bend)
        if len(chain.memo) < 256:  # requests choose the bend: bound the cache
            chain.memo[key] = got
    return got.copy()


def _scatter(N: int, parts: list[tuple[NDArray[np.intp], ArcSet]]) -> ArcSet:
    R = max(a.lo.shape[1] for _, a in parts)
    lo, hi = np.full((N, R), np.nan), np.full((N, R), np.nan)
    cnt = np.zeros(N, np.int64)
    for rows, a in parts:
        lo[rows] = _pad_last(a.lo, R, np.nan)
        hi[rows] = _pad_last(a.hi, R, np.nan)
        cnt[rows] = a.count
    return ArcSet(lo, hi, cnt)


def _target_rotation(R_sh: Array, t: Targets) -> Array:
    """Target rotation in the shoulder frame; for 5-D rows any rotation whose column 1 is
    the hand direction."""
    Rt = np.einsum("nji,njk->nik", R_sh, t.rotation)
    if np.any(t.five_d):
        h = np.einsum("nji,nj->ni", R_sh, t.hand)
        helper = np.where(np.abs(h[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 0, 1.0]]))
        x = helper - np.einsum("ni,ni->n", helper, h)[:, None] * h
        x /= np.linalg.norm(x, axis=1)[:, None]
        R5 = np.stack([x, h, np.cross(x, h)], axis=2)
        Rt = np.where(t.five_d[:, None, None], R5, Rt)
    return Rt


def _verify_batch(g: ArmGeometry, J: Array, t: Targets) -> tuple[Array, Array]:
    """FK check of solutions ``J (N, S, n)``: position [m] and orientation [rad] errors."""
    N, S, n = J.shape
    flat = np.nan_to_num(J.reshape(N * S, n))
    o = g.arm_offset
    b = flat[:, 0] if g.body else np.zeros(N * S)
    gm = flat[:, 1] if g.body else np.zeros(N * S)
    R, p, _ = arm_fk(g, b, gm, flat[:, o:])
    R, p = R.reshape(N, S, 3, 3), p.reshape(N, S, 3)
    ep = np.linalg.norm(p - t.position[:, None, :], axis=-1)
    er6 = rotation_angle(np.einsum("nsji,njk->nsik", R, t.rotation))
    y = R[..., :, 1]
    er5 = np.arctan2(
        np.linalg.norm(np.cross(y, t.hand[:, None, :]), axis=-1), np.einsum("nsi,ni->ns", y, t.hand)
    )
    return ep, np.where(t.five_d[:, None], er5, er6)


def _linf(q: Array, seed: Array) -> Array:
    d = np.mod(q - seed + np.pi, TWO_PI) - np.pi
    return np.max(np.abs(d), axis=-1)


def _sub_circle(c: Circle, idx: NDArray[np.intp]) -> Circle:
    return Circle(
        c.wrist[idx],
        c.d[idx],
        c.n[idx],
        c.a_c[idx],
        c.r[idx],
        c.u[idx],
        c.v[idx],
        c.reach[idx],
        c.reference_margin[idx],
        c.hand[idx],
    )


def _numeric(
    chain: Chain,
    targets: Targets,
    *,
    seeds: Array | None,
    max_step: float | None,
    rng: np.random.Generator | None,
    obstacles: Sequence[Obstacle],
) -> list[IKResult]:
    """Numerical IK for chains without a closed form; one solution per target."""
    from core.ik_numeric import solve_numeric

    batch = solve_numeric(chain, targets, seed=seeds, rng=rng)
    out: list[IKResult] = []
    hits: list[list[str]] = [[] for _ in range(len(targets))]
    starts = 0
    near_step = seeds is not None and max_step is not None
    if obstacles:
        batch, hits, starts = _numeric_clear(chain, targets, batch, obstacles, rng, seeds, max_step)
    for i in range(len(targets)):
        if not batch.success[i]:
            out.append(
                IKResult(
                    IKStatus.UNREACHABLE,
                    message="numerical IK did not converge "
                    "within the joint limits (the target may be out of reach)",
                    solver="numerical",
                )
            )
            continue
        q = batch.q[i]
        hit = hits[i]
        if hit:
            out.append(
                IKResult(
                    IKStatus.INFEASIBLE,
                    message="the solution found collides with "
                    + ", ".join(hit)
                    + f"; no clear one{' within max_joint_step' if near_step else ''}"
                    f" came from {starts} random starts"
                    " (numerical IK has no redundancy sectors: a clear solution may exist)",
                    solver="numerical",
                )
            )
            continue
        sol = IKSolution(
            q.copy(),
            float("nan"),
            None,
            float(batch.position_error[i]),
            float(batch.orientation_error[i]),
        )
        if seeds is not None and max_step is not None and float(_linf(q, seeds[i])) > max_step:
            out.append(
                IKResult(
                    IKStatus.INFEASIBLE,
                    message="no solution within max_joint_step of the seed",
                    solver="numerical",
                )
            )
            continue
        out.append(IKResult(IKStatus.OK, (sol,), solver="numerical"))
    return out


NUMERIC_CLEAR_STARTS = 16
"""Random starts (within the limits) of numerical IK for a target whose solution collides."""

NUMERIC_CLEAR_NEAR = 0.5
"""Half-width [rad] / [m] of the box about the seed of the first half of those starts
(without ``max_joint_step``; with it, every start lies within the step of the seed)."""


def _numeric_clear(
    chain: Chain,
    targets: Targets,
    batch: Any,
    obstacles: Sequence[Obstacle],
    rng: np.random.Generator | None,
    seeds: Array | None,
    max_step: float | None,
) -> tuple[Any, list[list[str]], int]:
    """``batch`` (a :class:`~core.ik_numeric.NumericIKBatch`) with each converged solution
    that collides replaced by the first clear one numerical IK finds from up to
    :data:`NUMERIC_CLEAR_STARTS` random starts (drawn from ``rng``, which keeps the answer
    reproducible; with ``seeds``, near them, and with ``max_step`` too, within the step of
    the seed, where only a solution within the step replaces it); the obstacles that each
    row's solution then hits (:func:`_numeric_collisions`, empty for a clear one or a row
    that did not converge); and the starts tried."""
    from dataclasses import replace as dc_replace

    from core.fk import link_frames
    from core.ik_numeric import NumericIKOptions, solve_numeric

    gen = np.random.default_rng(0) if rng is None else rng
    hits = [
        _numeric_collisions(chain, f, obstacles) if ok else []
        for ok, f in zip(batch.success, link_frames(chain, batch.q), strict=True)
    ]
    hit = np.array([bool(h) for h in hits])
    q, pe, oe = batch.q.copy(), batch.position_error.copy(), batch.orientation_error.copy()
    lo, hi = chain.limits[:, 0], chain.limits[:, 1]
    starts = 0
    while hit.any() and starts < NUMERIC_CLEAR_STARTS:
        starts += 1
        idx = np.flatnonzero(hit)
        start = gen.uniform(lo, hi, (idx.size, chain.dof))
        if seeds is not None and (max_step is not None or starts <= NUMERIC_CLEAR_STARTS // 2):
            # near the seed: within the step when one is given, else the first half of
            # the starts within NUMERIC_CLEAR_NEAR of it
            w = NUMERIC_CLEAR_NEAR if max_step is None else max_step
            off = gen.uniform(-w, w, (idx.size, chain.dof))
            start = np.clip(seeds[idx] + off, lo, hi)
        got = solve_numeric(
            chain, targets.rows(idx), seed=start, rng=gen, options=NumericIKOptions(restarts=0)
        )
        fr = link_frames(chain, got.q)
        for j, i in enumerate(idx.tolist()):
            near = seeds is None or max_step is None or _linf(got.q[j], seeds[i]) <= max_step
            if got.success[j] and near and not _numeric_collisions(chain, fr[j], obstacles):
                q[i], pe[i], oe[i] = got.q[j], got.position_error[j], got.orientation_error[j]
                hit[i], hits[i] = False, []
    out = dc_replace(batch, q=q, position_error=pe, orientation_error=oe)
    return out, hits, starts


def _numeric_collisions(chain: Chain, frames: Array, obstacles: Sequence[Obstacle]) -> list[str]:
    """Obstacles hit by the link capsules of a configuration with link frames ``(n+1,4,4)``."""
    from core.geometry import point_box_distance, segment_box_distance, segment_segment_distance
    from core.obstacles import Box, Capsule, Sphere

    hit: list[str] = []
    for ob in obstacles:
        for k, link in enumerate(chain.links):
            if link.radius <= 0:
                continue
            F = frames[k]
            origin = chain.joints[k].point
            seg = (F[:3, :3] @ (link.segment - origin).T).T + F[:3, 3]
            a, b = seg[0], seg[1]
            if isinstance(ob, Sphere):
                d = float(segment_segment_distance(a, b, ob.center, ob.center)) - ob.radius
            elif isinstance(ob, Capsule):
                d = float(segment_segment_distance(a, b, ob.a, ob.b)) - ob.radius
            elif isinstance(ob, Box):
                d = float(
                    segment_box_distance(a, b, ob.center, ob.size / 2, ob.rotation)
                    if np.any(a != b)
                    else point_box_distance(a, ob.center, ob.size / 2, ob.rotation)
                )
            else:
                raise TypeError(type(ob).__name__)
            if d - link.radius < 0:
                hit.append(f"obstacle:{ob.id}")
                break
    return hit
