"""The asyncio shell that runs one instance in real time: ``d2caf run CONFIG``.

It owns the wall clock and the signals: it calls :meth:`Application.step` with the time, sleeps
until there is more to do, logs what happened as JSON lines, and on SIGINT or SIGTERM closes the
instance cleanly (frame counters persisted, store flushed, transports closed). With an ``rpc``
section in the configuration it also serves the operator interface (:mod:`d2caf.rpc`), polled
between steps: requests are answered within one poll period (20 ms).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

from d2caf.app import Application, AppReport
from d2caf.errors import D2cafError
from d2caf.log_levels import event_level, level_number
from d2caf.operator import OperatorService
from d2caf.rpc import RpcServer
from d2caf.world import LINK, Event

__all__ = ["JsonLog", "run", "run_instance"]

_POLL_S = 0.02  # how often the shell looks at its sockets when nothing is scheduled sooner
LINK_RECORD_PERIOD_S = 60.0
"""How often (instance seconds) the links' statistics are recorded in the world store (``link``
events, read back by ``d2caf log``); once more when the instance stops."""


class JsonLog:
    """Structured log: one JSON object per line (``t``, ``event``, ``level``, fields).

    ``level`` leaves out the events below it (:mod:`d2caf.log_levels`: ``recorded`` and
    ``frame_sent`` are ``debug``); by default every event is written."""

    def __init__(
        self,
        stream: TextIO | None = None,
        *,
        clock: Callable[[], float] = time.time,
        level: str = "debug",
    ):
        self._stream = stream or sys.stderr
        self._clock = clock
        self._threshold = level_number(level)

    def __call__(self, event: str, **fields: Any) -> None:
        level = event_level(event)
        if level_number(level) < self._threshold:
            return
        record = {"t": round(self._clock(), 6), "event": event, "level": level, **fields}
        self._stream.write(json.dumps(record, default=str) + "\n")
        self._stream.flush()


async def run_instance(
    app: Application,
    *,
    stop: asyncio.Event,
    log: JsonLog,
    clock: Callable[[], float] = time.time,
    duration_s: float | None = None,
    rpc: RpcServer | None = None,
) -> None:
    """Step the instance until ``stop`` is set (or ``duration_s`` passed); then close it.

    The operator interface is served when the configuration has an ``rpc`` section (or
    ``rpc`` is given: a server built by the caller, closed here too). The links' statistics
    are recorded in the world model every :data:`LINK_RECORD_PERIOD_S` and at the end."""
    started = clock()
    links = _LinkRecorder(app, log)
    log(
        "started",
        instance=app.id,
        name=app.config.name,
        topside=app.config.topside,
        streams=list(app.comms.streams()),
    )
    try:
        if rpc is None and app.config.rpc is not None:
            service = OperatorService(app, on_recorded=lambda seq: log("recorded", seq=seq))
            rpc = RpcServer(service, app.config.rpc)
        if rpc is not None:
            log(
                "rpc_listening",
                endpoint=rpc.endpoint,
                pub=rpc.pub_endpoint,
                curve=rpc.config.curve is not None,
            )
        while not stop.is_set():
            now = clock()
            if duration_s is not None and now - started >= duration_s:
                break
            report = app.step(now)
            if rpc is not None:
                try:
                    rpc.poll(now)
                except D2cafError as exc:  # a socket error must not stop the instance
                    log("error", detail=f"rpc: {exc}")
            _log_step(log, report)
            links.maybe_record(now)
            wait_s = min(_POLL_S, max(0.0, app.next_wakeup_s(now) - clock()))
            with contextlib.suppress(TimeoutError):  # the usual case: time to step again
                await asyncio.wait_for(stop.wait(), timeout=wait_s)
    finally:
        if rpc is not None:
            rpc.close()
        links.record(clock())
        app.close(clock())
        log("stopped", instance=app.id)


def _log_step(log: JsonLog, report: AppReport) -> None:
    for seq in report.recorded:
        log("recorded", seq=seq)
    for stream, counter, nbytes in report.link.sent:
        log("frame_sent", stream=stream, counter=counter, bytes=nbytes)
    for stream, reason in report.link.refused:
        log("frame_refused", stream=stream, reason=reason)
    for stream, reason in report.link.foreign:  # another protocol on a shared medium
        log("frame_foreign", stream=stream, reason=reason)
    for error in report.errors:
        log("error", detail=error)
    for exc in report.link.subscriber_errors:
        log("error", detail=f"a subscriber failed: {exc!r}")


class _LinkRecorder:
    """Records each stream's totals as a ``link`` event of the world model when they changed."""

    def __init__(self, app: Application, log: JsonLog) -> None:
        self._app = app
        self._log = log
        self._last: dict[str, dict[str, Any]] = {}
        self._recorded_s: float | None = None

    def maybe_record(self, now_s: float) -> None:
        if self._recorded_s is None or now_s - self._recorded_s >= LINK_RECORD_PERIOD_S:
            self.record(now_s)

    def record(self, now_s: float) -> None:
        self._recorded_s = now_s
        events = []
        for name, stats in self._app.comms.stats().items():
            totals = stats.as_dict()
            totals.pop("per_minute", None)
            if self._last.get(name) == totals:
                continue
            self._last[name] = totals
            data = {"stream": name, **totals}
            events.append(Event(now_s, LINK, f"link:{name}", data, cause="link statistics"))
        if not events:
            return
        try:
            for seq in self._app.world.record(events):
                self._log("recorded", seq=seq)
        except D2cafError as exc:  # a closed or failing store must not stop the instance
            self._log("error", detail=f"link statistics: {exc}")


def run(app: Application, *, log: JsonLog | None = None, duration_s: float | None = None) -> None:
    """Run an instance until SIGINT/SIGTERM (or ``duration_s``), in a fresh event loop."""
    log = log or JsonLog()

    async def main() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for signum in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(signum, stop.set)
        await run_instance(app, stop=stop, log=log, duration_s=duration_s)

    asyncio.run(main())
