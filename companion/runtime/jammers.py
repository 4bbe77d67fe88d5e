"""The jammers as the companion sees them: JAMMER_BEARING into the tracker, estimates out to the planner."""

from __future__ import annotations

import asyncio
import dataclasses
from collections.abc import Callable
from statistics import NormalDist
from typing import Any

import numpy as np

from companion.estimation.tracker import JammerTracker, source_of
from companion.link.connection import MavConnection
from companion.planning.types import JammerEstimate, VehicleState
from companion.runtime.telemetry_view import TelemetryView
from uavdc.errors import LinkLost
from uavdc.mission import Mission

__all__ = ["BEARING_STAMP_TRUST_S", "PLAN_SIGMA", "JammerService", "margin_sigmas"]

BEARING_STAMP_TRUST_S = 2.0  # vehicle s: a bearing stamp further from now is not on the vehicle clock
# Corridors are cut against the jammer estimate inflated by this many position standard deviations
# (unless the mission's planner.corridor_confidence asks for a chance constraint).
PLAN_SIGMA = 1.0


def margin_sigmas(confidence: float | None) -> float:
    """Position σs the corridors keep from each jammer estimate: Φ⁻¹(p) for a chance p, else PLAN_SIGMA.

    A corridor point x is cut against the estimate μ inflated by r; the true jammer is closer to x
    than the corridor assumed only if its offset along x − μ exceeds r, which for a Gaussian estimate
    has probability 1 − Φ(r / σ) with σ ≤ the largest axis: r = Φ⁻¹(p) σ_max keeps it below 1 − p,
    per point and per jammer (1.645 σ for 95 %; the fixed 1 σ is 84 %).
    """
    return PLAN_SIGMA if confidence is None else NormalDist().inv_cdf(confidence)


class JammerService:
    """Bearings from ``link`` into a :class:`JammerTracker`, taken where the vehicle was (``view``)."""

    def __init__(self, mission: Mission, view: TelemetryView, clock: Callable[[], float]) -> None:
        self._mission = mission
        self._view = view
        self._clock = clock
        self.tracker = JammerTracker(mission)
        self._margin_sigmas = margin_sigmas(mission.planner.corridor_confidence)

    async def run(self, link: MavConnection, wall_s: Callable[[float], float]) -> None:
        """Follow JAMMER_BEARING on ``link``; ``wall_s`` turns vehicle seconds into wall seconds."""
        while True:
            try:
                async for rx in link.messages("JAMMER_BEARING"):
                    st = self._view.measured_state()
                    if st is not None:
                        t_s, p = self.bearing_time_and_place(rx, st)
                        self.tracker.update_bearing(t_s, rx.jammer_id, rx.bearing_deg, rx.stddev_deg, p,
                                                    elevation_deg=rx.elevation_deg, power_dbm=rx.power_dbm,
                                                    source=source_of(rx))  # fmt: skip
            except LinkLost:
                await asyncio.sleep(wall_s(0.5))

    def bearing_time_and_place(self, rx: Any, st: VehicleState) -> tuple[float, np.ndarray]:
        """When and where a bearing was taken: its own stamp and the vehicle's position then.

        The payload's ``time_usec`` is trusted only when it is on the vehicle clock (within
        BEARING_STAMP_TRUST_S of now, in vehicle seconds; a payload with its own clock is not);
        otherwise the receipt time and the latest position are used.
        """
        stamp = getattr(rx, "time_usec", None)
        if isinstance(stamp, int):
            t_b = stamp * 1e-6
            if abs(t_b - st.t_s) <= BEARING_STAMP_TRUST_S:
                p = self._view.track_history.at(t_b, max_gap_s=BEARING_STAMP_TRUST_S)
                if p is not None:
                    return t_b, p
        return st.t_s, st.p

    def planner_estimates(self, t_s: float) -> list[JammerEstimate]:
        """Tracker estimates with the corridor inflation the planner uses (:func:`margin_sigmas` of the position σ).

        The tracker's ``radius_m`` is 3σ. Jammers only limit the data rate, never safety (obstacles and
        limits do not depend on them), and a shortfall is made up by the next replans (the data still
        missing is measured), so corridors are cut against PLAN_SIGMA·σ: larger uncertainty still shrinks
        the corridor, but a 100 m 3σ disc does not make every SN near a jammer unservable.
        A jammer the tracker has no fix for yet (no prior, not yet triangulated) is left out: its
        "anywhere in the box" placeholder would make every SN unservable, while the data actually
        received (SENSOR_LINK) keeps the plan honest until a fix arrives.
        """
        if not self._mission.jammers:
            return []
        out: list[JammerEstimate] = self.tracker.known_estimates(t_s)
        sigmas = self._margin_sigmas
        return [dataclasses.replace(j, radius_m=j.radius_m * sigmas / 3.0) for j in out]

    def tracked_now(self) -> tuple[float, dict[int, list[float]]]:
        """The tracker's estimates now (not predicted to the plan's start): what the tracking error is judged on."""
        now = self._clock()
        if not self._mission.jammers:
            return now, {}
        return now, {j.index: np.round(j.position, 2).tolist() for j in self.tracker.known_estimates(now)}
