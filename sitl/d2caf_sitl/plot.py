"""The plot of a simulated run (``d2caf sim --plot``): what happened, not only where vehicles
went.

:func:`run_picture` turns a finished :class:`~d2caf_sitl.squad.SquadSimulation` into a
:class:`~d2caf.cli_plot.MissionPicture` (the true tracks, every task where it is by its final
state, the mines with those the squad missed, identifications of objects that are no mine, the
fault plan and the channel's blackouts, and each vehicle's tasks in time from the event log);
:func:`plot_run` draws it with :func:`~d2caf.cli_plot.draw_mission`, the drawing ``d2caf log
--plot`` shares.
"""

from __future__ import annotations

from bisect import bisect_left
from pathlib import Path
from typing import TYPE_CHECKING

from d2caf.cli_plot import FaultMark, MissionPicture, PlotTask, TaskSpan, draw_mission
from d2caf.errors import ConfigError
from d2caf.tasks import Task, TaskId

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from d2caf_sitl.squad import SquadSimulation

__all__ = ["plot_run", "run_picture"]

_OUTCOMES = {"done": "done", "failed": "failed"}
"""A vehicle's task phase at its end -> the colour of its bar (stopped: abandoned)."""


def plot_run(squad: SquadSimulation, path: str | Path | None = None) -> Figure:
    """Draw ``squad`` after its run into ``path`` (PNG, or what the suffix says); the figure.
    With waterspace measured, the no-go zones and the reserved boxes are on the map."""
    picture = run_picture(squad)
    if squad.waterspace_watch is None:
        return draw_mission(picture, path)
    from d2caf_sitl.waterspace_plot import draw_waterspace

    figure = draw_mission(picture)
    draw_waterspace(figure, squad, picture.vehicles or sorted(picture.tracks))
    return draw_mission_saved(figure, path)


def run_picture(squad: SquadSimulation) -> MissionPicture:
    timed: dict[str, list[tuple[float, float, float]]] = {}
    for entry in squad.sim.event_log():
        if entry.kind == "position":
            fields = entry.fields
            timed.setdefault(fields["vehicle"], []).append(
                (entry.time_s, fields["east_m"], fields["north_m"])
            )
    area = squad.scenario.area
    identified, tasks = _tasks(squad)
    mines = squad.world.mines
    return MissionPicture(
        title=(
            f"{squad.scenario.name}, seed {squad.seed}: "
            f"{sum(1 for t in tasks if t.state == 'done')}/{len(tasks)} tasks done, "
            f"{len(identified)}/{len(mines)} mines identified"
        ),
        end_s=squad.sim.now_s,
        tracks={name: [(e, n) for _, e, n in points] for name, points in timed.items()},
        tasks=tasks,
        spans=_spans(squad),
        faults=_faults(squad, timed),
        area=(area.east_min_m, area.north_min_m, area.east_max_m, area.north_max_m),
        mines=[(m.east_m, m.north_m) for m in mines],
        missed_mines=[(m.east_m, m.north_m) for m in mines if m.id not in identified],
        clutter=[(c.east_m, c.north_m) for c in squad.world.clutter],
        vehicles=[v.name for v in squad.scenario.vehicles if v.name in squad.nodes],
    )


def _tasks(squad: SquadSimulation) -> tuple[set[int], list[PlotTask]]:
    """The mines identified (identify tasks done on them), and every task to draw."""
    mine_ids = {m.id for m in squad.world.mines}
    identified: set[int] = set()
    tasks = []
    for record in squad.tasks.values():
        state = squad.final_state(record.task_id).value
        contact = record.contact
        flag = None
        if record.task_type == "identify" and contact is not None:
            if contact.object_id in mine_ids:
                if state == "done":
                    identified.add(contact.object_id)
            else:
                flag = "false identification"
        if contact is not None:
            tasks.append(
                PlotTask(str(record.task_id), record.task_type, contact.east_m, contact.north_m,
                         state, flag=flag)
            )  # fmt: skip
            continue
        known = _known_task(squad, record.task_id)
        if known is not None:
            area = known.area
            shape = None if area is None else (area.width_m, area.length_m, area.orientation_deg)
            tasks.append(
                PlotTask(str(record.task_id), record.task_type, known.east_m, known.north_m,
                         state, shape)
            )  # fmt: skip
    return identified, tasks


def _known_task(squad: SquadSimulation, task_id: TaskId) -> Task | None:
    for app in squad.apps.values():
        task = None if app.tasks is None else app.tasks.get(task_id)
        if task is not None:
            return task
    return None


def _spans(squad: SquadSimulation) -> list[TaskSpan]:
    """Each vehicle's tasks in time: from its adapter running one to the phase after."""
    spans = []
    running: dict[str, tuple[str, float]] = {}
    for entry in squad.sim.event_log():
        if entry.kind == "instance_killed":  # its vehicles' tasks end with it
            for vehicle in entry.fields["vehicles"]:
                began = running.pop(vehicle, None)
                if began is not None:
                    spans.append(TaskSpan(vehicle, began[0], began[1], entry.time_s, "abandoned"))
            continue
        if entry.kind != "vehicle_task":
            continue
        vehicle, phase, task = entry.fields["vehicle"], entry.fields["phase"], entry.fields["task"]
        began = running.pop(vehicle, None)
        if began is not None:
            outcome = _OUTCOMES.get(phase, "abandoned")
            spans.append(TaskSpan(vehicle, began[0], began[1], entry.time_s, outcome))
        if phase == "running" and task is not None:
            running[vehicle] = (str(task), entry.time_s)
    for vehicle, (task, start_s) in running.items():
        spans.append(TaskSpan(vehicle, task, start_s, squad.sim.now_s, "active"))
    return spans


def _faults(
    squad: SquadSimulation, timed: dict[str, list[tuple[float, float, float]]]
) -> list[FaultMark]:
    """The fault plan and the channel's blackouts, each with the vehicles it struck."""
    by_node = {v.node_id: v.name for v in squad.scenario.vehicles}
    marks = []
    for fault in squad.scenario.faults:
        if fault.kind in ("restart", "kill"):
            detached = [v.name for v in squad.scenario.vehicles if v.via == fault.target]
            struck = (fault.target, *detached)
        elif fault.kind == "cut":
            struck = (fault.target,)
        elif fault.kind == "partition":
            struck = tuple(by_node[n] for n in sorted(fault.group) if n in by_node)
        else:
            struck = ()
        where = _where(timed, struck[0], fault.start_s) if struck and fault.target else None
        marks.append(FaultMark(fault.kind, str(fault), fault.start_s, fault.end_s, struck, where))
    for blackout in squad.scenario.channel.blackouts:
        nodes = () if blackout.nodes is None else tuple(sorted(blackout.nodes))
        struck = tuple(by_node[n] for n in nodes if n in by_node)
        label = (
            f"blackout {'squad' if not struck else ', '.join(struck)} "
            f"{blackout.start_s:.0f}-{blackout.end_s:.0f} s"
        )
        marks.append(FaultMark("blackout", label, blackout.start_s, blackout.end_s, struck))
    return marks


def _where(
    timed: dict[str, list[tuple[float, float, float]]], vehicle: str, time_s: float
) -> tuple[float, float] | None:
    """Where ``vehicle`` was at ``time_s`` (its last position logged by then)."""
    points = timed.get(vehicle)
    if not points:
        return None
    at = max(0, bisect_left([t for t, _, _ in points], time_s) - 1)
    return points[at][1], points[at][2]


def sea_chart(
    area: tuple[float, float, float, float], path: str | Path, *, pixels_per_m: float = 0.5
) -> None:
    """Draw a made-up sea chart of ``area`` (east_min, north_min, east_max, north_max, metres)
    into ``path``: depth shading and 5 m contours of a smooth seabed, the image exactly the
    area (no axes, no margin), for the topside page's background (``d2caf sim --topside``).
    The shipped ``scenarios/default-background.png`` is ``sea_chart`` of the default area."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    e0, n0, e1, n1 = area
    east, north = np.meshgrid(np.linspace(e0, e1, 300), np.linspace(n0, n1, 240))
    # a shelf deepening to the north-east, a bank and a channel: depths 8..40 m
    depth = (
        12.0
        + 18.0 * (east - e0) / (e1 - e0) * (north - n0) / (n1 - n0)
        + 6.0 * np.sin(east / 310.0) * np.cos(north / 270.0)
        - 7.0 * np.exp(-(((east - e0 - 0.3 * (e1 - e0)) / 260.0) ** 2 + ((north - n0 - 0.6 * (n1 - n0)) / 200.0) ** 2))
    )  # fmt: skip
    figure = Figure(
        figsize=((e1 - e0) * pixels_per_m / 100, (n1 - n0) * pixels_per_m / 100), dpi=100
    )
    FigureCanvasAgg(figure)
    axes = figure.add_axes((0.0, 0.0, 1.0, 1.0))
    axes.set_axis_off()
    axes.contourf(east, north, depth, levels=np.arange(5, 45, 2.5), cmap="Blues", alpha=0.55)
    lines = axes.contour(east, north, depth, levels=np.arange(10, 45, 5), colors="#5f7f99",
                         linewidths=0.6)  # fmt: skip
    axes.clabel(lines, fmt="%d m", fontsize=7, inline=True)
    axes.set_xlim(e0, e1)
    axes.set_ylim(n0, n1)
    figure.savefig(path, dpi=100)


def draw_mission_saved(figure: Figure, path: str | Path | None) -> Figure:
    """Save ``figure`` into ``path`` as :func:`~d2caf.cli_plot.draw_mission` does."""
    if path is not None:
        try:
            figure.savefig(path, dpi=110)
        except OSError as exc:
            raise ConfigError(f"--plot {path}: {exc.strerror or exc}") from None
    return figure
