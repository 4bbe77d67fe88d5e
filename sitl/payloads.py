"""The two payloads as message sources: data radio (SENSOR_LINK) and bearing sensor (JAMMER_BEARING).

Both the full SITL and the payloads-only mode drive a :class:`Payloads` with the
vehicle's true mission-frame position and the simulated time; it returns the
messages that are due. Component ids: the first direction finder 158
(MAV_COMP_ID_PERIPHERAL), the data radio 159, further direction finders (``sim.payloads[k]``,
k >= 1) MAV_COMP_ID_USER1 + k - 1 (25, 26, ...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sitl.bearing import DirectionFinder
from sitl.jammers import JammerTruth
from sitl.radio import LinkSample, RadioModel
from uavdc.dialect import uavdc as mavlink
from uavdc.mission import Mission, Payload

__all__ = ["BEARING_COMPONENT", "RADIO_COMPONENT", "Outgoing", "Payloads", "bearing_component"]

BEARING_COMPONENT = mavlink.MAV_COMP_ID_PERIPHERAL  # 158
RADIO_COMPONENT = 159
DEFAULT_LINK_HZ = 10.0
MIN_RADIO_HZ = 10.0


def bearing_component(k: int) -> int:
    """The MAVLink component id of direction finder ``k`` (``sim.payloads[k]``)."""
    return BEARING_COMPONENT if k == 0 else mavlink.MAV_COMP_ID_USER1 + k - 1


@dataclass(frozen=True, slots=True)
class Outgoing:
    """A message and the component that sends it."""

    component: int
    msg: mavlink.MAVLink_message


class Payloads:
    """Radio + bearing sensor of one mission; ``due(t, p)`` returns the messages to send now."""

    def __init__(self, mission: Mission, radio_rng: np.random.Generator, bearing_rng: np.random.Generator, *,
                 exact_bearings: bool = False) -> None:  # fmt: skip
        self.mission = mission
        self.radio = RadioModel(mission, radio_rng)
        self.jammers = JammerTruth(mission)
        sim = mission.sim
        self.bearing_hz = sim.bearing_hz if sim is not None else 5.0
        noise = sim.bearing_noise_deg if sim is not None else 2.0
        specs = list(sim.payloads) if sim is not None else [Payload()]
        if exact_bearings:
            specs = [spec.model_copy(update={"readings": "exact"}) for spec in specs]
        # One generator per payload, spawned in mission order: adding a payload leaves the others' draws alone.
        rngs = bearing_rng.spawn(len(specs))
        self.finders = [DirectionFinder(spec, self.radio.channel, self.radio.k_linear, noise, rng)
                        for spec, rng in zip(specs, rngs, strict=True)]  # fmt: skip
        self._bearing_hz_of = [spec.rate_hz for spec in specs]  # None: follows bearing_hz
        self.link_hz = DEFAULT_LINK_HZ
        self._next_link_t = 0.0
        self._next_radio_t = 0.0
        self._next_bearing_t = [0.0] * len(specs)
        self._last_link_t: float | None = None
        self.last_links: list[LinkSample] = []

    @property
    def components(self) -> tuple[int, ...]:
        """Every payload component: the direction finders, then the data radio."""
        return (*(bearing_component(k) for k in range(len(self.finders))), RADIO_COMPONENT)

    @property
    def fastest_bearing_hz(self) -> float:
        """The highest JAMMER_BEARING rate of any direction finder."""
        return max((hz or self.bearing_hz) for hz in self._bearing_hz_of)

    def heartbeats(self) -> list[Outgoing]:
        """One HEARTBEAT from every payload component (each is a device on the vehicle's bus)."""
        return [Outgoing(c, payload_heartbeat()) for c in self.components]

    def set_link_hz(self, hz: float) -> None:
        self.link_hz = hz
        self._next_radio_t = min(self._next_radio_t, self._next_link_t)

    def set_bearing_hz(self, hz: float) -> None:
        """SET_MESSAGE_INTERVAL of JAMMER_BEARING: every direction finder streams at ``hz`` from now on."""
        self.bearing_hz = hz
        self._bearing_hz_of = [None] * len(self.finders)

    def due(self, t_s: float, p_xyh: ArrayLike, *, time_usec: int | None = None) -> list[Outgoing]:
        """Messages due at payload time ``t_s`` (jammer motion time); stamped ``time_usec`` (default t_s)."""
        out: list[Outgoing] = []
        usec = int(t_s * 1e6) if time_usec is None else time_usec
        if self.radio.n_sensors and t_s + 1e-9 >= self._next_radio_t:
            # The radio integrates bits at >= MIN_RADIO_HZ even when SENSOR_LINK is slow or switched off.
            dt = 0.0 if self._last_link_t is None else t_s - self._last_link_t
            self._last_link_t = t_s
            self.last_links = self.radio.sample(p_xyh, self.jammers.position_xyh(t_s), dt)
            self._next_radio_t = _next(self._next_radio_t, 1.0 / max(self.link_hz, MIN_RADIO_HZ), t_s)
            if self.link_hz > 0 and t_s + 1e-9 >= self._next_link_t:
                for s in self.last_links:
                    sinr_db = s.sinr_db if math.isfinite(s.sinr_db) else -200.0
                    msg = mavlink.MAVLink_sensor_link_message(
                        usec, s.sensor_id, sinr_db, s.rate_bps, s.bits_received, s.bits_required
                    )
                    out.append(Outgoing(RADIO_COMPONENT, msg))
                self._next_link_t = _next(self._next_link_t, 1.0 / self.link_hz, t_s)
        if not self.jammers.n_jammers:
            return out
        jam: np.ndarray | None = None
        for k, finder in enumerate(self.finders):
            hz = self._bearing_hz_of[k] or self.bearing_hz
            if hz <= 0 or t_s + 1e-9 < self._next_bearing_t[k]:
                continue
            jam = self.jammers.position_xyh(t_s) if jam is None else jam
            for b in finder.measure(p_xyh, jam):
                msg = mavlink.MAVLink_jammer_bearing_message(
                    usec, b.jammer_id, b.bearing_deg, b.elevation_deg, b.stddev_deg, b.power_dbm
                )
                out.append(Outgoing(bearing_component(k), msg))
            self._next_bearing_t[k] = _next(self._next_bearing_t[k], 1.0 / hz, t_s)
        return out


def _next(due_t: float, period_s: float, now_s: float) -> float:
    """Next due time of a periodic stream; skips missed slots instead of bursting."""
    nxt = due_t + period_s
    if nxt <= now_s:
        nxt = now_s + period_s
    return nxt


def payload_heartbeat() -> mavlink.MAVLink_heartbeat_message:
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
    )
