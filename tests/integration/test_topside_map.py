"""The operator's map in a real browser (Debian's chromium through Playwright: the ``chromium``
fixture of ``conftest.py``): zoom with the wheel, pan by dragging, fit to the squad, the scale bar
and the north arrow, a vehicle selected into its panel, names in every table, and vehicles whose
reports are stale or lost marked on the map (each differently). The squad is a fixed picture
(the server's ``extra``: three vehicles, one of them a gateway's detached vehicle, their
collaborators' liveness), so that what the page must show is known. Screenshots of a laptop's
1366 x 768 screen go to ``docs/img/`` (shown in docs/running-a-squad.md)."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from playwright.async_api import Page, expect

from d2caf.operator import OperatorService
from d2caf.topside import TopsideServer
from d2caf.topside.server import Background
from d2caf_sitl.plot import sea_chart

EXPECT_MS = 15_000

DOCS_IMG = Path(__file__).resolve().parents[2] / "docs" / "img"
NOW_S = 5000.0
BACKGROUND_M = (-200.0, -200.0, 1800.0, 1300.0)
VEHICLES = [
    {"name": "survey-1", "id": 1, "east_m": 300.0, "north_m": 900.0, "heading_deg": 90.0,
     "speed_mps": 2.0, "depth_m": 12.0, "energy_wh": 600.0, "adapter": "mavlink",
     "d2caf": "onboard", "task": "1/1", "track": [[0, 900], [150, 900], [300, 900]]},
    {"name": "reacq-can", "id": 2, "east_m": 1200.0, "north_m": 400.0, "heading_deg": 200.0,
     "speed_mps": 0.0, "depth_m": 5.0, "energy_wh": 400.0, "adapter": "can",
     "d2caf": "onboard", "task": None, "track": [[1000, 0], [1200, 400]]},
    {"name": "reacq-ccl", "id": 3, "east_m": 700.0, "north_m": 200.0, "heading_deg": 0.0,
     "speed_mps": 1.5, "depth_m": 8.0, "energy_wh": 800.0, "adapter": "ccl",
     "d2caf": "detached", "task": "1/2", "track": [[700, 0], [700, 200]]},
]  # fmt: skip
COLLABORATORS = [
    {"id": 1, "liveness": "alive", "age_s": 12.0, "messages_heard": 40, "energy_pct": 60.0,
     "current_task": {"task_id": {"creator": 1, "sequence": 1}, "progress_pct": 48.0},
     "link": {"frames_heard": 37, "frames_lost": 3, "frame_age_s": 12.0, "via": None}},
    {"id": 2, "liveness": "stale", "age_s": 700.0, "messages_heard": 9, "energy_pct": 40.0,
     "current_task": None},
    {"id": 4, "liveness": "lost", "age_s": 2400.0, "messages_heard": 3, "energy_pct": None,
     "current_task": None},
]  # fmt: skip
VEHICLES.append(
    {"name": "reacq-lost", "id": 4, "east_m": 1500.0, "north_m": 1000.0, "heading_deg": 0.0,
     "speed_mps": None, "depth_m": None, "energy_wh": None, "adapter": "mavlink",
     "d2caf": "onboard", "task": None, "track": []}
)  # fmt: skip


def task(ident: str, state: str, east_m: float, north_m: float, **more: Any) -> dict[str, Any]:
    entry = {"id": ident, "task_type": "reacquire", "state": state, "east_m": east_m,
             "north_m": north_m, "vehicle": None, "progress_pct": 0.0, "priority": 3, "area": None}  # fmt: skip
    return {**entry, **more}


TASKS = [
    # the one survey-1 runs, under its icon: its table row shows what survey-1 last reported
    task("1/1", "active", 300.0, 900.0, vehicle=1, progress_pct=10.0),
    task("1/2", "active", 700.0, 200.0, vehicle=3, progress_pct=20.0),
    # two at one point: their labels one under the other
    task("1/3", "open", 1000.0, 700.0),
    task("1/4", "failed", 1000.0, 700.0, task_type="identify"),
]


def picture() -> dict[str, Any]:
    return {
        "tasks": TASKS,
        "area": {"east_min_m": 0, "north_min_m": 0, "east_max_m": 1600, "north_max_m": 1100},
        "vehicles": VEHICLES,
        "collaborators": COLLABORATORS,
        "stations": [{"name": "gateway-1", "id": 5, "east_m": 800.0, "north_m": -50.0}],
        "contacts": [{"id": 7, "east_m": 400.0, "north_m": 500.0, "time_s": 900.0}],
    }


async def view(page: Page) -> dict[str, float]:
    result: dict[str, float] = await page.evaluate(
        """() => { const m = window.d2caf.map, c = m.getCenter();
                   return {zoom: m.getZoom(), east: c.lng, north: c.lat}; }"""
    )
    return result


async def changed(page: Page, before: dict[str, float]) -> dict[str, float]:
    """The view once it differs from ``before`` and Leaflet's zoom animation is over."""
    await page.wait_for_function(
        """(zoom) => { const m = window.d2caf.map;
                       return m.getZoom() !== zoom && !m._animatingZoom && !m._panAnim?._inProgress; }""",
        arg=before["zoom"],
        timeout=EXPECT_MS,
    )
    return await view(page)


async def drive(page: Page, server: TopsideServer, service: OperatorService) -> None:
    await marks_and_controls(page, server)
    await the_timeline_lists_changes(page, service)
    await tasks_are_readable(page)
    await zoom_pan_and_fit(page)
    await select_vehicles(page)
    await names_everywhere(page)


async def marks_and_controls(page: Page, server: TopsideServer) -> None:
    await page.set_viewport_size({"width": 1366, "height": 768})
    await page.goto(server.url)
    vehicles = page.locator("#map [data-vehicle]")
    await expect(vehicles).to_have_count(len(VEHICLES), timeout=EXPECT_MS)
    await expect(page.locator("#map #area")).to_have_count(1)
    await expect(page.locator(".leaflet-control-scale-line")).to_contain_text("m")
    await expect(page.locator("#north-arrow")).to_be_visible()
    # the background image under the map, over its bounds
    image = page.locator("#map img.background")
    await expect(image).to_have_count(1)
    await page.wait_for_function(
        "() => { const i = document.querySelector('#map img.background');"
        " return i && i.complete && i.naturalWidth > 0; }",
        timeout=EXPECT_MS,
    )
    assert (await image.get_attribute("src") or "").endswith("/api/background")
    shown = await image.bounding_box()
    corner: dict[str, float] = await page.evaluate(
        "([e, n]) => window.d2caf.toScreen(e, n)", [BACKGROUND_M[0], BACKGROUND_M[3]]
    )
    assert shown is not None
    assert abs(shown["x"] - corner["x"]) < 2 and abs(shown["y"] - corner["y"]) < 2
    # with the squad's datum: a latitude and longitude grid, labelled in degrees and minutes
    await expect(page.locator(".grid-label").first).to_be_attached()
    labels = await page.locator(".grid-label").all_inner_texts()
    assert any(text.startswith("43°") and text.endswith("N") for text in labels), labels
    assert any(text.startswith("6°") and text.endswith("E") for text in labels), labels
    # stale and lost vehicles are marked, each its own way; the others are not
    marks = {
        await vehicles.nth(i).get_attribute("data-vehicle"): await vehicles.nth(i).get_attribute(
            "data-liveness"
        )
        for i in range(len(VEHICLES))
    }
    assert marks == {
        "survey-1": "alive",
        "reacq-can": "stale",
        "reacq-ccl": "unknown",
        "reacq-lost": "lost",
    }
    stale = page.locator('#map [data-vehicle="reacq-can"]')
    lost = page.locator('#map [data-vehicle="reacq-lost"]')
    alive = page.locator('#map [data-vehicle="survey-1"]')
    styles = [
        await item.evaluate("e => [getComputedStyle(e).borderStyle, getComputedStyle(e).opacity]")
        for item in (alive, stale, lost)
    ]
    assert styles[0] == ["none", "1"] and styles[1][0] == "dashed" and styles[2][0] == "solid"
    assert float(styles[2][1]) < float(styles[1][1]) < 1.0, styles
    await page.screenshot(path=str(DOCS_IMG / "topside-map.png"))


async def tasks_are_readable(page: Page) -> None:
    # the labels of two tasks at one point do not overprint; an active task shows round its
    # vehicle (its ring is wider than the vehicle's icon)
    labels = [page.locator(f'#map [data-task-id="{i}"] ~ .task-label') for i in ("1/3", "1/4")]
    first, second = [await label.bounding_box() for label in labels]
    assert first is not None and second is not None
    assert (
        first["y"] + first["height"] <= second["y"] or second["y"] + second["height"] <= first["y"]
    )
    ring = await page.locator('#map [data-task-id="1/1"]').bounding_box()
    icon = await page.locator('#map [data-vehicle="survey-1"]').bounding_box()
    assert ring is not None and icon is not None and ring["width"] > icon["width"]
    # the progress of a running task is its vehicle's last report, not the task's older figure
    row = page.locator('#tasks tr[data-task-id="1/1"]')
    await expect(row).to_contain_text("48 %")
    await expect(row).to_contain_text("survey-1 (1)")


async def zoom_pan_and_fit(page: Page) -> None:
    # zoom with the wheel over the map, then pan by dragging it
    before = await view(page)
    box = await page.locator("#map").bounding_box()
    assert box is not None and box["width"] >= 600 and box["height"] >= 500  # 1366 x 768
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    await page.mouse.move(cx, cy)
    await page.mouse.wheel(0, -300)
    zoomed = await changed(page, before)
    assert zoomed["zoom"] > before["zoom"], (before, zoomed)
    scale_text = await page.locator(".leaflet-control-scale-line").inner_text()
    await page.mouse.move(cx, cy)
    await page.mouse.down()
    await page.mouse.move(cx - 200, cy + 100, steps=8)
    await page.mouse.up()
    panned = await view(page)
    assert panned["zoom"] == zoomed["zoom"]
    assert panned["east"] > zoomed["east"] and panned["north"] > zoomed["north"], (zoomed, panned)
    assert await page.locator("#inject-form").is_hidden()  # a drag is no click on the map
    await page.mouse.move(cx + 10, cy + 10)
    await expect(page.locator("#cursor")).to_contain_text("east ")
    await expect(page.locator("#cursor")).to_contain_text("°, 6.0")  # and where on the earth
    # fit to the squad: back to a view of all of it
    await page.click("#fit")
    fitted = await view(page)
    assert fitted["zoom"] < zoomed["zoom"]
    assert scale_text != await page.locator(".leaflet-control-scale-line").inner_text()


async def select_vehicles(page: Page) -> None:
    # select a vehicle: its panel, and its row marked
    await page.locator('#map [data-vehicle="survey-1"]').click()
    panel = page.locator("#vehicle-panel")
    await expect(panel).to_be_visible()
    await expect(page.locator("#panel-name")).to_have_text("survey-1")
    await expect(page.locator("#panel-speed")).to_have_text("2.0 m/s")
    await expect(page.locator("#panel-depth")).to_have_text("12.0 m")
    await expect(page.locator("#panel-heading")).to_have_text("90°")
    await expect(page.locator("#panel-energy")).to_have_text("60 %")
    await expect(page.locator("#panel-task")).to_have_text("1/1, 48 %")
    await expect(page.locator("#panel-age")).to_have_text("0:12 ago")
    await expect(page.locator("#panel-link")).to_have_text(
        "3/40 (8 %) frames lost, last one 0:12 ago"
    )
    await expect(page.locator('#map [data-vehicle="survey-1"]')).to_have_attribute(
        "data-selected", "yes"
    )
    await expect(page.locator('#vehicles tr[data-vehicle="survey-1"]')).to_have_attribute(
        "data-selected", "yes"
    )
    assert await page.locator("#inject-form").is_hidden()  # a vehicle's click is its own
    # the stale one from its row in the table: the panel says so
    await page.locator('#vehicles tr[data-vehicle="reacq-can"]').click()
    await expect(page.locator("#panel-liveness")).to_have_text("stale")
    await expect(page.locator("#panel-age")).to_have_text("11:40 ago")
    await page.screenshot(path=str(DOCS_IMG / "topside-selected.png"))
    await page.click("#panel-close")
    await expect(panel).to_be_hidden()


async def the_timeline_lists_changes(page: Page, service: OperatorService) -> None:
    # the world model's changes of tasks, newest first, as they come
    made = service.inject("identify", 50.0, 60.0, now_s=NOW_S)["id"]
    rows = page.locator(f'#timeline tr[data-task="{made}"]')
    await expect(rows).to_have_count(1, timeout=EXPECT_MS)
    await expect(rows.first).to_contain_text("new → open")
    service.cancel(made, now_s=NOW_S + 60)
    await expect(rows).to_have_count(2, timeout=EXPECT_MS)
    await expect(page.locator("#timeline tbody tr").first).to_have_attribute("data-to", "cancelled")
    await expect(rows.first).to_contain_text("open → cancelled")


async def names_everywhere(page: Page) -> None:
    # names everywhere: the gateway's detached vehicle has its row, collaborators their names
    rows = page.locator("#vehicles tr[data-vehicle]")
    await expect(rows).to_have_count(len(VEHICLES))
    await expect(page.locator('#vehicles tr[data-vehicle="reacq-ccl"]')).to_contain_text("1/2")
    await expect(page.locator('#collaborators tr[data-collaborator="1"]')).to_contain_text(
        "survey-1 (1)"
    )


def test_the_map_zooms_pans_selects_and_marks_stale_vehicles(
    tmp_path: Path, chromium: Any, topside_app: Any
) -> None:
    app = topside_app(9)
    service = OperatorService(app)
    chart = tmp_path / "chart.png"
    sea_chart(BACKGROUND_M, chart, pixels_per_m=0.2)
    server = TopsideServer(
        lambda: service,
        lambda: NOW_S,
        extra=picture,
        push_period_s=0.2,
        datum=(43.0, 6.0),
        background=Background(chart, BACKGROUND_M),
    )

    async def scenario() -> None:
        await server.start()
        try:
            async with chromium.context() as context:
                page = await context.new_page()
                errors = chromium.page_errors(page)
                await drive(page, server, service)
            assert errors == [], errors
        finally:
            await server.stop()
            app.close()

    asyncio.run(scenario())
