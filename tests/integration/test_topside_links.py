"""The link to each vehicle on the operator's page, in a real browser (the ``chromium`` fixture):
frames lost and the last frame heard, in the collaborators table and the vehicle's panel.

A topside instance hears two senders over a lossy medium that drops known frames: vehicle 1,
which runs d2caf (3 of its 10 frames lost), and gateway 5, which speaks for its detached
vehicle 17 (1 of its 4 frames lost). Frames lost are the gaps in each source's frame counters
(``d2caf.comms.PeerStats``); a detached vehicle's link is its gateway's.
"""

from __future__ import annotations

import asyncio
from typing import Any

from playwright.async_api import Page, expect

from d2caf.app import Application
from d2caf.codec import CodecRegistry
from d2caf.comms import CommunicationsManager, DataStream
from d2caf.link.frames import FrameCodec
from d2caf.link.queue import OutgoingQueues, QueuePolicy
from d2caf.operator import OperatorService
from d2caf.topside import TopsideServer
from d2caf.transport import IdealMedium, MediumHub
from d2caf_codecs.sets import d2caf_message_set

EXPECT_MS = 15_000
NOW_S = 100.0
DROPPED = {1: {2, 3, 6}, 5: {1}}
"""Per source instance: the indices (0, 1, ...) of its frames the medium loses."""


class DropChosenFrames:
    """An ideal medium that loses the frames of :data:`DROPPED`: a lossy channel whose losses
    are known, so that the numbers the page must show are known."""

    def __init__(self) -> None:
        self.inner = IdealMedium()
        self.sent: dict[int, int] = {}

    def transmit(self, node: int, data: bytes, now_s: float) -> object:
        index = self.sent.get(node, 0)
        self.sent[node] = index + 1
        if index in DROPPED.get(node, set()):
            return None
        return self.inner.transmit(node, data, now_s)

    def poll(self, now_s: float) -> Any:
        return self.inner.poll(now_s)

    def next_transmit_s(self, node: int, now_s: float) -> float:
        return now_s

    def add_node(self, node: int) -> None:
        self.inner.add_node(node)


def status(sender: int, east_m: float) -> dict[str, Any]:
    return {"sender": sender, "time_of_day_s": 3600.0, "east_m": east_m, "north_m": 200.0,
            "depth_m": 10.0, "heading_deg": 90.0, "speed_mps": 1.5, "energy_pct": 80,
            "current_task": None, "capability_bits": 1, "squad_size": 3}  # fmt: skip


def sender(hub: MediumHub, node: int, app: Application) -> CommunicationsManager:
    """A squad member's link: the topside's frame configuration (key, sizes), its own id."""
    config = app.comms.streams()["acoustic"].frames.config
    manager = CommunicationsManager(CodecRegistry(), node)
    queues = OutgoingQueues({"d2caf.Status": QueuePolicy(priority=1.0, ttl_s=60.0)})
    frames = FrameCodec(d2caf_message_set(), config, local_id=node)
    manager.add_stream(DataStream("acoustic", hub.transport(node), frames, queues))
    return manager


def heard_over_a_lossy_link(topside_app: Any) -> Application:
    hub = MediumHub(DropChosenFrames())
    app = topside_app(9, hub.transport(9))
    vehicle, gateway = sender(hub, 1, app), sender(hub, 5, app)
    for second in range(10):
        now = float(second)
        vehicle.send("d2caf.Status", status(1, 100.0 + 10 * second), now_s=now)
        vehicle.step(now)
        if second < 4:  # the gateway's detached vehicle reports less often
            gateway.send("d2caf.Status", status(17, 600.0), now_s=now)
            gateway.step(now)
        app.step(now)
    return app


async def shows_the_links(page: Page, server: TopsideServer) -> None:
    await page.goto(server.url)
    own = page.locator('#collaborators tr[data-collaborator="1"]')
    await expect(own).to_have_attribute("data-frames-lost", "3", timeout=EXPECT_MS)
    await expect(own).to_contain_text("3/10 (30 %)")
    await expect(own).to_contain_text("1:31 ago")  # its last frame at t = 9 s, now 100 s
    detached = page.locator('#collaborators tr[data-collaborator="17"]')
    await expect(detached).to_have_attribute("data-frames-lost", "1")
    await expect(detached).to_contain_text("1/4 (25 %)")
    await expect(detached).to_contain_text("1:37 ago via 5")  # the gateway's last frame, t = 3 s
    gateway = page.locator('#collaborators tr[data-collaborator="5"]')
    await expect(gateway).to_contain_text("1/4 (25 %)")
    # the vehicle's panel says the same
    await page.locator('#vehicles tr[data-vehicle="vehicle-1"]').click()
    link = page.locator("#panel-link")
    await expect(link).to_have_text("3/10 (30 %) frames lost, last one 1:31 ago")
    await expect(link).to_have_attribute("data-frames-heard", "7")
    await page.locator('#vehicles tr[data-vehicle="vehicle-17"]').click()
    await expect(link).to_have_text("1/4 (25 %) frames lost, last one 1:37 ago via 5")


def test_the_page_shows_the_frames_lost_and_the_last_frame_of_each_vehicle(
    chromium: Any, topside_app: Any
) -> None:
    app = heard_over_a_lossy_link(topside_app)
    service = OperatorService(app)
    # what the page shows is what collaborators.list answers over RPC
    links = {c["id"]: c["link"] for c in service.collaborators(NOW_S)}
    assert links[1] == {"frames_heard": 7, "frames_lost": 3, "last_frame_s": 9.0,
                        "frame_age_s": 91.0, "streams": ["acoustic"], "via": None}  # fmt: skip
    assert links[17] == {"frames_heard": 3, "frames_lost": 1, "last_frame_s": 3.0,
                         "frame_age_s": 97.0, "streams": ["acoustic"], "via": 5}  # fmt: skip
    server = TopsideServer(lambda: service, lambda: NOW_S, push_period_s=0.2)

    async def scenario() -> None:
        await server.start()
        try:
            async with chromium.context(viewport=(1366, 768)) as context:
                page = await context.new_page()
                errors = chromium.page_errors(page)
                await shows_the_links(page, server)
            assert errors == [], errors
        finally:
            await server.stop()

    try:
        asyncio.run(scenario())
    finally:
        app.close()
