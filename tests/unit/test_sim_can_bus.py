"""The simulator's CAN bus: what python-can's virtual bus delivers, without its copies."""

from __future__ import annotations

import itertools

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from d2caf_sitl.sim_can_bus import SimCanChannel

_channels = itertools.count(1)


def _frame(arbitration_id: int, data: bytes, timestamp: float = 0.0) -> can.Message:
    return can.Message(
        timestamp=timestamp, arbitration_id=arbitration_id, is_extended_id=False, data=data
    )


def _seen(msg: can.Message) -> tuple[int, bytes, bool, bool, bool, int]:
    return (
        msg.arbitration_id,
        bytes(msg.data),
        msg.is_extended_id,
        msg.is_remote_frame,
        msg.is_error_frame,
        msg.dlc,
    )


sends = st.lists(
    st.tuples(
        st.integers(0, 2),  # which node sends
        st.integers(0, 0x7FF),
        st.binary(min_size=0, max_size=8),
        st.booleans(),  # the receivers read between sends
    ),
    max_size=30,
)


@given(sends)
def test_every_node_receives_what_the_virtual_bus_would_deliver(
    plan: list[tuple[int, int, bytes, bool]],
) -> None:
    channel = SimCanChannel("sim")
    ours = [channel.bus() for _ in range(3)]
    name = f"d2caf-test-simbus-{next(_channels)}"
    theirs = [
        can.Bus(interface="virtual", channel=name, receive_own_messages=False) for _ in range(3)
    ]
    got_ours: list[list[tuple[int, bytes, bool, bool, bool, int]]] = [[], [], []]
    got_theirs: list[list[tuple[int, bytes, bool, bool, bool, int]]] = [[], [], []]

    def drain() -> None:
        for buses, got in ((ours, got_ours), (theirs, got_theirs)):
            for bus, seen in zip(buses, got, strict=True):
                while (msg := bus.recv(timeout=0.0)) is not None:
                    seen.append(_seen(msg))

    try:
        for sender, arbitration_id, data, read in plan:
            ours[sender].send(_frame(arbitration_id, data))
            theirs[sender].send(_frame(arbitration_id, data))
            if read:
                drain()
        drain()
    finally:
        for bus in (*ours, *theirs):
            bus.shutdown()
    assert got_ours == got_theirs
    assert sum(len(seen) for seen in got_ours) == 2 * len(plan)


def test_a_receiver_gets_a_copy_of_its_own_with_the_senders_timestamp() -> None:
    channel = SimCanChannel("sim")
    sender, receiver = channel.bus(), channel.bus()
    sent = _frame(0x101, b"\x01\x02", timestamp=12.5)
    sender.send(sent)
    got = receiver.recv(timeout=0.0)
    assert got is not None and got is not sent
    assert got.timestamp == 12.5 and got.is_rx and got.channel == "sim"
    got.data[0] = 0xFF  # the receiver's changes stay its own
    assert sent.data == bytearray(b"\x01\x02")
    assert sender.recv(timeout=0.0) is None  # no own frames
    sender.shutdown()
    receiver.shutdown()


def test_filters_apply_and_a_shut_bus_is_detached() -> None:
    channel = SimCanChannel("sim")
    sender = channel.bus()
    only_0x10 = channel.bus(can_filters=[{"can_id": 0x10, "can_mask": 0x7FF}])
    sender.send(_frame(0x11, b""))
    sender.send(_frame(0x10, b"\x07"))
    got = only_0x10.recv(timeout=0.0)
    assert got is not None and got.arbitration_id == 0x10
    assert only_0x10.recv(timeout=0.0) is None
    only_0x10.shutdown()
    assert channel.nodes == 1
    with pytest.raises(can.CanOperationError):
        only_0x10.recv(timeout=0.0)
    sender.shutdown()
    with pytest.raises(can.CanOperationError):
        sender.send(_frame(0x10, b""))


def test_waiting_for_ever_on_an_empty_bus_is_refused() -> None:
    channel = SimCanChannel("sim")
    bus = channel.bus()
    with pytest.raises(can.CanOperationError, match="one thread"):
        bus.recv(timeout=None)
    assert bus.recv(timeout=1.0) is None  # at once: nothing can arrive meanwhile
    bus.shutdown()
