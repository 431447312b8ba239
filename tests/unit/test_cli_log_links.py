"""``d2caf log STORE`` tells each collaborator's link: the frames lost of its own frames, or of
the gateway whose frames carried it, from the link statistics an instance records."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from d2caf.cli import main
from d2caf.codec import CodecRegistry
from d2caf.comms import CommunicationsManager, DataStream
from d2caf.link.frames import FrameCodec, FrameConfig
from d2caf.link.queue import OutgoingQueues, QueuePolicy
from d2caf.runtime.sqlite_store import SQLiteStore
from d2caf.transport import IdealMedium, MediumHub
from d2caf.world import COLLABORATOR, LINK, Event
from d2caf_codecs.sets import d2caf_message_set


class DropSecondFrames(IdealMedium):
    """Loses the second frame of every node."""

    def __init__(self) -> None:
        super().__init__()
        self.sent: dict[int, int] = {}

    def transmit(self, node: int, data: bytes, now_s: float) -> Any:
        self.sent[node] = self.sent.get(node, 0) + 1
        return None if self.sent[node] == 2 else super().transmit(node, data, now_s)


def manager(hub: MediumHub, node: int) -> CommunicationsManager:
    comms = CommunicationsManager(CodecRegistry(), node)
    frames = FrameCodec(d2caf_message_set(), FrameConfig(auth_key=bytes(16)), local_id=node)
    queues = OutgoingQueues({"d2caf.Status": QueuePolicy(priority=1.0, ttl_s=60.0)})
    comms.add_stream(DataStream("acoustic", hub.transport(node), frames, queues))
    return comms


def status(sender: int) -> dict[str, Any]:
    return {"sender": sender, "time_of_day_s": 3600.0, "east_m": 1.0, "north_m": 2.0,
            "depth_m": 3.0, "heading_deg": 0.0, "speed_mps": 1.0, "energy_pct": 50,
            "current_task": None, "capability_bits": 1, "squad_size": 2}  # fmt: skip


def test_d2caf_log_tells_the_frames_lost_of_each_collaborator(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    hub = MediumHub(DropSecondFrames())
    topside, vehicle, gateway = manager(hub, 9), manager(hub, 1), manager(hub, 5)
    for second in range(5):
        vehicle.send("d2caf.Status", status(1), now_s=float(second))
        gateway.send("d2caf.Status", status(17), now_s=float(second))  # its detached vehicle
        for comms in (vehicle, gateway, topside):
            comms.step(float(second))
    totals = topside.stats()["acoustic"].as_dict()
    totals.pop("per_minute")
    events = [Event(5.0, COLLABORATOR, f"collaborator:{i}", {"id": i}) for i in (1, 5, 17)]
    events.append(Event(5.0, LINK, "link:acoustic", {"stream": "acoustic", **totals}))
    store = tmp_path / "world.sqlite"
    with SQLiteStore(store) as written:
        written.append(events)
    assert main(["log", str(store), "--json", "--only", "collaborators"]) == 0
    rows = {
        row["collaborator"]: row["link"]
        for row in json.loads(capsys.readouterr().out)["collaborators"]
    }
    assert rows == {
        "1": {"frames_heard": 4, "frames_lost": 1, "via": None},
        "5": {"frames_heard": 4, "frames_lost": 1, "via": None},
        "17": {"frames_heard": 4, "frames_lost": 1, "via": "5"},
    }
    assert main(["log", str(store), "--only", "collaborators"]) == 0
    table = capsys.readouterr().out
    assert "1/5 via 5" in table and table.count("1/5") == 3
