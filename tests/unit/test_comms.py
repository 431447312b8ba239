"""The CommunicationsManager end to end over in-memory media: ideal, and the acoustic model."""

from __future__ import annotations

from typing import Any

import pytest

from d2caf.codec import CodecRegistry
from d2caf.comms import CommunicationsManager, DataStream
from d2caf.errors import EncodeError, PluginError
from d2caf.link.frames import FrameCodec, FrameConfig
from d2caf.link.queue import OutgoingQueues, QueuePolicy, Reason
from d2caf.log_levels import event_level
from d2caf.transport import IdealMedium, Medium, MediumHub
from d2caf_codecs.compact import message_set_from_text
from d2caf_codecs.sets import d2caf_message_set
from d2caf_sitl.channel import AcousticChannel, Blackout, ChannelConfig, RangeLoss

KEY = bytes(range(16))


def status(sender: int, **changes: Any) -> dict[str, Any]:
    value: dict[str, Any] = {
        "sender": sender,
        "time_of_day_s": 3600.0,
        "east_m": 100.0,
        "north_m": -50.0,
        "depth_m": 12.5,
        "heading_deg": 90.0,
        "speed_mps": 1.5,
        "energy_pct": 80,
        "current_task": None,
        "capability_bits": 3,
        "squad_size": 2,
    }
    value.update(changes)
    return value


def task(creator: int, sequence: int) -> dict[str, Any]:
    return {
        "task_id": {"creator": creator, "sequence": sequence},
        "task_type": "reacquire",
        "east_m": 400.0,
        "north_m": 200.0,
        "area": None,
        "priority": 3,
        "created_time_of_day_s": 3600.0,
        "parameter": None,
    }


class Instance:
    """One node: a manager with one acoustic stream, and what its subscribers heard."""

    def __init__(
        self,
        hub: MediumHub,
        node: int,
        *,
        policies: dict[str, QueuePolicy] | None = None,
        auth_key: bytes | None = KEY,
        codec_set: Any = None,
        min_frame_interval_s: float = 0.0,
    ) -> None:
        self.node = node
        self.registry = CodecRegistry()
        self.manager = CommunicationsManager(self.registry, node)
        frames = FrameCodec(
            codec_set or d2caf_message_set(), FrameConfig(auth_key=auth_key), local_id=node
        )
        self.stream = DataStream(
            "acoustic",
            hub.transport(node),
            frames,
            OutgoingQueues(policies or {}),
            min_frame_interval_s=min_frame_interval_s,
        )
        self.manager.add_stream(self.stream)
        self.heard: list[tuple[str, dict[str, Any]]] = []
        for key in self.stream.frames.codec_set.codecs:
            self.registry.subscribe(key, lambda k, m: self.heard.append((k, m)))


def run(instances: list[Instance], until_s: float, step_s: float = 0.5) -> None:
    now = 0.0
    while now <= until_s:
        for instance in instances:
            instance.manager.step(now)
        now += step_s


def test_a_status_reaches_the_other_instance_and_is_counted() -> None:
    hub = MediumHub(IdealMedium())
    a, b = Instance(hub, 1), Instance(hub, 2)
    a.manager.send("d2caf.Status", status(1), now_s=0.0)
    run([a, b], 2.0)
    codec = b.registry.find_codec("d2caf.Status")
    assert b.heard == [("d2caf.Status", codec.decode(codec.encode(status(1))))]
    assert a.heard == []
    sent, received = a.manager.stats()["acoustic"], b.manager.stats()["acoustic"]
    assert sent.frames_sent == 1 and sent.messages_sent == 1
    assert received.frames_received == 1 and received.messages_received == 1
    # a 26-bit header and a 103-bit Status in 17 bytes, a 4-byte tag and a 2-byte CRC
    assert sent.bytes_sent == received.bytes_received == 17 + 4 + 2
    assert sent.minute(0.0).bytes_sent == 23


def test_messages_cross_the_acoustic_model_with_its_delay() -> None:
    channel = AcousticChannel(ChannelConfig(loss=RangeLoss(base_loss=0.0, range_50_m=1e6)), seed=1)
    channel.set_position(1, 0.0, 0.0)
    channel.set_position(2, 1500.0, 0.0)
    hub = MediumHub(channel)
    a, b = Instance(hub, 1), Instance(hub, 2)
    a.manager.send("d2caf.Status", status(1), now_s=0.0)
    a.manager.step(0.0)
    for now in (1.0, 4.1):  # 1 s of travel plus 3.2 s of air time: not yet
        b.manager.step(now)
        assert b.heard == []
    b.manager.step(4.2)
    assert [key for key, _ in b.heard] == ["d2caf.Status"]


def test_several_messages_share_one_frame_and_the_rest_wait_with_a_reason() -> None:
    hub = MediumHub(IdealMedium())
    a, b = Instance(hub, 1, min_frame_interval_s=10.0), Instance(hub, 2)
    for sequence in range(4):
        a.manager.send("d2caf.Task", task(1, sequence), now_s=0.0)
    report = a.manager.step(0.0)
    assert len(report.sent) == 1
    b.manager.step(0.0)
    assert len(b.heard) == 2  # two 14-byte tasks fill a 32-byte frame with a tag
    waiting = report.unsent["acoustic"]
    assert len(waiting) == 2 and set(waiting.values()) == {Reason.NO_ROOM}
    run([a, b], 12.0)
    assert len(b.heard) == 4


def test_nothing_is_sent_in_a_blackout_and_the_reason_says_so() -> None:
    config = ChannelConfig(
        loss=RangeLoss(base_loss=0.0, range_50_m=1e6), blackouts=(Blackout(0.0, 100.0),)
    )
    channel = AcousticChannel(config, seed=1)
    channel.set_position(1, 0.0, 0.0)
    channel.set_position(2, 500.0, 0.0)
    hub = MediumHub(channel)
    a, b = Instance(hub, 1), Instance(hub, 2)
    a.manager.send("d2caf.Status", status(1), now_s=0.0)
    report = a.manager.step(10.0)
    assert report.sent == []
    assert set(report.unsent["acoustic"].values()) == {Reason.BLACKOUT}
    for now in (50.0, 99.0, 100.0, 110.0):
        a.manager.step(now)
        b.manager.step(now)
    assert [key for key, _ in b.heard] == ["d2caf.Status"]


def test_an_acked_message_leaves_the_queue_once_the_peer_acknowledges_it() -> None:
    hub = MediumHub(IdealMedium())
    policies = {"d2caf.Task": QueuePolicy(ack=True, resend_after_s=30.0, ttl_s=600.0)}
    a, b = Instance(hub, 1, policies=policies), Instance(hub, 2)
    a.manager.send("d2caf.Task", task(1, 7), now_s=0.0, to=2)
    a.manager.step(0.0)
    assert len(a.stream.queues) == 1  # sent, waiting for its ack
    b.manager.step(0.0)
    b.manager.send("d2caf.Status", status(2), now_s=1.0)
    b.manager.step(1.0)  # the ack rides in b's next frame
    a.manager.step(1.0)
    assert len(a.stream.queues) == 0
    assert a.stream.frames.next_counter == 1  # never resent


def test_an_unacked_message_is_resent_until_acknowledged() -> None:
    hub = MediumHub(IdealMedium())
    policies = {"d2caf.Task": QueuePolicy(ack=True, resend_after_s=30.0, ttl_s=600.0)}
    a, b = Instance(hub, 1, policies=policies), Instance(hub, 2)
    a.manager.send("d2caf.Task", task(1, 7), now_s=0.0, to=2)
    for now in (0.0, 10.0, 31.0, 62.0):
        a.manager.step(now)  # b never answers
    assert a.manager.stats()["acoustic"].frames_sent == 3
    b.manager.step(62.0)
    # each resend is a new frame: the task layer merges the copies (idempotent updates)
    assert [key for key, _ in b.heard] == ["d2caf.Task"] * 3
    assert all(message == b.heard[0][1] for _, message in b.heard)


def _set_of_another_fingerprint() -> Any:
    # 4 fingerprint bits: one set in 16 shares d2caf's, so pick one that does not
    ours = int(d2caf_message_set().fingerprint[0], 16)
    for n in range(1, 64):
        other = message_set_from_text(
            f"set: other{n}\nmessages:\n  - {{name: Ping, id: 1, fields: "
            "[{name: n, kind: uint, max: 7}]}\n"
        )
        if int(other.fingerprint[0], 16) != ours:
            return other
    raise AssertionError("every candidate set shares d2caf's fingerprint bits")


def test_frames_of_another_message_set_are_refused_and_counted() -> None:
    other = _set_of_another_fingerprint()
    hub = MediumHub(IdealMedium())
    a = Instance(hub, 1, codec_set=other)
    b = Instance(hub, 2)
    a.manager.send(f"{other.name}.Ping", {"n": 3}, now_s=0.0)
    a.manager.step(0.0)
    report = b.manager.step(0.0)
    assert b.heard == []
    assert b.manager.stats()["acoustic"].frames_refused["fingerprint"] == 1
    assert report.refused and "fingerprint" in report.refused[0][1]


class DropEveryOther:
    """A medium that loses every second frame: lost frames show as counter gaps."""

    def __init__(self) -> None:
        self.inner = IdealMedium()
        self.count = 0

    def transmit(self, node: int, data: bytes, now_s: float) -> object:
        self.count += 1
        if self.count % 2 == 0:
            return None
        return self.inner.transmit(node, data, now_s)

    def poll(self, now_s: float) -> Any:
        return self.inner.poll(now_s)

    def next_transmit_s(self, node: int, now_s: float) -> float:
        return now_s

    def add_node(self, node: int) -> None:
        self.inner.add_node(node)


def test_lost_frames_are_counted_from_counter_gaps() -> None:
    medium: Medium = DropEveryOther()
    hub = MediumHub(medium)
    a, b = Instance(hub, 1), Instance(hub, 2)
    for index in range(10):
        a.manager.send("d2caf.Status", status(1, energy_pct=index), now_s=float(index))
        a.manager.step(float(index))
        b.manager.step(float(index))
    stats = b.manager.stats()["acoustic"]
    assert stats.frames_received == 5
    assert stats.frames_lost == 4  # the gaps between the five heard (the last loss is unseen)


def test_a_message_that_cannot_be_encoded_is_refused_at_send_time() -> None:
    hub = MediumHub(IdealMedium())
    a = Instance(hub, 1)
    with pytest.raises(EncodeError, match="depth_m: 7000"):
        a.manager.send("d2caf.Status", status(1, depth_m=7000.0), now_s=0.0)
    assert len(a.stream.queues) == 0
    with pytest.raises(PluginError, match=r"ccl\.MDAT_STATE"):
        a.manager.send("ccl.MDAT_STATE", {}, now_s=0.0)


class DropFromOne(DropEveryOther):
    """Loses every second frame of node 1 only."""

    def transmit(self, node: int, data: bytes, now_s: float) -> object:
        if node != 1:
            return self.inner.transmit(node, data, now_s)
        return super().transmit(node, data, now_s)


def test_lost_frames_are_counted_per_source_with_when_it_was_last_heard() -> None:
    hub = MediumHub(DropFromOne())
    a, b, c = Instance(hub, 1), Instance(hub, 2), Instance(hub, 3)
    for index in range(10):
        for sender in (a, c):
            sender.manager.send("d2caf.Status", status(sender.node), now_s=float(index))
            sender.manager.step(float(index))
        b.manager.step(float(index))
    stats = b.manager.stats()["acoustic"]
    heard = {source: (p.frames_heard, p.frames_lost) for source, p in stats.peers.items()}
    assert heard == {1: (5, 4), 3: (10, 0)}  # a's last loss is unseen until it sends again
    assert stats.frames_lost == 4
    assert stats.peers[1].last_heard_s == 8.0 and stats.peers[3].last_heard_s == 9.0
    assert stats.as_dict()["peers"]["1"] == {
        "frames_heard": 5,
        "frames_lost": 4,
        "last_heard_s": 8.0,
        "last_counter": 8,
        "senders": [1],
    }
    links = b.manager.peer_links()
    assert links[1] == {"frames_heard": 5, "frames_lost": 4, "last_frame_s": 8.0,
                        "streams": ["acoustic"], "via": None}  # fmt: skip


def test_a_member_carried_by_a_gateway_has_the_gateway_s_link() -> None:
    hub = MediumHub(DropFromOne())
    gateway, b = Instance(hub, 1), Instance(hub, 2)
    for index in range(4):  # the gateway speaks for its detached vehicle 17
        gateway.manager.send("d2caf.Status", status(17), now_s=float(index))
        gateway.manager.step(float(index))
        b.manager.step(float(index))
    links = b.manager.peer_links()
    assert links[17] == {"frames_heard": 2, "frames_lost": 1, "last_frame_s": 2.0,
                         "streams": ["acoustic"], "via": 1}  # fmt: skip
    assert links[1]["via"] is None and links[1]["frames_lost"] == 1


def test_a_frame_of_another_protocol_is_counted_as_foreign_not_refused() -> None:
    hub = MediumHub(IdealMedium())
    b = Instance(hub, 2)
    other = hub.transport(17)  # a CCL vehicle's modem on the same channel
    other.send(bytes([0x0E]) + bytes(range(31)), 0.0)  # a 32-byte CCL MDAT_STATE-like frame
    report = b.manager.step(0.0)
    stats = b.manager.stats()["acoustic"]
    assert report.refused == [] and b.heard == []
    assert len(report.foreign) == 1 and "crc" in report.foreign[0][1]
    assert stats.frames_foreign == 1 and stats.frames_refused["crc"] == 1
    assert event_level("frame_foreign") == "debug"  # a shared medium is not an error


def test_a_subscriber_that_raises_is_counted_and_reported_and_the_others_still_hear() -> None:
    hub = MediumHub(IdealMedium())
    a, b = Instance(hub, 1), Instance(hub, 2)

    def broken(key: str, message: Any) -> None:
        raise RuntimeError(f"cannot take {key}")

    b.registry.subscribe("d2caf.Status", broken)
    a.manager.send("d2caf.Status", status(1), now_s=0.0)
    a.manager.step(0.0)
    report = b.manager.step(0.0)
    assert [str(e) for e in report.subscriber_errors] == ["cannot take d2caf.Status"]
    assert len(b.heard) == 1  # the subscriber before it was served
    assert b.manager.stats()["acoustic"].subscriber_errors == 1
    assert b.manager.stats()["acoustic"].as_dict()["subscriber_errors"] == 1


def test_d2caf_run_logs_foreign_frames_at_debug_and_subscriber_errors_as_errors() -> None:
    import io
    import json

    from d2caf.app import AppReport
    from d2caf.comms import StepReport
    from d2caf.runtime.runner import JsonLog, _log_step

    link = StepReport(
        refused=[("acoustic", "replay: counter 3 seen")],
        foreign=[("acoustic", "crc: CRC-16 1234 does not match")],
        subscriber_errors=[RuntimeError("cannot take d2caf.Status")],
    )
    for level, expected in (
        ("debug", ["frame_refused", "frame_foreign", "error"]),
        ("info", ["frame_refused", "error"]),  # a CCL vehicle on the channel is no news
    ):
        stream = io.StringIO()
        _log_step(JsonLog(stream, clock=lambda: 1.0, level=level), AppReport(link))
        records = [json.loads(line) for line in stream.getvalue().splitlines()]
        assert [r["event"] for r in records] == expected
        assert (
            "a subscriber failed: RuntimeError('cannot take d2caf.Status')" in records[-1]["detail"]
        )
