"""``POST /v1/fk``: batch forward kinematics."""

from __future__ import annotations

from fastapi import APIRouter

from api_schemas.fk import FKRequest, FKResponse
from service.deps import BodyDep, CatalogDep, SettingsDep
from service.kinematics import collector_paused, forward_kinematics
from service.openapi import COMMON_ERRORS, json_request_body
from service.responses import JSONBytesResponse

__all__ = ["router"]

router = APIRouter(prefix="/fk", tags=["kinematics"])


@router.post(
    "",
    summary="Forward kinematics (batch)",
    response_model=FKResponse,
    openapi_extra=json_request_body(FKRequest),
    responses=COMMON_ERRORS,
)
def post_fk(body: BodyDep, settings: SettingsDep, catalog: CatalogDep) -> JSONBytesResponse:
    """Batch forward kinematics: tool poses, optional link frames and Jacobians [v; w]."""
    with collector_paused():
        return JSONBytesResponse(
            forward_kinematics(body, catalog=catalog, max_rows=settings.max_targets)
        )
