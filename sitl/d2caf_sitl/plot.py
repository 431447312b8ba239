"""The plot of a run: the area, the true objects, the contacts, the tracks and the tasks."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

from d2caf.errors import ConfigError
from d2caf.tasks import TaskState

if TYPE_CHECKING:
    from d2caf_sitl.squad import SquadSimulation

__all__ = ["plot_run"]

_TASK_COLOURS = {
    TaskState.DONE: "tab:green",
    TaskState.FAILED: "tab:red",
    TaskState.OPEN: "tab:gray",
    TaskState.ABANDONED: "tab:orange",
    TaskState.CLAIMED: "tab:blue",
    TaskState.ACTIVE: "tab:blue",
    TaskState.CANCELLED: "black",
}


def plot_run(squad: SquadSimulation, path: str | Path) -> None:
    """Draw ``squad`` after its run into ``path`` (PNG, or what the suffix says)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    tracks: dict[str, list[tuple[float, float]]] = defaultdict(list)
    for entry in squad.sim.event_log():
        if entry.kind == "position":
            tracks[entry.fields["vehicle"]].append(
                (entry.fields["east_m"], entry.fields["north_m"])
            )
    figure, axes = plt.subplots(figsize=(9, 7))
    area = squad.scenario.area
    axes.add_patch(
        Rectangle(
            (area.east_min_m, area.north_min_m),
            area.width_m,
            area.height_m,
            fill=False,
            linestyle="--",
            color="gray",
        )
    )
    for name, points in tracks.items():
        east, north = zip(*points, strict=True)
        axes.plot(east, north, linewidth=1.0, label=name)
    mines = squad.world.mines
    clutter = squad.world.clutter
    axes.scatter([m.east_m for m in mines], [m.north_m for m in mines], marker="x", c="red", s=40)
    axes.scatter([c.east_m for c in clutter], [c.north_m for c in clutter], marker=".", c="gray")
    for record in squad.tasks.values():
        if record.contact is None:
            continue
        state = squad.final_state(record.task_id)
        marker = "o" if record.task_type == "reacquire" else "s"
        axes.scatter(
            [record.contact.east_m],
            [record.contact.north_m],
            marker=marker,
            facecolors="none",
            edgecolors=_TASK_COLOURS[state],
            s=90 if marker == "o" else 140,
        )
    axes.set_aspect("equal")
    axes.set_xlabel("east (m)")
    axes.set_ylabel("north (m)")
    axes.set_title(
        f"{squad.scenario.name}, seed {squad.seed}: tracks, mines (x), clutter (.),"
        " reacquire (o) / identify (□) tasks by state"
    )
    axes.legend(loc="upper right", fontsize="small")
    try:
        figure.savefig(path, dpi=110, bbox_inches="tight")
    except OSError as exc:
        raise ConfigError(f"--plot {path}: {exc.strerror or exc}") from None
    finally:
        plt.close(figure)
