"""Replan pacing on a machine that cannot keep a sped-up clock: a budget that runs out with nothing verified is
raised (within what the lead can cover), calm replans lower it again, each change is said (fake clock, scripted
planner, no sockets)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.planning.budget import DEFAULT_BUDGET_MS
from companion.planning.reasons import BudgetExhausted
from companion.planning.types import PlanResult, VehicleState
from companion.runtime.replan_loop import BUDGET_CALM_REPLANS, REPLAN_LEAD_MAX_S
from tests.support.replan_harness import ReplanHarness, jerk_plan, plan_result, spline_source

SPEEDUP = 10.0


def _cruising(rate: float = SPEEDUP) -> ReplanHarness:
    h = ReplanHarness(t0_s=10.0)
    h.clock.rate = rate
    start = VehicleState(t_s=0.0, p=np.array([0.0, 0.0, 30.0]), v=np.array([10.0, 0.0, 0.0]), a=np.zeros(3))
    src = spline_source(jerk_plan(start, np.zeros((60, 3))))
    h.streamer.source = src
    p, v, _ = src.at(10.0)
    h.measured = VehicleState(t_s=10.0, p=np.array(p), v=np.array(v), a=np.zeros(3))
    return h


def _plan(h: ReplanHarness, *, out_of_budget: bool) -> None:
    def answer(start: VehicleState) -> PlanResult:
        h.clock.t = start.t_s - 0.05
        res = plan_result(jerk_plan(start, np.zeros((20, 3))))
        if out_of_budget:
            return dataclasses.replace(res, feasible=False, why=(BudgetExhausted(h.loop.budget_ms(), 70.0),))
        return res

    h.worker.plans.append(answer)


async def test_a_budget_that_runs_out_is_raised_up_to_what_the_lead_covers_and_calm_replans_lower_it() -> None:
    h = _cruising()
    share = h.loop.budget_ms()
    assert share == pytest.approx(0.5 * 1e3 / (h.mission.planner.replan_hz * SPEEDUP))  # half a period of wall
    budgets = []
    for _ in range(4):
        _plan(h, out_of_budget=True)
        assert not await h.loop.replan_once()
        budgets.append(h.loop.budget_ms())
    # Doubled, then held where a replan's latency (1.25x its budget) at 1.5x still fits the longest lead.
    ceiling = 1e3 * REPLAN_LEAD_MAX_S / (1.5 * 1.25 * SPEEDUP)
    assert budgets[0] == pytest.approx(2 * share)
    assert budgets[-1] == pytest.approx(min(ceiling, DEFAULT_BUDGET_MS)) and budgets[-2] == budgets[-1]
    raised = [t for t in h.events() if "budget raised" in t]
    assert len(raised) == len(set(budgets)) and "10.0x clock" in raised[0]
    for k in range(BUDGET_CALM_REPLANS):
        _plan(h, out_of_budget=False)
        assert await h.loop.replan_once()
        if k < BUDGET_CALM_REPLANS - 1:
            assert h.loop.budget_ms() == budgets[-1]
    assert h.loop.budget_ms() < budgets[-1]
    assert [t for t in h.events() if "budget lowered" in t]


async def test_at_real_time_the_budget_is_already_the_most_a_replan_gets() -> None:
    h = _cruising(rate=1.0)
    assert h.loop.budget_ms() == DEFAULT_BUDGET_MS
    _plan(h, out_of_budget=True)
    await h.loop.replan_once()
    assert h.loop.budget_ms() == DEFAULT_BUDGET_MS and not [t for t in h.events() if "budget raised" in t]
