"""`d2caf sweep`: seeded sweeps on Dask, streamed to SQLite, resumed, re-run, summarised."""

from __future__ import annotations

import json
import multiprocessing
import socket
import sqlite3
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import pytest
import yaml

from d2caf.allocation.lalliance import LAllianceAllocator, lalliance_allocator
from d2caf.cli import main
from d2caf.errors import ConfigError
from d2caf.plugins import registry
from d2caf_sitl.cli import run_sim
from d2caf_sitl.scenario import load_scenario
from d2caf_sitl.squad import SquadOptions, SquadSimulation
from d2caf_sitl.sweep import allocator_key, execute_sweep, load_sweep
from d2caf_sitl.sweep_results import RESULTS_FILE, ResultStore, describe

# A generated squad of three (1 survey, 2 reacquisition) on 400 m x 300 m with 2 mines: one run
# is about a second of CPU.
SMALL = {"generator": "small-squad", "width_m": 400, "height_m": 300, "mines": 2}


def _sweep_file(tmp_path: Path, name: str, **document: Any) -> Path:
    parameters = {k: v for k, v in SMALL.items() if k != "generator"}
    parameters.update(document.pop("parameters", {}))
    body = {"name": name, "generator": SMALL["generator"], "parameters": parameters, **document}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(body), encoding="utf-8")
    return path


def _rows(out: Path) -> list[tuple[str, int, str, int]]:
    with sqlite3.connect(out / RESULTS_FILE) as db:
        query = "SELECT run_id, seed, status, attempts FROM runs ORDER BY run_id"
        return [tuple(row) for row in db.execute(query)]


def _without_wall_time(report: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in report.items() if k not in ("wall_time_s", "speedup")}


def _direct(scenario: Mapping[str, Any], seed: int, allocator: str) -> dict[str, Any]:
    squad = SquadSimulation(
        load_scenario(scenario), seed=seed, options=SquadOptions(allocator=allocator)
    )
    return _without_wall_time(squad.report(squad.run()))


def _every_report_is_the_d2caf_sim_one(
    tmp_path: Path, runs: Sequence[Any], recorded: Mapping[str, Any]
) -> None:
    """Every recorded report is the one `d2caf sim` gives for the same scenario and seed."""
    # the first through the command line, from a scenario file; all of them through its
    # function (run_sim), two at a time in fresh processes that never saw Dask
    run0 = runs[0]
    scenario_file = tmp_path / "scenario.yaml"
    scenario_file.write_text(yaml.safe_dump(dict(run0.scenario)), encoding="utf-8")
    report_file = tmp_path / "report.json"
    argv = ["sim", str(scenario_file), "--seed", str(run0.seed), "--quiet"]
    main([*argv, "--allocator", run0.allocator, "--report", str(report_file)])
    assert _without_wall_time(recorded[run0.run_id].report or {}) == _without_wall_time(
        json.loads(report_file.read_text())
    )
    files = []
    for index, run in enumerate(runs):
        files.append(tmp_path / f"scenario-{index}.yaml")
        files[-1].write_text(yaml.safe_dump(dict(run.scenario)), encoding="utf-8")
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=context) as pool:
        direct = [
            pool.submit(run_sim, str(f), seed=r.seed, allocator=r.allocator, quiet=True)
            for f, r in zip(files, runs, strict=True)
        ]
        for run, future in zip(runs, direct, strict=True):
            row = recorded[run.run_id]
            assert row.report is not None and row.seed == run.seed
            assert row.report["seed"] == run.seed and row.report["allocator"] == run.allocator
            expected = _without_wall_time(future.result())
            assert _without_wall_time(row.report) == expected, (run.point, run.seed)


# 2 seeds a point in `make test` (8 runs), the full 5 (20 runs) in `make soak`
@pytest.mark.parametrize("seeds", [2, pytest.param(5, marks=pytest.mark.soak)])
def test_a_local_sweep_is_interrupted_resumed_and_every_report_is_the_d2caf_sim_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], seeds: int
) -> None:
    path = _sweep_file(
        tmp_path,
        "local",
        parameters={"frame_loss": [0.0, 0.3]},
        allocators=["lalliance", "auction"],
        seeds=seeds,
    )
    sweep = load_sweep(path)
    total = 4 * seeds  # 2 frame losses x 2 allocators
    assert len(sweep.runs) == total and len({r.run_id for r in sweep.runs}) == total
    assert set(sweep.varied) == {"frame_loss", "allocator"}
    out = tmp_path / "out"

    # interrupted part-way: the runs done are in the database, the rest is not
    interrupted = total // 2 - 1
    first = execute_sweep(sweep, out, workers=2, max_runs=interrupted, quiet=True)
    assert (first.recorded, first.submitted, first.stopped) == (interrupted, total, True)
    assert len(_rows(out)) == interrupted

    # without --resume the command refuses to mix two sweeps' results
    assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 1
    assert "--resume" in capsys.readouterr().err

    # resumed on the command line: only the runs left are run
    assert main(["sweep", str(path), "--out", str(out), "--workers", "2", "--resume"]) == 0
    printed = capsys.readouterr().out
    left = total - interrupted
    expected = f"{left} runs this time ({interrupted} recorded before), {total}/{total} recorded"
    assert f"{expected}, 0 failed" in printed
    rows = _rows(out)
    assert sorted(r[0] for r in rows) == sorted(r.run_id for r in sweep.runs)
    assert all(status == "ok" and attempts == 1 for _, _, status, attempts in rows)

    # every report is the one `d2caf sim` gives for the same scenario document and seed
    store = ResultStore(out / RESULTS_FILE)
    try:
        recorded = {row.run_id: row for row in store.rows()}
    finally:
        store.close()
    _every_report_is_the_d2caf_sim_one(tmp_path, sweep.runs, recorded)

    # the seeds differ: within a point, no two runs are the same run
    for point_id in {r.point_id for r in sweep.runs}:
        digests = {
            recorded[r.run_id].report["log_digest"]  # type: ignore[index]
            for r in sweep.runs
            if r.point_id == point_id
        }
        assert len(digests) == seeds

    # the results: the table names every point, the summary and the plot are written
    assert "lalliance" in printed and "auction" in printed and "oracle gap" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary) == 4 and all(point["runs"] == seeds for point in summary)
    for point in summary:
        makespans = [
            recorded[r.run_id].report["mission_complete_s"]  # type: ignore[index]
            for r in sweep.runs
            if r.point_id == point["point_id"]
        ]
        done = [m for m in makespans if m is not None]
        assert point["complete"] == len(done)
        assert point["metrics"]["makespan_s"]["mean"] == pytest.approx(sum(done) / len(done))
    assert (out / "vs_frame_loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


@pytest.fixture
def dask_cluster(tmp_path: Path) -> Iterator[str]:
    """A Dask scheduler and one worker, each its own process, on 127.0.0.1."""
    address = f"tcp://127.0.0.1:{_free_port()}"
    port = address.rsplit(":", 1)[1]
    dask = [sys.executable, "-m", "dask"]
    logs = [(tmp_path / f"{name}.log").open("w") for name in ("scheduler", "worker")]
    scheduler = subprocess.Popen(
        [*dask, "scheduler", "--host", "127.0.0.1", "--port", port, "--no-dashboard"],
        stdout=logs[0],
        stderr=subprocess.STDOUT,
        cwd=tmp_path,
    )
    worker = subprocess.Popen(
        [
            *dask,
            "worker",
            address,
            "--host",
            "127.0.0.1",
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--no-dashboard",
        ],
        stdout=logs[1],
        stderr=subprocess.STDOUT,
        cwd=tmp_path,
    )
    try:
        from dask.distributed import Client

        with Client(address, timeout="30s") as client:  # type: ignore[no-untyped-call]
            client.wait_for_workers(1, timeout=60)
        yield address
    finally:
        for process in (worker, scheduler):
            process.terminate()
        for process in (worker, scheduler):
            try:
                process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        for log in logs:
            log.close()


@pytest.fixture
def only_here_allocator() -> Iterator[str]:
    """An allocators plugin registered in this process only: the cluster's worker has never
    heard of it (the plugin installed where the sweep is started but not on the workers)."""
    key = "only-here"
    registry.register("allocators", key, lalliance_allocator, origin="test_sweep")
    try:
        yield key
    finally:
        registry.unregister("allocators", key)


def test_a_sweep_runs_on_an_existing_cluster_and_a_failed_run_is_rerun_alone(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    dask_cluster: str,
    only_here_allocator: str,
) -> None:
    path = _sweep_file(
        tmp_path, "remote", allocators=["auction", only_here_allocator], seeds=[3, 4]
    )
    out = tmp_path / "out"
    code = main(["sweep", str(path), "--scheduler", dask_cluster, "--out", str(out), "--quiet"])
    printed = capsys.readouterr().out
    assert code == 1  # two runs failed
    sweep = load_sweep(path)
    store = ResultStore(out / RESULTS_FILE)
    try:
        rows = {row.run_id: row for row in store.rows()}
    finally:
        store.close()
    assert len(rows) == 4
    failed = sorted((r for r in rows.values() if r.status == "failed"), key=lambda r: r.seed)
    assert [(r.spec.allocator, r.seed) for r in failed] == [
        (only_here_allocator, 3),
        (only_here_allocator, 4),
    ]
    for row in failed:
        assert row.report is None and row.error is not None
        assert f"unknown allocators plugin {only_here_allocator!r}" in row.error
        assert row.traceback is not None and "Traceback (most recent call last)" in row.traceback
        assert "run_one" in row.traceback  # the worker's own frames, not just the message
        assert f"--rerun {row.run_id}" in printed
    # the worker's reports are the ones this process computes
    for run in sweep.runs:
        row = rows[run.run_id]
        if row.status == "ok":
            assert row.report is not None and row.worker
            assert _without_wall_time(row.report) == _direct(run.scenario, run.seed, "auction")

    # re-run the first failed run alone, here, where the plugin is known: it is recorded ok
    target = failed[0]
    assert main(["sweep", str(path), "--out", str(out), "--rerun", target.run_id]) == 0
    assert f"run {target.run_id} (seed 3) ok, attempt 2" in capsys.readouterr().out
    after = {row[0]: row for row in _rows(out)}
    assert after[target.run_id][2:] == ("ok", 2)
    assert after[failed[1].run_id][2:] == ("failed", 1)  # the other one was not touched
    assert all(after[i][2:] == ("ok", 1) for i, row in rows.items() if row.status == "ok")
    store = ResultStore(out / RESULTS_FILE)
    try:
        rerun_row = store.get(target.run_id)
    finally:
        store.close()
    assert rerun_row is not None and rerun_row.report is not None
    assert _without_wall_time(rerun_row.report) == _direct(
        target.spec.scenario, 3, only_here_allocator
    )

    # an unknown run id names the failed ones
    assert main(["sweep", str(path), "--out", str(out), "--rerun", "nope"]) == 1
    assert failed[1].run_id in capsys.readouterr().err


def test_a_bad_point_is_refused_before_anything_runs(tmp_path: Path) -> None:
    path = _sweep_file(tmp_path, "bad", parameters={"frame_loss": [0.1, 1.5]})
    with pytest.raises(ConfigError, match=r"point .*frame_loss=1\.5.*base_loss"):
        load_sweep(path)
    with pytest.raises(ConfigError, match="reacquire_vehicles: unknown parameter"):
        load_sweep({"scenario": "default", "parameters": {"reacquire_vehicles": [1, 2]}})
    with pytest.raises(ConfigError, match=r"allocators\[1\].*nope"):
        load_sweep({"scenario": "default", "allocators": ["lalliance", "nope"]})
    with pytest.raises(ConfigError, match=r"allocators\[0\].*theta"):
        load_sweep(
            {"scenario": "default", "allocators": [{"kind": "lalliance", "params": {"theta": -1}}]}
        )
    with pytest.raises(ConfigError, match="seeds"):
        load_sweep({**SMALL, "seeds": 0})


def test_every_problem_of_a_sweep_file_is_named_at_once() -> None:
    with pytest.raises(ConfigError) as refused:
        load_sweep(
            {
                "scenario": "default",
                "parameters": {"frame_loss": [0.1, 1.5], "reacquire_vehicles": [1]},
                "allocators": ["lalliance", "nope", {"kind": "lalliance", "params": {"theta": -1}}],
                "seeds": 0,
                "colour": "blue",
            }
        )
    lines = str(refused.value).splitlines()
    assert [line.split(": ")[1] for line in lines] == [
        "colour",
        "parameters.reacquire_vehicles",
        "allocators[1]",
        "allocators[2]",
        "seeds",
    ]
    assert all(line.startswith("sweep: ") for line in lines)
    # a point's scenario is checked once the grid is right, whatever else is wrong
    with pytest.raises(ConfigError) as refused:
        load_sweep({"scenario": "default", "parameters": {"frame_loss": [0.1, 1.5]}, "seeds": 0})
    assert sorted(line.split(": ")[1] for line in str(refused.value).splitlines()) == [
        "point frame_loss=1.5",
        "seeds",
    ]


def test_a_sweep_file_expands_into_points_with_their_squad_size_and_blackout() -> None:
    sweep = load_sweep(
        {
            "generator": "small-squad",
            "parameters": {"reacquire_vehicles": [1, 3], "blackout_s": 600, "frame_loss": 0.2},
            "allocators": [
                "lalliance",
                {"kind": "lalliance", "label": "patient", "params": {"tau_periods": 20}},
            ],
            "seeds": [7, 8, 9],
        }
    )
    assert len(sweep.runs) == 2 * 2 * 3 and sweep.varied == ("reacquire_vehicles", "allocator")
    first = sweep.runs[0]
    assert first.point == {
        "reacquire_vehicles": 1,
        "blackout_s": 600,
        "frame_loss": 0.2,
        "allocator": "lalliance",
        "vehicles": 2,
    }
    channel = first.scenario["channel"]
    assert channel["loss"]["base_loss"] == 0.2
    assert channel["blackouts"] == [{"start_s": 600.0, "end_s": 1200.0, "nodes": None}]
    assert {r.point["vehicles"] for r in sweep.runs} == {2, 4}
    # an allocator with parameters is built with them
    patient = next(r for r in sweep.runs if r.point["allocator"] == "patient")
    key = allocator_key(patient.allocator, patient.allocator_params)
    try:
        built = registry.load("allocators", key)({})
        assert isinstance(built, LAllianceAllocator) and built.params.tau_periods == 20
    finally:
        registry.unregister("allocators", key)


def test_the_statistics_of_a_point() -> None:
    stats = describe([10.0, 20.0, 30.0, 40.0])
    assert (stats.n, stats.mean, stats.median) == (4, 25.0, 25.0)
    assert stats.p95 == pytest.approx(38.5)
    # t(0.975, 3) = 3.182, s = 12.91: half width 20.54
    assert stats.ci_low == pytest.approx(25.0 - 20.54, abs=0.01)
    assert stats.ci_high == pytest.approx(25.0 + 20.54, abs=0.01)
    assert describe([]).mean is None and describe([5.0]).ci_low is None


@pytest.mark.parametrize(
    "path",
    sorted((Path(__file__).resolve().parents[2] / "examples" / "sweeps").glob("*.yaml")),
    ids=lambda p: p.name,
)
def test_the_example_sweeps_load(path: Path) -> None:
    sweep = load_sweep(path)
    assert sweep.runs and "allocator" in sweep.varied
