"""Fuzz the operator interface's JSON-RPC dispatcher: any bytes in, valid JSON-RPC 2.0 or nothing out.

The dispatcher of a real :class:`RpcServer` (every operator method, over an ``inproc://``
endpoint that is never used) is called directly with the request bytes, as the server's poll
does: no network. Requests are arbitrary bytes, arbitrary JSON, and requests to the real methods
with arbitrary parameters by position and by name, alone and in batches, by authenticated and
unauthenticated clients. Bad parameters must be answered -32602 (or -32002/-32003), never -32603
("a bug in a method").
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from d2caf.app import Application
from d2caf.config import RpcConfig, parse_config
from d2caf.operator import OperatorService
from d2caf.rpc import INTERNAL_ERROR, RpcServer
from d2caf.transport import IdealMedium, MediumHub
from d2caf_codecs.conformance.fuzzing import budget


@pytest.fixture(scope="module")
def server() -> Iterator[RpcServer]:
    document = {
        "instance": {"id": 1, "name": "ops"},
        "task_dictionary": "mcm",
        "streams": {
            "acoustic": {
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
                "frame": {"auth_key_hex": "cd" * 16},
            }
        },
    }
    app = Application.build(
        parse_config(document, "ops.yaml"),
        transports={"acoustic": MediumHub(IdealMedium()).transport(1)},
    )
    service = OperatorService(app)
    service.inject("identify", 10.0, 20.0, now_s=0.0)
    rpc = RpcServer(service, RpcConfig(f"inproc://fuzz-{uuid.uuid4().hex}"))
    try:
        yield rpc
    finally:
        rpc.close()
        app.close()


json_scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.integers(min_value=-(10**400), max_value=10**400)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=16)
    | st.sampled_from(["1/1", "1/2", "0/0", "identify", "survey", "task", "done", "failed"])
)
json_values = st.recursive(
    json_scalars,
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=10,
)
METHODS = [
    "instance.status",
    "collaborators.list",
    "tasks.list",
    "tasks.get",
    "tasks.inject",
    "tasks.cancel",
    "world.history",
    "world.events",
    "link.stats",
    "rpc.methods",
]
PARAMS = [
    "task_type",
    "east_m",
    "north_m",
    "priority",
    "area",
    "parameter",
    "task_id",
    "state",
    "since_s",
    "subject",
    "limit",
    "after_seq",
    "width_m",
    "length_m",
    "heading_deg",
]
params = (
    st.lists(json_values, max_size=6)
    | st.dictionaries(st.sampled_from(PARAMS) | st.text(max_size=6), json_values, max_size=6)
    | json_values
)
requests = st.fixed_dictionaries(
    {"jsonrpc": st.sampled_from(["2.0", "2.0", "2.0", "1.0", 2])},
    optional={
        "method": st.sampled_from(METHODS) | json_values,
        "params": params,
        "id": json_scalars,
    },
)
payloads = (
    st.binary(max_size=200)
    | json_values.map(lambda v: json.dumps(v).encode())
    | requests.map(lambda r: json.dumps(r).encode())
    | st.lists(requests, min_size=1, max_size=4).map(lambda b: json.dumps(b).encode())
    | st.text(max_size=60).map(lambda t: t.encode("utf-8", "surrogatepass"))
)


def check_reply(item: Any) -> None:
    assert isinstance(item, dict), item
    assert item.get("jsonrpc") == "2.0" and "id" in item, item
    if "error" in item:
        assert "result" not in item, item
        error = item["error"]
        assert isinstance(error, dict) and isinstance(error.get("code"), int), item
        assert isinstance(error.get("message"), str), item
        assert error["code"] != INTERNAL_ERROR, f"a method failed on its input: {item}"
    else:
        assert "result" in item, item


def check(server: RpcServer, payload: bytes, authenticated: bool) -> None:
    try:
        reply = server.dispatcher.handle(payload, authenticated=authenticated)
    except Exception as exc:  # the property: the dispatcher never raises
        raise AssertionError(
            f"handle({payload!r:.300}) raised {type(exc).__name__}: {exc}"
        ) from exc
    if reply is None:
        return
    assert isinstance(reply, bytes)
    document = json.loads(reply)
    if isinstance(document, list):
        assert document, "an empty batch reply"
        for item in document:
            check_reply(item)
    else:
        check_reply(document)


@budget(300)
@given(payload=payloads, authenticated=st.booleans())
@example(
    payload=b'{"jsonrpc":"2.0","method":"tasks.inject","params":["identify",1e999,0],"id":1}',
    authenticated=True,
)
@example(
    payload=b'{"jsonrpc":"2.0","method":"tasks.inject","params":["identify",1'
    + b"0" * 400
    + b',0],"id":1}',
    authenticated=True,
)
@example(
    payload=b'{"jsonrpc":"2.0","method":"world.history","params":{"since_s":1'
    + b"0" * 400
    + b'},"id":1}',
    authenticated=False,
)
def test_dispatcher_answers_json_rpc_or_nothing(
    server: RpcServer, payload: bytes, authenticated: bool
) -> None:
    check(server, payload, authenticated)


def test_notifications_get_no_reply(server: RpcServer) -> None:
    payload = json.dumps({"jsonrpc": "2.0", "method": "tasks.list"}).encode()
    assert server.dispatcher.handle(payload) is None
    batch = json.dumps([{"jsonrpc": "2.0", "method": "nothing", "params": [1]}]).encode()
    assert server.dispatcher.handle(batch) is None
