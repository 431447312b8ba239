"""The shipped example configurations run: each instance with an agent is started with ``d2caf
run`` against its SITL stub (a MAVLink autopilot, a CAN vehicle, a CCL vehicle behind the
channel broker), hears its vehicle, and its agent takes on a task injected by the operator.
The examples are started as shipped but for their ports (free ones, so that tests can run side
by side) and their store (in the test's folder)."""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import pytest
import yaml

from d2caf.cli import main
from d2caf.cli_examples import example_path, examples
from d2caf.errors import D2cafError
from d2caf.rpc import RpcClient

REPO = Path(__file__).resolve().parents[2]
SCENARIOS = REPO / "sitl" / "d2caf_sitl" / "scenarios"
KEY = "00112233445566778899aabbccddeeff"
ENV = {**os.environ, "PYTHONPATH": str(REPO), "D2CAF_ACOUSTIC_KEY": KEY}


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextmanager
def process(argv: list[str], cwd: Path, log: Path) -> Iterator[subprocess.Popen[bytes]]:
    with log.open("wb") as out:
        child = subprocess.Popen(argv, cwd=cwd, stdout=out, stderr=subprocess.STDOUT, env=ENV)
    try:
        yield child
    finally:
        child.send_signal(signal.SIGTERM)
        try:
            child.wait(timeout=20)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def wait_for(check: Callable[[], Any], deadline_s: float, what: str) -> Any:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"no {what} within {deadline_s} s")


def instance_document(name: str, tmp_path: Path, broker: str) -> dict[str, Any]:
    document: dict[str, Any] = yaml.safe_load(example_path(name).read_text(encoding="utf-8"))
    document["world"]["path"] = str(tmp_path / "world.sqlite")
    document["streams"]["acoustic"]["transport"]["endpoint"] = broker
    document["rpc"]["bind"] = f"tcp://127.0.0.1:{free_port()}"
    return document


def run_example(document: dict[str, Any], tmp_path: Path, stack: ExitStack) -> RpcClient:
    config = tmp_path / "example.yaml"
    config.write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
    argv = [sys.executable, "-m", "d2caf", "run", str(config), "--log-level", "info"]
    stack.enter_context(process(argv, tmp_path, tmp_path / "instance.log"))
    return stack.enter_context(RpcClient(document["rpc"]["bind"], timeout_s=5.0))


def agent_of(client: RpcClient) -> dict[str, Any] | None:
    try:
        status = client.call("instance.status")
    except D2cafError:  # not up yet: asked again
        return None
    agents: list[dict[str, Any]] = status["agents"]
    return agents[0] if agents else None


def takes_on_a_task(client: RpcClient, tmp_path: Path, deadline_s: float = 300.0) -> None:
    """The agent hears its vehicle, then runs a task injected near it."""
    agent = wait_for(
        lambda: (a := agent_of(client)) and a["status"] is not None and a,
        deadline_s,
        "vehicle status at the agent: " + (tmp_path / "instance.log").read_text()[-2000:],
    )
    here = agent["status"]
    task = client.call(
        "tasks.inject",
        {"task_type": "reacquire", "east_m": here["east_m"] + 40, "north_m": here["north_m"]},
    )
    wait_for(
        lambda: (a := agent_of(client)) and a["task_id"] == task["id"] and a["phase"] == "running",
        deadline_s,
        f"agent running {task['id']}: " + (tmp_path / "instance.log").read_text()[-2000:],
    )


def test_d2caf_examples_lists_the_shipped_examples(capsys: pytest.CaptureFixture[str]) -> None:
    names = [example.name for example in examples()]
    assert {"topside", "gateway", "vehicle-mavlink", "vehicle-can", "gateway-ccl"} <= set(names)
    assert main(["examples"]) == 0
    out = capsys.readouterr().out
    for name in names:
        assert name in out
    assert main(["examples", "vehicle-can"]) == 0
    assert capsys.readouterr().out == example_path("vehicle-can").read_text(encoding="utf-8")
    assert main(["examples", "nope"]) == 1
    assert "vehicle-mavlink" in capsys.readouterr().err  # the known ones are named


def test_the_mavlink_vehicle_example_flies_a_task_of_the_operator(tmp_path: Path) -> None:
    document = instance_document("vehicle-mavlink", tmp_path, f"tcp://127.0.0.1:{free_port()}")
    port = free_port()
    adapter = document["agents"][0]["adapter"]
    adapter["url"] = f"udpin:127.0.0.1:{port}"
    stub = [sys.executable, "-m", "d2caf_sitl.mavlink_vehicle", "--url", f"udpout:127.0.0.1:{port}"]
    stub += ["--sysid", str(adapter["target_system"]), "--lat", "43", "--lon", "6"]
    with ExitStack() as stack:
        stack.enter_context(process(stub, tmp_path, tmp_path / "stub.log"))
        takes_on_a_task(run_example(document, tmp_path, stack), tmp_path)


def test_the_can_vehicle_example_drives_a_task_of_the_operator(tmp_path: Path) -> None:
    document = instance_document("vehicle-can", tmp_path, f"tcp://127.0.0.1:{free_port()}")
    adapter = document["agents"][0]["adapter"]
    adapter["channel"] = f"239.74.{random.randrange(1, 250)}.{random.randrange(1, 250)}"
    adapter["bus"]["port"] = free_port()
    stub = [sys.executable, "-m", "d2caf_sitl.can_vehicle", "--interface", "udp_multicast"]
    stub += ["--channel", adapter["channel"], "--port", str(adapter["bus"]["port"])]
    with ExitStack() as stack:
        stack.enter_context(process(stub, tmp_path, tmp_path / "stub.log"))
        takes_on_a_task(run_example(document, tmp_path, stack), tmp_path)


def test_the_gateway_example_tasks_its_detached_ccl_vehicle(tmp_path: Path) -> None:
    broker = f"tcp://127.0.0.1:{free_port()}"
    document = instance_document("gateway-ccl", tmp_path, broker)
    adapter = document["agents"][0]["adapter"]
    adapter["transport"]["endpoint"] = broker
    vehicle = [sys.executable, "-m", "d2caf_sitl.launcher", "ccl-vehicle", "--broker", broker]
    vehicle += [
        "--node",
        str(adapter["vehicle_node"]),
        "--gateway-node",
        str(adapter["gateway_node"]),
    ]
    vehicle += ["--scenario", str(SCENARIOS / "squad20.yaml"), "--vehicle", "reacq-ccl-1"]
    vehicle += ["--epoch", str(time.time())]
    with ExitStack() as stack:
        channel = [sys.executable, "-m", "d2caf_sitl.broker", "--bind", broker]
        stack.enter_context(process(channel, tmp_path, tmp_path / "broker.log"))
        stack.enter_context(process(vehicle, tmp_path, tmp_path / "vehicle.log"))
        client = run_example(document, tmp_path, stack)
        takes_on_a_task(client, tmp_path)
        # the d2caf stream hears the CCL frames on the shared channel: counted, not warned of
        wait_for(
            lambda: client.call("link.stats")["acoustic"].get("frames_foreign", 0) >= 1,
            120.0,
            "a CCL frame counted as foreign on the d2caf stream",
        )
    log = (tmp_path / "instance.log").read_text()
    assert '"frame_refused"' not in log, log[-2000:]
