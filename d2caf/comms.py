"""The CommunicationsManager (paper Fig. 3): data streams, frames, queues, codecs and subscribers.

A data stream is a transport plus the frame layer (a :class:`~d2caf.link.frames.FrameCodec`
bound to one message set) plus the outgoing queues. Incoming bytes become a frame, the frame
its messages, and each message goes to every subscriber of its key through the
:class:`~d2caf.codec.CodecRegistry`. Outgoing messages wait in the queues until the link lets the
stream send (its TDMA slot, no blackout, the air time of the last frame past); then the frame
builder fills one frame with the most valuable ones.

The manager is sans-I/O: :meth:`CommunicationsManager.step` takes the time and does the work the
time allows; the transports it is given are the only thing that touches a medium.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from d2caf.codec import CodecRegistry, Message
from d2caf.errors import EncodeError, FrameError, TransportError
from d2caf.link.frames import FrameCodec, ParsedFrame
from d2caf.link.queue import OutgoingQueues, Reason, Selection
from d2caf.transport import Transport

__all__ = [
    "FOREIGN_REASONS",
    "CommunicationsManager",
    "DataStream",
    "MinuteStats",
    "PeerStats",
    "StepReport",
    "StreamStats",
]

_MINUTES_KEPT = 120

FOREIGN_REASONS = frozenset({"crc"})
"""Refusals that mark a frame of another protocol on a shared medium rather than a bad d2caf
frame: the transports deliver whole frames (a modem checks its own CRC, IP links are reliable),
so a frame whose d2caf CRC does not match was not framed by d2caf (a CCL vehicle's, say). They
are counted (``frames_refused`` by reason and ``frames_foreign``), not reported as refusals."""


@dataclass
class MinuteStats:
    """Traffic of one stream in one minute (minute = floor(time / 60 s))."""

    frames_sent: int = 0
    bytes_sent: int = 0
    frames_received: int = 0
    bytes_received: int = 0


@dataclass
class PeerStats:
    """The frames of one source instance heard on one stream, and those of its never heard.

    ``frames_lost`` counts the gaps in the source's frame counters (every frame it built counts,
    whoever it was addressed to): a loss is seen once a later frame of the source arrives."""

    frames_heard: int = 0
    frames_lost: int = 0
    last_heard_s: float | None = None
    """When the last frame of the source arrived (the receiver's clock, seconds)."""
    last_counter: int | None = None
    """The highest frame counter heard from the source."""
    senders: set[int] = field(default_factory=set)
    """The ``sender`` ids its messages named: its vehicle, a gateway's detached vehicle."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames_heard": self.frames_heard,
            "frames_lost": self.frames_lost,
            "last_heard_s": self.last_heard_s,
            "last_counter": self.last_counter,
            "senders": sorted(self.senders),
        }


@dataclass
class StreamStats:
    """What one stream sent, received, refused and lost; totals and per minute."""

    frames_sent: int = 0
    bytes_sent: int = 0
    messages_sent: int = 0
    frames_received: int = 0
    bytes_received: int = 0
    messages_received: int = 0
    frames_refused: Counter[str] = field(default_factory=Counter)
    frames_lost: int = 0
    """Frames of peers never heard: gaps in their frame counters."""
    frames_foreign: int = 0
    """Frames of another protocol heard on the medium (refusals in :data:`FOREIGN_REASONS`)."""
    send_errors: int = 0
    subscriber_errors: int = 0
    """Exceptions raised by subscribers of the messages received (each also in the step report)."""
    peers: dict[int, PeerStats] = field(default_factory=dict)
    """Per source instance heard: its frames heard and lost, and when last heard."""
    minutes: dict[int, MinuteStats] = field(default_factory=dict)

    def minute(self, now_s: float) -> MinuteStats:
        index = int(now_s // 60)
        stats = self.minutes.get(index)
        if stats is None:
            stats = self.minutes[index] = MinuteStats()
            for old in [m for m in self.minutes if m <= index - _MINUTES_KEPT]:
                del self.minutes[old]
        return stats

    def bytes_sent_per_minute(self, now_s: float, window_min: int = 10) -> float:
        """Mean bytes sent per minute over the last ``window_min`` whole minutes before now."""
        current = int(now_s // 60)
        minutes = range(current - window_min, current)
        return sum(self.minutes.get(m, MinuteStats()).bytes_sent for m in minutes) / window_min

    def as_dict(self) -> dict[str, Any]:
        return {
            "frames_sent": self.frames_sent,
            "bytes_sent": self.bytes_sent,
            "messages_sent": self.messages_sent,
            "frames_received": self.frames_received,
            "bytes_received": self.bytes_received,
            "messages_received": self.messages_received,
            "frames_refused": dict(self.frames_refused),
            "frames_lost": self.frames_lost,
            "frames_foreign": self.frames_foreign,
            "send_errors": self.send_errors,
            "subscriber_errors": self.subscriber_errors,
            "peers": {str(source): peer.as_dict() for source, peer in sorted(self.peers.items())},
            "per_minute": {str(m): vars(s) for m, s in sorted(self.minutes.items())},
        }


@dataclass
class StepReport:
    """What one :meth:`CommunicationsManager.step` did."""

    received: list[tuple[str, int, str, Message]] = field(default_factory=list)
    """``(stream, source instance, key, message)`` delivered to subscribers."""
    refused: list[tuple[str, str]] = field(default_factory=list)
    """``(stream, reason text)`` of frames refused."""
    foreign: list[tuple[str, str]] = field(default_factory=list)
    """``(stream, reason text)`` of frames of another protocol (:data:`FOREIGN_REASONS`)."""
    sent: list[tuple[str, int, int]] = field(default_factory=list)
    """``(stream, frame counter, bytes)`` of frames sent."""
    unsent: dict[str, dict[int, Reason]] = field(default_factory=dict)
    """Per stream: why each queued message stayed queued."""
    subscriber_errors: list[BaseException] = field(default_factory=list)
    """What subscribers raised (the other subscribers and messages were served all the same)."""


class DataStream:
    """One link of an instance: a transport, the frame layer and the outgoing queues."""

    def __init__(
        self,
        name: str,
        transport: Transport,
        frames: FrameCodec,
        queues: OutgoingQueues,
        *,
        min_frame_interval_s: float = 0.0,
        ack_frames: bool = True,
    ) -> None:
        self.name = name
        self.transport = transport
        self.frames = frames
        self.queues = queues
        self.min_frame_interval_s = min_frame_interval_s
        self.ack_frames = ack_frames
        self.stats = StreamStats()
        self.last_frame_s: float | None = None
        self._to_ack: deque[tuple[int, int]] = deque(maxlen=frames.config.max_acks)
        bind = getattr(transport, "bind_stream", None)  # a modem link asks the queues at its DRQ
        if callable(bind):
            bind(self)

    def carries(self, key: str) -> bool:
        return key in self.frames.codec_set.codecs

    def may_send(self, now_s: float) -> bool:
        if self.last_frame_s is not None and now_s < self.last_frame_s + self.min_frame_interval_s:
            return False
        return self.transport.next_send_s(now_s) <= now_s

    def note_heard(self, parsed: ParsedFrame, now_s: float) -> None:
        """Count counter gaps as lost frames (per source too), and remember the frame for an ack."""
        header = parsed.header
        peer = self.stats.peers.get(header.source)
        if peer is None:
            peer = self.stats.peers[header.source] = PeerStats()
        peer.frames_heard += 1
        peer.last_heard_s = now_s
        previous = peer.last_counter
        if previous is not None and header.counter > previous + 1:
            self.stats.frames_lost += header.counter - previous - 1
            peer.frames_lost += header.counter - previous - 1
        if previous is None or header.counter > previous:
            peer.last_counter = header.counter
        if self.ack_frames and parsed.messages:
            self._to_ack.appendleft((header.source, header.counter))


class CommunicationsManager:
    """Streams in, subscribers out; queues in, frames out. Time is always given."""

    def __init__(self, registry: CodecRegistry, local_id: int) -> None:
        self.registry = registry
        self.local_id = local_id
        self._streams: dict[str, DataStream] = {}

    # -- configuration ----------------------------------------------------------------------------
    def add_stream(self, stream: DataStream) -> None:
        if stream.name in self._streams:
            raise TransportError(f"a stream named {stream.name!r} exists already")
        if stream.frames.local_id != self.local_id:
            raise TransportError(
                f"stream {stream.name!r}: its frames are for instance {stream.frames.local_id}, "
                f"this is {self.local_id}"
            )
        self.registry.register_set(stream.frames.codec_set)
        self._streams[stream.name] = stream

    def streams(self) -> dict[str, DataStream]:
        return dict(self._streams)

    # -- outgoing -----------------------------------------------------------------------------------
    def send(
        self,
        key: str,
        message: Mapping[str, Any],
        *,
        now_s: float,
        to: int | None = None,
        streams: Iterable[str] | None = None,
    ) -> dict[str, int]:
        """Queue a message on every stream that carries its key (or the named ones), for
        instance ``to`` (``None``: every instance, each stream's broadcast id).

        Returns the message id per stream. The message is encoded once here, so that a value
        that cannot be encoded is refused now (``EncodeError``) rather than at sending time.
        """
        codec = self.registry.find_codec(key)
        size_bits = codec.bit_size(message)
        names = list(streams) if streams is not None else list(self._streams)
        queued: dict[str, int] = {}
        for name in names:
            stream = self._streams.get(name)
            if stream is None:
                raise TransportError(f"no stream {name!r}; streams: {', '.join(self._streams)}")
            if not stream.carries(key):
                if streams is not None:
                    raise EncodeError(f"stream {name!r} does not carry {key}")
                continue
            queued[name] = stream.queues.push(
                key,
                dict(message),
                size_bits=size_bits,
                now_s=now_s,
                destination=stream.frames.broadcast if to is None else to,
            )
        if not queued:
            raise EncodeError(f"no stream carries {key}")
        return queued

    # -- the step ------------------------------------------------------------------------------------
    def step(self, now_s: float) -> StepReport:
        """Receive what has arrived, deliver it, then send what the links allow now."""
        report = StepReport()
        for stream in self._streams.values():
            self._receive(stream, now_s, report)
        for stream in self._streams.values():
            self._send(stream, now_s, report)
        return report

    def _receive(self, stream: DataStream, now_s: float, report: StepReport) -> None:
        for received in stream.transport.receive(now_s):
            stats = stream.stats
            stats.frames_received += 1
            stats.bytes_received += len(received.data)
            minute = stats.minute(now_s)
            minute.frames_received += 1
            minute.bytes_received += len(received.data)
            try:
                parsed = stream.frames.parse(received.data)
            except FrameError as exc:
                stats.frames_refused[exc.reason] += 1
                if exc.reason in FOREIGN_REASONS:
                    stats.frames_foreign += 1
                    report.foreign.append((stream.name, str(exc)))
                else:
                    report.refused.append((stream.name, str(exc)))
                continue
            header = parsed.header
            if header.source == self.local_id:
                stats.frames_refused["own"] += 1  # our own frame echoed back by the medium
                continue
            for counter in stream.frames.acked_counters(parsed):
                stream.queues.acknowledge(counter, now_s=now_s)
            stream.note_heard(parsed, now_s)
            if not header.is_for(self.local_id):
                continue
            peer = stats.peers[header.source]
            for key, message in parsed.messages:
                sender = message.get("sender")
                if isinstance(sender, int) and not isinstance(sender, bool):
                    peer.senders.add(sender)
                stats.messages_received += 1
                report.received.append((stream.name, header.source, key, message))
                try:
                    self.registry.publish(key, message)
                except ExceptionGroup as group:
                    stats.subscriber_errors += len(group.exceptions)
                    report.subscriber_errors.extend(group.exceptions)

    def _send(self, stream: DataStream, now_s: float, report: StepReport) -> None:
        stream.queues.expire(now_s)
        blackout = stream.transport.in_blackout(now_s)
        if not blackout and not stream.may_send(now_s):
            return
        acks = tuple(stream._to_ack)
        capacity = stream.frames.body_capacity_bits(len(acks))
        selection: Selection = stream.queues.select(now_s, capacity, blackout=blackout)
        report.unsent[stream.name] = dict(selection.unsent)
        if blackout or not selection.chosen:
            return
        messages = [(item.key, item.value) for item in selection.chosen]
        destinations = {item.destination for item in selection.chosen}
        destination = destinations.pop() if len(destinations) == 1 else stream.frames.broadcast
        frame = stream.frames.build(messages, destination=destination, acks=acks)
        try:
            stream.transport.send(frame.data, now_s)
        except TransportError as exc:
            stream.stats.send_errors += 1
            report.refused.append((stream.name, f"send: {exc}"))
            return
        stream.queues.mark_sent(selection, frame_counter=frame.header.counter, now_s=now_s)
        stream._to_ack.clear()
        stream.last_frame_s = now_s
        stats = stream.stats
        stats.frames_sent += 1
        stats.bytes_sent += len(frame.data)
        stats.messages_sent += len(messages)
        minute = stats.minute(now_s)
        minute.frames_sent += 1
        minute.bytes_sent += len(frame.data)
        report.sent.append((stream.name, frame.header.counter, len(frame.data)))

    # -- introspection ---------------------------------------------------------------------------
    def stats(self) -> dict[str, StreamStats]:
        return {name: stream.stats for name, stream in self._streams.items()}

    def peer_links(self) -> dict[int, dict[str, Any]]:
        """The link to each squad member heard, by its id: frames heard and lost (gaps in the
        counters of the instance whose frames carry it), when its last frame came, the streams.

        A member is the source instance of frames and every ``sender`` their messages named;
        ``via`` is the instance whose frames carry a member that is not that instance itself (a
        gateway's detached vehicle, a vehicle whose id is not its instance's), else ``None``."""
        carried: list[tuple[int, int, str, PeerStats]] = []  # (member, source, stream, peer)
        for name, stream in self._streams.items():
            for source, peer in sorted(stream.stats.peers.items()):
                carried.append((source, source, name, peer))
                carried.extend((member, source, name, peer) for member in sorted(peer.senders))
        links: dict[int, dict[str, Any]] = {}
        own = {member for member, source, _, _ in carried if member == source}
        for member, source, name, peer in carried:
            if member in own and member != source:
                continue  # its own frames tell its link; another's carrying it do not
            link = links.setdefault(member, {"frames_heard": 0, "frames_lost": 0,
                                             "last_frame_s": None, "streams": [], "via": None})  # fmt: skip
            if name in link["streams"] and (member == source or link["via"] == source):
                continue  # that stream's frames of this source are counted already
            link["via"] = None if member == source else source
            link["frames_heard"] += peer.frames_heard
            link["frames_lost"] += peer.frames_lost
            last = link["last_frame_s"]
            if peer.last_heard_s is not None and (last is None or peer.last_heard_s > last):
                link["last_frame_s"] = peer.last_heard_s
            if name not in link["streams"]:
                link["streams"].append(name)
        return links

    def next_wakeup_s(self, now_s: float) -> float:
        """When :meth:`step` has something to do next, at the earliest (for event loops)."""
        times = []
        for stream in self._streams.values():
            if len(stream.queues):
                start = stream.transport.next_send_s(now_s)
                if stream.last_frame_s is not None:
                    start = max(start, stream.last_frame_s + stream.min_frame_interval_s)
                times.append(start)
        return min(times, default=now_s + 1.0)
