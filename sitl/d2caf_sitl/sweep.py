"""``d2caf sweep``: seeded scenario sweeps on Dask (the ``sweeps`` plugin ``sitl``).

A sweep file names a scenario (``scenario: default`` or a path) or the ``small-squad`` generator,
parameters (a list is a range, one value is held), allocators and seeds::

    name: loss-vs-allocator
    generator: small-squad         # or  scenario: default | path/to/scenario.yaml
    parameters:
      frame_loss: [0.0, 0.3]       # channel.loss.base_loss
      reacquire_vehicles: [2, 4]   # generator only
      blackout_s: 0                # one squad-wide blackout of this length (at blackout_start_s)
    allocators: [lalliance, auction, {kind: lalliance, label: lalliance-theta4, params: {theta: 4}}]
    seeds: 5                       # 1..5; or a list of seeds

Every run is a pure function of (scenario document, allocator, seed) -> the ``d2caf sim`` report
(:func:`run_one`). The runs go to a Dask cluster (a local one of processes by default, or an
existing scheduler), stream back as they finish and are written one row each to
``OUT/results.sqlite``; ``--resume`` skips the runs recorded there, ``--rerun RUN_ID`` re-runs one
recorded run alone. At the end the summary table and the plots are written to ``OUT``.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
import os
import traceback
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from d2caf.errors import ConfigError, PluginError, UsageError
from d2caf.plugins import registry
from d2caf.yamlfile import parse_yaml, read_yaml
from d2caf_sitl.scenario import default_scenario_path, load_scenario
from d2caf_sitl.squad import SquadOptions, SquadSimulation
from d2caf_sitl.sweep_results import (
    RESULTS_FILE,
    Outcome,
    ResultStore,
    RunRow,
    RunSpec,
    summarize,
    summary_table,
    write_plots,
    write_summary,
)

__all__ = [
    "GENERATORS",
    "RunSpec",
    "Sweep",
    "SweepOutcome",
    "allocator_key",
    "execute_sweep",
    "load_sweep",
    "rerun",
    "run_one",
    "run_sweep",
    "small_squad",
]

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------- the generator


def small_squad(
    *,
    survey_vehicles: int = 1,
    reacquire_vehicles: int = 2,
    width_m: float = 600.0,
    height_m: float = 400.0,
    mines: int = 3,
    clutter_density_per_km2: float = 4.0,
    duration_s: float = 7200.0,
) -> dict[str, Any]:
    """A small MCM scenario document (one run takes about a second on one core).

    Survey vehicles speak MAVLink; reacquisition vehicles alternate MAVLink and CAN, so that a
    sweep goes through both adapters. All run d2caf onboard, on one TDMA cycle of 5 s slots.
    """
    vehicles: list[dict[str, Any]] = []
    for i in range(survey_vehicles):
        vehicles.append(
            {
                "name": f"survey-{i + 1}",
                "node_id": len(vehicles) + 1,
                "role": "survey",
                "capabilities": ["survey"],
                "adapter": "mavlink",
                "speed_mps": 2.0,
                "start": {"east_m": -20.0 - 20.0 * i, "north_m": -20.0},
            }
        )
    for i in range(reacquire_vehicles):
        vehicles.append(
            {
                "name": f"reacq-{i + 1}",
                "node_id": len(vehicles) + 1,
                "role": "reacquire",
                "capabilities": ["reacquire", "identify"],
                "adapter": "mavlink" if i % 2 == 0 else "can",
                "speed_mps": 1.5,
                "start": {"east_m": -20.0, "north_m": 20.0 * i},
            }
        )
    return {
        "name": "small-squad",
        "seed": 1,
        "duration_s": duration_s,
        "area": {
            "east_min_m": 0.0,
            "north_min_m": 0.0,
            "east_max_m": width_m,
            "north_max_m": height_m,
        },
        "mines": {"count": mines},
        "clutter": {"density_per_km2": clutter_density_per_km2},
        "survey_sonar": {"range_m": 100.0, "pd": 0.9, "pfa": 0.15, "position_error_m": 3.0},
        "reacquisition_sensor": {"range_m": 10.0, "dwell_s": 120.0, "p_correct_class": 0.9},
        "channel": {
            "rate": 1,
            "loss": {"base_loss": 0.0, "range_50_m": 3000.0, "width_m": 400.0},
            "tdma": {"slot_s": 5.0, "order": [v["node_id"] for v in vehicles]},
        },
        "vehicles": vehicles,
    }


GENERATORS: dict[str, Callable[..., dict[str, Any]]] = {"small-squad": small_squad}
"""Scenario generators by name: keyword parameters -> a scenario document."""

_GENERATOR_PARAMS: dict[str, tuple[str, ...]] = {
    "small-squad": ("survey_vehicles", "reacquire_vehicles", "width_m", "height_m"),
}
_INT_PARAMS = ("survey_vehicles", "reacquire_vehicles", "mines")

# Parameters any scenario takes: they edit its document after loading or generating it.
_OVERRIDES = (
    "frame_loss",
    "blackout_s",
    "blackout_start_s",
    "mines",
    "mine_density_per_km2",
    "clutter_density_per_km2",
    "duration_s",
)


def _apply_overrides(document: dict[str, Any], params: Mapping[str, Any]) -> dict[str, Any]:
    """The scenario document with the sweep's override parameters written into it."""
    doc: dict[str, Any] = json.loads(json.dumps(document))  # a deep copy, JSON-clean
    if "frame_loss" in params:
        channel = doc.setdefault("channel", {})
        loss = channel.get("loss") or {}
        channel["loss"] = {**loss, "base_loss": params["frame_loss"]}
    blackout_s = params.get("blackout_s", 0)
    if blackout_s:
        start_s = params.get("blackout_start_s", 600.0)
        channel = doc.setdefault("channel", {})
        blackouts = list(channel.get("blackouts") or [])
        blackouts.append({"start_s": start_s, "end_s": start_s + blackout_s, "nodes": None})
        channel["blackouts"] = blackouts
    mine_keys = [k for k in ("mines", "mine_density_per_km2") if k in params]
    if mine_keys and "objects" in doc:
        raise ConfigError(f"{mine_keys[0]}: the scenario lists explicit objects, no mine count")
    if "mines" in params:
        doc["mines"] = {"count": params["mines"]}
    if "mine_density_per_km2" in params:
        doc["mines"] = {"density_per_km2": params["mine_density_per_km2"]}
    if "clutter_density_per_km2" in params:
        doc["clutter"] = {"density_per_km2": params["clutter_density_per_km2"]}
    if "duration_s" in params:
        doc["duration_s"] = params["duration_s"]
    return doc


# --------------------------------------------------------------------------- the sweep file


@dataclass(frozen=True)
class AllocatorChoice:
    """One allocator of a sweep: a plugin key, its parameters, the label of its line."""

    label: str
    kind: str
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep file, expanded into its runs."""

    name: str
    source: str
    runs: tuple[RunSpec, ...]
    varied: tuple[str, ...]
    """The parameters that take more than one value (``allocator`` included)."""


_SWEEP_KEYS = ("name", "scenario", "generator", "parameters", "allocators", "seeds")


def _canonical(value: object) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _digest(value: object) -> str:
    return hashlib.sha256(_canonical(value).encode()).hexdigest()[:16]


def _allocators(raw: object, where: str) -> list[AllocatorChoice]:
    if raw is None:
        raw = ["lalliance"]
    if not isinstance(raw, list) or not raw:
        raise ConfigError(f"{where}: must be a non-empty list of allocators")
    choices = []
    for i, item in enumerate(raw):
        path = f"{where}[{i}]"
        if isinstance(item, str):
            choices.append(AllocatorChoice(item, item))
            continue
        if not isinstance(item, Mapping):
            raise ConfigError(f"{path}: a plugin key or {{kind, label, params}}, got {item!r}")
        unknown = sorted(set(item) - {"kind", "label", "params"})
        if unknown:
            raise ConfigError(f"{path}.{unknown[0]}: unknown key (known: kind, label, params)")
        kind = item.get("kind")
        if not isinstance(kind, str) or not kind:
            raise ConfigError(f"{path}.kind: an allocators plugin key is required")
        params = item.get("params") or {}
        if not isinstance(params, Mapping):
            raise ConfigError(f"{path}.params: must be a mapping, got {params!r}")
        label = item.get("label", kind if not params else f"{kind} {_canonical(params)}")
        if not isinstance(label, str) or not label:
            raise ConfigError(f"{path}.label: must be a non-empty string")
        choices.append(AllocatorChoice(label, kind, dict(params)))
    labels = [c.label for c in choices]
    for label in labels:
        if labels.count(label) > 1:
            raise ConfigError(f"{where}: the label {label!r} is used twice")
    for i, choice in enumerate(choices):
        try:
            factory = registry.load("allocators", choice.kind)
            factory(dict(choice.params))  # its own check of its parameters, now, not per run
        except (PluginError, ConfigError) as exc:
            raise ConfigError(f"{where}[{i}]: {exc}") from None
    return choices


def _seeds(raw: object) -> list[int]:
    if isinstance(raw, int) and not isinstance(raw, bool):
        if raw < 1:
            raise ConfigError(f"seeds: must be at least 1, got {raw}")
        return list(range(1, raw + 1))
    if isinstance(raw, list) and raw:
        for i, seed in enumerate(raw):
            if isinstance(seed, bool) or not isinstance(seed, int):
                raise ConfigError(f"seeds[{i}]: must be an integer, got {seed!r}")
        if len(set(raw)) != len(raw):
            raise ConfigError("seeds: a seed is listed twice")
        return list(raw)
    raise ConfigError(f"seeds: a count or a non-empty list of seeds, got {raw!r}")


def _parameters(raw: object, generator: str | None) -> dict[str, list[Any]]:
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"parameters: must be a mapping, got {raw!r}")
    known = list(_OVERRIDES) + list(_GENERATOR_PARAMS.get(generator or "", ()))
    grid: dict[str, list[Any]] = {}
    for name, value in raw.items():
        if name not in known:
            extra = "" if generator else " (vehicle counts need a generator)"
            raise ConfigError(
                f"parameters.{name}: unknown parameter{extra} (known: {', '.join(sorted(known))})"
            )
        values = value if isinstance(value, list) else [value]
        if not values:
            raise ConfigError(f"parameters.{name}: an empty list")
        for i, v in enumerate(values):
            where = f"parameters.{name}" + (f"[{i}]" if isinstance(value, list) else "")
            integer = name in _INT_PARAMS
            if isinstance(v, bool) or not isinstance(v, int if integer else int | float):
                kind = "an integer" if integer else "a number"
                raise ConfigError(f"{where}: must be {kind}, got {v!r}")
            if v < 0:
                raise ConfigError(f"{where}: must be at least 0, got {v!r}")
        grid[name] = values
    return grid


def _base_document(
    raw: Mapping[str, Any], base_dir: Path
) -> tuple[dict[str, Any] | None, str | None]:
    """The scenario document of ``scenario:``, or the generator's name."""
    if ("scenario" in raw) == ("generator" in raw):
        raise ConfigError("scenario: give exactly one of scenario and generator")
    if "generator" in raw:
        name = raw["generator"]
        if name not in GENERATORS:
            raise ConfigError(f"generator: {name!r} is not one of {', '.join(GENERATORS)}")
        return None, str(name)
    scenario = raw["scenario"]
    if not isinstance(scenario, str) or not scenario:
        raise ConfigError(f"scenario: 'default' or a scenario file, got {scenario!r}")
    if scenario == "default":
        text = default_scenario_path().read_text(encoding="utf-8")
        document = parse_yaml(text, "default.yaml", ConfigError)
    else:
        path = Path(scenario)
        document = read_yaml(path if path.is_absolute() else base_dir / path, ConfigError)
    if not isinstance(document, Mapping):
        raise ConfigError(f"scenario: {scenario} is not a scenario document")
    return dict(document), None


def load_sweep(source: str | Path | Mapping[str, Any], *, base_dir: Path | None = None) -> Sweep:
    """A validated :class:`Sweep` from a sweep file (or its parsed document).

    Every point's scenario is validated here, before anything runs: a bad parameter is an
    error naming the point, not a failed run.
    """
    if isinstance(source, Mapping):
        where, raw, here = "sweep", source, base_dir or Path.cwd()
    else:
        where, here = str(source), Path(source).resolve().parent
        raw = read_yaml(source, ConfigError)
    try:
        return _load(raw, where, here)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _load(raw: object, where: str, base_dir: Path) -> Sweep:
    if not isinstance(raw, Mapping):
        raise ConfigError("the sweep file must be a mapping")
    unknown = sorted(str(k) for k in raw if k not in _SWEEP_KEYS)
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown key (known: {', '.join(sorted(_SWEEP_KEYS))})")
    name = raw.get("name", Path(where).stem if where != "sweep" else "sweep")
    if not isinstance(name, str) or not name:
        raise ConfigError(f"name: must be a non-empty string, got {name!r}")
    base, generator = _base_document(raw, base_dir)
    grid = _parameters(raw.get("parameters"), generator)
    allocators = _allocators(raw.get("allocators"), "allocators")
    seeds = _seeds(raw.get("seeds", 1))
    generator_params = _GENERATOR_PARAMS.get(generator or "", ())
    names = list(grid)
    runs: list[RunSpec] = []
    for values in itertools.product(*(grid[n] for n in names)):
        params = dict(zip(names, values, strict=True))
        point_where = ", ".join(f"{k}={v}" for k, v in params.items()) or "the scenario"
        try:
            if generator is not None:
                made = GENERATORS[generator](
                    **{k: v for k, v in params.items() if k in generator_params}
                )
            else:
                assert base is not None
                made = base
            document = _apply_overrides(made, params)
            scenario = load_scenario(document)
        except ConfigError as exc:
            raise ConfigError(f"point {point_where}: {exc}") from None
        vehicles = sum(1 for v in scenario.vehicles if v.role != "gateway")
        for choice in allocators:
            point = {**params, "allocator": choice.label, "vehicles": vehicles}
            point_id = _digest({"scenario": document, "allocator": [choice.kind, choice.params]})
            for seed in seeds:
                run_id = _digest(
                    {
                        "scenario": document,
                        "allocator": choice.kind,
                        "params": choice.params,
                        "seed": seed,
                    }
                )
                runs.append(
                    RunSpec(run_id, point_id, point, seed, document, choice.kind, choice.params)
                )
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):
        raise ConfigError(
            "parameters: two points give the same scenario (a parameter has no effect)"
        )
    varied = [n for n in names if len(grid[n]) > 1]
    if len(allocators) > 1:
        varied.append("allocator")
    return Sweep(name, where, tuple(runs), tuple(varied))


# --------------------------------------------------------------------------- one run


def allocator_key(kind: str, params: Mapping[str, Any]) -> str:
    """The allocators plugin key that builds ``kind`` with ``params`` (registered on first use).

    The squad simulator takes an allocator by key; an allocator with parameters gets its own
    key in this process's registry: ``kind{"param":value}``.
    """
    if not params:
        return kind
    key = f"{kind}{_canonical(params)}"
    if key not in registry.keys("allocators"):
        base = registry.load("allocators", kind)
        fixed = dict(params)

        def factory(extra: Mapping[str, Any]) -> Any:
            return base({**fixed, **extra})

        registry.register("allocators", key, factory, origin="d2caf sweep")
    return key


def run_one(run: RunSpec) -> dict[str, Any]:
    """The ``d2caf sim`` report of one run: a pure function of its scenario, allocator, seed."""
    scenario = load_scenario(run.scenario)
    options = SquadOptions(allocator=allocator_key(run.allocator, run.allocator_params))
    squad = SquadSimulation(scenario, seed=run.seed, options=options)
    return squad.report(squad.run())


def execute(run: RunSpec) -> Outcome:
    """:func:`run_one` on a worker: an exception becomes a failed outcome with its traceback."""
    worker = f"{os.uname().nodename}:{os.getpid()}"
    try:
        report = run_one(run)
    except Exception as exc:  # any failure of a run is recorded, not raised: the sweep goes on
        return Outcome(
            run.run_id, False, None, f"{type(exc).__name__}: {exc}", traceback.format_exc(), worker
        )
    return Outcome(run.run_id, True, report, None, None, worker)


# --------------------------------------------------------------------------- the sweep


@dataclass
class SweepOutcome:
    """What one ``execute_sweep`` call did."""

    total: int
    skipped: int
    submitted: int = 0
    recorded: int = 0
    failed: int = 0
    stopped: bool = False
    """Stopped early (``max_runs`` or an interrupt): ``--resume`` goes on."""
    failed_ids: list[str] = field(default_factory=list)


def _distributed() -> Any:
    """``dask.distributed``, imported when a sweep runs (its API is untyped: Any here)."""
    import dask.distributed

    return dask.distributed


@contextmanager
def _client(scheduler: str | None, workers: int | None) -> Iterator[Any]:
    """A Dask client: of the scheduler at ``scheduler``, or of a local cluster of processes."""
    dask = _distributed()
    Client, LocalCluster = dask.Client, dask.LocalCluster
    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="20s")
        except OSError as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        try:
            yield client
        finally:
            client.close()
        return
    n = workers or os.cpu_count() or 1
    # one single-threaded process per worker: a run holds the GIL for its whole second
    with (
        LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        ) as cluster,
        Client(cluster) as client,
    ):
        yield client


def execute_sweep(
    sweep: Sweep,
    out_dir: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    resume: bool = False,
    max_runs: int | None = None,
    console: Console | None = None,
    quiet: bool = False,
) -> SweepOutcome:
    """Run the sweep's runs not yet in ``OUT/results.sqlite`` on Dask, recording each as it ends."""
    as_completed = _distributed().as_completed
    if scheduler is not None and workers is not None:
        raise UsageError("--workers: only for the local cluster (not with --scheduler)")
    if workers is not None and workers < 1:
        raise UsageError(f"--workers: must be at least 1, got {workers}")
    if max_runs is not None and max_runs < 1:
        raise UsageError(f"--max-runs: must be at least 1, got {max_runs}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    store = ResultStore(out / RESULTS_FILE)
    try:
        recorded = store.recorded_ids()
        if recorded and not resume:
            raise UsageError(
                f"{out / RESULTS_FILE} holds {len(recorded)} runs already: --resume to go on"
                " with that sweep, or give another --out"
            )
        todo = [r for r in sweep.runs if r.run_id not in recorded]
        outcome = SweepOutcome(total=len(sweep.runs), skipped=len(sweep.runs) - len(todo))
        if max_runs is not None:
            outcome.stopped = len(todo) > max_runs
        store.note_sweep(sweep.name, sweep.source)
        if not todo:
            return outcome
        by_id = {r.run_id: r for r in todo}
        out_console = console or Console(stderr=True)
        with (
            _client(scheduler, workers) as client,
            Progress(
                TextColumn(f"[bold]{sweep.name}[/]"),
                BarColumn(),
                TextColumn("{task.fields[counts]}"),
                TimeElapsedColumn(),
                console=out_console,
                transient=True,
                disable=quiet,
            ) as progress,
        ):
            futures = [
                client.submit(execute, run, key=f"d2caf-run-{run.run_id}", pure=False)
                for run in todo
            ]
            outcome.submitted = len(futures)
            bar = progress.add_task("runs", total=len(todo), counts="")

            def show() -> None:
                left = len(todo) - outcome.recorded
                progress.update(
                    bar,
                    completed=outcome.recorded,
                    counts=f"done {outcome.recorded - outcome.failed}"
                    f"  failed {outcome.failed}  left {left}",
                )

            show()
            pending = set(futures)
            try:
                for future in as_completed(futures):
                    pending.discard(future)
                    run = by_id[str(future.key).removeprefix("d2caf-run-")]
                    result = _outcome_of(future, run)
                    store.record(run, result)
                    outcome.recorded += 1
                    if not result.ok:
                        outcome.failed += 1
                        outcome.failed_ids.append(run.run_id)
                    future.release()
                    show()
                    if max_runs is not None and outcome.recorded >= max_runs:
                        break
            except KeyboardInterrupt:
                outcome.stopped = True
                out_console.print("interrupted: the runs recorded so far are kept (--resume)")
            if pending:
                client.cancel(list(pending))
        return outcome
    finally:
        store.close()


def _outcome_of(future: Any, run: RunSpec) -> Outcome:
    """A finished future's outcome; a task Dask itself failed (e.g. its worker died) is a
    failed run too, with the traceback Dask kept."""
    if future.status == "finished":
        result: Outcome = future.result()
        return result
    try:
        exc = future.exception()
        tb = future.traceback()
        text = "".join(traceback.format_exception(type(exc), exc, tb))
        error = f"{type(exc).__name__}: {exc}"
    except Exception as exc:  # a cancelled future has no exception to give
        text, error = repr(exc), f"{type(exc).__name__}: {exc}"
    return Outcome(run.run_id, False, None, error, text, "")


def rerun(out_dir: str | Path, run_id: str, *, console: Console | None = None) -> RunRow:
    """Re-run one recorded run alone, in this process, and record its new outcome."""
    store = ResultStore(Path(out_dir) / RESULTS_FILE)
    try:
        row = store.get(run_id)
        if row is None:
            failed = store.failed_ids()
            hint = f"; failed runs: {', '.join(failed)}" if failed else ""
            raise UsageError(f"--rerun {run_id}: no such run in {store.path}{hint}")
        run = row.spec
        result = execute(run)
        store.record(run, result)
        new = store.get(run_id)
        assert new is not None
        if (
            row.report is not None
            and new.report is not None
            and _comparable(row.report) != _comparable(new.report)
        ):
            (console or Console(stderr=True)).print(
                f"[red]run {run_id}: the report differs from the recorded one[/]"
            )
        return new
    finally:
        store.close()


_WALL_FIELDS = ("wall_time_s", "speedup")


def _comparable(report: Mapping[str, Any]) -> dict[str, Any]:
    """A report without the fields that depend on the machine (wall time, speed-up)."""
    return {k: v for k, v in report.items() if k not in _WALL_FIELDS}


# --------------------------------------------------------------------------- the command


def run_sweep(
    sweep_path: str,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    out_dir: str | None = None,
    resume: bool = False,
    rerun_id: str | None = None,
    max_runs: int | None = None,
    quiet: bool = False,
    console: Console | None = None,
) -> int:
    """``d2caf sweep``: run (or resume) a sweep, or re-run one run; print and write the results.

    Returns the exit status: 0 when every run of the sweep is recorded ok, 1 otherwise.
    """
    out_console = console or Console(stderr=True)
    stdout = Console(highlight=False, soft_wrap=False, width=160)
    sweep = load_sweep(sweep_path)
    out = Path(out_dir) if out_dir is not None else Path(f"sweep-{sweep.name}")
    if rerun_id is not None:
        if max_runs is not None or resume:
            raise UsageError("--rerun: runs one run alone (no --resume or --max-runs)")
        if scheduler is not None or workers is not None:
            raise UsageError("--rerun: runs in this process (no --scheduler or --workers)")
        row = rerun(out, rerun_id, console=out_console)
        if row.status == "ok":
            from d2caf_sitl.cli import summary_table as run_table

            assert row.report is not None
            stdout.print(run_table(row.report))
            stdout.print(f"run {rerun_id} (seed {row.seed}) ok, attempt {row.attempts}")
            return 0
        stdout.print(row.traceback or "")
        stdout.print(f"run {rerun_id} (seed {row.seed}) failed again, attempt {row.attempts}")
        return 1
    outcome = execute_sweep(
        sweep,
        out,
        scheduler=scheduler,
        workers=workers,
        resume=resume,
        max_runs=max_runs,
        console=out_console,
        quiet=quiet,
    )
    store = ResultStore(out / RESULTS_FILE)
    try:
        rows = store.rows([r.run_id for r in sweep.runs])
    finally:
        store.close()
    summary = summarize(rows, sweep.varied)
    write_summary(summary, out)
    plots = write_plots(summary, sweep.varied, out)
    if not quiet:
        stdout.print(
            summary_table(summary, title=f"sweep {sweep.name}: {len(rows)}/{outcome.total} runs")
        )
    failed = [row for row in rows if row.status != "ok"]
    stdout.print(
        f"{outcome.recorded} runs this time ({outcome.skipped} recorded before),"
        f" {len(rows)}/{outcome.total} recorded, {len(failed)} failed; results in {out}"
        + (f"; plots: {', '.join(p.name for p in plots)}" if plots else "")
    )
    for row in failed:
        stdout.print(
            f"  failed: run {row.run_id} seed {row.seed} {row.error}"
            f"  (d2caf sweep {sweep_path} --out {out} --rerun {row.run_id})"
        )
    if len(rows) < outcome.total:
        stdout.print(f"{outcome.total - len(rows)} runs left: --resume to go on")
        if max_runs is None:  # interrupted, not stopped as asked
            return 1
    return 1 if failed else 0
