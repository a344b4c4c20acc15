"""Batched arc sets (partition, runs, union) against the scalar reference merge()."""

from __future__ import annotations

import numpy as np

from core.intervals import member, merge, partition, runs, union


def _check(S, W, st, lo, hi, cnt):
    for i in range(S.shape[0]):
        ref = merge(
            [(S[i, j], S[i, j] + W[i, j]) for j in range(S.shape[1]) if st[i, j] and W[i, j] > 0]
        )
        got = list(zip(lo[i, : cnt[i]], hi[i, : cnt[i]], strict=True))
        assert len(ref) == len(got)
        for (a, b), (c, d) in zip(ref, got, strict=True):
            assert abs(a - c) < 1e-12 and abs(b - d) < 1e-12


def test_runs_equal_scalar_merge():
    """runs() merges a cyclic partition exactly like merge() does arc by arc."""
    rng = np.random.default_rng(0)
    for _ in range(300):
        c = rng.uniform(-np.pi, np.pi, (5, int(rng.integers(0, 8))))
        c[rng.random(c.shape) < 0.2] = np.nan
        S, W, _ = partition(c)
        st = rng.random(S.shape) < 0.5
        _check(S, W, st, *runs(S, W, st))


def test_runs_with_repeated_boundaries():
    """Zero-width arcs from repeated boundaries never split or start a run."""
    rng = np.random.default_rng(1)
    for _ in range(300):
        base = rng.uniform(-np.pi, np.pi, (4, int(rng.integers(1, 6))))
        c = np.concatenate([base, base[:, :2], base[:, :1]], 1)
        S, W, _ = partition(c)
        st = rng.random(S.shape) < 0.5
        _check(S, W, st, *runs(S, W, st))


def test_union_membership():
    """union() contains exactly the angles that one of its input arcs contains."""
    rng = np.random.default_rng(2)
    for _ in range(300):
        c = rng.uniform(-np.pi, np.pi, (5, 6))
        S, W, _ = partition(c)
        lo, hi, _ = runs(S, W, rng.random(S.shape) < 0.5)
        ulo, uhi, _ = union(lo, hi)
        x = rng.uniform(-np.pi, np.pi, (5, 50))
        assert np.array_equal(member(ulo, uhi, x), member(lo, hi, x))


def test_full_circle_and_empty():
    """All-true partitions give the full circle, all-false give nothing."""
    S, W, _ = partition(np.array([[0.5, -1.0, 2.0]]))
    lo, hi, cnt = runs(S, W, np.ones_like(S, bool))
    assert cnt[0] == 1 and lo[0, 0] == -np.pi and hi[0, 0] == np.pi
    assert runs(S, W, np.zeros_like(S, bool))[2][0] == 0
