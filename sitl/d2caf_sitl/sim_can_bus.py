"""A CAN bus for the single-threaded simulator: python-can's ``BusABC``, without its copies.

python-can's ``virtual`` interface delivers a ``copy.deepcopy`` of every frame to every other
bus of its channel through a locked ``queue.Queue``, and stamps it with the wall clock. In the
simulator, where every stub and adapter runs on one thread and one virtual clock, that copy was
the largest part of a CAN frame's cost. :class:`SimCanChannel` connects its buses with plain
deques, and each receiver gets a new ``can.Message`` of its own (the payload copied, so that no
receiver sees another's changes), keeping the sender's timestamp (the stub's virtual time).

It is a real ``BusABC``: filters, ``recv(timeout=...)``, ``shutdown`` and the context manager
behave as python-can documents them; a bus does not hear its own frames (python-can's
``receive_own_messages=False``). Nothing can arrive while a single thread waits, so
``recv(timeout=None)`` on an empty bus raises ``CanOperationError`` instead of blocking for ever.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import can

__all__ = ["SimCanBus", "SimCanChannel"]


class SimCanChannel:
    """One simulated CAN segment; :meth:`bus` opens a node on it."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._inboxes: list[deque[can.Message]] = []

    def bus(self, **kwargs: Any) -> SimCanBus:
        """A new bus on this channel (``kwargs``: ``BusABC`` options such as ``can_filters``)."""
        return SimCanBus(self, **kwargs)

    @property
    def nodes(self) -> int:
        """How many open buses the channel has."""
        return len(self._inboxes)

    def _attach(self, inbox: deque[can.Message]) -> None:
        self._inboxes.append(inbox)

    def _detach(self, inbox: deque[can.Message]) -> None:
        self._inboxes = [other for other in self._inboxes if other is not inbox]

    def _deliver(self, sender: deque[can.Message], msg: can.Message) -> None:
        for inbox in self._inboxes:
            if inbox is sender:
                continue
            inbox.append(
                can.Message(
                    timestamp=msg.timestamp,
                    arbitration_id=msg.arbitration_id,
                    is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame,
                    is_error_frame=msg.is_error_frame,
                    channel=self.name,
                    dlc=msg.dlc,
                    data=bytearray(msg.data),
                    is_fd=msg.is_fd,
                    is_rx=True,
                    bitrate_switch=msg.bitrate_switch,
                    error_state_indicator=msg.error_state_indicator,
                    check=False,
                )
            )


class SimCanBus(can.BusABC):
    """A node of a :class:`SimCanChannel` (see the module documentation)."""

    def __init__(self, channel: SimCanChannel, **kwargs: Any) -> None:
        self._sim_channel = channel
        self._inbox: deque[can.Message] = deque()
        self.channel_info = f"simulated CAN channel {channel.name!r}"
        channel._attach(self._inbox)
        super().__init__(channel=channel.name, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("Cannot operate on a closed bus")
        self._sim_channel._deliver(self._inbox, msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame that passes the filters; None at once when there is none (on one
        thread no frame can arrive while waiting), unless ``timeout`` is None."""
        while True:
            msg, already_filtered = self._recv_internal(timeout)
            if msg is None:
                return None
            if already_filtered or self._matches_filters(msg):
                return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise can.CanOperationError("Cannot operate on a closed bus")
        if self._inbox:
            return self._inbox.popleft(), False
        if timeout is None:
            raise can.CanOperationError(
                f"{self.channel_info}: nothing can arrive while the simulator's one thread waits"
            )
        return None, False

    def shutdown(self) -> None:
        if not self._is_shutdown:
            self._sim_channel._detach(self._inbox)
        super().shutdown()
