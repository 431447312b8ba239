"""Whatever signal ends ``d2caf squad``, no process of its squad outlives it.

``d2caf squad`` runs a squad of one MAVLink vehicle (5 processes: the broker, the vehicle's
instance and the topside, the vehicle's stub, the world) as a child of the test, with and
without ``--netns`` (the squad in a loopback-only network namespace, behind a second launcher).
Once the squad is up, the launcher gets SIGINT, SIGTERM or SIGKILL; every process that
descended from it must then be gone (a zombie left to a parent that does not reap counts as
gone). SIGINT and SIGTERM also stop it cleanly: no
traceback, and the report is written.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

SCENARIO = """\
name: one-vehicle
seed: 1
duration_s: 3600
area: {east_min_m: 0, north_min_m: 0, east_max_m: 200, north_max_m: 200}
objects: []
channel: {rate: 1, tdma: {slot_s: 4, order: [1]}}
vehicles:
  - {name: reacq-a, node_id: 1, role: reacquire, capabilities: [reacquire], adapter: mavlink,
     speed_mps: 2.0, start: {east_m: 0, north_m: 0}}
"""
SQUAD_PROCESSES = 5


def _proc_stat(pid: int) -> tuple[str, int, int] | None:
    """(state, parent pid, start time) of a process, None if there is none."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text(encoding="ascii", errors="replace")
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "
    return fields[0], int(fields[1]), int(fields[19])


def _descendants(root: int) -> dict[int, int]:
    """Every live descendant of ``root``: pid -> start time (to tell a reused pid apart)."""
    children: dict[int, list[int]] = {}
    started: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            stat = _proc_stat(int(entry))
            if stat is not None and stat[0] != "Z":
                children.setdefault(stat[1], []).append(int(entry))
                started[int(entry)] = stat[2]
    out: dict[int, int] = {}
    todo = [root]
    while todo:
        for child in children.get(todo.pop(), []):
            out[child] = started[child]
            todo.append(child)
    return out


def _alive(processes: dict[int, int]) -> list[int]:
    """Those of ``processes`` still running (not a zombie, not a new process on the pid)."""
    alive = []
    for pid, start in processes.items():
        stat = _proc_stat(pid)
        if stat is not None and stat[0] != "Z" and stat[2] == start:
            alive.append(pid)
    return alive


def _wait(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {what}")
        time.sleep(0.2)


@contextlib.contextmanager
def _launcher(tmp_path: Path, netns: bool, seen: dict[int, int]) -> Iterator[subprocess.Popen[str]]:
    """``d2caf squad`` running; on the way out, it and every process in ``seen`` killed."""
    scenario = tmp_path / "one-vehicle.yaml"
    scenario.write_text(SCENARIO, encoding="utf-8")
    command = [sys.executable, "-m", "d2caf", "squad", str(scenario), "--time-scale", "10"]
    command += ["--workdir", str(tmp_path / "work"), "--report", str(tmp_path / "report.json")]
    command += ["--netns"] if netns else []
    with (tmp_path / "out.txt").open("w") as out, (tmp_path / "err.txt").open("w") as err:
        launcher = subprocess.Popen(command, stdout=out, stderr=err, text=True)
        try:
            yield launcher
        finally:  # whatever the test found, leave nothing behind
            launcher.kill()
            launcher.wait(timeout=60)
            for pid in _alive(seen):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


def _squad_up(
    tmp_path: Path, launcher: subprocess.Popen[str], seen: dict[int, int]
) -> dict[int, int]:
    """Wait until the world process writes its state (every process started); the squad (also
    added to ``seen``)."""
    state = tmp_path / "work" / "world-state.json"

    def up() -> bool:
        assert launcher.poll() is None, (tmp_path / "err.txt").read_text()
        return state.exists()

    _wait(up, 240, "the squad is up")
    squad = _descendants(launcher.pid)
    seen.update(squad)
    assert len(squad) >= SQUAD_PROCESSES, squad
    return squad


@pytest.fixture(params=[False, True], ids=["host", "netns"])
def netns(request: pytest.FixtureRequest) -> bool:
    if request.param:
        request.getfixturevalue("netns_prefix")  # skips, with the reason, where there is none
    return bool(request.param)


@pytest.mark.parametrize(
    "sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=lambda s: signal.Signals(s).name
)
def test_no_process_of_the_squad_outlives_its_launcher(
    tmp_path: Path, netns: bool, sig: signal.Signals
) -> None:
    seen: dict[int, int] = {}
    with _launcher(tmp_path, netns, seen) as launcher:
        squad = _squad_up(tmp_path, launcher, seen)
        launcher.send_signal(sig)
        launcher.wait(timeout=120)
        _wait(lambda: not _alive(squad), 60, f"every process of the squad gone after {sig.name}")
    if sig is not signal.SIGKILL:  # a clean stop: no traceback, a report
        err = (tmp_path / "err.txt").read_text()
        out = (tmp_path / "out.txt").read_text()
        assert "Traceback" not in err + out, err[-3000:] + out[-3000:]
        assert (tmp_path / "report.json").exists()
