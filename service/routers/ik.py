"""``POST /v1/ik``: batch closed-form IK with redundancy control and constraints."""

from __future__ import annotations

from fastapi import APIRouter

from api_schemas.ik import IKRequest, IKResponse
from service.deps import BodyDep, CatalogDep, SettingsDep
from service.kinematics import collector_paused, inverse_kinematics
from service.openapi import COMMON_ERRORS, json_request_body
from service.responses import JSONBytesResponse

__all__ = ["router"]

router = APIRouter(prefix="/ik", tags=["kinematics"])


@router.post(
    "",
    summary="Inverse kinematics (batch)",
    response_model=IKResponse,
    openapi_extra=json_request_body(IKRequest),
    responses=COMMON_ERRORS,
)
def post_ik(body: BodyDep, settings: SettingsDep, catalog: CatalogDep) -> JSONBytesResponse:
    """Batch IK: per-target status, solutions, feasible and forbidden alpha intervals."""
    with collector_paused():
        return JSONBytesResponse(
            inverse_kinematics(body, catalog=catalog, max_targets=settings.max_targets)
        )
