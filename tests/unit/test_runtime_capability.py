"""What the vehicle demonstrably flies: the verdict on its top speed from the command against the track."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from companion.planning.types import VehicleState
from companion.runtime.capability import (
    CRUISE_SPREAD,
    FLOOR_MPS,
    HOLD_OFF_S,
    LAG_MIN_M,
    PLAN_SHARE,
    SAMPLE_S,
    WINDOW_S,
    LagSample,
    SpeedVerdict,
    TopSpeedJudge,
    TopSpeedWatch,
    lag_sample,
)
from companion.runtime.phases import Phase


def _run(judge: TopSpeedJudge, samples: Iterator[LagSample]) -> list[tuple[float, SpeedVerdict]]:
    out = []
    for s in samples:
        v = judge.add(s)
        if v is not None:
            out.append((s.t_s, v))
    return out


def _saturated(cmd: float, top: float, *, t0: float = 0.0, lag0: float = 1.0, until: float = 30.0,
               noise: float = 0.0, seed: int = 1) -> Iterator[LagSample]:  # fmt: skip
    """A vehicle that flies ``top`` while ``cmd`` is asked: the lag grows by their difference every second."""
    rng = np.random.default_rng(seed)
    t = t0
    while t <= until:
        yield LagSample(t, cmd, top + noise * float(rng.normal()), lag0 + (cmd - top) * (t - t0)
                        + noise * float(rng.normal()))
        t += SAMPLE_S


def test_a_vehicle_that_cannot_reach_the_commanded_speed_shows_its_top_speed() -> None:
    verdicts = _run(TopSpeedJudge(), _saturated(9.6, 8.0, until=8.0, noise=0.05))
    assert verdicts, "a lag growing 1.6 m/s for 8 s went unnoticed"
    t, v = verdicts[0]
    # Not before a whole window, and not before the vehicle is clearly behind.
    assert t >= 0.9 * WINDOW_S and 1.0 + 1.6 * t >= LAG_MIN_M
    assert v.flown_mps == pytest.approx(8.0, abs=0.2) and v.commanded_mps == pytest.approx(9.6)
    assert v.lag_rate_mps == pytest.approx(1.6, abs=0.2)
    assert v.plan_mps == pytest.approx(PLAN_SHARE * v.flown_mps) and v.plan_mps < 8.0
    assert "at most 8.0 m/s where 9.6 m/s is asked" in v.describe()


def test_a_vehicle_that_keeps_up_is_never_judged() -> None:
    """A steady tracking error (the autopilot's own lag at speed) and noise: no verdict in a minute."""
    rng = np.random.default_rng(3)
    samples = (LagSample(0.2 * i, 9.6, 9.6 + 0.1 * float(rng.normal()), 1.5 + 0.3 * float(rng.normal()))
               for i in range(300))
    assert _run(TopSpeedJudge(), samples) == []


def test_an_offset_that_does_not_grow_is_no_evidence() -> None:
    """A vehicle 6 m behind (a gust, a guard stop) that flies the commanded speed: not a top speed."""
    samples = (LagSample(0.2 * i, 9.6, 9.55, 6.0) for i in range(100))
    assert _run(TopSpeedJudge(), samples) == []


def test_the_lag_of_an_acceleration_that_the_vehicle_then_wins_back_is_no_evidence() -> None:
    """The lag peaks while the command accelerates and shrinks once it cruises: no verdict."""
    def samples() -> Iterator[LagSample]:
        for i in range(150):
            t = 0.2 * i
            cmd = min(2.0 * t, 10.0)  # 2 m/s² up to 10 m/s
            # Up to 3.4 m behind (more than any flight in the closed-loop tables), won back after 10 s.
            lag = 3.4 * np.sin(np.pi * min(t, 10.0) / 10.0)
            rate = 0.34 * np.pi * np.cos(np.pi * t / 10.0) if t < 10.0 else 0.0
            yield LagSample(t, cmd, max(cmd - rate, 0.0), float(lag))
    assert _run(TopSpeedJudge(), samples()) == []


def test_a_verdict_empties_the_window_and_a_telemetry_gap_is_no_evidence() -> None:
    judge = TopSpeedJudge()
    verdicts = _run(judge, _saturated(9.6, 8.0, until=30.0))
    times = [t for t, _ in verdicts]
    assert len(times) >= 2 and all(b - a >= 0.9 * WINDOW_S for a, b in itertools.pairwise(times))
    # Two samples a window apart span it but show nothing in between: no verdict from them.
    gap = TopSpeedJudge()
    assert gap.add(LagSample(0.0, 9.6, 8.0, 4.0)) is None
    assert gap.add(LagSample(0.1, 9.6, 8.0, 4.2)) is None
    assert gap.add(LagSample(WINDOW_S, 9.6, 8.0, 12.0)) is not None  # three samples, spanning it: judged
    again = TopSpeedJudge()
    assert again.add(LagSample(1.0, 9.6, 8.0, 4.0)) is None
    assert again.add(LagSample(1.0, 9.6, 8.0, 4.0)) is None  # the same measurement twice counts once
    assert len(again._window) == 1


def test_the_plan_never_goes_below_the_floor() -> None:
    v = SpeedVerdict(flown_mps=0.5, commanded_mps=5.0, lag_m=10.0, lag_rate_mps=4.5, window_s=4.0)
    assert v.plan_mps == FLOOR_MPS


def test_the_lag_is_measured_along_the_commanded_direction() -> None:
    behind = lag_sample(0.0, np.array([0.0, 0.0, 30.0]), np.array([8.0, 0.0, 0.0]),
                        np.array([5.0, 2.0, 30.0]), np.array([10.0, 0.0, 0.0]))
    assert behind.lag_m == pytest.approx(5.0) and behind.commanded_mps == 10.0 and behind.flown_mps == 8.0
    ahead = lag_sample(0.0, np.array([5.0, 0.0, 30.0]), np.zeros(3), np.array([0.0, 0.0, 30.0]),
                       np.array([0.0, -3.0, 0.0]))
    assert ahead.lag_m == pytest.approx(0.0)  # beside the commanded direction: no lag along it
    hover = lag_sample(0.0, np.zeros(3), np.zeros(3), np.array([3.0, 0.0, 0.0]), np.zeros(3))
    assert hover.lag_m == 0.0 and hover.commanded_mps == 0.0


@dataclass
class _Flight:
    """The watch's peers, in memory: a command flying +x at ``cmd`` m/s, a vehicle flying ``top``."""

    cmd: float = 9.6
    top: float = 8.0
    t: float = 0.0
    phase: Phase = Phase.TRANSIT
    in_control: bool = True
    enabled: bool = True
    verdicts: list[SpeedVerdict] = field(default_factory=list)

    def at(self, t_s: float) -> tuple[Any, Any, Any]:
        return (self.cmd * t_s, 0.0, 30.0), (self.cmd, 0.0, 0.0), (0.0, 0.0, 0.0)

    @property
    def source(self) -> _Flight:
        return self

    @property
    def near_ground_ok(self) -> bool:
        return False

    def measured_state(self) -> VehicleState:
        return VehicleState(t_s=self.t + 0.02, p=np.array([self.top * self.t, 0.0, 30.0]),
                            v=np.array([self.top, 0.0, 0.0]), a=np.zeros(3))

    def latest(self, name: str) -> Any:
        return SimpleNamespace(time_boot_ms=round(self.t * 1000))


def _watch(f: _Flight) -> TopSpeedWatch:
    clock = SimpleNamespace(now=lambda: f.t, wall_s=lambda s: s)
    return TopSpeedWatch(clock=clock, control=f, view=f, stream=f, on_verdict=f.verdicts.append)  # type: ignore[arg-type]


def test_the_watch_judges_only_the_mission_flown_on_our_setpoints() -> None:
    f = _Flight()
    w = _watch(f)
    at: list[float] = []
    for i in range(50):
        f.t = 1.0 + SAMPLE_S * i
        f.phase = Phase.HOLD if i == 15 else Phase.TRANSIT  # one hold: the evidence before it is dropped
        w.sample()
        if len(f.verdicts) > len(at):
            at.append(f.t)
    assert len(f.verdicts) == 1 and f.verdicts[0].flown_mps == pytest.approx(8.0)
    assert at[0] >= 1.0 + SAMPLE_S * 16 + 0.9 * WINDOW_S - 1e-9  # a whole window after the hold
    # After a verdict the lowered plans fly first: nothing is judged for HOLD_OFF_S, then a whole window.
    for i in range(50, 200):
        f.t = 1.0 + SAMPLE_S * i
        w.sample()
        if len(f.verdicts) > len(at):
            at.append(f.t)
    assert len(at) >= 2 and at[1] - at[0] >= HOLD_OFF_S + 0.9 * WINDOW_S - 1e-9
    # Not ours (a pilot took over), or the climb: nothing is judged however far behind.
    for phase, ours in ((Phase.TRANSIT, False), (Phase.TAKEOFF, True), (Phase.LAND, True)):
        g = _Flight(phase=phase, in_control=ours)
        wg = _watch(g)
        for i in range(100):
            g.t = 1.0 + SAMPLE_S * i
            wg.sample()
        assert g.verdicts == [], phase


def test_a_verdict_waits_for_the_command_to_cruise() -> None:
    """A command still accelerating (8 to 10 m/s over 4 s) is not judged, however far behind the vehicle falls;
    once the window's command spreads by at most CRUISE_SPREAD of its median, it is."""
    def samples() -> Iterator[LagSample]:
        for i in range(60):
            t = 0.2 * i
            yield LagSample(t, 8.0 + 0.5 * min(t, 4.0), 7.0, 1.0 + 1.5 * t)
    verdicts = _run(TopSpeedJudge(), samples())
    assert verdicts
    first_t, v = verdicts[0]
    assert first_t >= 4.0 + (2.0 - CRUISE_SPREAD * 10.0) / 0.5 - 1e-9  # 10 - cmd(t - 4) <= 15 % of 10
    assert v.flown_mps == pytest.approx(7.0)
