"""Obstacles on the wire (sphere, box, capsule) and their conversion to :mod:`core.obstacles`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from api_schemas.common import Quaternion, Vec3, WireModel
from api_schemas.errors import FieldError, Loc
from core.errors import InputError
from core.obstacles import Box, Capsule, Obstacle, Sphere
from core.se3 import matrix_from_quat

__all__ = [
    "MAX_OBSTACLES",
    "BoxObstacle",
    "CapsuleObstacle",
    "ObstacleModel",
    "SphereObstacle",
    "obstacles_to_core",
]

MAX_OBSTACLES = 64
"""Most obstacles one request may carry."""

Positive = Annotated[float, Field(strict=True, gt=0.0, le=1e3, allow_inf_nan=False)]
ObstacleId = Annotated[
    Annotated[str, Field(strict=True)] | Annotated[int, Field(strict=True)],
    Field(
        description="names the obstacle in forbidden sectors ('obstacle:<id>'); "
        "default: its index in the list"
    ),
]


class SphereObstacle(WireModel):
    """A sphere in the base frame."""

    type: Literal["sphere"]
    center: Vec3 = Field(description="centre [m]")
    radius: Positive = Field(description="radius [m] > 0")
    id: ObstacleId | None = None


class BoxObstacle(WireModel):
    """An oriented box in the base frame."""

    type: Literal["box"]
    center: Vec3 = Field(description="centre [m]")
    size: Annotated[list[Positive], Field(min_length=3, max_length=3)] = Field(
        description="full edge lengths (lx, ly, lz) [m] > 0"
    )
    orientation: Quaternion | None = Field(default=None, description="box axes in the base frame")
    id: ObstacleId | None = None


class CapsuleObstacle(WireModel):
    """A capsule: the segment a-b swept by a sphere."""

    type: Literal["capsule"]
    a: Vec3 = Field(description="segment end [m]")
    b: Vec3 = Field(description="segment end [m]")
    radius: Positive = Field(description="radius [m] > 0")
    id: ObstacleId | None = None


ObstacleModel = Annotated[
    SphereObstacle | BoxObstacle | CapsuleObstacle, Field(discriminator="type")
]


def obstacles_to_core(
    obstacles: Sequence[SphereObstacle | BoxObstacle | CapsuleObstacle],
    *,
    loc: Loc = ("obstacles",),
) -> list[Obstacle]:
    """Core obstacles with string ids (default: the index); duplicate ids are an error."""
    out: list[Obstacle] = []
    seen: set[str] = set()
    for i, ob in enumerate(obstacles):
        oid = str(i) if ob.id is None else str(ob.id)
        if oid in seen:
            raise FieldError((*loc, i, "id"), f"duplicate obstacle id '{oid}'", value=oid)
        seen.add(oid)
        try:
            if isinstance(ob, SphereObstacle):
                out.append(Sphere(np.array(ob.center), ob.radius, oid))
            elif isinstance(ob, BoxObstacle):
                R = (
                    np.eye(3)
                    if ob.orientation is None
                    else matrix_from_quat(np.array(ob.orientation))
                )
                out.append(Box(np.array(ob.center), np.array(ob.size), R, oid))
            else:
                out.append(Capsule(np.array(ob.a), np.array(ob.b), ob.radius, oid))
        except InputError as exc:
            raise FieldError((*loc, i, exc.field or "type"), str(exc)) from None
    return out
