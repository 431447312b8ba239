"""The operator adds a no-go zone over JSON-RPC (``waterspace.no_go.add``): the instance's plans
keep out of it at once; a bad zone is invalid params naming the key; an instance without a
waterspace section refuses."""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from typing import Any

import pytest

from d2caf.app import Application
from d2caf.config import RpcConfig, parse_config
from d2caf.operator import OperatorService
from d2caf.rpc import INVALID_PARAMS, RpcServer
from d2caf.rpc.protocol import REFUSED
from d2caf.transport import IdealMedium, MediumHub
from d2caf.waterspace_geometry import Box

DOCUMENT: dict[str, Any] = {
    "instance": {"id": 1, "name": "ops"},
    "task_dictionary": "mcm",
    "streams": {"acoustic": {"transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"}}},
}
ZONE = {"name": "wreck", "east_min_m": 10, "north_min_m": 20, "east_max_m": 30, "north_max_m": 40}


def serve(document: dict[str, Any]) -> Iterator[tuple[Application, RpcServer]]:
    hub = MediumHub(IdealMedium())
    app = Application.build(
        parse_config(document, "ops.yaml"), transports={"acoustic": hub.transport(1)}
    )
    rpc = RpcServer(OperatorService(app), RpcConfig(f"inproc://ws-{uuid.uuid4().hex}"))
    try:
        yield app, rpc
    finally:
        rpc.close()
        app.close()


@pytest.fixture
def managed() -> Iterator[tuple[Application, RpcServer]]:
    yield from serve({**DOCUMENT, "waterspace": {"no_go": []}})


def call(server: RpcServer, method: str, params: Any) -> dict[str, Any]:
    request = {"jsonrpc": "2.0", "method": method, "params": params, "id": 1}
    reply = server.dispatcher.handle(json.dumps(request).encode(), authenticated=True)
    assert reply is not None
    answer: dict[str, Any] = json.loads(reply)
    return answer


def test_a_zone_added_is_kept_and_applies_to_plans_at_once(
    managed: tuple[Application, RpcServer],
) -> None:
    app, server = managed
    answer = call(server, "waterspace.no_go.add", ZONE)
    assert answer["result"]["name"] == "wreck" and answer["result"]["bottom_m"] == 11000.0
    assert app.waterspace is not None
    [zone] = app.waterspace.settings.no_go
    assert zone.box == Box(10.0, 20.0, 30.0, 40.0)
    again = call(server, "waterspace.no_go.add", ZONE)
    assert again["error"]["code"] == INVALID_PARAMS and "known already" in again["error"]["data"]


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"east_max_m": 0}, "minimum is above its maximum"),
        ({"top_m": 30, "bottom_m": 10}, "top below bottom"),
        ({"north_max_m": "far"}, "north_max_m"),
        ({"top_m": -5}, "top_m"),
    ],
)
def test_a_bad_zone_is_invalid_params_naming_what_is_wrong(
    managed: tuple[Application, RpcServer], change: dict[str, Any], named: str
) -> None:
    _, server = managed
    answer = call(server, "waterspace.no_go.add", {**ZONE, **change})
    assert answer["error"]["code"] == INVALID_PARAMS, answer
    assert named in answer["error"]["data"], answer


def test_an_instance_without_a_waterspace_section_refuses() -> None:
    for _app, server in serve(DOCUMENT):
        answer = call(server, "waterspace.no_go.add", ZONE)
        assert answer["error"]["code"] == REFUSED, answer
