"""The actions on the caller's bike: push, reset, pause, resume, single step, speed."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body

from app.web.deps import BikeDep
from app.web.models import Ok, PushIn, ResetIn, SpeedIn, StepIn
from app.web.openapi import BIKE_CHANGE

router = APIRouter(tags=["actions"], responses=BIKE_CHANGE)
STEP_WAIT_S = 2.0


@router.post("/api/push", response_model=Ok)
def post_push(body: PushIn, bike: BikeDep) -> Ok:
    bike.push(body.impulse_ns, body.height_m)
    return Ok(state=bike.state())


@router.post("/api/reset", response_model=Ok)
def post_reset(bike: BikeDep, body: Annotated[ResetIn | None, Body()] = None) -> Ok:
    bike.reset((body or ResetIn()).lean_deg)
    return Ok(state=bike.state())


@router.post("/api/pause", response_model=Ok)
def post_pause(bike: BikeDep) -> Ok:
    bike.pause()
    return Ok(state=bike.state())


@router.post("/api/resume", response_model=Ok)
def post_resume(bike: BikeDep) -> Ok:
    bike.resume()
    return Ok(state=bike.state())


@router.post("/api/step", response_model=Ok)
def post_step(bike: BikeDep, body: Annotated[StepIn | None, Body()] = None) -> Ok:
    periods = (body or StepIn()).periods
    before = bike.latest().t_s
    bike.single_step(periods)
    # The loop runs the requested periods on its next tick: wait for their last row
    # (bounded; after that the state is whatever has arrived).
    bike.wait_until(before + periods * bike.dt_control, timeout_s=STEP_WAIT_S)
    return Ok(state=bike.state())


@router.post("/api/speed", response_model=Ok)
def post_speed(body: SpeedIn, bike: BikeDep) -> Ok:
    bike.set_speed(body.speed)
    return Ok(state=bike.state())
