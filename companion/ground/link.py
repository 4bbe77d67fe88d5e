"""The companion side of the ground link: :class:`GroundLink`.

An async context manager owning one supervisor task. While connected it runs a
``TaskGroup``: *status* (the retained status at ``status_hz``) and *outbox*
(acks and events, QoS 1) as named tasks, and *receive* (mission and command
messages → :class:`~companion.ground.dispatch.Dispatcher`) in the group's body.
When the broker goes away the group ends with
:class:`~uavdc.errors.GroundLinkError` and the supervisor reconnects after a
jittered, capped backoff.

The flight never waits on the broker: :meth:`GroundLink.publish_event` only
appends to a bounded buffer (oldest dropped, drops counted and reported after
reconnecting), status is not buffered at all (the first one after reconnecting
carries the latest state), and the core's methods are called from the link's
own tasks.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import time
from collections import deque
from collections.abc import AsyncIterator, Awaitable, Callable
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol

from companion.ground.backoff import Backoff
from companion.ground.client import Incoming, open_session
from companion.ground.core import CompanionCore
from companion.ground.dispatch import Dispatcher, EventReply
from companion.ground.payloads import MissionAck, encode_event, encode_online, encode_status
from companion.ground.settings import MqttSettings
from companion.ground.topics import Topics
from uavdc.errors import GroundLinkError, UsageError

__all__ = ["GroundLink", "LinkState", "LinkStats", "Session", "SessionFactory"]

_log = logging.getLogger("companion.ground")

# How long closing may spend telling the ground we are going (pending events, then "offline").
_CLOSE_FLUSH_S = 2.0


class Session(Protocol):
    """What the link needs from a connected client (:class:`~companion.ground.client.MqttSession`)."""

    async def subscribe(self, topic: str, *, qos: int = 1) -> None: ...

    async def publish(self, topic: str, payload: bytes, *, qos: int = 0, retain: bool = False) -> None: ...

    def messages(self) -> AsyncIterator[Incoming]: ...


class SessionFactory(Protocol):
    def __call__(self, settings: MqttSettings, *, client_id: str,
                 will: tuple[str, bytes] | None = None) -> AbstractAsyncContextManager[Session]: ...


class LinkState(enum.Enum):
    NEW = "new"
    CONNECTING = "connecting"
    CONNECTED = "connected"
    WAITING = "waiting"  # backing off before the next attempt
    CLOSED = "closed"


@dataclass(frozen=True, slots=True)
class LinkStats:
    """Counters since the link was opened."""

    connections: int
    attempts: int
    received: int
    status_sent: int
    published: int
    dropped: int
    last_error: str | None


@dataclass(frozen=True, slots=True)
class _Out:
    topic: str
    payload: bytes
    qos: int


class GroundLink:
    """MQTT link of one vehicle to the ground (docs/ground-link.md). Use as ``async with GroundLink(...) as link:``.

    ``status_hz`` defaults to 2 Hz so the "≥ 1 Hz" of docs/ground-link.md holds for every interval, not just on
    average.
    ``clock``/``sleep`` drive the status schedule and event stamps (inject fakes in tests); ``backoff``
    carries the seeded RNG of the reconnect jitter; ``session_factory`` is the seam to the MQTT client.
    """

    def __init__(
        self,
        settings: MqttSettings,
        core: CompanionCore,
        *,
        status_hz: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        backoff: Backoff | None = None,
        outbox_size: int = 256,
        client_id: str | None = None,
        session_factory: SessionFactory = open_session,
    ) -> None:
        if settings.vehicle is None:
            raise UsageError("the ground link needs a vehicle id (--vehicle, default: the system id)")
        if not status_hz > 0:
            raise UsageError(f"status rate must be > 0 Hz, got {status_hz}")
        if outbox_size < 1:
            raise UsageError("outbox_size must be >= 1")
        self._settings = settings
        self._core = core
        self._topics = Topics(settings.vehicle)
        self._dispatcher = Dispatcher(self._topics, core)
        self._period_s = 1.0 / status_hz
        self._clock = clock
        self._sleep = sleep
        self._backoff = backoff or Backoff()
        self._client_id = client_id or f"uavdc-{settings.vehicle}"
        self._factory = session_factory
        self._outbox: deque[_Out] = deque(maxlen=outbox_size)
        self._wake = asyncio.Event()
        self._state = LinkState.NEW
        self._task: asyncio.Task[None] | None = None
        self._closing = False
        self._connected_event = asyncio.Event()
        self._connections = 0
        self._attempts = 0
        self._received = 0
        self._status_seq = 0
        self._status_failed = False
        self._event_seq = 0
        self._published = 0
        self._dropped = 0
        self._dropped_unreported = 0
        self._last_error: str | None = None

    # -- public -------------------------------------------------------------------------------------------

    @property
    def topics(self) -> Topics:
        return self._topics

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def stats(self) -> LinkStats:
        return LinkStats(connections=self._connections, attempts=self._attempts, received=self._received,
                         status_sent=self._status_seq, published=self._published, dropped=self._dropped,
                         last_error=self._last_error)

    def publish_event(self, text: str, *, kind: str = "runtime", phase: str | None = None) -> None:
        """Queue a human-readable event for the ``events`` topic. Never blocks, never raises on link trouble.

        Call it from the event loop's thread (e.g. as an ``EventLog`` listener).
        """
        self._enqueue(_Out(self._topics.events, self._event_payload(text, kind=kind, phase=phase), 1))

    async def wait_connected(self, count: int = 1) -> None:
        """Wait until the link has connected ``count`` times in total (1 = the first connection)."""
        while self._connections < count:
            if self._state is LinkState.CLOSED:
                raise GroundLinkError("ground link closed")
            await self._connected_event.wait()

    async def __aenter__(self) -> GroundLink:
        if self._state is not LinkState.NEW:
            raise GroundLinkError(f"GroundLink cannot be entered twice (state {self._state.value})")
        self._state = LinkState.CONNECTING
        self._task = asyncio.create_task(self._supervise(), name=f"ground-link:{self._topics.vehicle}")
        return self

    async def __aexit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                        tb: TracebackType | None) -> None:
        self._closing = True
        task = self._task
        if task is not None and not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        elif task is not None and not task.cancelled() and task.exception() is not None:
            _log.error("ground link supervisor ended: %s", task.exception())
        self._state = LinkState.CLOSED
        self._connected_event.set()

    # -- internals ----------------------------------------------------------------------------------------

    def _event_payload(self, text: str, *, kind: str, phase: str | None = None) -> bytes:
        self._event_seq += 1
        return encode_event(seq=self._event_seq, t_s=self._clock(), kind=kind, text=text, phase=phase)

    def _enqueue(self, item: _Out) -> None:
        if len(self._outbox) == self._outbox.maxlen:
            self._dropped += 1
            self._dropped_unreported += 1
        self._outbox.append(item)
        self._wake.set()

    async def _supervise(self) -> None:
        outage_logged = False
        while True:
            self._state = LinkState.CONNECTING
            self._attempts += 1
            try:
                will = (self._topics.online, encode_online(False))
                async with self._factory(self._settings, client_id=self._client_id, will=will) as session:
                    outage_logged = False
                    await self._serve(session)
            except GroundLinkError as exc:
                self._last_error = str(exc)
                if not outage_logged:
                    # One warning per outage; the retries themselves are debug noise.
                    _log.warning("ground link: %s; retrying", exc)
                    outage_logged = True
                else:
                    _log.debug("ground link: %s", exc)
            except Exception as exc:
                # A bug in the link must not end it for the rest of the flight; log it and start over.
                self._last_error = f"internal error: {exc!r}"
                _log.exception("ground link failed")
            if self._closing:
                # The link is closing: an error the session raised while it shut down (the MQTT client's
                # disconnect failing under the cancellation) replaced the CancelledError. Not an outage:
                # reconnecting would keep the link, and the process, alive for ever.
                raise asyncio.CancelledError
            self._state = LinkState.WAITING
            await self._sleep(self._backoff.next_delay_s())

    async def _serve(self, session: Session) -> None:
        await session.subscribe(self._topics.mission, qos=1)
        await session.subscribe(self._topics.command, qos=1)
        await session.publish(self._topics.online, encode_online(True), qos=1, retain=True)
        self._connections += 1
        self._state = LinkState.CONNECTED
        self._backoff.reset()
        self._connected_event.set()
        self._connected_event = asyncio.Event()
        _log.info("ground link connected to %s as vehicle %s", self._settings.url, self._topics.vehicle)
        notes = []
        if self._connections > 1:
            notes.append(f"ground link reconnected (was: {self._last_error})")
        if self._dropped_unreported:
            notes.append(f"{self._dropped_unreported} events dropped while the broker was unreachable")
        if notes:
            # Sent directly, ahead of the buffer: queued, it could push out one of the events it reports on.
            await session.publish(self._topics.events, self._event_payload("; ".join(notes), kind="link"), qos=1)
            self._published += 1
            self._dropped_unreported = 0
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._send_status(session), name="ground-link:status")
                tg.create_task(self._flush(session), name="ground-link:outbox")
                # Receive in the group's body, not as a third task: on Python 3.11 a task failing after
                # the body has finished leaks a cancel request on this task (fixed in 3.12), which would
                # then cancel the next connection attempt.
                await self._receive(session)
        except ExceptionGroup as eg:
            raise _single(eg) from None
        finally:
            if self._closing:
                await self._say_goodbye(session)

    async def _receive(self, session: Session) -> None:
        async for msg in session.messages():
            self._received += 1
            if msg.topic == self._topics.mission:
                # Validation of up to 1 MiB of JSON off the loop, which also streams the setpoints.
                decoded = await asyncio.to_thread(self._dispatcher.decode, msg)
            else:
                decoded = self._dispatcher.decode(msg)
            for reply in self._dispatcher.apply(decoded):
                if isinstance(reply, MissionAck):
                    self._enqueue(_Out(self._topics.mission_ack, reply.encode(), 1))
                elif isinstance(reply, EventReply):
                    self.publish_event(reply.text, kind=reply.kind)
        raise GroundLinkError("broker closed the message stream")

    async def _send_status(self, session: Session) -> None:
        next_s = self._clock()
        while True:
            try:
                snap = self._core.status()
            except Exception:
                # A broken status must not end the link (which also carries abort commands); log it once.
                if not self._status_failed:
                    _log.exception("status() failed; status messages paused until it works again")
                self._status_failed = True
            else:
                self._status_failed = False
                self._status_seq += 1
                payload = encode_status(snap, vehicle=self._topics.vehicle, seq=self._status_seq,
                                        sent_s=self._clock())
                await session.publish(self._topics.status, payload, qos=0, retain=True)
            next_s += self._period_s
            now_s = self._clock()
            if next_s < now_s:
                next_s = now_s  # fell behind (a stall): skip missed slots instead of a burst
            await self._sleep(next_s - now_s)

    async def _flush(self, session: Session) -> None:
        while True:
            while self._outbox:
                item = self._outbox[0]
                await session.publish(item.topic, item.payload, qos=item.qos)
                # The item may have been pushed out by an overflow meanwhile; only pop what we sent.
                if self._outbox and self._outbox[0] is item:
                    self._outbox.popleft()
                self._published += 1
            self._wake.clear()
            await self._wake.wait()

    async def _say_goodbye(self, session: Session) -> None:
        async def goodbye() -> None:
            while self._outbox:
                item = self._outbox.popleft()
                await session.publish(item.topic, item.payload, qos=item.qos)
                self._published += 1
            await session.publish(self._topics.online, encode_online(False), qos=1, retain=True)

        # wait_for, not asyncio.timeout: it runs the goodbye as a task of its own. This runs in the
        # closing task's ``finally``, whose cancel request is still counted, and the session's publish
        # re-raises a counted cancel (client._reraise_lost_cancel): in this task the goodbye would end
        # before its first message (the last events were lost that way).
        with contextlib.suppress(GroundLinkError, TimeoutError):
            await asyncio.wait_for(goodbye(), _CLOSE_FLUSH_S)


def _single(eg: BaseExceptionGroup[BaseException]) -> BaseException:
    """The first leaf of an exception group (the link's tasks fail one at a time)."""
    first: BaseException = eg
    while isinstance(first, BaseExceptionGroup):
        first = first.exceptions[0]
    return first
