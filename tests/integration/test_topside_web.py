"""The topside web page in a real browser: Debian's chromium, headless, driven by Playwright.

A simulated squad (the default scenario) runs paced at 100x real time in the test's asyncio loop
with the TopsideServer of its gateway; the browser loads the page, sees every vehicle, injects an
``identify`` task by clicking on the map, and the task reaches the gateway's operator view and
the world model of every instance of the squad; the page's button cancels it.

Needs ``/usr/bin/chromium`` (``apt-get install -y chromium``; ``D2CAF_CHROMIUM`` names another
binary) and the ``playwright`` package (the dev extras): the ``chromium`` fixture of
``conftest.py`` starts it; Playwright's own browser download is not used.
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from aiohttp import web
from playwright.async_api import BrowserContext, Locator, Page, expect

from d2caf.app import Application
from d2caf.operator import OperatorService
from d2caf.tasks import TaskId, TaskManager, TaskState
from d2caf.topside import TopsideServer
from d2caf_sitl.scenario import load_default_scenario
from d2caf_sitl.squad import SquadSimulation
from d2caf_sitl.topside import PacedSquad, serve_simulation_async, topside_app

PACE = 100.0
PROPAGATION_S = 1800.0
"""Simulated time the squad gets to hear of a change (the acoustic TDMA cycle is 25 s)."""
EXPECT_MS = 15_000


def _state(tasks: TaskManager | None, task_id: TaskId) -> TaskState | None:
    task = None if tasks is None else tasks.get(task_id)
    return None if task is None else task.state


async def sim_until(paced: PacedSquad, done: Callable[[], bool], *, within_s: float) -> bool:
    """Wait (the squad running on) until ``done()`` or ``within_s`` more simulated seconds."""
    limit_s = paced.now_s + within_s
    while not done() and paced.now_s < limit_s and not paced.finished:
        await asyncio.sleep(0.05)
    return done()


async def click_on_map(page: Page, east_m: float, north_m: float) -> None:
    """Click the map where the point (east, north) is drawn."""
    where: dict[str, float] = await page.evaluate(
        "([east, north]) => window.d2caf.toScreen(east, north)", [east_m, north_m]
    )
    await page.mouse.click(where["x"], where["y"])


async def browse(
    context: BrowserContext,
    server: TopsideServer,
    paced: PacedSquad,
    squad: SquadSimulation,
    tmp_path: Path,
) -> None:
    service = OperatorService(topside_app(squad))
    page = await context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    await page.goto(server.url)
    await _check_the_map(page, squad)
    task_id, row = await _inject_by_clicking(page, service, paced, squad)
    await _cancel_with_the_button(page, row, service, paced, squad, task_id)
    await _check_the_tables(page, service, paced, tmp_path)
    assert errors == [], errors


async def _check_the_map(page: Page, squad: SquadSimulation) -> None:
    # every vehicle of the squad is on the map, the gateway as a station, the area drawn
    vehicles = page.locator("#map [data-vehicle]")
    await expect(vehicles).to_have_count(len(squad.nodes), timeout=EXPECT_MS)
    assert len(squad.nodes) == 4
    names = {await vehicles.nth(i).get_attribute("data-vehicle") for i in range(4)}
    assert names == set(squad.nodes) == {"survey-1", "reacq-mavlink", "reacq-can", "reacq-ccl"}
    await expect(page.locator('#map [data-station="gateway-1"]')).to_have_count(1)
    await expect(page.locator("#map #area")).to_have_count(1)
    await expect(page.locator("#map img.background")).to_have_count(1)  # the shipped chart
    await expect(page.locator("#connection")).to_have_attribute("data-state", "live")
    # the gateway's survey task is listed and drawn, coloured by its state
    survey = next(iter(squad.tasks))
    await expect(page.locator(f'#tasks tr[data-task-id="{survey}"]')).to_have_count(
        1, timeout=EXPECT_MS
    )
    drawn = page.locator(f'#map [data-task-id="{survey}"]')
    await expect(drawn).to_have_attribute("data-state", re.compile("^(open|claimed|active)$"))


async def _inject_by_clicking(
    page: Page, service: OperatorService, paced: PacedSquad, squad: SquadSimulation
) -> tuple[str, Locator]:
    # inject by clicking on the map: the form opens at the clicked point
    await click_on_map(page, 1200.0, 700.0)
    form = page.locator("#inject-form")
    await expect(form).to_be_visible()
    east = float(await page.locator("#inject-east").input_value())
    north = float(await page.locator("#inject-north").input_value())
    assert abs(east - 1200.0) < 10 and abs(north - 700.0) < 10, (east, north)
    await page.select_option("#inject-type", "identify")
    await page.select_option("#inject-priority", "5")
    await page.click("#inject-submit")
    await expect(page.locator("#inject-message")).to_contain_text("injected", timeout=EXPECT_MS)
    task_id = await form.get_attribute("data-injected")
    assert task_id is not None and task_id.startswith("5/")

    # the gateway has it (the operator view), then every instance of the squad
    listed = {task["id"]: task for task in service.tasks()}
    assert listed[task_id]["task_type"] == "identify"
    assert listed[task_id]["priority"] == 5
    assert abs(listed[task_id]["east_m"] - east) < 1 and abs(listed[task_id]["north_m"] - north) < 1
    ident = TaskId.parse(task_id)

    def known_everywhere() -> bool:
        return all(
            app.tasks is not None and app.tasks.get(ident) is not None
            for app in squad.apps.values()
        )

    assert await sim_until(paced, known_everywhere, within_s=PROPAGATION_S), {
        name: app.tasks is not None and app.tasks.get(ident) is not None
        for name, app in squad.apps.items()
    }
    assert len(squad.apps) == 4  # three vehicles onboard and the gateway (for the fourth)
    for app in squad.apps.values():
        known = None if app.tasks is None else app.tasks.get(ident)
        assert known is not None and known.task_type == "identify"
    row = page.locator(f'#tasks tr[data-task-id="{task_id}"]')
    await expect(row).to_have_count(1, timeout=EXPECT_MS)
    await expect(page.locator(f'#map [data-task-id="{task_id}"]')).to_have_count(1)
    return task_id, row


async def _cancel_with_the_button(
    page: Page,
    row: Locator,
    service: OperatorService,
    paced: PacedSquad,
    squad: SquadSimulation,
    task_id: str,
) -> None:
    ident = TaskId.parse(task_id)
    # cancel through the page's button
    await row.locator("button[data-cancel]").click()
    await expect(row).to_have_attribute("data-state", "cancelled", timeout=EXPECT_MS)
    await expect(row.locator("button[data-cancel]")).to_be_disabled()
    assert service.task(task_id)["state"] == "cancelled"

    def cancelled_everywhere() -> bool:
        return all(_state(app.tasks, ident) is TaskState.CANCELLED for app in squad.apps.values())

    assert await sim_until(paced, cancelled_everywhere, within_s=PROPAGATION_S), {
        name: _state(app.tasks, ident) for name, app in squad.apps.items()
    }


async def _check_the_tables(
    page: Page, service: OperatorService, paced: PacedSquad, tmp_path: Path
) -> None:
    # the tables: every collaborator the gateway heard, with its liveness; the link's figures
    heard = {str(c["id"]): c["liveness"] for c in service.collaborators(paced.now_s)}
    assert heard, "the gateway heard no one"
    rows = page.locator("#collaborators tr[data-collaborator]")
    await expect(rows).to_have_count(len(heard), timeout=EXPECT_MS)
    await expect(page.locator('#links tr[data-stream="acoustic"]')).to_have_count(1)
    await page.wait_for_timeout(600)  # one more push: the tracks have grown
    shot = tmp_path / "topside.png"
    await page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000


async def scenario(tmp_path: Path, chromium: Any) -> None:
    squad = SquadSimulation(load_default_scenario(), seed=1)
    stop = asyncio.Event()
    ready: dict[str, Any] = {}
    started = asyncio.Event()

    def on_ready(server: TopsideServer, paced: PacedSquad) -> None:
        ready.update(server=server, paced=paced)
        started.set()

    running = asyncio.create_task(
        serve_simulation_async(squad, pace=PACE, port=0, stop=stop, on_ready=on_ready)
    )
    try:
        await asyncio.wait_for(started.wait(), timeout=30)
        server, paced = ready["server"], ready["paced"]
        assert server.host == "127.0.0.1"
        async with chromium.context(viewport=(1400, 900)) as context:
            await browse(context, server, paced, squad, tmp_path)
    finally:
        stop.set()
        run = await asyncio.wait_for(running, timeout=30)
    assert run.sim_time_s > 0


def test_the_page_shows_the_squad_injects_by_clicking_and_cancels(
    tmp_path: Path, chromium: Any
) -> None:
    asyncio.run(scenario(tmp_path, chromium))  # a missing browser fails, saying how to install it


# -- another origin on the same machine (issue 16 point 1) ---------------------------------------
ATTACK_JS = """
(async () => {
  const target = "http://127.0.0.1:%(port)d";
  const task = JSON.stringify({task_type: "identify", east_m: 11, north_m: 22});
  const results = {};
  async function attempt(name, run) {
    try { results[name] = String(await run()); } catch (error) { results[name] = "error: " + error; }
  }
  // writes a page may send anywhere without a preflight: the browser sends them, blind
  await attempt("post_text_plain", async () => {
    const r = await fetch(target + "/api/tasks", {method: "POST", mode: "no-cors",
      headers: {"Content-Type": "text/plain"}, body: task});
    return r.type;
  });
  await attempt("cancel_no_cors", async () => {
    const r = await fetch(target + "/api/tasks/%(victim)s/cancel", {method: "POST",
      mode: "no-cors", body: "{}"});
    return r.type;
  });
  await attempt("form_post", () => new Promise((resolve) => {
    const frame = document.createElement("iframe");
    frame.name = "sink";
    document.body.appendChild(frame);
    const form = document.createElement("form");
    form.method = "POST"; form.enctype = "text/plain"; form.target = "sink";
    form.action = target + "/api/tasks";
    const field = document.createElement("input");
    field.name = task.slice(0, -1) + ', "x": "'; field.value = '"}';
    form.appendChild(field);
    document.body.appendChild(form);
    frame.onload = () => resolve("submitted");
    form.submit();
  }));
  // a write with JSON needs a preflight, which is never granted
  await attempt("post_json", async () => {
    const r = await fetch(target + "/api/tasks", {method: "POST",
      headers: {"Content-Type": "application/json"}, body: task});
    return r.status;
  });
  // reads: the answers are not this page's to see
  await attempt("read_state", async () => (await fetch(target + "/api/state")).text());
  await attempt("read_session", async () => (await fetch(target + "/api/session")).text());
  await attempt("websocket", () => new Promise((resolve) => {
    const socket = new WebSocket("ws://127.0.0.1:%(port)d/api/events");
    let heard = 0;
    socket.onmessage = (message) => { heard += 1; results.leaked = message.data.slice(0, 80); };
    socket.onclose = () => resolve("closed after " + heard + " messages");
    setTimeout(() => resolve("still open after " + heard + " messages"), 5000);
  }));
  window.results = results;
  document.title = "done";
})();
"""


async def attacker_site(port: int, victim: str) -> web.AppRunner:
    """A second local HTTP server (another origin): a page whose script attacks the topside."""
    script = ATTACK_JS % {"port": port, "victim": victim}
    html = f"<!doctype html><title>attacking</title><body><script>{script}</script></body>"

    async def index(request: web.Request) -> web.Response:
        return web.Response(text=html, content_type="text/html")

    app = web.Application()
    app.router.add_get("/", index)
    runner = web.AppRunner(app, access_log=None)
    await runner.setup()
    await web.TCPSite(runner, "127.0.0.1", 0).start()
    return runner


async def defend(context: BrowserContext, app: Application) -> None:
    service = OperatorService(app)
    victim = service.inject("reacquire", 100.0, 100.0, now_s=100.0)["id"]
    server = TopsideServer(lambda: service, lambda: 100.0, push_period_s=0.1)
    await server.start()
    attacker = await attacker_site(server.port, victim)
    try:
        attacker_port = int(attacker.addresses[0][1])
        assert attacker_port != server.port
        page = await context.new_page()
        await page.goto(f"http://127.0.0.1:{attacker_port}/")
        await expect(page).to_have_title("done", timeout=30_000)
        results: dict[str, str] = await page.evaluate("window.results")

        # nothing was written: the one task is still the only one, and still open
        assert [task["id"] for task in service.tasks()] == [victim], results
        assert service.task(victim)["state"] == "open", results
        # nothing was read: each read failed in the browser, the WebSocket heard nothing
        assert results["read_state"].startswith("error: "), results
        assert results["read_session"].startswith("error: "), results
        assert results["post_json"].startswith("error: "), results
        assert results["websocket"] == "closed after 0 messages", results
        assert "leaked" not in results, results
        # and it was the server that refused them (the blind writes did reach it)
        assert server.refused >= 6, (server.refused, results)

        # a name rebound to 127.0.0.1 is not the page's address: refused whole
        rebound = await page.goto(f"http://rebound.test:{server.port}/")
        assert rebound is not None and rebound.status == 403
        state = await page.goto(f"http://rebound.test:{server.port}/api/state")
        assert state is not None and state.status == 403

        # the page itself still can: inject by clicking on the map, cancel with the button
        own = await context.new_page()
        await own.goto(server.url)
        await expect(own.locator("body")).to_have_attribute("data-writes", "yes")
        await expect(own.locator(f'#tasks tr[data-task-id="{victim}"]')).to_have_count(1)
        await click_on_map(own, 60.0, 140.0)  # the map shows 80 m around the one task
        await own.select_option("#inject-type", "identify")
        await own.click("#inject-submit")
        await expect(own.locator("#inject-message")).to_contain_text("injected")
        made = await own.locator("#inject-form").get_attribute("data-injected")
        assert made is not None and service.task(made)["task_type"] == "identify"
        row = own.locator(f'#tasks tr[data-task-id="{made}"]')
        await row.locator("button[data-cancel]").click()
        await expect(row).to_have_attribute("data-state", "cancelled", timeout=EXPECT_MS)
        assert service.task(made)["state"] == "cancelled"
        await read_only(context, service, victim)
    finally:
        await attacker.cleanup()
        await server.stop()


async def read_only(context: BrowserContext, service: OperatorService, victim: str) -> None:
    """A page that takes no writes offers none: no inject form, no cancel button."""
    server = TopsideServer(lambda: service, lambda: 100.0, writes=False)
    await server.start()
    try:
        page = await context.new_page()
        await page.goto(server.url)
        await expect(page.locator("body")).to_have_attribute("data-writes", "no")
        await expect(page.locator("#map-hint")).to_contain_text("read-only")
        row = page.locator(f'#tasks tr[data-task-id="{victim}"]')
        await expect(row.locator("button[data-cancel]")).to_be_disabled()
        await click_on_map(page, 60.0, 140.0)
        await expect(page.locator("#inject-form")).to_be_hidden()
        assert service.task(victim)["state"] == "open"
    finally:
        await server.stop()


async def attack(chromium: Any, app: Application) -> None:
    try:
        rebound = "--host-resolver-rules=MAP rebound.test 127.0.0.1"
        async with chromium.context(viewport=(1200, 800), args=[rebound]) as context:
            await defend(context, app)
    finally:
        app.close()


def test_a_page_of_another_origin_can_neither_write_nor_read(
    chromium: Any, topside_app: Any
) -> None:
    asyncio.run(attack(chromium, topside_app(1)))
