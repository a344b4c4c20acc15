"""``POST /v1/ik``: batch closed-form IK with redundancy control and constraints."""

from __future__ import annotations

from fastapi import APIRouter, Request
from starlette.concurrency import run_in_threadpool

from api_schemas.ik import IKRequest, IKResponse
from service.catalog import RobotCatalog
from service.kinematics import IKPlan, collector_paused, ik_response, plan_ik
from service.openapi import COMMON_ERRORS, json_request_body
from service.responses import EncodedJSONResponse
from service.settings import Settings

__all__ = ["router"]

router = APIRouter(prefix="/ik", tags=["kinematics"])


@router.post(
    "",
    summary="Inverse kinematics (batch)",
    response_model=IKResponse,
    openapi_extra=json_request_body(IKRequest),
    responses=COMMON_ERRORS,
)
async def post_ik(request: Request) -> EncodedJSONResponse:
    """Batch IK: per-target status, solutions, feasible and forbidden alpha intervals.

    Runs in the thread pool; small closed-form requests get here only while the kernels
    compile (:mod:`service.warmup`): the fast path in front of the routes
    (:mod:`service.fastpath`) answers them on the event loop (and hands on the validated
    plan of other small requests)."""
    plan: IKPlan | None = getattr(request.state, "ik_plan", None)
    if plan is not None:
        return await run_in_threadpool(_run, plan)
    body = await request.body()
    state = request.app.state
    settings = state.settings
    return await run_in_threadpool(_solve, body, state.catalog, settings)


def _run(plan: IKPlan) -> EncodedJSONResponse:
    with collector_paused():
        return EncodedJSONResponse(ik_response(plan))


def _solve(body: bytes, catalog: RobotCatalog, settings: Settings) -> EncodedJSONResponse:
    with collector_paused():
        plan = plan_ik(
            body,
            catalog=catalog,
            max_targets=settings.max_targets,
            max_numerical=settings.max_numerical_targets,
            max_obstacle_pairs=settings.max_obstacle_pairs,
        )
        return EncodedJSONResponse(ik_response(plan))
