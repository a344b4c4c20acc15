"""Wire format of the mrobot service: pydantic v2 models and conversions to and from core types.

One module per concern: :mod:`~api_schemas.common` (numbers, poses, provenance),
:mod:`~api_schemas.robots`, :mod:`~api_schemas.obstacles`, :mod:`~api_schemas.fk`,
:mod:`~api_schemas.ik`, and :mod:`~api_schemas.errors`.
"""

from api_schemas.common import UNIT_TOLERANCE, Pose, PoseOut, Provenance, provenance
from api_schemas.errors import (
    FieldError,
    InvalidRequestError,
    LimitError,
    SchemaError,
    UnknownRobotError,
)
from api_schemas.fk import FKQuery, FKRequest, FKResponse, fk_response, parse_fk_request
from api_schemas.ik import (
    IKCall,
    IKQuery,
    IKRequest,
    IKResponse,
    ik_call,
    ik_results,
    parse_ik_request,
)
from api_schemas.obstacles import BoxObstacle, CapsuleObstacle, SphereObstacle, obstacles_to_core
from api_schemas.robots import (
    RobotDefinition,
    RobotList,
    RobotSummary,
    chain_from_definition,
    chain_to_definition,
    resolve_robot,
)

__all__ = [
    "UNIT_TOLERANCE",
    "BoxObstacle",
    "CapsuleObstacle",
    "FKQuery",
    "FKRequest",
    "FKResponse",
    "FieldError",
    "IKCall",
    "IKQuery",
    "IKRequest",
    "IKResponse",
    "InvalidRequestError",
    "LimitError",
    "Pose",
    "PoseOut",
    "Provenance",
    "RobotDefinition",
    "RobotList",
    "RobotSummary",
    "SchemaError",
    "SphereObstacle",
    "UnknownRobotError",
    "chain_from_definition",
    "chain_to_definition",
    "fk_response",
    "ik_call",
    "ik_results",
    "obstacles_to_core",
    "parse_fk_request",
    "parse_ik_request",
    "provenance",
    "resolve_robot",
]
