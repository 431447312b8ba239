"""The results of a sweep: the SQLite store (one row per run), the summary per point, the plots.

The store is written one row per run as the runs finish, so that an interrupted sweep keeps
what it did. A row holds the run's inputs (the scenario document, the allocator and its
parameters, the seed) and its outcome: the report, or the error and traceback.
"""

from __future__ import annotations

import json
import math
import sqlite3
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rich import box
from rich.table import Table

from d2caf.errors import ConfigError

__all__ = [
    "METRICS",
    "RESULTS_FILE",
    "Outcome",
    "PointSummary",
    "ResultStore",
    "RunRow",
    "RunSpec",
    "Stats",
    "describe",
    "summarize",
    "summary_table",
    "write_plots",
    "write_summary",
]

RESULTS_FILE = "results.sqlite"


@dataclass(frozen=True)
class RunSpec:
    """Everything one run depends on (and its identity, a hash of exactly that)."""

    run_id: str
    point_id: str
    point: Mapping[str, Any]
    """The point's parameters (``allocator`` is the allocator's label) and ``vehicles``."""
    seed: int
    scenario: Mapping[str, Any]
    """The scenario document, generated and with the overrides applied."""
    allocator: str
    allocator_params: Mapping[str, Any]


@dataclass(frozen=True)
class Outcome:
    """What a worker sends back: the report, or the error and its traceback."""

    run_id: str
    ok: bool
    report: dict[str, Any] | None
    error: str | None
    traceback: str | None
    worker: str


@dataclass(frozen=True)
class RunRow:
    """One recorded run."""

    spec: RunSpec
    status: str
    """``ok`` or ``failed``."""
    report: dict[str, Any] | None
    error: str | None
    traceback: str | None
    worker: str | None
    attempts: int

    @property
    def run_id(self) -> str:
        return self.spec.run_id

    @property
    def seed(self) -> int:
        return self.spec.seed


_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    point_id TEXT NOT NULL,
    point TEXT NOT NULL,
    seed INTEGER NOT NULL,
    allocator TEXT NOT NULL,
    allocator_params TEXT NOT NULL,
    scenario TEXT NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('ok', 'failed')),
    report TEXT,
    error TEXT,
    traceback TEXT,
    worker TEXT,
    attempts INTEGER NOT NULL DEFAULT 1
);
CREATE TABLE IF NOT EXISTS sweep (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""

_COLUMNS = (
    "run_id, point_id, point, seed, allocator, allocator_params, scenario,"
    " status, report, error, traceback, worker, attempts"
)


class ResultStore:
    """``results.sqlite``: one row per run, committed as soon as the run is recorded."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._db = sqlite3.connect(self.path)
            self._db.executescript(_SCHEMA)
        except sqlite3.Error as exc:
            raise ConfigError(f"{self.path}: not a sweep results database: {exc}") from None

    def close(self) -> None:
        self._db.close()

    def note_sweep(self, name: str, source: str) -> None:
        with self._db:
            self._db.executemany(
                "INSERT OR REPLACE INTO sweep (key, value) VALUES (?, ?)",
                [("name", name), ("source", source)],
            )

    def record(self, run: RunSpec, outcome: Outcome) -> None:
        """Write (or, for a re-run, overwrite) the run's row; ``attempts`` counts the writes."""
        values = (
            run.run_id,
            run.point_id,
            json.dumps(run.point, sort_keys=True),
            run.seed,
            run.allocator,
            json.dumps(run.allocator_params, sort_keys=True),
            json.dumps(run.scenario, sort_keys=True),
            "ok" if outcome.ok else "failed",
            None if outcome.report is None else json.dumps(outcome.report, sort_keys=True),
            outcome.error,
            outcome.traceback,
            outcome.worker,
        )
        with self._db:
            self._db.execute(
                f"INSERT INTO runs ({_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, 1)"
                " ON CONFLICT (run_id) DO UPDATE SET status = excluded.status,"
                " report = excluded.report, error = excluded.error,"
                " traceback = excluded.traceback, worker = excluded.worker,"
                " attempts = runs.attempts + 1",
                values,
            )

    def recorded_ids(self) -> set[str]:
        return {row[0] for row in self._db.execute("SELECT run_id FROM runs")}

    def failed_ids(self) -> list[str]:
        query = "SELECT run_id FROM runs WHERE status = 'failed' ORDER BY run_id"
        return [row[0] for row in self._db.execute(query)]

    def get(self, run_id: str) -> RunRow | None:
        cursor = self._db.execute(f"SELECT {_COLUMNS} FROM runs WHERE run_id = ?", (run_id,))
        row = cursor.fetchone()
        return None if row is None else _row(row)

    def rows(self, run_ids: Sequence[str] | None = None) -> list[RunRow]:
        """The recorded rows of ``run_ids`` in that order (every row when ``None``)."""
        everything = [_row(r) for r in self._db.execute(f"SELECT {_COLUMNS} FROM runs")]
        if run_ids is None:
            return everything
        by_id = {row.run_id: row for row in everything}
        return [by_id[i] for i in run_ids if i in by_id]


def _row(values: Sequence[Any]) -> RunRow:
    (run_id, point_id, point, seed, allocator, params, scenario, status) = values[:8]
    report, error, tb, worker, attempts = values[8:]
    spec = RunSpec(
        run_id,
        point_id,
        json.loads(point),
        seed,
        json.loads(scenario),
        allocator,
        json.loads(params),
    )
    return RunRow(
        spec, status, None if report is None else json.loads(report), error, tb, worker, attempts
    )


# --------------------------------------------------------------------------- statistics

# Two-sided 95 % quantiles of Student's t for 1..30 degrees of freedom.
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)  # fmt: skip


def _t975(df: int) -> float:
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959963984540054  # Cornish-Fisher expansion about the normal quantile
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


@dataclass(frozen=True)
class Stats:
    """Of one metric over a point's runs: the 95 % CI is the mean's (Student t)."""

    n: int
    mean: float | None = None
    median: float | None = None
    p95: float | None = None
    ci_low: float | None = None
    ci_high: float | None = None


def describe(values: Sequence[float]) -> Stats:
    """Mean, median, 95th percentile (linear interpolation) and the mean's 95 % CI."""
    n = len(values)
    if n == 0:
        return Stats(0)
    ordered = sorted(values)
    mean = statistics.fmean(ordered)
    rank = 0.95 * (n - 1)
    low, high = math.floor(rank), math.ceil(rank)
    p95 = ordered[low] + (ordered[high] - ordered[low]) * (rank - low)
    if n == 1:
        return Stats(1, mean, ordered[0], p95, None, None)
    half = _t975(n - 1) * statistics.stdev(ordered) / math.sqrt(n)
    return Stats(n, mean, statistics.median(ordered), p95, mean - half, mean + half)


METRICS: dict[str, str] = {
    "makespan_s": "makespan (mission complete) s",
    "tasks_completed": "tasks completed",
    "duplicate_effort_s": "duplicate effort s",
    "bytes_per_vehicle_per_min": "bytes / vehicle / min",
}


def _metrics(report: Mapping[str, Any]) -> dict[str, float | None]:
    return {
        "makespan_s": report.get("mission_complete_s"),
        "tasks_completed": report["tasks"]["completed"],
        "duplicate_effort_s": report["duplicate_effort_s"],
        "bytes_per_vehicle_per_min": report["acoustic"]["bytes_per_vehicle_per_min"],
    }


@dataclass(frozen=True)
class PointSummary:
    """One point of a sweep: its parameters and its metrics over its seeds."""

    point_id: str
    point: Mapping[str, Any]
    runs: int
    ok: int
    failed: int
    complete: int
    """Runs whose mission completed (the makespan is over these)."""
    metrics: Mapping[str, Stats]
    oracle_gap: Stats | None = None
    """Makespan over the oracle's, where a report carries ``oracle_makespan_s`` (the squad
    simulator solves no oracle: ``None`` for its reports)."""
    failed_ids: tuple[str, ...] = field(default_factory=tuple)


def summarize(rows: Sequence[RunRow], varied: Sequence[str] = ()) -> list[PointSummary]:
    """One summary per point, in the order of the rows (the sweep's order)."""
    del varied  # every parameter is kept in the point; the table shows the varied ones
    groups: dict[str, list[RunRow]] = {}
    for row in rows:
        groups.setdefault(row.spec.point_id, []).append(row)
    summaries = []
    for point_id, members in groups.items():
        reports = [r.report for r in members if r.status == "ok" and r.report is not None]
        values: dict[str, list[float]] = {name: [] for name in METRICS}
        gaps: list[float] = []
        for report in reports:
            for name, value in _metrics(report).items():
                if value is not None:
                    values[name].append(float(value))
            oracle = report.get("oracle_makespan_s")
            done = report.get("mission_complete_s")
            if oracle and done is not None:
                gaps.append(done / oracle - 1.0)
        summaries.append(
            PointSummary(
                point_id,
                members[0].spec.point,
                len(members),
                len(reports),
                len(members) - len(reports),
                len(values["makespan_s"]),
                {name: describe(v) for name, v in values.items()},
                describe(gaps) if gaps else None,
                tuple(r.run_id for r in members if r.status != "ok"),
            )
        )
    return summaries


def _shown_parameters(summaries: Sequence[PointSummary]) -> list[str]:
    """The point parameters that differ between points (all of them if only one point)."""
    names: list[str] = []
    for s in summaries:
        names.extend(k for k in s.point if k not in names)
    varied = [n for n in names if len({json.dumps(s.point.get(n)) for s in summaries}) > 1]
    if any(n in _SQUAD_SIZE for n in varied):  # the squad size says it in one column
        varied = [n for n in varied if n not in _SQUAD_SIZE]
    return varied or [n for n in names if n != "vehicles"]


def _fmt(value: float | None, digits: int = 0) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def summary_table(summaries: Sequence[PointSummary], *, title: str = "sweep") -> Table:
    """The table of the points: makespan statistics, tasks, duplicate effort, bytes."""
    params = _shown_parameters(summaries)
    table = Table(title=title, box=box.SIMPLE_HEAD, title_justify="left")
    for name in params:
        table.add_column(name, justify="left" if name == "allocator" else "right")
    for column in (
        "runs ok",
        "complete",
        "makespan s",
        "median",
        "p95",
        "95% CI",
        "tasks done",
        "dup. s",
        "B/veh/min",
        "oracle gap",
    ):
        table.add_column(column, justify="right")
    for s in summaries:
        m = s.metrics["makespan_s"]
        ci = "-" if m.ci_low is None else f"{m.ci_low:.0f}-{m.ci_high:.0f}"
        gap = "n/a" if s.oracle_gap is None else f"{100 * (s.oracle_gap.mean or 0.0):+.1f}%"
        table.add_row(
            *(str(s.point.get(name, "")) for name in params),
            f"{s.ok}/{s.runs}",
            f"{s.complete}/{s.ok}",
            _fmt(m.mean),
            _fmt(m.median),
            _fmt(m.p95),
            ci,
            _fmt(s.metrics["tasks_completed"].mean, 1),
            _fmt(s.metrics["duplicate_effort_s"].mean),
            _fmt(s.metrics["bytes_per_vehicle_per_min"].mean, 1),
            gap,
        )
    table.caption = (
        "makespan over the runs whose mission completed; CI: the mean's 95 % (Student t);"
        " other columns are means over the ok runs. Oracle gap: n/a, the squad simulator solves"
        " no oracle (benchmarks/allocation.py compares allocators with it)."
    )
    return table


def write_summary(summaries: Sequence[PointSummary], out_dir: Path) -> Path:
    """``summary.json``: every point with all its statistics."""
    path = out_dir / "summary.json"
    document = [asdict(s) for s in summaries]
    path.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return path


# --------------------------------------------------------------------------- plots

_SQUAD_SIZE = ("reacquire_vehicles", "survey_vehicles")
_LABELS = {
    "frame_loss": "frame loss (base loss probability)",
    "blackout_s": "blackout length s",
    "mines": "mines",
    "mine_density_per_km2": "mines per km²",
    "clutter_density_per_km2": "clutter per km²",
    "width_m": "area width m",
    "height_m": "area height m",
    "duration_s": "duration s",
}


def write_plots(
    summaries: Sequence[PointSummary], varied: Sequence[str], out_dir: Path
) -> list[Path]:
    """One figure per varied numeric parameter: each metric against it, one line per
    allocator (and per value of the other varied parameters). Squad-size parameters are
    drawn against the number of vehicles."""
    axes_params = [v for v in varied if v != "allocator"]
    if not summaries or not axes_params:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for x_param in axes_params:
        squad_size = x_param in _SQUAD_SIZE
        others = [v for v in varied if v != x_param]
        lines: dict[str, list[PointSummary]] = {}
        for s in summaries:
            label = ", ".join(
                str(s.point[o]) if o == "allocator" else f"{o}={s.point[o]}" for o in others
            )
            lines.setdefault(label or "all", []).append(s)
        figure, panels = plt.subplots(2, 2, figsize=(10, 7), constrained_layout=True)
        for panel, (metric, title) in zip(panels.flat, METRICS.items(), strict=True):
            key = "vehicles" if squad_size else x_param
            all_x = sorted({float(s.point[key]) for s in summaries})
            # lines side by side a little, so that the bars of equal x do not hide each other
            step = 0.015 * ((all_x[-1] - all_x[0]) or 1.0)
            for index, (label, members) in enumerate(lines.items()):
                shift = (index - (len(lines) - 1) / 2) * step
                xs, ys, low, high = [], [], [], []
                for s in sorted(members, key=lambda s: float(s.point[key])):
                    st = s.metrics[metric]
                    if st.mean is None:
                        continue
                    xs.append(float(s.point[key]) + shift)
                    ys.append(st.mean)
                    low.append(0.0 if st.ci_low is None else st.mean - st.ci_low)
                    high.append(0.0 if st.ci_high is None else st.ci_high - st.mean)
                if xs:
                    panel.errorbar(xs, ys, yerr=[low, high], marker="o", capsize=3, label=label)
            panel.set_xticks(all_x)
            panel.set_title(title)
            panel.set_xlabel(
                "squad size (vehicles)" if squad_size else _LABELS.get(x_param, x_param)
            )
            panel.grid(True, alpha=0.3)
        panels.flat[0].legend(fontsize="small")
        figure.suptitle("mean over seeds, bars: 95 % CI of the mean")
        name = "vs_squad_size.png" if squad_size else f"vs_{x_param}.png"
        path = out_dir / name
        figure.savefig(path, dpi=90)
        plt.close(figure)
        paths.append(path)
    return paths
