"""Obstacle primitives (spheres, boxes, capsules) in the base frame S.

Lengths in [m]. Each obstacle carries an ``id`` that names it in explanations
(forbidden sectors are tagged ``obstacle:<id>``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from core.errors import InputError

__all__ = ["Box", "Capsule", "Obstacle", "Sphere"]

Array = NDArray[np.float64]


def _point(x: ArrayLike, name: str, oid: str) -> Array:
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(
            f"obstacle '{oid}': {name} must be 3 finite numbers",
            field=name,
            value=np.asarray(x).tolist(),
        )
    a = a.copy()
    a.setflags(write=False)
    return a


def _positive(x: float, name: str, oid: str) -> float:
    if not (np.isfinite(x) and x > 0):
        raise InputError(f"obstacle '{oid}': {name} must be > 0, got {x}", field=name, value=x)
    return float(x)


@dataclass(frozen=True)
class Sphere:
    """A sphere: ``center (3,)`` [m], ``radius`` [m] > 0."""

    center: Array
    radius: float
    id: str = "0"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point(self.center, "center", self.id))
        object.__setattr__(self, "radius", _positive(self.radius, "radius", self.id))


@dataclass(frozen=True)
class Capsule:
    """A capsule: segment ``a``-``b`` (3,) [m] swept by a sphere of ``radius`` [m] > 0."""

    a: Array
    b: Array
    radius: float
    id: str = "0"

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", _point(self.a, "a", self.id))
        object.__setattr__(self, "b", _point(self.b, "b", self.id))
        object.__setattr__(self, "radius", _positive(self.radius, "radius", self.id))


@dataclass(frozen=True)
class Box:
    """An oriented box: ``center (3,)`` [m], full edge lengths ``size (3,)`` [m] > 0 and
    ``rotation (3, 3)`` (box axes in the base frame)."""

    center: Array
    size: Array
    rotation: Array = field(default_factory=lambda: np.eye(3))
    id: str = "0"

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point(self.center, "center", self.id))
        size = _point(self.size, "size", self.id)
        if not np.all(size > 0):
            raise InputError(
                f"obstacle '{self.id}': size must be > 0", field="size", value=size.tolist()
            )
        object.__setattr__(self, "size", size)
        R = np.asarray(self.rotation, dtype=np.float64)
        if (
            R.shape != (3, 3)
            or not np.all(np.isfinite(R))
            or np.abs(R.T @ R - np.eye(3)).max() > 1e-6
        ):
            raise InputError(
                f"obstacle '{self.id}': rotation must be a rotation matrix", field="orientation"
            )
        R = R.copy()
        R.setflags(write=False)
        object.__setattr__(self, "rotation", R)


Obstacle = Sphere | Box | Capsule
