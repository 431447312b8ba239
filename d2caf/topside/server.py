"""The topside web server (aiohttp): the page, its JSON API and a WebSocket of live updates.

:class:`TopsideServer` serves one instance's :class:`~d2caf.operator.OperatorService` to a
browser. It runs in the asyncio loop of whatever steps the instance (the real-time runner or the
paced simulator), so a request never sees the instance half way through a step.

Routes::

    GET  /                        the page (static/index.html)
    GET  /static/{file}           its script and style sheet (nothing comes from the internet)
    GET  /api/session             {"token", "writes"}: a page session's anti-CSRF token
    GET  /api/state               status, collaborators, tasks, task trees, waterspace, link
                                  statistics, task types, vehicles, area
    POST /api/tasks               inject: {"task_type", "east_m", "north_m"[, "priority"]}
    POST /api/tasks/{id}/cancel   cancel ("1/3" as /api/tasks/1/3/cancel)
    GET  /api/background          the image under the map, if one was given
    GET  /api/events              WebSocket: {"type": "state", ...} pushed every push_period_s

Every request passes the page's guard first (:mod:`d2caf.topside.guard`: ``Host``, ``Origin``,
and for a write ``application/json``, the session's token in ``X-D2caf-Token`` and a page that
takes writes); a refusal is ``403`` (``415`` for the content type) with the header named. Bad
input gets ``400 {"error": "<field>: ..."}``; an unknown task 404; a refused action (a task
already done, an instance without tasks, no task id left) 409.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from d2caf.errors import D2cafError, UsageError
from d2caf.geo import EARTH_RADIUS_M
from d2caf.operator import OperatorService, RefusedError, UnknownTaskError
from d2caf.topside.guard import TOKEN_HEADER, PageGuard, Refusal, page_writes

__all__ = ["STATIC_DIR", "Background", "TopsideServer"]

STATIC_DIR = Path(__file__).resolve().parent / "static"
_MAX_BODY_BYTES = 16 * 1024
_INJECT_FIELDS = frozenset({"task_type", "east_m", "north_m", "priority", "area", "parameter"})
_TRACK_POINTS = 500
"""Points kept per vehicle track reconstructed from the collaborators' reported positions."""
_HEADERS = {
    # no other page may frame this one (a framed page's own token would click for the framer)
    "Content-Security-Policy": "frame-ancestors 'none'",
    "X-Frame-Options": "DENY",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}
Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def _finite(value: Any) -> Any:
    """JSON the browser can parse: NaN and infinities become null, tuples lists."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _json(data: Any, status: int = 200) -> web.Response:
    return web.json_response(_finite(data), status=status)


def _error(status: int, message: str) -> web.Response:
    return _json({"error": message}, status)


class _Timeline:
    """The latest changes of tasks (a state or a vehicle), read from the world model as it
    grows: what the page's timeline lists, newest first."""

    def __init__(self, keep: int = 100) -> None:
        self._seq = 0
        self._last: dict[str, tuple[Any, Any]] = {}
        self._entries: collections.deque[dict[str, Any]] = collections.deque(maxlen=keep)

    def update(self, service: OperatorService) -> list[dict[str, Any]]:
        for _ in range(10):  # at most 10000 new events per state: the rest the next time
            seq, events = service.events_since(self._seq)
            if not events:
                break
            self._seq = seq
            for event in events:
                if event["kind"] == "task":
                    self._add(event)
        return list(reversed(self._entries))

    def _add(self, event: dict[str, Any]) -> None:
        task = str(event["subject"]).partition(":")[2]
        data = event["data"]
        now = (data.get("state"), data.get("vehicle"))
        before = self._last.get(task)
        if now == before:
            return
        self._last[task] = now
        self._entries.append(
            {
                "time_s": event["time_s"],
                "task": task,
                "task_type": data.get("task_type"),
                "from": None if before is None else before[0],
                "to": now[0],
                "vehicle": now[1],
                "cause": event["cause"],
            }
        )


@dataclass(frozen=True)
class Background:
    """An image under the map, as pMarineViewer takes one: ``path`` (PNG, JPEG, ...) stretched
    over ``bounds_m``, ``(east_min_m, north_min_m, east_max_m, north_max_m)``."""

    path: Path
    bounds_m: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        e0, n0, e1, n1 = self.bounds_m
        if not all(math.isfinite(x) for x in self.bounds_m) or not (e0 < e1 and n0 < n1):
            raise UsageError(f"background bounds {self.bounds_m}: need east_min < east_max, "
                             "north_min < north_max")  # fmt: skip
        if not Path(self.path).is_file():
            raise UsageError(f"background {self.path}: no such image file")

    def as_state(self) -> dict[str, Any]:
        e0, n0, e1, n1 = self.bounds_m
        return {"url": "/api/background", "east_min_m": e0, "north_min_m": n0,
                "east_max_m": e1, "north_max_m": n1}  # fmt: skip


class TopsideServer:
    """Serves the topside page for the instance ``service_for()`` returns, at ``clock()`` time.

    ``datum`` (latitude, longitude in degrees) lets the page show latitude and longitude (its
    grid and the cursor's position); ``background`` is an image drawn under the map. ``extra()`` adds keys to the state (the simulator gives
    ``area``, ``vehicles`` with their true tracks, ``stations``, ``contacts`` and its ``datum``);
    without it, vehicles and their tracks come from the positions the collaborators report.

    ``writes``: whether the page takes inject and cancel (:func:`~d2caf.topside.guard.page_writes`:
    by default yes on a loopback ``host``, never off it). ``allowed_origins``: more origins than
    the page's own that may use it (``http://127.0.0.1:9000`` for an SSH tunnel on another port).
    """

    def __init__(
        self,
        service_for: Callable[[], OperatorService],
        clock: Callable[[], float],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        extra: Callable[[], dict[str, Any]] | None = None,
        push_period_s: float = 0.5,
        writes: bool | None = None,
        allowed_origins: Iterable[str] = (),
        datum: tuple[float, float] | None = None,
        background: Background | None = None,
    ) -> None:
        if not push_period_s > 0:
            raise UsageError(f"push_period_s: {push_period_s} is not positive")
        self.guard = PageGuard(writes=page_writes(host, writes), allowed_origins=allowed_origins)
        self.refused = 0
        """How many requests the guard refused (another origin, a foreign Host, no token...)."""
        self._service_for = service_for
        self._clock = clock
        self.host = host
        self._requested_port = port
        self._extra = extra
        self._push_period_s = push_period_s
        self._datum = None if datum is None else _datum(*datum)
        self._background = background
        self._timeline = _Timeline()
        self._tracks: dict[int, list[list[float]]] = {}
        self._sockets: set[web.WebSocketResponse] = set()
        self._runner: web.AppRunner | None = None
        self._port: int | None = None
        self.app = self._build()

    # -- lifecycle ------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        """The port actually bound (after :meth:`start`)."""
        if self._port is None:
            raise UsageError("the topside server is not started")
        return self._port

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    async def start(self) -> int:
        """Bind and serve; returns the port (a free one when ``port=0``)."""
        if self._runner is not None:
            return self.port
        runner = web.AppRunner(self.app, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, self.host, self._requested_port)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            raise UsageError(
                f"port: cannot listen on {self.host}:{self._requested_port}: {exc.strerror or exc}"
            ) from None
        self._runner = runner
        addresses = runner.addresses
        self._port = int(addresses[0][1]) if addresses else self._requested_port
        return self._port

    async def stop(self) -> None:
        """Close the live connections and stop serving; safe twice."""
        if self._runner is not None:
            await self._runner.cleanup()  # on_shutdown, then the push loop's cleanup
            self._runner = None

    async def _pushing(self, app: web.Application) -> AsyncIterator[None]:
        # with the web application (start/stop, or aiohttp's test server): the push loop
        pusher = asyncio.get_running_loop().create_task(self._push_loop())
        yield
        pusher.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await pusher

    async def _close_sockets(self, app: web.Application) -> None:
        for socket in list(self._sockets):
            await socket.close()
        self._sockets.clear()

    # -- the state --------------------------------------------------------------------------------
    def state(self) -> dict[str, Any]:
        """Everything the page draws, as plain data."""
        service = self._service_for()
        now_s = self._clock()
        collaborators = service.collaborators(now_s)
        state: dict[str, Any] = {
            "time_s": now_s,
            "status": service.status(now_s),
            "collaborators": collaborators,
            "tasks": service.tasks(),
            "task_tree": service.task_tree(),
            "waterspace": service.waterspace(now_s),
            "links": service.link_stats(now_s),
            "task_types": _task_types(service),
            "area": None,
            "vehicles": self._reported_vehicles(collaborators),
            "stations": [],
            "contacts": [],
            "datum": self._datum,
            "background": None if self._background is None else self._background.as_state(),
            "timeline": self._timeline.update(service),
        }
        if self._extra is not None:
            state.update(self._extra())
        return state

    def _reported_vehicles(self, collaborators: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Vehicles where they last said they were, with the track of what they said."""
        vehicles = []
        for entry in collaborators:
            east, north = entry.get("east_m"), entry.get("north_m")
            if not isinstance(east, int | float) or not isinstance(north, int | float):
                continue
            track = self._tracks.setdefault(int(entry["id"]), [])
            if not track or track[-1] != [east, north]:
                track.append([float(east), float(north)])
                if len(track) > _TRACK_POINTS:
                    del track[: len(track) - _TRACK_POINTS]
            vehicles.append(
                {
                    "name": f"vehicle-{entry['id']}",
                    "id": entry["id"],
                    "east_m": east,
                    "north_m": north,
                    "heading_deg": entry.get("heading_deg"),
                    "liveness": entry.get("liveness"),
                    "track": list(track),
                }
            )
        return vehicles

    # -- the web application ----------------------------------------------------------------------
    def _build(self) -> web.Application:
        app = web.Application(client_max_size=_MAX_BODY_BYTES, middlewares=[self._guarded])
        app.router.add_get("/", self._index)
        app.router.add_static("/static/", STATIC_DIR, follow_symlinks=False)
        app.router.add_get("/api/session", self._get_session)
        app.router.add_get("/api/state", self._get_state)
        app.router.add_get("/api/tasks", self._get_tasks)
        app.router.add_post("/api/tasks", self._post_task)
        app.router.add_post(r"/api/tasks/{task_id:\d+/\d+}/cancel", self._post_cancel)
        app.router.add_post("/api/tasks/{task_id}/cancel", self._post_cancel)
        app.router.add_get("/api/events", self._events)
        app.router.add_get("/api/background", self._get_background)
        app.on_shutdown.append(self._close_sockets)
        app.on_response_prepare.append(_add_headers)
        app.cleanup_ctx.append(self._pushing)
        return app

    @web.middleware
    async def _guarded(self, request: web.Request, handler: Handler) -> web.StreamResponse:
        transport = request.transport
        sockname = None if transport is None else transport.get_extra_info("sockname")
        try:
            self.guard.check(
                method=request.method,
                host=request.headers.get("Host"),
                origin=request.headers.get("Origin"),
                content_type=request.content_type,
                token=request.headers.get(TOKEN_HEADER),
                local_address=None if not sockname else (str(sockname[0]), int(sockname[1])),
            )
        except Refusal as exc:
            self.refused += 1
            return _error(exc.status, str(exc))
        return await handler(request)

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def _get_background(self, request: web.Request) -> web.StreamResponse:
        if self._background is None:
            return _error(404, "no background image")
        return web.FileResponse(self._background.path)

    async def _get_session(self, request: web.Request) -> web.Response:
        return _json({"token": self.guard.new_token(), "writes": self.guard.writes})

    async def _get_state(self, request: web.Request) -> web.Response:
        return _json(self.state())

    async def _get_tasks(self, request: web.Request) -> web.Response:
        try:
            return _json(self._service_for().tasks(request.query.get("state")))
        except UsageError as exc:
            return _error(400, str(exc))

    async def _post_task(self, request: web.Request) -> web.Response:
        body = await _json_body(request)
        if isinstance(body, web.Response):
            return body
        unknown = sorted(set(body) - _INJECT_FIELDS)
        if unknown:
            return _error(
                400, f"{unknown[0]}: unknown field; known: {', '.join(sorted(_INJECT_FIELDS))}"
            )
        for name in ("task_type", "east_m", "north_m"):
            if name not in body:
                return _error(400, f"{name}: missing")
        return self._act(
            lambda service: service.inject(
                body["task_type"],
                body["east_m"],
                body["north_m"],
                now_s=self._clock(),
                priority=body.get("priority", 3),
                area=body.get("area"),
                parameter=body.get("parameter"),
            ),
            201,
        )

    async def _post_cancel(self, request: web.Request) -> web.Response:
        task_id = request.match_info["task_id"]
        return self._act(lambda service: service.cancel(task_id, now_s=self._clock()), 200)

    def _act(
        self, action: Callable[[OperatorService], dict[str, Any]], status: int
    ) -> web.Response:
        try:
            result = action(self._service_for())
        except UnknownTaskError as exc:
            return _error(404, str(exc))
        except RefusedError as exc:
            return _error(409, str(exc))
        except UsageError as exc:
            return _error(400, str(exc))
        except D2cafError as exc:  # the instance could not do it (a link refused the message)
            return _error(409, str(exc))
        return _json(result, status)

    # -- live updates -------------------------------------------------------------------------------
    async def _events(self, request: web.Request) -> web.StreamResponse:
        socket = web.WebSocketResponse(heartbeat=30.0, max_msg_size=_MAX_BODY_BYTES)
        await socket.prepare(request)
        self._sockets.add(socket)
        try:
            await socket.send_str(self._state_message())
            async for message in socket:  # the page sends nothing; this waits for the close
                if message.type is WSMsgType.ERROR:
                    break
        finally:
            self._sockets.discard(socket)
        return socket

    def _state_message(self) -> str:
        return json.dumps(_finite({"type": "state", "state": self.state()}))

    async def _push_loop(self) -> None:
        while True:
            await asyncio.sleep(self._push_period_s)
            if not self._sockets:
                continue
            try:
                text = self._state_message()
            except Exception:  # one bad state must not end the live updates
                continue
            for socket in list(self._sockets):
                if socket.closed:
                    self._sockets.discard(socket)
                    continue
                try:
                    await socket.send_str(text)
                except (ConnectionError, RuntimeError):  # the page went away mid-send
                    self._sockets.discard(socket)


async def _add_headers(request: web.Request, response: web.StreamResponse) -> None:
    for name, value in _HEADERS.items():
        response.headers.setdefault(name, value)


def _datum(lat_deg: float, lon_deg: float) -> dict[str, float]:
    """The squad's datum for the page's latitude and longitude (``d2caf.geo``'s flat earth)."""
    if not (math.isfinite(lat_deg) and -90.0 < lat_deg < 90.0 and math.isfinite(lon_deg)):
        raise UsageError(f"datum: {lat_deg}, {lon_deg} is no latitude and longitude")
    return {"lat_deg": lat_deg, "lon_deg": lon_deg, "earth_radius_m": EARTH_RADIUS_M}


def _task_types(service: OperatorService) -> list[dict[str, Any]]:
    """What the inject form offers: each type of the instance's dictionary, point or area, its
    parameter's name and unit (``None``: it takes none), and whether it decomposes."""
    tasks = service.app.tasks
    if tasks is None:
        return []
    dictionary = tasks.dictionary
    return [
        {
            "name": name,
            "geometry": dictionary[name].geometry.value,
            "parameter": dictionary[name].parameter,
            "parameter_unit": dictionary[name].parameter_unit,
            "composite": dictionary.decomposition(name) is not None,
        }
        for name in dictionary.names
    ]


async def _json_body(request: web.Request) -> dict[str, Any] | web.Response:
    """The request's JSON object, or the 400 answer that says what is wrong with it."""
    try:
        raw = await request.read()
    except web.HTTPRequestEntityTooLarge:
        return _error(413, f"body: larger than {_MAX_BODY_BYTES} bytes")
    try:
        body = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return _error(400, f"body: not JSON ({exc})")
    if not isinstance(body, dict):
        return _error(400, f"body: expected a JSON object, got {type(body).__name__}")
    return body
