"""The ground link against a real mosquitto: upload → ack → start → status, bad input, broker restart."""

from __future__ import annotations

import asyncio
import io
import json
import random
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import aiomqtt
import pytest
from ground_fake import FakeFlight, fly, reference_outcome
from mosquitto import Broker, broker  # noqa: F401  (fixture)

from companion.ground.backoff import Backoff
from companion.ground.client import open_session
from companion.ground.link import GroundLink, LinkState
from companion.ground.payloads import MAX_PAYLOAD_BYTES, Command
from companion.ground.settings import MqttSettings
from companion.ground.topics import Topics
from companion.ground.upload import upload
from companion.ground.watch import watch
from uavdc.errors import GroundLinkError
from uavdc.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "paper-dynamic-jamming.json"
INVALID = sorted((ROOT / "tests" / "data" / "invalid").glob("[0-9]*.json"))
VEHICLE = "v1"
TOPICS = Topics(VEHICLE)
STEPS = 40
pytestmark = pytest.mark.timeout(60)


def settings(b: Broker, vehicle: str | None = VEHICLE) -> MqttSettings:
    return MqttSettings.from_cli(b.url, vehicle=vehicle, env={})


class Observer:
    """A ground-side client collecting everything the companion publishes."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, dict[str, Any]]] = []
        self._arrived = asyncio.Event()

    def of(self, suffix: str) -> list[dict[str, Any]]:
        return [doc for topic, doc in self.messages if topic == f"{TOPICS.root}/{suffix}"]

    def events(self, kind: str) -> list[str]:
        return [e["text"] for e in self.of("events") if e["kind"] == kind]

    async def until(self, predicate: Any, timeout_s: float = 10.0) -> None:
        async with asyncio.timeout(timeout_s):
            while not predicate():
                self._arrived.clear()
                await self._arrived.wait()

    async def run(self, client: aiomqtt.Client) -> None:
        async for msg in client.messages:
            assert isinstance(msg.payload, bytes)
            self.messages.append((str(msg.topic), json.loads(msg.payload)))
            self._arrived.set()


@asynccontextmanager
async def observing(b: Broker, *, identifier: str | None = None, clean: bool = True) -> AsyncIterator[Observer]:
    obs = Observer()
    async with aiomqtt.Client(b.host, b.port, identifier=identifier, clean_session=clean) as client:
        for topic in (TOPICS.status, TOPICS.events, TOPICS.mission_ack, TOPICS.online):
            await client.subscribe(topic, qos=1)
        task = asyncio.create_task(obs.run(client))
        try:
            yield obs
        finally:
            task.cancel()


async def eventually(predicate: Any, timeout_s: float = 10.0) -> None:
    """Wait until ``predicate()`` holds; the state belongs to other tasks, so poll it."""
    async with asyncio.timeout(timeout_s):
        while not predicate():  # noqa: ASYNC110
            await asyncio.sleep(0.01)


async def send(b: Broker, topic: str, payloads: list[bytes]) -> None:
    async with asyncio.timeout(20), aiomqtt.Client(b.host, b.port) as client:
        for p in payloads:
            await client.publish(topic, p, qos=1)


async def test_upload_start_status_until_done(broker: Broker) -> None:  # noqa: F811
    link_box: list[GroundLink] = []
    flight = FakeFlight(steps=STEPS, emit=lambda text: link_box[0].publish_event(text, kind="phase"))
    async with observing(broker) as obs:
        async with GroundLink(settings(broker), flight, status_hz=20.0) as link:
            link_box.append(link)
            await asyncio.wait_for(link.wait_connected(), 10)
            code, ack = await upload(settings(broker), MISSION, timeout_s=10)
            assert (code, ack) == (0, {"accepted": True, "name": "paper-dynamic-jamming", "errors": []})
            assert flight.mission is not None and flight.mission.name == "paper-dynamic-jamming"

            flying = asyncio.create_task(fly(flight))
            await send(broker, TOPICS.command, [json.dumps({"command": "start"}).encode()])
            await obs.until(lambda: "command start accepted" in obs.events("command"))
            flight.allow_landing()
            await asyncio.wait_for(flying, 20)
            await obs.until(lambda: any(s["phase"] == "DONE" for s in obs.of("status")))
        await obs.until(lambda: obs.of("online")[-1] == {"online": False})  # said goodbye on close

    statuses = obs.of("status")
    seqs = [s["seq"] for s in statuses]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert {"IDLE", "COLLECT", "DONE"} <= {s["phase"] for s in statuses}
    last = statuses[-1]
    assert last["vehicle"] == VEHICLE and last["mission"] == "paper-dynamic-jamming"
    assert last["position_m"] == [10.0 * STEPS, 0.0, 0.0]
    mission = load_mission(MISSION)
    assert [(s["id"], s["bits_collected"], s["bits_required"]) for s in last["sensors"]] == [
        (s.id, 1000 * STEPS * (i + 1), s.data_bits) for i, s in enumerate(mission.sensors)]
    assert [j["id"] for j in last["jammers"]] == [j.id for j in mission.jammers]
    assert "phase DONE at step 40" in obs.events("phase")
    assert flight.outcome() == reference_outcome(mission, steps=STEPS)

    # status is retained: a ground station arriving late still gets the last one
    async with observing(broker) as late:
        await late.until(lambda: bool(late.of("status")))
        assert late.of("status")[0]["phase"] == "DONE"


def _bad_payloads() -> tuple[list[tuple[bytes, str]], list[tuple[bytes, str]]]:
    """At least 50 different bad messages (every invalid mission file of tests/data/invalid, then the rest):
    (payload, a word the reason must contain) for the mission and command topics."""
    valid = MISSION.read_bytes()
    doc = json.loads(valid)
    mission_bad: list[tuple[bytes, str]] = [(p.read_bytes(), ":") for p in INVALID]
    mission_bad += [
        (b"", "empty"),
        (b"\xff\xfe\x00garbage", "JSON"),
        (b"null", "object"),
        (b"[1, 2, 3]", "object"),
        (b"42", "object"),
        (b'"hello"', "object"),
        (b"{" + b" " * MAX_PAYLOAD_BYTES + b"}", "limit"),
        (valid, "flying"),
        (json.dumps({**doc, "format": "uavdc-mission/2"}).encode(), "format"),
        (valid.replace(b'"seed": 1', b'"seed": NaN') if b'"seed": 1' in valid else b'{"a": NaN}', "NaN"),
        (b"[" * 100 + b"]" * 100, "object"),
    ]
    command_bad: list[tuple[bytes, str]] = [
        (b"start", "not JSON"),
        (b"{}", "missing"),
        (b'{"command": "fly"}', "unknown command"),
        (b'{"command": 1}', "string"),
        (b'{"command": "START"}', "unknown command"),
        (b'{"command": "start", "extra": 1}', "unknown field"),
        (b"[]", "object"),
        (b"", "not JSON"),
        (b'{"command": null}', "missing"),
        (b'{"command": "start"}', "already flying"),
        (b'{"command": ["start"]}', "string"),
        (b'{"command": "' + b"x" * 2000 + b'"}', "limit"),
        (b"\x00\x01", "not JSON"),
        (b'{"command": "land "}', "unknown command"),
        (b'"start"', "object"),
        (b'{"cmd": "start"}', "unknown field"),
    ]
    return mission_bad, command_bad


async def test_fifty_bad_payloads_during_flight_change_nothing(broker: Broker) -> None:  # noqa: F811
    mission_bad, command_bad = _bad_payloads()
    assert len(mission_bad) + len(command_bad) >= 50
    assert len({p for p, _ in mission_bad}) == len(mission_bad)
    assert len({p for p, _ in command_bad}) == len(command_bad)
    mission = load_mission(MISSION)
    flight = FakeFlight(steps=STEPS)
    assert flight.offer_mission(mission) is None
    async with observing(broker) as obs, GroundLink(settings(broker), flight, status_hz=20.0) as link:
        await asyncio.wait_for(link.wait_connected(), 10)
        flying = asyncio.create_task(fly(flight))
        await send(broker, TOPICS.command, [b'{"command": "start"}'])
        await obs.until(lambda: "command start accepted" in obs.events("command"))
        assert flight.phase in {"TAKEOFF", "COLLECT"}

        await send(broker, TOPICS.mission, [p for p, _ in mission_bad])
        await send(broker, TOPICS.command, [p for p, _ in command_bad])
        await obs.until(lambda: len(obs.of("mission/ack")) >= len(mission_bad)
                        and len(obs.events("command")) >= 1 + len(command_bad))
        assert flight.phase == "COLLECT"  # still in the air for all of them
        flight.allow_landing()
        await asyncio.wait_for(flying, 20)

    acks = obs.of("mission/ack")
    assert len(acks) == len(mission_bad)
    for ack, (_, word) in zip(acks, mission_bad, strict=True):
        assert ack["accepted"] is False and ack["errors"], ack
        assert all(": " in e for e in ack["errors"]), ack  # every error is "path: reason"
        assert any(word in e for e in ack["errors"]), (word, ack)
    replies = obs.events("command")[1:]
    assert len(replies) == len(command_bad)
    for text, (_, word) in zip(replies, command_bad, strict=True):
        assert ("rejected" in text or "refused" in text) and word in text, (word, text)
    assert flight.missions_offered == 2  # the initial one, and the valid one refused while flying
    assert flight.outcome() == reference_outcome(mission, steps=STEPS)
    assert link.stats.received == 1 + len(mission_bad) + len(command_bad)


async def test_broker_restart_mid_flight(broker: Broker) -> None:  # noqa: F811
    mission = load_mission(MISSION)
    link_box: list[GroundLink] = []
    flight = FakeFlight(steps=STEPS, emit=lambda text: link_box[0].publish_event(text, kind="phase"))
    assert flight.offer_mission(mission) is None
    # A persistent session: the broker keeps what the companion sends while this observer is away.
    async with (observing(broker, identifier="restart-observer", clean=False) as obs,
                GroundLink(settings(broker), flight, status_hz=20.0) as link):
        link_box.append(link)
        await asyncio.wait_for(link.wait_connected(), 10)
        flying = asyncio.create_task(fly(flight))
        await send(broker, TOPICS.command, [b'{"command": "start"}'])
        await obs.until(lambda: "command start accepted" in obs.events("command"))
        broker.stop()
        await eventually(lambda: link.state is not LinkState.CONNECTED)
        # the flight goes on without the broker; its events wait in the bounded buffer
        steps_at_outage, attempts_at_outage = flight.step, link.stats.attempts
        await eventually(lambda: flight.step == STEPS)
        assert flight.step > steps_at_outage
        # stay down until the backoff has grown to its cap: the worst case for reconnecting
        await eventually(lambda: link.stats.attempts >= attempts_at_outage + 5)
        assert link.state is not LinkState.CONNECTED and link.stats.connections == 1
        broker.start()
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await asyncio.wait_for(link.wait_connected(2), 5.0)  # acceptance: reconnected within 5 s
        reconnect_s = loop.time() - t0
        flight.allow_landing()
        await asyncio.wait_for(flying, 20)
        sent = link.stats.status_sent
        await eventually(lambda: link.stats.status_sent >= sent + 2)  # one status at least after landing
    print(f"reconnected {reconnect_s:.2f} s after the broker restart")

    async with observing(broker, identifier="restart-observer", clean=False) as obs2:
        await obs2.until(lambda: any("phase DONE" in t for t in obs2.events("phase")))
        await obs2.until(lambda: bool(obs2.of("status")))
        assert obs2.of("status")[-1]["phase"] == "DONE"  # the status went on after the outage
    # Nothing the flight said was lost: what the observer did not see live, the broker kept for it.
    # QoS 1 is at-least-once, so an event in flight at the outage may arrive twice; seq tells.
    events = {e["seq"]: e for e in obs.of("events") + obs2.of("events")}
    assert sorted(events) == list(range(1, max(events) + 1))
    texts = [events[k]["text"] for k in sorted(events)]
    assert [t for t in texts if t.startswith("waypoint")] == [f"waypoint {k} reached" for k in range(10, STEPS + 1, 10)]
    assert any("reconnected" in t for t in texts)
    assert flight.outcome() == reference_outcome(mission, steps=STEPS)
    assert link.stats.connections == 2 and link.stats.dropped == 0


async def test_upload_refused_while_flying_exits_2(broker: Broker) -> None:  # noqa: F811
    mission = load_mission(MISSION)
    flight = FakeFlight(steps=STEPS)
    assert flight.offer_mission(mission) is None
    assert flight.command(Command.START) is None
    async with GroundLink(settings(broker), flight) as link:
        await asyncio.wait_for(link.wait_connected(), 10)
        code, ack = await upload(settings(broker), MISSION, timeout_s=10)
    assert code == 2 and ack["accepted"] is False and ack["name"] == mission.name
    assert any(e.startswith("mission: vehicle is flying") for e in ack["errors"]), ack
    assert flight.phase == "TAKEOFF" and flight.missions_offered == 2


async def test_upload_without_companion_times_out(broker: Broker) -> None:  # noqa: F811
    with pytest.raises(GroundLinkError, match="no ack from vehicle v1"):
        await upload(settings(broker), MISSION, timeout_s=0.3)


async def test_upload_to_unreachable_broker_fails(broker: Broker) -> None:  # noqa: F811
    broker.stop()
    with pytest.raises(GroundLinkError, match=r"broker mqtt://127\.0\.0\.1"):
        await upload(settings(broker), MISSION, timeout_s=1)


async def test_watch_prints_status_events_and_acks(broker: Broker) -> None:  # noqa: F811
    flight = FakeFlight(steps=STEPS)
    out = io.StringIO()
    async with GroundLink(settings(broker), flight, status_hz=20.0) as link:
        await asyncio.wait_for(link.wait_connected(), 10)
        watcher = asyncio.create_task(watch(settings(broker, vehicle=None), out=out, duration_s=30))
        async with open_session(settings(broker), client_id="probe") as probe:
            # wait until the watcher sees the retained status, i.e. it is subscribed
            await eventually(lambda: "status #" in out.getvalue())
            await probe.publish(TOPICS.command, b'{"command": "warp"}', qos=1)
            await probe.publish(TOPICS.mission, MISSION.read_bytes(), qos=1)
            await eventually(lambda: "accepted" in out.getvalue())
        watcher.cancel()
        with pytest.raises(asyncio.CancelledError):
            await watcher
    text = out.getvalue()
    assert "[v1] status #" in text and "IDLE" in text
    assert "[v1] event command: command rejected: unknown command 'warp'" in text
    assert "[v1] mission 'paper-dynamic-jamming' accepted" in text
    assert "[v1] online" in text


async def test_watch_survives_a_broker_restart(broker: Broker) -> None:  # noqa: F811
    out = io.StringIO()
    flight = FakeFlight(steps=STEPS)
    async with GroundLink(settings(broker), flight, status_hz=20.0) as link:
        await asyncio.wait_for(link.wait_connected(), 10)
        watcher = asyncio.create_task(watch(settings(broker), out=out, duration_s=30,
                                            backoff=Backoff(max_s=0.5, rng=random.Random(2))))
        await eventually(lambda: "status #" in out.getvalue())
        broker.stop()
        await eventually(lambda: "connection lost" in out.getvalue())
        broker.start()
        await eventually(lambda: "reconnected to mqtt://" in out.getvalue())
        await asyncio.wait_for(link.wait_connected(2), 5.0)
        mark = len(out.getvalue())
        await eventually(lambda: "status #" in out.getvalue()[mark:])  # the view is live again
        watcher.cancel()
        with pytest.raises(asyncio.CancelledError):
            await watcher
