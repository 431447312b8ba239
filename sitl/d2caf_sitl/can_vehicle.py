"""CAN vehicle stub: a guidance controller that speaks the frames of ``d2caf_can_vehicle.dbc``.

The vehicle knows points, not tasks: it takes ``GOTO`` (a point, a depth, a speed and a rolling
command sequence number), ``HOLD`` (keep station where you are) and ``ABORT`` (stop where you are),
and reports ``NAV``, ``POWER`` and ``GUIDANCE`` at their cycle times plus a 1 Hz ``HEARTBEAT``.
Frame layouts come from the shipped DBC file and are encoded and decoded with cantools.

:class:`CanVehicle` is sans-I/O at its core: :meth:`CanVehicle.handle` takes one received frame and
:meth:`CanVehicle.tick` returns the frames due, both on a clock the caller gives (simulated or
wall). :meth:`CanVehicle.service` and :meth:`CanVehicle.run` move frames to and from the bus.
Frames with an unknown id, a wrong length, an extended id, or the remote/error flag are ignored.

Link cut (the vehicle's CAN link to the controller gone dead while it flies on): while
:meth:`CanVehicle.run`'s ``link_cut()`` is true, frames received are drained and discarded and the
status frames are not sent, but the vehicle still ticks (it keeps flying to its goal); ``stats``
counts them as ``cut_in`` and ``cut_out``. The CLI cuts the link on SIGUSR1 and mends it on
SIGUSR2, printing ``can_vehicle: link cut`` or ``can_vehicle: link mended`` (one flushed line
on stdout); the handlers are installed before the ``can_vehicle: serving`` line.

Standalone: ``python -m d2caf_sitl.can_vehicle --interface virtual --channel d2caf`` (python-can
``virtual`` is per-process; across processes use ``--interface udp_multicast --channel 239.74.163.2``;
``kill -USR1 PID`` cuts its link, ``kill -USR2 PID`` mends it).
"""

from __future__ import annotations

import argparse
import enum
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import can
import cantools

from d2caf.errors import ConfigError
from d2caf.numbers import is_finite
from d2caf_sitl.vehicle import Goal, Vehicle, VehicleSpec, VehicleState
from d2caf_specs import spec_path

__all__ = ["DBC_NAME", "CanVehicle", "GuidanceState", "LastCommand", "main"]

DBC_NAME = "d2caf_can_vehicle.dbc"
HEARTBEAT_PERIOD_S = 1.0
BATTERY_LOW_PCT = 10.0
# An 8S lithium-ion pack: 3.2 V to 4.2 V a cell.
PACK_EMPTY_V = 25.6
PACK_FULL_V = 33.6
_EPS = 1e-9


class GuidanceState(enum.IntEnum):
    """``GUIDANCE.state`` (the DBC's ``VAL_`` table)."""

    IDLE = 0
    TRANSIT = 1
    HOLDING = 2
    ABORTED = 3
    FAULT = 4


class LastCommand(enum.IntEnum):
    """``GUIDANCE.last_cmd``."""

    NONE = 0
    GOTO = 1
    HOLD = 2
    ABORT = 3


class _Stream:
    """One cyclic status message: its period and when it is next due."""

    def __init__(self, name: str, period_s: float) -> None:
        if not is_finite(period_s) or period_s <= 0:
            raise ConfigError(f"{name}: period {period_s!r} s is not a positive duration")
        self.name = name
        self.period_s = period_s
        self.due_s: float | None = None

    def due(self, now_s: float) -> bool:
        if self.due_s is None or now_s + _EPS >= self.due_s:
            base = now_s if self.due_s is None else self.due_s
            self.due_s = base + self.period_s
            if self.due_s <= now_s:  # fell behind by more than a period: don't burst
                self.due_s = now_s + self.period_s
            return True
        return False


def _rate_period(name: str, rate_hz: float | None, cycle_time_ms: int | None) -> float:
    if rate_hz is not None:
        if not is_finite(rate_hz) or rate_hz <= 0:
            raise ConfigError(f"{name}: rate {rate_hz!r} Hz is not a positive number")
        return 1.0 / rate_hz
    if not cycle_time_ms:
        raise ConfigError(f"{name}: no rate given and no GenMsgCycleTime in the DBC")
    return cycle_time_ms / 1000.0


class CanVehicle:
    """A simulated vehicle behind a CAN guidance controller.

    ``nav_hz``, ``power_hz`` and ``guidance_hz`` default to the DBC's ``GenMsgCycleTime``
    (5 Hz, 1 Hz, 2 Hz); the heartbeat is always 1 Hz. ``GUIDANCE`` is also sent at the first
    tick after any accepted command or state change.
    """

    def __init__(
        self,
        bus: can.BusABC | None,
        *,
        vehicle: Vehicle,
        dbc_path: str | Path | None = None,
        nav_hz: float | None = None,
        power_hz: float | None = None,
        guidance_hz: float | None = None,
    ) -> None:
        self.bus = bus
        self.vehicle = vehicle
        self.dbc_path = Path(dbc_path) if dbc_path is not None else spec_path(DBC_NAME)
        db = cantools.database.load_file(str(self.dbc_path), database_format="dbc")
        if not isinstance(db, cantools.database.can.Database):
            raise ConfigError(f"{self.dbc_path}: not a CAN database")
        self.db = db
        self._msg = {name: self.db.get_message_by_name(name) for name in _MESSAGES}
        self._commands = {self._msg[name].frame_id: name for name in ("GOTO", "HOLD", "ABORT")}
        self._encoded: dict[str, tuple[tuple[float, ...], bytes]] = {}
        """Per message, the clamped values last encoded and their bytes."""
        self._bounds = {
            name: [
                (
                    sig.name,
                    None if sig.minimum is None else float(sig.minimum),
                    None if sig.maximum is None else float(sig.maximum),
                )
                for sig in message.signals
            ]
            for name, message in self._msg.items()
        }
        """Per message, its signals' names and ranges (looked up once, not at every frame)."""
        self._streams = [
            _Stream("NAV", _rate_period("NAV", nav_hz, self._msg["NAV"].cycle_time)),
            _Stream("POWER", _rate_period("POWER", power_hz, self._msg["POWER"].cycle_time)),
            _Stream(
                "GUIDANCE", _rate_period("GUIDANCE", guidance_hz, self._msg["GUIDANCE"].cycle_time)
            ),
            _Stream("HEARTBEAT", HEARTBEAT_PERIOD_S),
        ]
        self._state = GuidanceState.IDLE
        self._goal_reached = False
        self._cmd_seq = 0
        self._last_cmd = LastCommand.NONE
        self._heartbeat_counter = 0
        self._bad_frame = False
        self._guidance_now = False
        self._reported_state: GuidanceState | None = None
        self._start_s: float | None = None
        self._last_s: float | None = None
        self.stats: dict[str, int] = {
            "received": 0,
            "accepted": 0,
            "ignored": 0,
            "malformed": 0,
            "sent": 0,
            "cut_in": 0,  # received while the link was cut: discarded
            "cut_out": 0,  # due while the link was cut: not sent
        }

    # -- state ------------------------------------------------------------------------------------
    @property
    def state(self) -> GuidanceState:
        return GuidanceState.FAULT if self.vehicle.depleted else self._state

    @property
    def goal_reached(self) -> bool:
        return self._goal_reached

    @property
    def cmd_seq(self) -> int:
        return self._cmd_seq

    def _advance(self, now_s: float) -> None:
        if not is_finite(now_s):
            raise ConfigError(f"now_s: {now_s!r} is not a time")
        if self._last_s is None:
            self._start_s = self._last_s = now_s
            return
        if now_s > self._last_s:
            self.vehicle.step(now_s - self._last_s)
            self._last_s = now_s
        if self._state is GuidanceState.TRANSIT and self.vehicle.arrived:
            self._state = GuidanceState.HOLDING
            self._goal_reached = True
        if self.state is not self._reported_state:
            self._guidance_now = True

    # -- receive ----------------------------------------------------------------------------------
    def handle(self, msg: can.Message, now_s: float) -> bool:
        """Act on one received frame; ``True`` if it was an accepted command."""
        self._advance(now_s)
        self.stats["received"] += 1
        name = None
        if not (msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id):
            name = self._commands.get(msg.arbitration_id)
        if name is None:
            self.stats["ignored"] += 1
            return False
        message = self._msg[name]
        try:
            if len(msg.data) != message.length:
                raise ValueError(f"{len(msg.data)} bytes, not {message.length}")
            values = message.decode(bytes(msg.data), decode_choices=False)
            if not isinstance(values, dict):
                raise ValueError("not a plain message")
        except Exception:  # cantools raises several types on bad payloads
            self.stats["malformed"] += 1
            self._bad_frame = True
            return False
        self._command(name, values)
        self.stats["accepted"] += 1
        return True

    def _command(self, name: str, values: Mapping[str, Any]) -> None:
        here = self.vehicle.state
        self._cmd_seq = int(values["cmd_seq"])
        self._goal_reached = False
        self._guidance_now = True
        if name == "GOTO":
            speed = float(values["speed_mps"])
            self.vehicle.go_to(
                Goal(
                    east_m=float(values["east_m"]),
                    north_m=float(values["north_m"]),
                    depth_m=float(values["depth_m"]),
                    speed_mps=speed if speed > 0 else None,
                    hold=True,
                )
            )
            self._state = GuidanceState.TRANSIT
            self._last_cmd = LastCommand.GOTO
        elif name == "HOLD":
            # hold where it believes it is
            self.vehicle.go_to(
                Goal(here.nav_east_m, here.nav_north_m, here.depth_m, None, hold=True)
            )
            self._state = GuidanceState.HOLDING
            self._last_cmd = LastCommand.HOLD
        else:
            self.vehicle.stop()
            self._state = GuidanceState.ABORTED
            self._last_cmd = LastCommand.ABORT

    # -- send -------------------------------------------------------------------------------------
    def tick(self, now_s: float) -> list[can.Message]:
        """Step the vehicle to ``now_s`` and return the status frames now due."""
        self._advance(now_s)
        out: list[can.Message] = []
        for stream in self._streams:
            due = stream.due(now_s)
            if stream.name == "GUIDANCE" and self._guidance_now and not due:
                due = True
            if due:
                out.append(self._frame(stream.name, getattr(self, f"_{stream.name.lower()}")()))
        return out

    def next_due_s(self) -> float | None:
        """When the next cyclic frame is due (``None`` before the first tick)."""
        dues = [s.due_s for s in self._streams if s.due_s is not None]
        return min(dues) if dues else None

    def _frame(self, name: str, values: dict[str, float]) -> can.Message:
        message = self._msg[name]
        clamped: dict[str, float] = {}
        for signal_name, low, high in self._bounds[name]:
            value = values.get(signal_name, 0.0)
            if not is_finite(value):
                value = 0.0
            if low is not None:
                value = max(low, value)
            if high is not None:
                value = min(high, value)
            clamped[signal_name] = value
        # every signal is given and clamped to its range: cantools' strict check could not fail;
        # a frame that says what the last one said is those bytes again (a vehicle at rest)
        said = tuple(clamped.values())
        last = self._encoded.get(name)
        if last is not None and last[0] == said:
            data = last[1]
        else:
            data = message.encode(clamped, scaling=True, padding=False, strict=False)
            self._encoded[name] = (said, data)
        self.stats["sent"] += 1
        return can.Message(
            timestamp=self._last_s or 0.0,
            arbitration_id=message.frame_id,
            is_extended_id=False,
            data=data,
        )

    def _nav(self) -> dict[str, float]:
        s = self.vehicle.state
        return {  # the navigated position, not the truth
            "east_m": s.nav_east_m,
            "north_m": s.nav_north_m,
            "depth_m": s.depth_m,
            "heading_deg": s.heading_deg % 360.0,
            "speed_mps": s.speed_mps,
        }

    def _power(self) -> dict[str, float]:
        v = self.vehicle
        fraction = max(0.0, min(1.0, v.energy_left_pct / 100.0))
        voltage = PACK_EMPTY_V + (PACK_FULL_V - PACK_EMPTY_V) * fraction
        power = 0.0 if v.depleted else v.spec.power_w(v.state.speed_mps)
        return {
            "battery_pct": v.energy_left_pct,
            "voltage_v": voltage,
            "current_a": power / voltage,
            "energy_wh": v.state.energy_wh,
        }

    def _guidance(self) -> dict[str, float]:
        goal = self.vehicle.goal
        distance = 0.0 if goal is None else self.vehicle.distance_to(goal.east_m, goal.north_m)
        self._guidance_now = False
        self._reported_state = self.state
        return {
            "state": float(self.state),
            "goal_reached": float(self._goal_reached),
            "cmd_seq": float(self._cmd_seq),
            "distance_to_goal_m": distance,
            "last_cmd": float(self._last_cmd),
        }

    def _heartbeat(self) -> dict[str, float]:
        values = {
            "counter": float(self._heartbeat_counter),
            "fault_battery_low": float(self.vehicle.energy_left_pct < BATTERY_LOW_PCT),
            "fault_battery_empty": float(self.vehicle.depleted),
            "fault_bad_frame": float(self._bad_frame),
            "uptime_s": float(int((self._last_s or 0.0) - (self._start_s or 0.0))),
        }
        self._heartbeat_counter = (self._heartbeat_counter + 1) % 256
        self._bad_frame = False
        return values

    # -- I/O --------------------------------------------------------------------------------------
    def _require_bus(self) -> can.BusABC:
        if self.bus is None:
            raise ConfigError("this CanVehicle has no bus")
        return self.bus

    def service(self, now_s: float) -> list[can.Message]:
        """Handle every frame already waiting on the bus, then send the frames due; returns them."""
        bus = self._require_bus()
        while (msg := bus.recv(timeout=0.0)) is not None:
            self.handle(msg, now_s)
        out = self.tick(now_s)
        for frame in out:
            bus.send(frame)
        return out

    def run(
        self,
        *,
        clock: Callable[[], float] = time.monotonic,
        duration_s: float | None = None,
        stop: threading.Event | None = None,
        poll_s: float = 0.05,
        time_scale: float = 1.0,
        link_cut: Callable[[], bool] | None = None,
    ) -> None:
        """Serve the bus on ``clock`` until ``duration_s`` has passed or ``stop`` is set.

        ``time_scale``: clock seconds per wall-clock second (a clock running faster than the
        wall clock waits for frames that much shorter). While ``link_cut()`` is true, frames
        received are discarded and none are sent; the vehicle still ticks (it flies on)."""
        if not is_finite(time_scale) or time_scale <= 0:
            raise ConfigError(f"time_scale: {time_scale!r} is not a positive number")
        bus = self._require_bus()

        def cut() -> bool:
            return link_cut is not None and link_cut()

        start = clock()
        while not (stop is not None and stop.is_set()):
            now = clock()
            if duration_s is not None and now - start >= duration_s:
                return
            for frame in self.tick(now):  # ticks even while cut: it flies on
                if cut():
                    self.stats["cut_out"] += 1
                    self.stats["sent"] -= 1  # counted when made; it never went out
                else:
                    bus.send(frame)
            due = self.next_due_s()
            wait = poll_s if due is None else max(0.0, min(poll_s, (due - now) / time_scale))
            msg = bus.recv(timeout=wait)
            while msg is not None:
                if cut():
                    self.stats["cut_in"] += 1  # drained, never seen
                else:
                    self.handle(msg, clock())
                msg = bus.recv(timeout=0.0)


_MESSAGES = ("GOTO", "HOLD", "ABORT", "NAV", "POWER", "GUIDANCE", "HEARTBEAT")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m d2caf_sitl.can_vehicle",
        description=(
            "A simulated vehicle behind a CAN guidance controller (d2caf_can_vehicle.dbc)."
            " SIGUSR1 cuts its link (frames in are discarded, none go out, the vehicle flies"
            " on), SIGUSR2 mends it; each prints 'can_vehicle: link cut' / 'can_vehicle: link"
            " mended'."
        ),
    )
    parser.add_argument("--interface", default="virtual", help="python-can interface")
    parser.add_argument("--channel", default="d2caf", help="python-can channel")
    parser.add_argument("--port", type=int, default=None, help="udp_multicast port")
    parser.add_argument("--dbc", type=Path, default=None, help="DBC file (default: shipped)")
    parser.add_argument("--east", type=float, default=0.0, help="start east, m")
    parser.add_argument("--north", type=float, default=0.0, help="start north, m")
    parser.add_argument("--depth", type=float, default=0.0, help="start depth, m")
    parser.add_argument("--cruise-speed", type=float, default=1.5, help="m/s")
    parser.add_argument("--max-speed", type=float, default=2.5, help="m/s")
    parser.add_argument("--nav-hz", type=float, default=None)
    parser.add_argument("--power-hz", type=float, default=None)
    parser.add_argument("--guidance-hz", type=float, default=None)
    parser.add_argument("--duration", type=float, default=None, help="stop after this many s")
    parser.add_argument(
        "--time-scale",
        type=float,
        default=1.0,
        help="simulated seconds per wall-clock second (the peer must run its clock as fast)",
    )
    args = parser.parse_args(argv)

    try:
        spec = VehicleSpec(cruise_speed_mps=args.cruise_speed, max_speed_mps=args.max_speed)
        vehicle = Vehicle(
            spec,
            VehicleState(
                east_m=args.east,
                north_m=args.north,
                depth_m=args.depth,
                energy_wh=spec.battery_wh,
            ),
        )
        kwargs: dict[str, Any] = {"receive_own_messages": False}
        if args.port is not None:
            kwargs["port"] = args.port
        bus = can.Bus(interface=args.interface, channel=args.channel, **kwargs)
    except (ConfigError, can.CanError, ValueError, OSError) as exc:
        print(f"can_vehicle: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    cut = threading.Event()
    if threading.current_thread() is threading.main_thread():
        # our own SIGINT handler: a shell without job control (a CI runner) starts its
        # background children with SIGINT ignored, and Ctrl-C must stop the stub all the same
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        signal.signal(signal.SIGUSR1, lambda *_: _set_link(cut, True))
        signal.signal(signal.SIGUSR2, lambda *_: _set_link(cut, False))
    try:
        stub = CanVehicle(
            bus,
            vehicle=vehicle,
            dbc_path=args.dbc,
            nav_hz=args.nav_hz,
            power_hz=args.power_hz,
            guidance_hz=args.guidance_hz,
        )
        print(f"can_vehicle: serving {args.interface}:{args.channel}", flush=True)
        scale = args.time_scale
        if not is_finite(scale) or scale <= 0:
            raise ConfigError(f"--time-scale: {scale!r} is not a positive number")
        origin = time.monotonic()
        stub.run(
            clock=lambda: origin + (time.monotonic() - origin) * scale,
            duration_s=args.duration,
            stop=stop,
            time_scale=scale,
            link_cut=cut.is_set,
        )
    except KeyboardInterrupt:
        pass
    except ConfigError as exc:
        print(f"can_vehicle: {exc}", file=sys.stderr)
        return 2
    finally:
        bus.shutdown()
    return 0


def _set_link(cut: threading.Event, dead: bool) -> None:
    """Signal handler: cut or mend the link, and say so on stdout."""
    if dead:
        cut.set()
    else:
        cut.clear()
    # os.write to fd 1, not print: a signal landing inside a print would make print re-enter
    os.write(1, f"can_vehicle: link {'cut' if dead else 'mended'}\n".encode())


if __name__ == "__main__":
    sys.exit(main())
