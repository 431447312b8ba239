"""The topside server's HTTP API and WebSocket, through aiohttp's test client (loopback only).

The instance behind it is a real Application (a topside, no agent) with a real OperatorService,
on an ideal in-memory medium with a peer that hears what it sends.
"""

from __future__ import annotations

import asyncio
import io
import json
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from aiohttp.test_utils import TestClient, TestServer

from d2caf.app import Application
from d2caf.config import parse_config
from d2caf.errors import ConfigError, UsageError
from d2caf.operator import OperatorService
from d2caf.runtime.runner import JsonLog
from d2caf.tasks import TaskId, TaskState
from d2caf.topside import TopsideServer, run_topside
from d2caf.topside.guard import TOKEN_HEADER
from d2caf.topside.run import serve_topside
from d2caf.transport import IdealMedium, MediumHub


def config(node: int) -> Any:
    document = {
        "instance": {"id": node, "name": f"node-{node}"},
        "message_sets": ["d2caf"],
        "task_dictionary": "mcm",
        "streams": {
            "acoustic": {
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
                "frame": {"auth_key_hex": "ab" * 16},
                "queues": {"d2caf.Task": {"priority": 4.0, "ack": True}},
            }
        },
    }
    return parse_config(document, f"node-{node}.yaml")


class Clock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


class Squad:
    """A topside (1) and a peer (2) on an ideal medium."""

    def __init__(self) -> None:
        hub = MediumHub(IdealMedium())
        self.topside = Application.build(config(1), transports={"acoustic": hub.transport(1)})
        self.peer = Application.build(config(2), transports={"acoustic": hub.transport(2)})
        self.service = OperatorService(self.topside)
        self.clock = Clock()

    def run(self, seconds: float) -> None:
        end_s = self.clock.now_s + seconds
        while self.clock.now_s < end_s:
            self.topside.step(self.clock.now_s)
            self.peer.step(self.clock.now_s)
            self.clock.now_s += 1.0

    def close(self) -> None:
        self.topside.close()
        self.peer.close()


Body = Callable[[TestClient[Any, Any], Squad], Awaitable[None]]


async def session_token(client: TestClient[Any, Any]) -> str:
    """A page session's anti-CSRF token, as the page gets it when it loads."""
    answer = await client.get("/api/session")
    assert answer.status == 200
    token = (await answer.json())["token"]
    assert isinstance(token, str) and token
    return token


async def write(client: TestClient[Any, Any], url: str, **options: Any) -> Any:
    """A POST the way the page sends it: JSON, with its session's token."""
    headers = {TOKEN_HEADER: await session_token(client), **options.pop("headers", {})}
    return await client.post(url, headers=headers, **options)


def with_client(body: Body, **options: Any) -> None:
    squad = Squad()
    server = TopsideServer(lambda: squad.service, squad.clock, **options)

    async def main() -> None:
        async with TestClient(TestServer(server.app)) as client:
            await body(client, squad)

    try:
        asyncio.run(main())
    finally:
        squad.close()


def test_the_page_and_its_files_are_served_locally() -> None:
    async def body(client: TestClient[Any, Any], squad: Squad) -> None:
        page = await client.get("/")
        assert page.status == 200
        html = await page.text()
        assert 'id="map"' in html and "/static/topside.js" in html and "/static/topside.css" in html
        assert "http://" not in html.replace('xmlns="http://www.w3.org/2000/svg"', "")
        assert "https://" not in html
        script = await client.get("/static/topside.js")
        assert script.status == 200 and "WebSocket" in await script.text()
        assert (await client.get("/static/topside.css")).status == 200
        assert (await client.get("/static/../server.py")).status in (403, 404)
        assert (await client.get("/static/missing.js")).status == 404

    with_client(body)


def test_the_state_has_status_tasks_collaborators_links_and_task_types() -> None:
    async def body(client: TestClient[Any, Any], squad: Squad) -> None:
        squad.peer.inject_task("reacquire", 10.0, 20.0, now_s=squad.clock.now_s)
        squad.run(10)
        answer = await client.get("/api/state")
        assert answer.status == 200
        state = await answer.json()
        assert state["time_s"] == squad.clock.now_s
        assert state["status"]["id"] == 1 and state["status"]["topside"] is True
        assert [task["id"] for task in state["tasks"]] == ["2/0"]
        assert state["tasks"][0]["state"] == "open"
        assert [c["id"] for c in state["collaborators"]] == [2]
        assert state["collaborators"][0]["liveness"] == "alive"
        assert state["links"]["acoustic"]["frames_received"] >= 1
        types = {t["name"]: t["geometry"] for t in state["task_types"]}
        assert types == {
            "survey": "area",
            "reacquire": "point",
            "identify": "point",
            "neutralize": "point",
            "clearance": "area",
        }
        assert state["area"] is None and state["vehicles"] == []

    with_client(body)


def test_a_task_injected_over_http_is_created_here_and_reaches_the_squad() -> None:
    async def body(client: TestClient[Any, Any], squad: Squad) -> None:
        answer = await write(
            client,
            "/api/tasks",
            json={"task_type": "identify", "east_m": 300, "north_m": -40, "priority": 6},
        )
        assert answer.status == 201, await answer.text()
        task = await answer.json()
        assert (task["id"], task["task_type"], task["priority"]) == ("1/0", "identify", 6)
        assert [t["id"] for t in squad.service.tasks()] == ["1/0"]
        squad.run(10)
        heard = squad.peer.tasks.get(TaskId(1, 0)) if squad.peer.tasks else None
        assert heard is not None and (heard.east_m, heard.north_m) == (300.0, -40.0)
        survey = await write(
            client,
            "/api/tasks",
            json={
                "task_type": "survey",
                "east_m": 0,
                "north_m": 0,
                "area": {"width_m": 200, "length_m": 300},
            },
        )
        assert survey.status == 201, await survey.text()
        assert (await survey.json())["area"]["length_m"] == 300

    with_client(body)


BAD_TASKS: list[tuple[Any, int, str]] = [
    ({"east_m": 1, "north_m": 2}, 400, "task_type: missing"),
    ({"task_type": "identify", "north_m": 2}, 400, "east_m: missing"),
    ({"task_type": "identify", "east_m": 1}, 400, "north_m: missing"),
    ({"task_type": "identify", "east_m": "east", "north_m": 2}, 400, "east_m:"),
    ({"task_type": "identify", "east_m": 1, "north_m": True}, 400, "north_m:"),
    ({"task_type": "identify", "east_m": 1, "north_m": 2, "priority": 9}, 400, "priority:"),
    ({"task_type": "identify", "east_m": 1, "north_m": 2, "priority": "high"}, 400, "priority:"),
    ({"task_type": "asw", "east_m": 1, "north_m": 2}, 400, "task_type:"),
    ({"task_type": "", "east_m": 1, "north_m": 2}, 400, "task_type:"),
    ({"task_type": "survey", "east_m": 1, "north_m": 2}, 400, "area:"),
    ({"task_type": "identify", "east_m": 1, "north_m": 2, "colour": "red"}, 400, "colour:"),
    ([1, 2, 3], 400, "body:"),
    ("identify", 400, "body:"),
]


@pytest.mark.parametrize(("payload", "status", "message"), BAD_TASKS)
def test_a_bad_task_is_refused_with_the_field_named(
    payload: Any, status: int, message: str
) -> None:
    async def body(client: TestClient[Any, Any], squad: Squad) -> None:
        answer = await write(client, "/api/tasks", json=payload)
        assert answer.status == status
        assert (await answer.json())["error"].startswith(message)
        assert squad.service.tasks() == []

    with_client(body)


@pytest.mark.parametrize(
    "raw",
    [b"{not json", b"\xff\xfe", b'{"task_type": "identify", "east_m": NaN, "north_m": 0}', b""],
)
def test_a_body_that_is_not_a_good_json_object_is_refused(raw: bytes) -> None:
    async def body(client: TestClient[Any, Any], squad: Squad) -> None:
        answer = await write(
            client, "/api/tasks", data=raw, headers={"Content-Type": "application/json"}
        )
        assert answer.status == 400
        error = (await answer.json())["error"]
        assert error.startswith(("body:", "east_m:"))
        assert squad.service.tasks() == []

    with_client(body)


def test_a_huge_body_is_refused() -> None:
    async def body(client: TestClient[Any, Any], squad: Squad) -> None:
        huge = json.dumps({"task_type": "identify", "east_m": 1, "north_m": 2, "x": "a" * 100_000})
        answer = await write(
            client, "/api/tasks", data=huge, headers={"Content-Type": "application/json"}
        )
        assert answer.status == 413
        assert squad.service.tasks() == []
        # and the server goes on answering
        assert (await client.get("/api/state")).status == 200

    with_client(body)


def test_cancel_over_http_and_the_errors_of_a_cancel() -> None:
    async def body(client: TestClient[Any, Any], squad: Squad) -> None:
        made = await write(
            client, "/api/tasks", json={"task_type": "reacquire", "east_m": 5, "north_m": 5}
        )
        task_id = (await made.json())["id"]
        creator, sequence = task_id.split("/")
        answer = await write(client, f"/api/tasks/{creator}/{sequence}/cancel", json={})
        assert answer.status == 200
        assert (await answer.json())["state"] == "cancelled"
        assert squad.service.task(task_id)["state"] == "cancelled"
        squad.run(10)
        heard = squad.peer.tasks.get(TaskId(1, 0)) if squad.peer.tasks else None
        assert heard is not None and heard.state is TaskState.CANCELLED
        again = await write(client, f"/api/tasks/{creator}/{sequence}/cancel", json={})
        assert again.status == 409 and "cannot be cancelled" in (await again.json())["error"]
        unknown = await write(client, "/api/tasks/1/99/cancel", json={})
        assert unknown.status == 404 and (await unknown.json())["error"].startswith("task_id:")
        garbage = await write(client, "/api/tasks/nonsense/cancel", json={})
        assert garbage.status == 400 and (await garbage.json())["error"].startswith("task_id:")

    with_client(body)


def test_the_websocket_pushes_the_state_and_its_changes() -> None:
    async def body(client: TestClient[Any, Any], squad: Squad) -> None:
        socket = await client.ws_connect("/api/events")
        first = json.loads(await socket.receive_str(timeout=30))
        assert first["type"] == "state" and first["state"]["tasks"] == []
        squad.service.inject("identify", 1.0, 2.0, now_s=squad.clock.now_s)
        for _ in range(100):
            message = json.loads(await socket.receive_str(timeout=30))
            if message["state"]["tasks"]:
                break
        assert [t["id"] for t in message["state"]["tasks"]] == ["1/0"]
        await socket.close()

    with_client(body, push_period_s=0.02)


class Reporting(OperatorService):
    """Collaborators that report positions (a real topside hears them in d2caf.Status)."""

    def __init__(self, app: Application) -> None:
        super().__init__(app)
        self.positions: list[tuple[float, float]] = []

    def collaborators(self, now_s: float) -> list[dict[str, Any]]:
        east, north = self.positions[-1]
        return [
            {"id": 7, "east_m": east, "north_m": north, "heading_deg": 90.0, "liveness": "alive"}
        ]


def test_without_extra_the_vehicles_and_tracks_come_from_reported_positions() -> None:
    squad = Squad()
    service = Reporting(squad.topside)
    server = TopsideServer(lambda: service, squad.clock)
    try:
        for point in [(0.0, 0.0), (10.0, 0.0), (10.0, 0.0), (20.0, 5.0)]:
            service.positions.append(point)
            state = server.state()
        (vehicle,) = state["vehicles"]
        assert (vehicle["name"], vehicle["east_m"], vehicle["north_m"]) == ("vehicle-7", 20.0, 5.0)
        assert vehicle["track"] == [[0.0, 0.0], [10.0, 0.0], [20.0, 5.0]]
    finally:
        squad.close()


def test_extra_adds_the_simulators_view() -> None:
    squad = Squad()
    area = {"east_min_m": 0, "north_min_m": 0, "east_max_m": 100, "north_max_m": 50}
    vehicles = [{"name": "auv", "east_m": 1.0, "north_m": 2.0, "track": [[0, 0], [1, 2]]}]
    server = TopsideServer(
        lambda: squad.service,
        squad.clock,
        extra=lambda: {"area": area, "vehicles": vehicles, "nan": float("nan")},
    )
    try:
        state = server.state()
        assert state["area"] == area and state["vehicles"] == vehicles
        assert "NaN" not in server._state_message()  # the browser's JSON.parse would choke
    finally:
        squad.close()


def test_the_server_binds_loopback_and_reports_its_port() -> None:
    squad = Squad()
    server = TopsideServer(lambda: squad.service, squad.clock)
    with pytest.raises(UsageError):
        _ = server.port

    async def main() -> None:
        port = await server.start()
        try:
            assert server.host == "127.0.0.1" and port == server.port > 0
            assert server.url == f"http://127.0.0.1:{port}/"
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(b"GET /api/state HTTP/1.0\r\n\r\n")
            answer = await reader.read()
            writer.close()
            assert answer.startswith(b"HTTP/1.0 200") and b'"node-1"' in answer
        finally:
            await server.stop()
            await server.stop()  # safe twice

    try:
        asyncio.run(main())
    finally:
        squad.close()


def test_serve_topside_steps_the_instance_and_serves_it() -> None:
    squad = Squad()
    seen: dict[str, Any] = {}

    async def main() -> None:
        stop = asyncio.Event()

        def ready(server: TopsideServer) -> None:
            seen["url"] = server.url

        async def client() -> None:
            while "url" not in seen:
                await asyncio.sleep(0.01)
            reader, writer = await asyncio.open_connection(
                "127.0.0.1", int(seen["url"].split(":")[2][:-1])
            )
            writer.write(b"GET /api/state HTTP/1.0\r\n\r\n")
            seen["answer"] = await reader.read()
            writer.close()
            stop.set()

        lines = io.StringIO()
        await asyncio.gather(
            serve_topside(squad.topside, port=0, stop=stop, log=JsonLog(lines), on_ready=ready),
            client(),
        )
        seen["log"] = lines.getvalue().splitlines()

    try:
        asyncio.run(main())
    finally:
        squad.close()
    assert b'"topside": true' in seen["answer"]
    assert any('"event": "topside"' in line for line in seen["log"])
    assert any('"event": "stopped"' in line for line in seen["log"])


def test_run_topside_refuses_an_instance_with_agents(tmp_path: Path) -> None:
    path = tmp_path / "onboard.yaml"
    path.write_text(
        "instance: {id: 3, name: auv}\n"
        "task_dictionary: mcm\n"
        "agents:\n"
        "  - {name: auv, vehicle_id: 3, adapter: {kind: mavlink, url: 'udpin:127.0.0.1:1',"
        " datum_lat_deg: 43.0, datum_lon_deg: 6.0}}\n",
        encoding="utf-8",
    )
    with pytest.raises(ConfigError, match="agents: a topside instance has none"):
        run_topside(str(path), port=0)
