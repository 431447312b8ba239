"""The waterspace on the map of a simulated run: the operator's no-go zones (hatched) and every
box a vehicle reserved during the mission (outlined in the vehicle's colour), over the picture
:func:`d2caf.cli_plot.draw_mission` drew."""

from __future__ import annotations

from typing import TYPE_CHECKING

from d2caf.cli_plot import vehicle_style

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from d2caf_sitl.squad import SquadSimulation

__all__ = ["draw_waterspace"]


def draw_waterspace(figure: Figure, squad: SquadSimulation, rows: list[str]) -> None:
    """Add the no-go zones and the reserved boxes to the map (the figure's first axes)."""
    watch = squad.waterspace_watch
    if watch is None or not figure.axes:
        return
    from matplotlib.patches import Rectangle

    chart = figure.axes[0]
    for zone in watch.settings.no_go:
        box = zone.box
        chart.add_patch(
            Rectangle(
                (box.east_min_m, box.north_min_m),
                box.east_max_m - box.east_min_m,
                box.north_max_m - box.north_min_m,
                facecolor="none",
                edgecolor="#c0392b",
                hatch="///",
                label="no-go zone",
            )
        )
    names = {v.node_id: v.name for v in squad.scenario.vehicles}
    labelled: set[str] = set()
    for vehicle, box in watch.reserved_boxes():
        name = names.get(vehicle, str(vehicle))
        colour = vehicle_style(rows.index(name) if name in rows else len(rows))["color"]
        label = None if name in labelled else f"reserved by {name}"
        labelled.add(name)
        chart.add_patch(
            Rectangle(
                (box.east_min_m, box.north_min_m),
                box.east_max_m - box.east_min_m,
                box.north_max_m - box.north_min_m,
                fill=False,
                edgecolor=colour,
                linewidth=0.6,
                alpha=0.7,
                label=label,
            )
        )
