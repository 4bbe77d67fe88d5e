"""GroundLink against an in-memory session: status rate, bounded outbox, reconnect, misuse."""

from __future__ import annotations

import asyncio
import itertools
import json
import random
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import pytest

from companion.ground.backoff import Backoff
from companion.ground.client import Incoming
from companion.ground.core import StatusSnapshot
from companion.ground.link import GroundLink, LinkState
from companion.ground.payloads import Command
from companion.ground.settings import MqttSettings
from companion.ground.watch import render_message
from uavdc.errors import GroundLinkError, UsageError
from uavdc.mission import Mission

SETTINGS = MqttSettings(host="127.0.0.1", port=1, vehicle="1")
pytestmark = pytest.mark.timeout(30)


class Core:
    def __init__(self) -> None:
        self.calls = 0

    def status(self) -> StatusSnapshot:
        self.calls += 1
        return StatusSnapshot(phase="IDLE", t_s=float(self.calls))

    def offer_mission(self, mission: Mission) -> str | None:
        return None

    def command(self, command: Command) -> str | None:
        return None


class FakeClock:
    """A clock that only moves when the link sleeps: the schedule is exact and independent of the machine."""

    def __init__(self) -> None:
        self.now_s = 100.0
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now_s

    async def sleep(self, delay_s: float) -> None:
        self.sleeps.append(delay_s)
        self.now_s += delay_s
        await asyncio.sleep(0)


class Session:
    def __init__(self) -> None:
        self.published: list[tuple[str, bytes, int, bool]] = []
        self.subscribed: list[str] = []
        self.inbox: asyncio.Queue[Incoming | Exception] = asyncio.Queue()

    async def subscribe(self, topic: str, *, qos: int = 1) -> None:
        self.subscribed.append(topic)

    async def publish(self, topic: str, payload: bytes, *, qos: int = 0, retain: bool = False) -> None:
        self.published.append((topic, payload, qos, retain))
        await asyncio.sleep(0)

    async def messages(self) -> AsyncIterator[Incoming]:
        while True:
            item = await self.inbox.get()
            if isinstance(item, Exception):
                raise item
            yield item

    def on(self, topic: str) -> list[dict[str, object]]:
        return [json.loads(p) for t, p, _, _ in self.published if t == topic]


class Broker:
    """Session factory: refuses the first ``refuse`` connections, then hands out fresh sessions."""

    def __init__(self, refuse: int = 0) -> None:
        self.refuse = refuse
        self.sessions: list[Session] = []
        self.wills: list[tuple[str, bytes] | None] = []

    @asynccontextmanager
    async def __call__(self, settings: MqttSettings, *, client_id: str,
                       will: tuple[str, bytes] | None = None) -> AsyncIterator[Session]:
        self.wills.append(will)
        if self.refuse > 0:
            self.refuse -= 1
            raise GroundLinkError("broker mqtt://127.0.0.1:1: [Errno 111] Connection refused")
        s = Session()
        self.sessions.append(s)
        yield s


async def until(predicate: object, limit: int = 100_000) -> None:
    for _ in range(limit):
        if predicate():  # type: ignore[operator]
            return
        await asyncio.sleep(0)
    raise AssertionError("condition not reached")


async def test_status_is_published_retained_at_the_configured_rate() -> None:
    clock, broker = FakeClock(), Broker()
    link = GroundLink(SETTINGS, Core(), status_hz=2.0, clock=clock, sleep=clock.sleep, session_factory=broker)
    async with link:
        await link.wait_connected()
        await until(lambda: len(broker.sessions[0].on("uavdc/1/status")) >= 10)
    session = broker.sessions[0]
    statuses = session.on("uavdc/1/status")
    sent = [s["sent_s"] for s in statuses[:10]]
    assert all(isinstance(t, float) for t in sent)
    assert [round(b - a, 6) for a, b in itertools.pairwise(sent)] == [0.5] * 9  # type: ignore[operator]
    assert [s["seq"] for s in statuses[:10]] == list(range(1, 11))
    assert all(r for t, _, _, r in session.published if t == "uavdc/1/status")  # retained
    assert session.subscribed == ["uavdc/1/mission", "uavdc/1/command"]
    assert session.on("uavdc/1/online")[0] == {"online": True}
    assert session.on("uavdc/1/online")[-1] == {"online": False}
    assert broker.wills[0] == ("uavdc/1/online", b'{"online": false}')


async def test_events_wait_in_a_bounded_buffer_while_the_broker_is_away() -> None:
    clock, broker = FakeClock(), Broker(refuse=3)
    link = GroundLink(SETTINGS, Core(), clock=clock, sleep=clock.sleep, session_factory=broker, outbox_size=8,
                      backoff=Backoff(rng=random.Random(5)))
    for k in range(20):
        link.publish_event(f"event {k}")  # not even entered: must not block or raise
    assert link.stats.dropped == 12
    async with link:
        await link.wait_connected()
        await until(lambda: len(broker.sessions[0].on("uavdc/1/events")) >= 9)
    events = broker.sessions[0].on("uavdc/1/events")
    assert events[0]["kind"] == "link" and events[0]["text"] == "12 events dropped while the broker was unreachable"
    assert [e["text"] for e in events[1:]] == [f"event {k}" for k in range(12, 20)]  # oldest dropped, order kept
    assert link.stats.connections == 1 and "Connection refused" in (link.stats.last_error or "")
    backoffs = clock.sleeps[:3]
    assert backoffs[0] <= 0.2 and all(d <= 2.0 for d in backoffs)


async def test_reconnects_after_the_session_fails_and_says_so() -> None:
    clock, broker = FakeClock(), Broker()
    link = GroundLink(SETTINGS, Core(), clock=clock, sleep=clock.sleep, session_factory=broker)
    async with link:
        await link.wait_connected()
        broker.sessions[0].inbox.put_nowait(GroundLinkError("broker mqtt://127.0.0.1:1: Disconnected"))
        await asyncio.wait_for(link.wait_connected(2), 5)
        assert link.state is LinkState.CONNECTED
        await until(lambda: len(broker.sessions[1].on("uavdc/1/events")) >= 1)
        second = broker.sessions[1]
        second.inbox.put_nowait(Incoming("uavdc/1/command", b'{"command": "land"}', retain=False))
        await until(lambda: len(second.on("uavdc/1/events")) >= 2)
    texts = [e["text"] for e in second.on("uavdc/1/events")]
    assert texts[0].startswith("ground link reconnected (was: broker mqtt://127.0.0.1:1: Disconnected)")
    assert "command land accepted" in texts
    assert link.state is LinkState.CLOSED and link.stats.received == 1


async def test_misuse_is_reported() -> None:
    with pytest.raises(UsageError, match="vehicle id"):
        GroundLink(MqttSettings(host="h", port=1), Core())
    with pytest.raises(UsageError, match="status rate"):
        GroundLink(SETTINGS, Core(), status_hz=0)
    broker = Broker()
    link = GroundLink(SETTINGS, Core(), session_factory=broker)
    async with link:
        with pytest.raises(GroundLinkError, match="entered twice"):
            await link.__aenter__()
    with pytest.raises(GroundLinkError, match="closed"):
        await link.wait_connected(5)


def test_watch_renders_each_message_kind() -> None:
    status = json.dumps({"seq": 7, "phase": "COLLECT", "t_s": 3.0, "position_m": [1.0, 2.0, 30.0],
                         "sensors": [{"id": "sn1", "bits_collected": 1500, "bits_required": 200000}],
                         "jammers": [{"id": "j1", "position_m": [300.0, 150.0]}], "solve_ms": 4.2}).encode()
    assert render_message("uavdc/1/status", status) == (
        "[1] status #7 COLLECT | t=3.0s | pos=(1.0, 2.0, 30.0) | sn1 1.5/200.0 kbit | j1≈(300, 150) | solve 4.2 ms")
    assert render_message("uavdc/1/events", b'{"kind": "failsafe", "text": "holding"}') == (
        "[1] event failsafe: holding")
    assert render_message("uavdc/1/mission/ack", b'{"accepted": false, "name": "m", "errors": ["a: b"]}') == (
        "[1] mission 'm' refused: a: b")
    assert render_message("uavdc/1/online", b'{"online": false}') == "[1] offline"
    assert render_message("uavdc/1/status", b"\x00junk") == "[1] status: unreadable payload (5 bytes)"


async def test_a_failing_status_does_not_end_the_link(caplog: pytest.LogCaptureFixture) -> None:
    class Flaky(Core):
        def status(self) -> StatusSnapshot:
            self.calls += 1
            if self.calls <= 5:
                raise RuntimeError("estimator not ready")
            return StatusSnapshot(phase="IDLE")

    clock, broker = FakeClock(), Broker()
    core = Flaky()
    async with GroundLink(SETTINGS, core, clock=clock, sleep=clock.sleep, session_factory=broker) as link:
        await link.wait_connected()
        await until(lambda: len(broker.sessions[0].on("uavdc/1/status")) >= 2)
        assert link.state is LinkState.CONNECTED
        broker.sessions[0].inbox.put_nowait(Incoming("uavdc/1/command", b'{"command": "abort"}', retain=False))
        await until(lambda: len(broker.sessions[0].on("uavdc/1/events")) >= 1)
    assert broker.sessions[0].on("uavdc/1/status")[0]["seq"] == 1
    assert caplog.text.count("status() failed") == 1  # logged once, not at the status rate
    assert broker.sessions[0].on("uavdc/1/events")[0]["text"] == "command abort accepted"


class _FailingClose(Broker):
    """A session whose closing raises the client's error (aiomqtt's disconnect failing while cancelled)."""

    @asynccontextmanager
    async def __call__(self, settings: MqttSettings, *, client_id: str,
                       will: tuple[str, bytes] | None = None) -> AsyncIterator[Session]:
        async with super().__call__(settings, client_id=client_id, will=will) as s:
            try:
                yield s
            finally:
                raise GroundLinkError("broker mqtt://127.0.0.1:1: Operation timed out")


async def test_closing_ends_the_link_even_if_the_session_fails_while_it_closes() -> None:
    # Found in `companion run --mqtt`: on Ctrl-C the session's own error replaced the cancellation, the
    # link took it for an outage and reconnected for ever, and the process never exited.
    clock, broker = FakeClock(), _FailingClose()
    link = GroundLink(SETTINGS, Core(), clock=clock, sleep=clock.sleep, session_factory=broker)
    async with link:
        await link.wait_connected()
    assert link.state is LinkState.CLOSED
    assert len(broker.sessions) == 1  # no new connection after the close
