"""The task tree and the waterspace on the operator's page, in a real browser (Debian's chromium
through Playwright: the ``chromium`` fixture of ``conftest.py``).

The state is made by a small squad of real instances on an ideal medium (no hand-written JSON):
a topside with a waterspace section and a no-go zone injects a clearance and decomposes it into
two survey boxes; the survey instances work them (one done, one at 40 %); two reacquisition
instances create contacts inside the area (adopted as the clearance's children), and every
vehicle reserves its task's water with the ``d2caf.Reservation`` its instance would send. One
reacquisition instance then falls silent, so its reservation expires. Only the vehicles' names
and positions come from the server's ``extra`` (as the simulator gives them).

The page must show: the tree (nodes, states, vehicles by name, the parent's state and progress
as the topside's TaskManager derives them), collapsing it, a node selected and highlighted on the
map, the clearance's area and its boxes, the live reservations in their holders' colours with
their depth band and time left, no expired one, the no-go zone, the layer control turning both
off and on, the double reservation the yield rule settles, and a clearance injected from the
page (its area dragged on the map) arriving in the task table and decomposed into the tree; an
error of the server shown in the form with nothing typed lost. At 1366 x 768 nothing is off
screen; the screenshots go to ``docs/img/`` (shown in docs/running-a-squad.md).
"""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from playwright.async_api import Page, expect

from d2caf.app import Application
from d2caf.config import parse_config
from d2caf.operator import OperatorService
from d2caf.plans import PlanParams
from d2caf.tasks import TaskId
from d2caf.tasks.decomposition import Worker
from d2caf.topside import TopsideServer
from d2caf.transport import IdealMedium, MediumHub
from d2caf.waterspace import RESERVATION_KEY, Reservation, WaterspaceSettings, footprint_of

EXPECT_MS = 15_000
DOCS_IMG = Path(__file__).resolve().parents[2] / "docs" / "img"
STATUS_PERIOD_S = 60.0
STEP_S = 5.0
ZONE = {
    "name": "cable",
    "east_min_m": -60,
    "north_min_m": -100,
    "east_max_m": -20,
    "north_max_m": 900,
}
NAMES = {1: "survey-1", 6: "survey-6", 2: "reacq-2", 7: "reacq-7"}
PLACES = {1: (560.0, 900.0), 6: (1584.0, 400.0), 2: (600.0, 500.0), 7: (1300.0, 300.0)}
STATE_COLOURS = {"active": "rgb(44, 160, 44)", "done": "rgb(140, 140, 140)"}  # topside.js's


class Squad:
    """The topside (9) and its squad's instances on one ideal medium, stepped together."""

    def __init__(self) -> None:
        self.hub = MediumHub(IdealMedium())
        self.now_s = 0.0
        self.topside = self._build(9, "topside", waterspace={"no_go": [ZONE]})
        self.service = OperatorService(self.topside)
        self.peers = {i: self._build(i, NAMES[i]) for i in NAMES}
        self.talking = [self.topside, *self.peers.values()]
        # the squad's table of workers, as a mission loads it (d2caf.decomposer)
        self.topside.decomposer.workers = [
            Worker(1, frozenset({"survey"}), 2.0),
            Worker(6, frozenset({"survey"}), 1.5),
        ]

    def _build(self, node: int, name: str, **more: Any) -> Application:
        document = {
            "instance": {"id": node, "name": name},
            "task_dictionary": "mcm",
            "status_period_s": STATUS_PERIOD_S,
            "streams": {
                "acoustic": {
                    "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
                    "frame": {"auth_key_hex": "ab" * 16},
                }
            },
            **more,
        }
        return Application.build(
            parse_config(document, f"{name}.yaml"),
            transports={"acoustic": self.hub.transport(node)},
        )

    def run(self, seconds: float) -> None:
        end_s = self.now_s + seconds
        while self.now_s < end_s:
            for app in self.talking:
                app.step(self.now_s)
            self.now_s += STEP_S

    def act(self, node: int, step: str, task_id: TaskId, **more: Any) -> None:
        """An instance's own transition of a task, sent to the squad."""
        app = self.peers[node]
        assert app.tasks is not None
        sent = getattr(app.tasks, step)(task_id, now_s=self.now_s, vehicle=node, **more)
        app.comms.send(sent.key, sent.message, now_s=self.now_s)

    def reserve(self, node: int, task_id: TaskId, *, depth_m: float, ends_in_s: float) -> None:
        """The reservation ``node``'s instance sends when its vehicle starts ``task_id``."""
        app = self.peers[node]
        assert app.tasks is not None
        task = app.tasks.tasks[task_id]
        needs = footprint_of(task, PlanParams(depth_m=depth_m), WaterspaceSettings())
        held = Reservation(node, task_id, needs.box, needs.band, task.priority,
                           ends_s=self.now_s + ends_in_s, expires_s=self.now_s + 720.0)  # fmt: skip
        app.comms.send(RESERVATION_KEY, held.message(self.now_s), now_s=self.now_s)

    def extra(self) -> dict[str, Any]:
        vehicles = [
            {"name": NAMES[i], "id": i, "east_m": e, "north_m": n, "heading_deg": 90.0,
             "speed_mps": 1.5, "depth_m": 20.0, "track": []}
            for i, (e, n) in PLACES.items()
        ]  # fmt: skip
        area = {"east_min_m": -200, "north_min_m": -150, "east_max_m": 2200, "north_max_m": 1650}
        return {"vehicles": vehicles, "area": area}

    def close(self) -> None:
        for app in [self.topside, *self.peers.values()]:
            app.close()


def clearance_squad() -> tuple[Squad, dict[str, str]]:
    squad = Squad()
    made = squad.service.inject(
        "clearance", 1000.0, 750.0, now_s=0.0, area={"width_m": 2000, "length_m": 1500},
        parameter=180,
    )  # fmt: skip
    squad.run(60)  # the topside decomposes it; the squad hears the boxes
    first, second = TaskId.parse(made["id"]).sequence + 1, TaskId.parse(made["id"]).sequence + 2
    box1, box2 = TaskId(9, first), TaskId(9, second)
    for node, box in ((1, box1), (6, box2)):
        squad.act(node, "claim", box)
    squad.run(10)
    for node, box in ((1, box1), (6, box2)):
        squad.act(node, "start", box)
        squad.reserve(node, box, depth_m=20.0, ends_in_s=5000.0)
    squad.run(10)
    contacts = {}
    for node, parameter in ((7, 3), (2, 4)):
        app = squad.peers[node]
        east, north = PLACES[node]
        contacts[node] = app.inject_task(
            "reacquire", east, north, now_s=squad.now_s, parameter=parameter
        ).id
        squad.run(10)
        squad.act(node, "claim", contacts[node])
        squad.run(10)
        squad.act(node, "start", contacts[node])
        squad.reserve(
            node,
            contacts[node],
            depth_m=20.0 if node == 2 else 10.0,
            ends_in_s=3000.0 if node == 2 else 300.0,
        )
        squad.run(10)
    squad.act(1, "report_progress", box1, progress_pct=40.0)
    squad.act(6, "complete", box2)
    squad.run(20)
    squad.talking.remove(squad.peers[7])  # reacq-7 falls silent: its reservation expires
    squad.run(1000)
    ids = {"clearance": made["id"], "box1": str(box1), "box2": str(box2),
           "contact2": str(contacts[2]), "contact7": str(contacts[7])}  # fmt: skip
    return squad, ids


async def drawn_in(page: Page, selector: str, colour: str) -> None:
    """Wait until the path ``selector`` is drawn (computed style, CSS included) in ``colour``:
    the map redraws its area tasks at every state, so the path is looked up each time."""
    await page.wait_for_function(
        """([selector, colour]) => { const e = document.querySelector(selector);
                                     return e !== null && getComputedStyle(e).stroke === colour; }""",
        arg=[selector, colour],
        timeout=EXPECT_MS,
    )


async def the_tree(page: Page, squad: Squad, ids: dict[str, str]) -> None:
    root = page.locator(f'#task-tree li[data-node="{ids["clearance"]}"]')
    await expect(root).to_have_count(1, timeout=EXPECT_MS)
    assert squad.topside.tasks is not None
    derived = squad.topside.tasks.tasks[TaskId.parse(ids["clearance"])]  # its manager's view
    await expect(root).to_have_attribute("data-state", derived.state.value)
    assert derived.state.value == "active"
    row = root.locator(":scope > .node-row")
    await expect(row.locator(".node-progress")).to_have_text(f"{round(derived.progress_pct)} %")
    children = root.locator(":scope > ul > li")
    await expect(children).to_have_count(4)
    shown = await children.evaluate_all("items => items.map(i => i.dataset.node)")
    assert shown == [c["id"] for c in squad.service.task_tree()[0]["children"]]
    assert set(shown) == {ids["box1"], ids["box2"], ids["contact2"], ids["contact7"]}
    expected = {
        ids["box1"]: ("survey", "active", "survey-1", "40 %"),
        ids["box2"]: ("survey", "done", "survey-6", "100 %"),
        ids["contact2"]: ("reacquire", "active", "reacq-2", "0 %"),
    }
    for node, (kind, state, vehicle, progress) in expected.items():
        item = root.locator(f'li[data-node="{node}"]')
        await expect(item).to_have_attribute("data-type", kind)
        await expect(item).to_have_attribute("data-state", state)
        await expect(item.locator(".node-vehicle")).to_have_text(vehicle)
        await expect(item.locator(".node-progress")).to_have_text(progress)
    # collapse and expand the clearance
    await row.locator(".toggle").click()
    await expect(root).to_have_attribute("aria-expanded", "false")
    await expect(root.locator(":scope > ul")).to_be_hidden()
    await row.locator(".toggle").click()
    await expect(root.locator(":scope > ul")).to_be_visible()


async def the_map(page: Page, ids: dict[str, str]) -> None:
    # the clearance's area dashed, its boxes outlined in their state's colour
    clearance = f'#map path[data-task-id="{ids["clearance"]}"]'
    await expect(page.locator(clearance)).to_have_attribute("data-composite", "yes")
    assert await page.locator(clearance).get_attribute("stroke-dasharray")
    for box, state in ((ids["box1"], "active"), (ids["box2"], "done")):
        selector = f'#map path.task[data-task-id="{box}"]'
        await expect(page.locator(selector)).to_have_attribute("data-parent", ids["clearance"])
        await expect(page.locator(selector)).to_have_attribute("data-state", state)
        await drawn_in(page, selector, STATE_COLOURS[state])
    # a tree node selected: highlighted on the map
    await page.locator(f'#task-tree button[data-choose="{ids["box1"]}"]').click()
    await expect(page.locator(f'#map path.task[data-task-id="{ids["box1"]}"]')).to_have_attribute(
        "data-chosen", "yes"
    )
    await expect(page.locator(f'#task-tree li[data-node="{ids["box1"]}"]')).to_have_attribute(
        "data-selected", "yes"
    )
    await expect(page.locator(f'#map path.task[data-task-id="{ids["box2"]}"]')).to_have_attribute(
        "data-chosen", "no"
    )
    # a contact chosen: its ring marked
    await page.locator(f'#task-tree button[data-choose="{ids["contact2"]}"]').click()
    await expect(
        page.locator(f'#map .task.point[data-task-id="{ids["contact2"]}"]')
    ).to_have_attribute("data-chosen", "yes")


async def the_waterspace(page: Page, squad: Squad, ids: dict[str, str]) -> None:
    live = squad.service.waterspace(squad.now_s)["reservations"]
    assert {(r["vehicle"], r["task_id"]) for r in live} == {(1, ids["box1"]), (2, ids["contact2"])}
    shapes = page.locator("#map path.reservation")
    await expect(shapes).to_have_count(2)
    # the expired one (reacq-7 fell silent) is gone; the done box's was released
    await expect(page.locator('#map path.reservation[data-vehicle="reacq-7"]')).to_have_count(0)
    await expect(page.locator('#map path.reservation[data-vehicle="survey-6"]')).to_have_count(0)
    # in its holder's colour, the vehicle's on the map
    held = '#map path.reservation[data-vehicle="survey-1"]'
    icon = await page.locator('#map [data-vehicle="survey-1"].vehicle').evaluate(
        "e => getComputedStyle(e).getPropertyValue('--colour').trim()"
    )
    stroke = await page.locator(held).get_attribute("stroke")
    assert stroke == icon, (stroke, icon)
    await expect(page.locator(held)).to_have_attribute("data-band", "16–24 m deep")
    # the tooltip: holder, task, depth band, time left, lifetime
    box = await page.locator(held).bounding_box()
    assert box is not None
    await page.mouse.move(box["x"] + 12, box["y"] + box["height"] - 12)
    tip = page.locator(".leaflet-tooltip")
    await expect(tip).to_contain_text(f"survey-1 holds {ids['box1']}: 16–24 m deep")
    await expect(tip).to_contain_text("window ends in")
    await expect(tip).to_contain_text("expires in")
    # the no-go zone, drawn its own way
    zone = page.locator('#map path.no-go[data-zone="cable"]')
    await expect(zone).to_have_count(1)
    assert await zone.get_attribute("stroke") == "#c00018"
    # the table and the double reservation the yield rule settles
    await expect(page.locator("#reservations tbody tr")).to_have_count(2)
    await expect(page.locator(f'#reservations tr[data-task-id="{ids["box1"]}"]')).to_contain_text(
        "survey-1"
    )
    await expect(page.locator("#conflicts")).to_have_text(
        f"Double reservations: survey-1 ({ids['box1']}) keeps the water reacq-2 "
        f"({ids['contact2']}) also holds."
    )
    await expect(page.locator("#waterspace-counts")).to_contain_text("expired 1")
    # the vehicle's panel says what water it holds
    await page.evaluate("() => window.d2caf.select('reacq-2')")
    await expect(page.locator("#panel-water")).to_contain_text(f"{ids['contact2']}, 16–24 m deep")
    await page.evaluate("() => window.d2caf.select('survey-6')")
    await expect(page.locator("#panel-water")).to_have_text("none held")
    await page.click("#panel-close")


async def the_layer_control(page: Page) -> None:
    control = page.locator(".leaflet-control-layers")
    await expect(control).to_be_visible()
    reservations = control.get_by_label("reservations")
    zones = control.get_by_label("no-go zones")
    await reservations.uncheck()
    await expect(page.locator("#map path.reservation")).to_have_count(0)
    await expect(page.locator("#map path.no-go")).to_have_count(1)
    await zones.uncheck()
    await expect(page.locator("#map path.no-go")).to_have_count(0)
    await reservations.check()
    await zones.check()
    await expect(page.locator("#map path.reservation")).to_have_count(2)
    await expect(page.locator('#map path.no-go[data-zone="cable"]')).to_have_count(1)


async def nothing_off_screen(page: Page) -> None:
    size = await page.evaluate(
        "() => [document.documentElement.scrollWidth, document.documentElement.scrollHeight]"
    )
    assert size[0] <= 1366 and size[1] <= 768, size
    for selector in ("#map", ".leaflet-control-layers", "#north-arrow", "#cursor", "aside"):
        box = await page.locator(selector).bounding_box()
        assert box is not None, selector
        assert box["x"] >= 0 and box["y"] >= 0, (selector, box)
        assert box["x"] + box["width"] <= 1366 and box["y"] + box["height"] <= 768, (selector, box)


async def inject_a_clearance(page: Page, squad: Squad) -> None:
    # click the map: the form; the clearance type asks for an area by its corners
    spot = await page.evaluate("() => window.d2caf.toScreen(2000, 1500)")
    await page.mouse.click(spot["x"], spot["y"])
    form = page.locator("#inject-form")
    await expect(form).to_be_visible()
    await page.select_option("#inject-type", "clearance")
    await expect(page.locator("#inject-area")).to_be_visible()
    await expect(page.locator("#inject-parameter-field")).to_contain_text("lane spacing (m)")
    await expect(page.locator("#map #pick-area")).to_have_count(1)  # 200 x 200 m round the click
    # a bad lane spacing: the server's error is shown, and nothing typed is lost
    await page.fill("#inject-parameter", "5000")
    await page.click("#inject-submit")
    await expect(page.locator("#inject-message")).to_contain_text("parameter:")
    await expect(form).to_be_visible()
    assert await page.locator("#inject-parameter").input_value() == "5000"
    assert await page.locator("#inject-type").input_value() == "clearance"
    # the area dragged on the map
    await page.click("#inject-draw")
    start = await page.evaluate("() => window.d2caf.toScreen(1400, 1100)")
    end = await page.evaluate("() => window.d2caf.toScreen(1800, 1400)")
    await page.mouse.move(start["x"], start["y"])
    await page.mouse.down()
    await page.mouse.move(end["x"], end["y"], steps=6)
    await page.mouse.up()
    await expect(page.locator("#inject-message")).to_contain_text("area drawn")
    # the area as it will go (redrawn at every state: read in one go in the page)
    found = await page.wait_for_function(
        "() => { const e = document.getElementById('pick-area');"
        " return e && e.getBoundingClientRect().toJSON(); }",
        timeout=EXPECT_MS,
    )
    drawn = await found.json_value()
    assert abs(drawn["x"] - start["x"]) < 3 and abs(drawn["y"] - end["y"]) < 3, (drawn, start, end)
    assert abs(drawn["x"] + drawn["width"] - end["x"]) < 3, (drawn, end)
    corners = [
        float(await page.locator(f"#inject-{name}").input_value())
        for name in ("east-min", "north-min", "east-max", "north-max")
    ]
    for got, wanted in zip(corners, (1400, 1100, 1800, 1400), strict=True):
        assert abs(got - wanted) < 15, corners  # a pixel is a few metres at this zoom
    await page.fill("#inject-parameter", "60")
    await page.click("#inject-submit")
    await expect(page.locator("#inject-message")).to_contain_text("injected", timeout=EXPECT_MS)
    made = await form.get_attribute("data-injected")
    assert made
    await expect(page.locator("#map #pick-area")).to_have_count(0)
    row = page.locator(f'#tasks tr[data-task-id="{made}"]')
    await expect(row).to_contain_text("clearance", timeout=EXPECT_MS)
    task = squad.service.task(made)
    assert task["parameter"] == 60 and task["composite"]
    assert abs(task["east_m"] - (corners[0] + corners[2]) / 2) <= 2
    assert abs(task["area"]["width_m"] - (corners[2] - corners[0])) <= 4
    assert abs(task["area"]["length_m"] - (corners[3] - corners[1])) <= 4
    # and the squad does the rest: decomposed into the tree at the topside's next steps
    squad.run(10)
    children = page.locator(f'#task-tree li[data-node="{made}"] > ul > li')
    await expect(children).to_have_count(2, timeout=EXPECT_MS)
    await expect(children.first).to_have_attribute("data-type", "survey")


def test_the_task_tree_and_the_waterspace_on_the_page(chromium: Any) -> None:
    squad, ids = clearance_squad()
    server = TopsideServer(
        lambda: squad.service, lambda: squad.now_s, extra=squad.extra, push_period_s=0.2
    )

    async def scenario() -> None:
        await server.start()
        try:
            async with chromium.context(viewport=(1366, 768)) as context:
                page = await context.new_page()
                errors = chromium.page_errors(page)
                await page.goto(server.url)
                await the_tree(page, squad, ids)
                await the_map(page, ids)
                await the_waterspace(page, squad, ids)
                await the_layer_control(page)
                await nothing_off_screen(page)
                await page.locator(f'#task-tree button[data-choose="{ids["box1"]}"]').click()
                await page.locator("#task-tree").scroll_into_view_if_needed()
                await page.mouse.move(5, 760)
                await page.screenshot(path=str(DOCS_IMG / "topside-tree.png"))
                await inject_a_clearance(page, squad)
                await page.screenshot(path=str(DOCS_IMG / "topside-clearance-injected.png"))
            assert errors == [], errors
        finally:
            await server.stop()
            squad.close()

    asyncio.run(scenario())
