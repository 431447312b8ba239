"""``d2caf log STORE``: what an instance's world store recorded, read back after the run.

Like ``mavlogdump`` for a MAVLink log or ``alogview`` for a MOOS one: a run at sea (``d2caf
run``) or in processes (``d2caf squad``) leaves one SQLite world store per instance, and this
command tells its history: every task with the states it went through (task trees as trees: a
composite task such as a clearance, then its children indented under it, with the state and
progress the store recorded for the parent; ``parent`` in the JSON), every transition (when,
from what to what, on which vehicle, and why the instance believed it), every collaborator with
what it last reported, and the links' statistics (``link`` events, recorded by the runner every
minute). Times are mission time: seconds since the store's first event (the start is printed in
UTC when the instance ran on the wall clock). ``--json`` gives the same as one JSON document,
``--plot FILE`` draws the mission: the tracks the collaborators reported, the tasks by their
last state, and a timeline of who did what.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich import box
from rich.console import Console
from rich.table import Table

from d2caf.errors import UsageError
from d2caf.world import COLLABORATOR, LINK, TASK, Event

__all__ = ["SECTIONS", "StoreHistory", "cmd_log", "read_history"]

SECTIONS = ("tasks", "transitions", "collaborators", "links")
_EPOCH_AFTER_S = 1e8  # a clock past this is the wall clock (1973): print the start as UTC


@dataclass
class Transition:
    """A task's state or vehicle changing, as this instance learnt it."""

    time_s: float
    task: str
    from_state: str | None
    to_state: str
    vehicle: Any
    progress_pct: Any
    cause: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.time_s,
            "task": self.task,
            "from": self.from_state,
            "to": self.to_state,
            "vehicle": self.vehicle,
            "progress_pct": self.progress_pct,
            "cause": self.cause,
        }


@dataclass
class StoreHistory:
    """The history of one world store, its times from its first event (mission time)."""

    path: str
    start_s: float
    end_s: float
    events: int
    tasks: dict[str, list[tuple[float, Mapping[str, Any], str]]] = field(default_factory=dict)
    collaborators: dict[str, list[tuple[float, Mapping[str, Any]]]] = field(default_factory=dict)
    links: dict[str, list[tuple[float, Mapping[str, Any]]]] = field(default_factory=dict)

    def transitions(self) -> list[Transition]:
        """Every change of a task's state or vehicle, in time order."""
        found: list[Transition] = []
        for task_id, history in self.tasks.items():
            state = vehicle = None
            for time_s, data, cause in history:
                new_state, new_vehicle = str(data.get("state")), data.get("vehicle")
                if (new_state, new_vehicle) != (state, vehicle):
                    progress = data.get("progress_pct")
                    found.append(
                        Transition(time_s, task_id, state, new_state, new_vehicle, progress, cause)
                    )
                state, vehicle = new_state, new_vehicle
        return sorted(found, key=lambda t: (t.time_s, t.task))

    def task_rows(self) -> list[dict[str, Any]]:
        rows = []
        for task_id, history in self.tasks.items():
            last = history[-1][1]
            states: list[str] = []
            for _, data, _ in history:
                if not states or states[-1] != data.get("state"):
                    states.append(str(data.get("state")))
            done = [t for t, data, _ in history if data.get("state") == "done"]
            rows.append(
                {
                    "task": task_id,
                    "type": last.get("task_type"),
                    "east_m": last.get("east_m"),
                    "north_m": last.get("north_m"),
                    "state": last.get("state"),
                    "vehicle": last.get("vehicle"),
                    "progress_pct": last.get("progress_pct"),
                    "first_heard_s": history[0][0],
                    "done_s": done[0] if done else None,
                    "states": states,
                    "updates": len(history),
                    "reason": last.get("reason"),
                    "parent": last.get("parent"),
                    "composite": bool(last.get("composite", False)),
                }
            )
        return rows

    def task_tree(self) -> list[tuple[int, dict[str, Any]]]:
        """The task rows as trees: each root (a task with no parent, or one whose parent this
        store never recorded) in the order first heard, its children under it, with their
        depth (0 for a root)."""
        rows = self.task_rows()
        known = {row["task"] for row in rows}
        children: dict[str, list[dict[str, Any]]] = {}
        for row in rows:
            if row["parent"] in known:
                children.setdefault(str(row["parent"]), []).append(row)
        out: list[tuple[int, dict[str, Any]]] = []
        placed: set[str] = set()

        def place(row: dict[str, Any], depth: int) -> None:
            if row["task"] in placed:  # a cycle of parent links (a malformed tree heard)
                return
            placed.add(row["task"])
            out.append((depth, row))
            for child in children.get(row["task"], []):
                place(child, depth + 1)

        for row in rows:
            if row["parent"] not in known:
                place(row, 0)
        for row in rows:  # what only a cycle holds
            place(row, 0)
        return out

    def collaborator_rows(self) -> list[dict[str, Any]]:
        rows = []
        for ident, history in self.collaborators.items():
            last = history[-1][1]
            positions = [d for _, d in history if _number(d.get("east_m"))]
            rows.append(
                {
                    "collaborator": ident,
                    "first_heard_s": history[0][0],
                    "last_heard_s": history[-1][0],
                    "messages_heard": last.get("messages_heard"),
                    "reports": len(positions),
                    "east_m": last.get("east_m"),
                    "north_m": last.get("north_m"),
                    "energy_pct": last.get("energy_pct"),
                    "liveness": last.get("liveness"),
                    "current_task": _task_of(last.get("current_task")),
                    "link": self.peer_link(ident),
                }
            )
        return rows

    def peer_link(self, member: str) -> dict[str, Any] | None:
        """The link to a squad member as the links' last statistics tell it: the frames heard
        and lost of its own frames, else of the instance whose frames carried it (``via``)."""
        own: list[Mapping[str, Any]] = []
        carried: list[tuple[str, Mapping[str, Any]]] = []
        for history in self.links.values():
            peers = history[-1][1].get("peers")
            for source, peer in (peers if isinstance(peers, Mapping) else {}).items():
                if not isinstance(peer, Mapping):
                    continue
                if source == member:
                    own.append(peer)
                elif member.isdigit() and int(member) in (peer.get("senders") or ()):
                    carried.append((source, peer))
        chosen = own or [peer for _, peer in carried]
        if not chosen:
            return None
        heard = sum(int(p.get("frames_heard") or 0) for p in chosen)
        lost = sum(int(p.get("frames_lost") or 0) for p in chosen)
        via = None if own else ", ".join(sorted({source for source, _ in carried}))
        return {"frames_heard": heard, "frames_lost": lost, "via": via}

    def link_rows(self) -> list[dict[str, Any]]:
        rows = []
        for stream, history in self.links.items():
            time_s, last = history[-1]
            refused = last.get("frames_refused") or {}
            rows.append(
                {
                    "stream": stream,
                    "as_of_s": time_s,
                    "frames_sent": last.get("frames_sent"),
                    "bytes_sent": last.get("bytes_sent"),
                    "frames_received": last.get("frames_received"),
                    "frames_lost": last.get("frames_lost"),
                    "frames_refused": sum(refused.values()) if isinstance(refused, dict) else 0,
                    "bytes_per_minute": _rate(history),
                }
            )
        return rows

    def tracks(self) -> dict[str, list[tuple[float, float, float]]]:
        """Each collaborator's reported positions: ``(t_s, east_m, north_m)``."""
        out: dict[str, list[tuple[float, float, float]]] = {}
        for ident, history in self.collaborators.items():
            points = [
                (t, float(d["east_m"]), float(d["north_m"]))
                for t, d in history
                if _number(d.get("east_m")) and _number(d.get("north_m"))
            ]
            if points:
                out[ident] = points
        return out

    def as_dict(self, sections: Iterable[str] = SECTIONS) -> dict[str, Any]:
        chosen = set(sections)
        document: dict[str, Any] = {
            "store": self.path,
            "start_s": self.start_s,
            "duration_s": self.end_s,
            "events": self.events,
        }
        makers = {
            "tasks": self.task_rows,
            "transitions": lambda: [t.as_dict() for t in self.transitions()],
            "collaborators": self.collaborator_rows,
            "links": self.link_rows,
        }
        for name in SECTIONS:
            if name in chosen:
                document[name] = makers[name]()
        return document


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _task_of(current: Any) -> str | None:
    if not isinstance(current, Mapping) or not isinstance(current.get("task_id"), Mapping):
        return None
    ident = current["task_id"]
    return f"{ident.get('creator')}/{ident.get('sequence')}"


def _rate(history: list[tuple[float, Mapping[str, Any]]]) -> float | None:
    """Mean bytes sent per minute between the first and the last record."""
    (t0, first), (t1, last) = history[0], history[-1]
    sent0, sent1 = first.get("bytes_sent"), last.get("bytes_sent")
    if t1 <= t0 or not isinstance(sent0, int | float) or not isinstance(sent1, int | float):
        return None
    return round((sent1 - sent0) / (t1 - t0) * 60.0, 1)


def read_history(path: str | Path) -> StoreHistory:
    """Read a world store (:class:`~d2caf.runtime.sqlite_store.SQLiteStore`) into its history;
    :class:`UsageError` when there is no store there."""
    from d2caf.runtime.sqlite_store import SQLiteStore

    target = Path(path)
    if not target.is_file() or target.stat().st_size == 0:
        raise UsageError(f"{path}: no world store there (d2caf run and d2caf squad write one)")
    with SQLiteStore(target) as store:
        events = [event for _, event in store.events()]
    return history_of(str(path), events)


def history_of(path: str, events: list[Event]) -> StoreHistory:
    """The history of ``events`` (a store's, in their order), timed from the first."""
    start = events[0].time_s if events else 0.0
    history = StoreHistory(path, start, (events[-1].time_s - start) if events else 0.0, len(events))
    for event in events:
        name = event.subject.partition(":")[2] or event.subject
        t = round(event.time_s - start, 3)
        if event.kind == TASK:
            history.tasks.setdefault(name, []).append((t, event.data, event.cause))
        elif event.kind == COLLABORATOR:
            history.collaborators.setdefault(name, []).append((t, event.data))
        elif event.kind == LINK:
            history.links.setdefault(name, []).append((t, event.data))
    return history


# -- the tables --------------------------------------------------------------------------------
def _cell(value: Any, digits: int = 0) -> str:
    if value is None:
        return "-"
    if _number(value):
        return f"{value:.{digits}f}"
    return str(value)


def _table(title: str, columns: list[str]) -> Table:
    table = Table(title=title, box=box.SIMPLE_HEAD, title_justify="left")
    for column in columns:
        table.add_column(column)
    return table


def _tasks_table(history: StoreHistory) -> Table:
    table = _table(
        "tasks",
        ["task", "type", "east, north m", "state", "vehicle", "progress", "heard s", "done s",
         "states"],
    )  # fmt: skip
    for depth, row in history.task_tree():
        # a child under its parent, indented; a composite task's progress is its children's
        name = ("  " * (depth - 1) + "└ " if depth else "") + row["task"]
        table.add_row(
            name,
            str(row["type"]),
            f"{_cell(row['east_m'])}, {_cell(row['north_m'])}",
            str(row["state"]),
            _cell(row["vehicle"]),
            f"{_cell(row['progress_pct'])} %",
            _cell(row["first_heard_s"], 1),
            _cell(row["done_s"], 1),
            " > ".join(row["states"]),
        )
    return table


def _transitions_table(history: StoreHistory) -> Table:
    table = _table("transitions", ["t s", "task", "from", "to", "vehicle", "progress", "cause"])
    for t in history.transitions():
        table.add_row(
            _cell(t.time_s, 1),
            t.task,
            t.from_state or "(new)",
            t.to_state,
            _cell(t.vehicle),
            f"{_cell(t.progress_pct)} %",
            t.cause,
        )
    return table


def _collaborators_table(history: StoreHistory) -> Table:
    table = _table(
        "collaborators",
        ["id", "first heard s", "last heard s", "messages", "reports", "last east, north m",
         "energy", "liveness", "task", "frames lost"],
    )  # fmt: skip
    for row in history.collaborator_rows():
        table.add_row(
            row["collaborator"],
            _cell(row["first_heard_s"], 1),
            _cell(row["last_heard_s"], 1),
            _cell(row["messages_heard"]),
            str(row["reports"]),
            f"{_cell(row['east_m'])}, {_cell(row['north_m'])}",
            f"{_cell(row['energy_pct'])} %",
            _cell(row["liveness"]),
            _cell(row["current_task"]),
            _lost_text(row["link"]),
        )
    return table


def _lost_text(link: Mapping[str, Any] | None) -> str:
    """``lost/sent`` of a member's frames (its gateway's, ``via``), as the page shows them."""
    if link is None:
        return "-"
    sent = link["frames_heard"] + link["frames_lost"]
    text = f"{link['frames_lost']}/{sent}"
    return text if link["via"] is None else f"{text} via {link['via']}"


def _links_table(history: StoreHistory) -> Table:
    table = _table(
        "links",
        ["stream", "as of s", "frames sent", "bytes sent", "B/min", "frames heard", "lost",
         "refused"],
    )  # fmt: skip
    for row in history.link_rows():
        table.add_row(
            row["stream"],
            _cell(row["as_of_s"], 1),
            _cell(row["frames_sent"]),
            _cell(row["bytes_sent"]),
            _cell(row["bytes_per_minute"], 1),
            _cell(row["frames_received"]),
            _cell(row["frames_lost"]),
            _cell(row["frames_refused"]),
        )
    if not history.links:
        table.caption = "no link statistics in this store (an instance records them every minute)"
    return table


def _start_text(start_s: float) -> str:
    if start_s > _EPOCH_AFTER_S:
        return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(start_s))
    return f"t = {start_s:.1f} s"


def cmd_log(args: argparse.Namespace) -> int:
    history = read_history(args.store)
    sections = args.only or list(SECTIONS)
    if args.plot is not None:
        from d2caf.cli_args import plot_suffixes, prepare_output
        from d2caf.cli_plot import plot_history

        prepare_output("--plot", args.plot, plot_suffixes())
        plot_history(history, args.plot)
    if args.json:
        print(json.dumps(history.as_dict(sections), indent=2))
        return 0
    console = Console(highlight=False, soft_wrap=False, width=_width())
    console.print(
        f"[bold]{history.path}[/bold]: {history.events} events over {history.end_s:.0f} s"
        f" from {_start_text(history.start_s)}; {len(history.tasks)} tasks,"
        f" {len(history.collaborators)} collaborators, {len(history.links)} streams"
    )
    tables = {
        "tasks": _tasks_table,
        "transitions": _transitions_table,
        "collaborators": _collaborators_table,
        "links": _links_table,
    }
    for name in SECTIONS:
        if name in sections:
            console.print(tables[name](history))
    return 0


def _width() -> int:
    probe = Console()
    return max(100, probe.width) if probe.is_terminal else 160
