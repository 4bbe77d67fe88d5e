"""The companion flying behind the ground link: a real mosquitto, the SITL in-process, real UDP.

Upload → ack → start → a SITL flight with status and events on MQTT; 50 bad payloads during a
flight; the broker stopped and restarted mid-flight. Flights are sped up (the SITL and the
companion share the factor) and use the shortest paper scenario.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import signal
import socket
import sys
import time
from collections import Counter
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import aiomqtt
import pytest
from mosquitto import Broker, broker  # noqa: F401  (fixture)
from test_ground_link import _bad_payloads

from companion.ground.link import GroundLink
from companion.ground.payloads import Command
from companion.ground.settings import MqttSettings
from companion.ground.topics import Topics
from companion.ground.upload import upload
from companion.runtime.config import RuntimeConfig
from companion.runtime.supervisor import FlightRecord, Supervisor, SupervisorState, ground_link_for
from sitl.server import Sitl
from uavdc.mission import Mission, load_mission

ROOT = Path(__file__).resolve().parents[2]
MISSION = ROOT / "missions" / "paper-no-jamming.json"
SPEEDUP = 5.0
VEHICLE = "v7"
TOPICS = Topics(VEHICLE)
AIRBORNE = {"TAKEOFF", "COLLECT", "TRANSIT"}
pytestmark = pytest.mark.timeout(120)


def _settings(b: Broker) -> MqttSettings:
    return MqttSettings.from_cli(b.url, vehicle=VEHICLE, env={})


class Observer:
    """A ground station: every status, event and ack of the vehicle, reconnecting (persistent session)
    when the broker goes away so nothing sent with QoS 1 is missed."""

    def __init__(self, b: Broker, identifier: str, topics: Topics = TOPICS) -> None:
        self.broker = b
        self.topics = topics
        self.identifier = identifier
        self.messages: list[tuple[str, dict[str, Any]]] = []
        self._arrived = asyncio.Event()
        self.subscribed = asyncio.Event()

    def of(self, suffix: str) -> list[dict[str, Any]]:
        return [doc for topic, doc in self.messages if topic == f"{self.topics.root}/{suffix}"]

    def airborne_status(self) -> list[dict[str, Any]]:
        return [s for s in self.of("status") if s["phase"] in AIRBORNE]

    async def until(self, predicate: Any, timeout_s: float = 60.0) -> None:
        async with asyncio.timeout(timeout_s):
            while not predicate():
                self._arrived.clear()
                await self._arrived.wait()

    async def run(self) -> None:
        while True:
            try:
                async with aiomqtt.Client(self.broker.host, self.broker.port, identifier=self.identifier,
                                          clean_session=False) as client:
                    t = self.topics
                    for topic in (t.status, t.events, t.mission_ack, t.online):
                        await client.subscribe(topic, qos=1)
                    self.subscribed.set()
                    async for msg in client.messages:
                        assert isinstance(msg.payload, bytes)
                        self.messages.append((str(msg.topic), json.loads(msg.payload)))
                        self._arrived.set()
            except aiomqtt.MqttError:
                await asyncio.sleep(0.2)


@asynccontextmanager
async def observing(b: Broker, identifier: str, topics: Topics = TOPICS) -> AsyncIterator[Observer]:
    obs = Observer(b, identifier, topics)
    task = asyncio.create_task(obs.run())
    try:
        await asyncio.wait_for(obs.subscribed.wait(), 10)  # subscribed before anything is sent
        yield obs
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


@asynccontextmanager
async def vehicle(b: Broker, tmp_path: Path, mission: Mission) -> AsyncIterator[tuple[Supervisor, GroundLink]]:
    """A SITL and a supervisor with its ground link (connected), as ``companion run --mqtt`` has them."""
    async with Sitl(mission, listen=("127.0.0.1", 0), speedup=SPEEDUP, autopilot="px4", seed=1) as sitl:
        config = RuntimeConfig(connect=(f"udpout:127.0.0.1:{sitl.port}",), out_dir=tmp_path / "record",
                               time_scale=SPEEDUP)
        supervisor = Supervisor(config)
        async with ground_link_for(_settings(b), supervisor) as link:
            await asyncio.wait_for(link.wait_connected(), 10)
            yield supervisor, link


async def publish(b: Broker, topic: str, payloads: list[bytes]) -> None:
    async with asyncio.timeout(20), aiomqtt.Client(b.host, b.port) as client:
        for p in payloads:
            await client.publish(topic, p, qos=1)


def command(name: str) -> bytes:
    return json.dumps({"command": name}).encode()


def assert_completed(record: FlightRecord, mission: Mission) -> None:
    out = record.outcome
    assert out.completed, (out.reason, [e.text for e in out.events][-10:])
    for s, sn in zip(out.sensors, mission.sensors, strict=True):
        assert s["bits_collected"] >= sn.data_bits, s


def assert_events_forwarded(obs: Observer, record: FlightRecord) -> None:
    """Every event of the companion reached the ground (QoS 1 may deliver one twice, never none)."""
    seen = Counter((e["kind"], e["text"]) for e in {e["seq"]: e for e in obs.of("events")}.values())
    wanted = Counter((e.kind, e.text) for e in record.outcome.events)
    assert not wanted - seen, wanted - seen


async def test_upload_start_fly_then_idle_again(broker: Broker, tmp_path: Path) -> None:  # noqa: F811
    mission = load_mission(MISSION)
    async with observing(broker, "ground-1") as obs, vehicle(broker, tmp_path, mission) as (sup, _link):
        await obs.until(lambda: bool(obs.of("status")), timeout_s=10)
        assert obs.of("status")[-1]["phase"] == "IDLE" and obs.of("status")[-1]["state"] == "idle"
        serving = asyncio.create_task(sup.serve())
        await obs.until(lambda: obs.of("status")[-1]["accepts_missions"] is True, timeout_s=10)
        assert sup.command(Command.START) == "no mission loaded"
        assert sup.command(Command.RTL) == "not flying (idle)" and sup.state is SupervisorState.IDLE
        code, ack = await upload(_settings(broker), MISSION, timeout_s=10)
        assert (code, ack) == (0, {"accepted": True, "name": mission.name, "errors": []})
        assert sup.state is SupervisorState.READY and sup.mission is not None
        await publish(broker, TOPICS.command, [command("start")])
        await obs.until(lambda: sup.last_flight is not None, timeout_s=90)
        record = sup.last_flight
        assert record is not None
        await obs.until(lambda: any("idle, ready for the next mission" in e["text"] for e in obs.of("events")))
        await obs.until(lambda: obs.of("status")[-1]["phase"] == "IDLE")

        # After the flight: idle, the mission spent, the next one accepted.
        assert sup.state is SupervisorState.IDLE and sup.mission is None
        assert "last one was flown" in (sup.command(Command.START) or "")
        code, ack = await upload(_settings(broker), MISSION, timeout_s=10)
        assert code == 0 and ack["accepted"] is True and sup.state is SupervisorState.READY
        assert not serving.done()
        serving.cancel()

    assert_completed(record, mission)
    assert record.out_dir is not None and (record.out_dir / "summary.json").is_file()
    assert json.loads((record.out_dir / "summary.json").read_text())["completed"] is True
    assert_events_forwarded(obs, record)
    assert any(e["text"] == "command start accepted" for e in obs.of("events"))

    flying = obs.airborne_status()
    assert len(flying) >= 10
    phases = {s["phase"] for s in flying}
    assert "TAKEOFF" in phases and phases & {"COLLECT", "TRANSIT"}, phases
    for s in flying:
        assert s["mission"] == mission.name and s["position_m"] is not None and len(s["position_m"]) == 3
        assert [x["id"] for x in s["sensors"]] == [sn.id for sn in mission.sensors]
        assert all(x["bits_required"] == sn.data_bits for x, sn in zip(s["sensors"], mission.sensors, strict=True))
    assert flying[-1]["position_m"][2] > 5.0  # airborne positions, not the ground placeholder
    # The bits the companion counted, as the ground sees them: never decreasing, all collected by the end.
    bits = [s["sensors"][0]["bits_collected"] for s in flying]
    assert bits == sorted(bits) and bits[-1] == int(record.outcome.sensors[0]["bits_collected"]), bits
    assert bits[-1] >= mission.sensors[0].data_bits
    last = obs.of("status")[-1]
    assert last["last_flight"] == {"number": 1, "mission": mission.name, "completed": True,
                                   "reason": record.outcome.reason, "phase": "DONE"}

    # ≥ 1 Hz: every interval between status messages in the air, by the link's (wall) clock, and on
    # average per vehicle second (the companion's clock runs SPEEDUP times faster).
    wall_gaps = [b["sent_s"] - a["sent_s"] for a, b in itertools.pairwise(flying)]
    assert max(wall_gaps) <= 1.0, max(wall_gaps)
    vehicle_s = flying[-1]["t_s"] - flying[0]["t_s"]
    assert vehicle_s > 0 and (len(flying) - 1) / vehicle_s >= 1.0


async def test_fifty_bad_payloads_during_a_real_flight(broker: Broker, tmp_path: Path) -> None:  # noqa: F811
    mission_bad, command_bad = _bad_payloads()
    n_bad = len(mission_bad) + len(command_bad)
    assert n_bad >= 50
    mission = load_mission(MISSION)
    async with observing(broker, "ground-2") as obs, vehicle(broker, tmp_path, mission) as (sup, link):
        flight = asyncio.create_task(sup.fly(mission))  # --mission with --mqtt: flies at once
        await obs.until(lambda: bool(obs.airborne_status()))
        received0 = link.stats.received
        await publish(broker, TOPICS.mission, [p for p, _ in mission_bad])
        await publish(broker, TOPICS.command, [p for p, _ in command_bad])
        replies = lambda: [e["text"] for e in obs.of("events") if e["kind"] == "command"]  # noqa: E731
        await obs.until(lambda: len(obs.of("mission/ack")) >= len(mission_bad)
                        and len(replies()) >= len(command_bad))
        assert not flight.done() and sup.state is SupervisorState.FLYING  # all answered in the air
        record = await asyncio.wait_for(flight, 90)
        # Started with its mission, the companion takes none from the ground, even after landing.
        assert "takes no missions" in (sup.offer_mission(mission) or "")
        assert "takes no missions" in (sup.command(Command.START) or "")

    assert link.stats.received - received0 == n_bad
    acks = obs.of("mission/ack")
    assert len(acks) == len(mission_bad)
    for ack, (_, word) in zip(acks, mission_bad, strict=True):
        assert ack["accepted"] is False and ack["errors"] and any(word in e for e in ack["errors"]), (word, ack)
    texts = replies()
    assert len(texts) == len(command_bad)
    for text, (_, word) in zip(texts, command_bad, strict=True):
        assert ("rejected" in text or "refused" in text) and word in text, (word, text)
    assert_completed(record, mission)
    assert record.outcome.reason == "mission complete"


async def test_broker_restart_mid_flight(broker: Broker, tmp_path: Path) -> None:  # noqa: F811
    mission = load_mission(MISSION)
    async with observing(broker, "ground-3") as obs, vehicle(broker, tmp_path, mission) as (sup, link):
        flight = asyncio.create_task(sup.fly(mission))
        await obs.until(lambda: bool(obs.airborne_status()))
        await asyncio.to_thread(broker.stop)
        await asyncio.sleep(1.5)  # the flight goes on without the broker
        assert not flight.done()
        await asyncio.to_thread(broker.start)
        t0 = time.monotonic()
        await asyncio.wait_for(link.wait_connected(2), 5.0)  # acceptance: reconnected within 5 s
        reconnect_s = time.monotonic() - t0
        assert not flight.done()  # still flying when the link came back
        record = await asyncio.wait_for(flight, 90)
        await obs.until(lambda: any("idle, ready for the next mission" in e["text"] for e in obs.of("events")))
    print(f"reconnected {reconnect_s:.2f} s after the broker restart")

    assert_completed(record, mission)
    assert link.stats.connections == 2 and link.stats.dropped == 0
    assert any("reconnected" in e["text"] for e in obs.of("events"))
    assert_events_forwarded(obs, record)  # including those sent while the broker was down


async def test_operator_commands_reach_the_flight(broker: Broker, tmp_path: Path) -> None:  # noqa: F811
    """abort (hold), then land, over MQTT during a real flight; rtl while landing is refused with the reason."""
    mission = load_mission(MISSION)
    async with observing(broker, "ground-7") as obs, vehicle(broker, tmp_path, mission) as (sup, _link):
        flight = asyncio.create_task(sup.fly(mission))
        await obs.until(lambda: any(s["phase"] in {"COLLECT", "TRANSIT"} for s in obs.of("status")))
        await publish(broker, TOPICS.command, [command("abort")])
        await obs.until(lambda: any(s["phase"] == "HOLD" for s in obs.of("status")))
        await publish(broker, TOPICS.command, [command("land"), command("rtl")])
        record = await asyncio.wait_for(flight, 60)
        await obs.until(lambda: any("idle, ready" in e["text"] for e in obs.of("events")))

    texts = [e["text"] for e in obs.of("events") if e["kind"] == "command"]
    assert texts[:2] == ["command abort accepted", "command land accepted"], texts
    assert texts[2].startswith("command rtl refused: already in LAND"), texts
    phases = [e.text for e in record.outcome.events if e.kind == "phase"]
    assert any("-> HOLD: operator abort" in t for t in phases) and any("-> LAND: operator land" in t for t in phases)
    assert not record.outcome.completed and record.outcome.phase == "DONE"


async def test_abort_before_takeoff_cancels_the_flight(broker: Broker, tmp_path: Path) -> None:  # noqa: F811
    """No autopilot answers: the flight waits in PREFLIGHT, where rtl is refused and abort cancels it."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a UDP port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    config = RuntimeConfig(connect=(f"udpout:127.0.0.1:{port}",), out_dir=tmp_path / "record",
                           ready_timeout_s=60.0)
    sup = Supervisor(config)
    async with observing(broker, "ground-4") as obs, ground_link_for(_settings(broker), sup) as link:
        await asyncio.wait_for(link.wait_connected(), 10)
        serving = asyncio.create_task(sup.serve(flights=1))
        code, _ = await upload(_settings(broker), MISSION, timeout_s=10)
        assert code == 0
        await publish(broker, TOPICS.command, [command("start")])
        await obs.until(lambda: any(s["phase"] == "PREFLIGHT" for s in obs.of("status")), timeout_s=20)
        await publish(broker, TOPICS.command, [command("rtl"), command("abort")])
        (record,) = await asyncio.wait_for(serving, 20)
        await obs.until(lambda: any("idle, ready" in e["text"] for e in obs.of("events")))

    texts = [e["text"] for e in obs.of("events")]
    assert any(t.startswith("command rtl refused: not airborne yet") for t in texts), texts
    assert "command abort accepted" in texts
    assert not record.outcome.completed and "before take-off" in record.outcome.reason
    assert sup.state is SupervisorState.IDLE and sup.mission is None


def _companion(*args: str) -> list[str]:
    return [sys.executable, "-m", "companion", *args]


async def test_cli_simulate_with_mqtt(broker: Broker, tmp_path: Path) -> None:  # noqa: F811
    """``companion simulate --mqtt``: the same flight and record as without, plus status and events;
    with MAVLink 2 signing on (the SITL then obeys only signed commands, so the flight proves it)."""
    out = tmp_path / "sim"
    key = tmp_path / "signing.key"
    key.write_text("ground-flight-test-passphrase\n")
    async with observing(broker, "ground-5") as obs:
        proc = await asyncio.create_subprocess_exec(
            *_companion("simulate", str(MISSION), "--out", str(out), "--speedup", str(SPEEDUP), "--quiet",
                        "--no-report", "--mqtt", broker.url, "--vehicle", VEHICLE, "--signing-key-file", str(key)),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        stdout, stderr = await asyncio.wait_for(proc.communicate(), 100)
        assert proc.returncode == 0, stderr.decode()[-3000:]
        await obs.until(lambda: any("idle, ready" in e["text"] for e in obs.of("events")))
    assert "paper-no-jamming: completed" in stdout.decode()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] is True and (out / "flight.tlog").is_file()
    texts = [e["text"] for e in obs.of("events")]
    # the companion's own events, from the state machine, reached the ground
    assert sum(1 for e in summary["events"] if e["text"] in texts) == len(summary["events"])
    assert {"TAKEOFF", "LAND"} <= {s["phase"] for s in obs.of("status")}


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM], ids=["sigint-inherited-ignored", "sigterm"])
async def test_cli_run_with_mqtt_waits_for_a_mission(broker: Broker, tmp_path: Path,  # noqa: F811
                                                     stop: signal.Signals) -> None:
    """``companion run --mqtt`` without ``--mission``: idle on the ground link (vehicle id = the system id),
    accepts a mission, ends cleanly on Ctrl-C or on a service manager's SIGTERM.

    Started with SIGINT ignored, as a shell starts a background job (and as it was under some CI runners):
    Python then leaves SIGINT ignored, and a companion relying on KeyboardInterrupt never stopped."""

    def background_job() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    async with observing(broker, "ground-6", Topics("3")) as obs:
        proc = await asyncio.create_subprocess_exec(
            *_companion("run", "--connect", "udpout:127.0.0.1:9", "--mqtt", broker.url, "--system", "3"),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, preexec_fn=background_job)
        try:
            await obs.until(lambda: any(s["state"] == "idle" for s in obs.of("status")), timeout_s=20)
            code, ack = await upload(MqttSettings.from_cli(broker.url, vehicle="3", env={}), MISSION, timeout_s=10)
            assert (code, ack["accepted"]) == (0, True)
            await obs.until(lambda: any(s["state"] == "ready" and s["mission"] == "paper-no-jamming"
                                        for s in obs.of("status")), timeout_s=10)
        finally:
            proc.send_signal(stop)
            try:
                _, stderr = await asyncio.wait_for(proc.communicate(), 20)
            except TimeoutError:
                proc.kill()  # a companion that did not stop must not outlive its test
                await proc.wait()
                raise
        await obs.until(lambda: obs.of("online")[-1] == {"online": False}, timeout_s=10)
    assert proc.returncode == 0, stderr.decode()[-3000:]
    assert "Traceback" not in stderr.decode()


async def test_a_flight_that_cannot_start_keeps_the_mission(broker: Broker, tmp_path: Path) -> None:  # noqa: F811
    """The autopilot link will not open (TCP refused): the ground hears why, the mission stays loaded."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # a TCP port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sup = Supervisor(RuntimeConfig(connect=(f"tcp:127.0.0.1:{port}",), out_dir=tmp_path / "record"))
    async with observing(broker, "ground-8") as obs, ground_link_for(_settings(broker), sup) as link:
        await asyncio.wait_for(link.wait_connected(), 10)
        serving = asyncio.create_task(sup.serve())
        code, _ = await upload(_settings(broker), MISSION, timeout_s=10)
        assert code == 0
        errors = lambda: [e["text"] for e in obs.of("events") if e["kind"] == "error"]  # noqa: E731
        for attempt in (1, 2):  # and again: the mission was kept for another start
            await publish(broker, TOPICS.command, [command("start")])
            await obs.until(lambda n=attempt: len(errors()) >= n, timeout_s=20)
            assert sup.state is SupervisorState.READY and sup.mission is not None
        assert not serving.done()
        serving.cancel()
    assert all("failed: cannot connect" in t for t in errors()) and len(errors()) == 2, errors()
    assert sup.last_flight is None
