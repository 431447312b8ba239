"""Every request/response example of the JSON-RPC 2.0 specification, section 7, over ZeroMQ.

https://www.jsonrpc.org/specification#examples: the examples' methods (``subtract``, ``sum``,
``update``, ``notify_hello``, ``notify_sum``, ``get_data``) are registered on a real
:class:`~d2caf.rpc.RpcServer` for this run; ``foobar`` and ``foo.get`` stay unknown. The
specification leaves ``error.data`` to the server and the order of batch replies free: answers
are compared without ``data`` (which must then be a sentence) and batches as multisets.
A notification gets no reply: after each one a probe request follows on the same socket, and the
first reply that arrives must be the probe's.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest

from d2caf.app import Application
from d2caf.config import RpcConfig, parse_config
from d2caf.operator import OperatorService
from d2caf.rpc import RpcClient, RpcServer
from d2caf.transport import IdealMedium, MediumHub

CONFIG: dict[str, Any] = {
    "instance": {"id": 1, "name": "spec"},
    "task_dictionary": "mcm",
    "streams": {
        "acoustic": {
            "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
            "frame": {"auth_key_hex": "cd" * 16},
        }
    },
}

PROBE = b'{"jsonrpc": "2.0", "method": "subtract", "params": [2, 1], "id": "probe"}'

# (what is sent, what the specification answers; None: no reply at all)
EXAMPLES: list[tuple[str, str, Any]] = [
    (
        "positional parameters",
        '{"jsonrpc": "2.0", "method": "subtract", "params": [42, 23], "id": 1}',
        {"jsonrpc": "2.0", "result": 19, "id": 1},
    ),
    (
        "positional parameters, swapped",
        '{"jsonrpc": "2.0", "method": "subtract", "params": [23, 42], "id": 2}',
        {"jsonrpc": "2.0", "result": -19, "id": 2},
    ),
    (
        "named parameters",
        '{"jsonrpc": "2.0", "method": "subtract", "params": {"subtrahend": 23, "minuend": 42}, "id": 3}',
        {"jsonrpc": "2.0", "result": 19, "id": 3},
    ),
    (
        "named parameters, reordered",
        '{"jsonrpc": "2.0", "method": "subtract", "params": {"minuend": 42, "subtrahend": 23}, "id": 4}',
        {"jsonrpc": "2.0", "result": 19, "id": 4},
    ),
    (
        "a notification",
        '{"jsonrpc": "2.0", "method": "update", "params": [1,2,3,4,5]}',
        None,
    ),
    ("a notification of an unknown method", '{"jsonrpc": "2.0", "method": "foobar"}', None),
    (
        "a non-existent method",
        '{"jsonrpc": "2.0", "method": "foobar", "id": "1"}',
        {"jsonrpc": "2.0", "error": {"code": -32601, "message": "Method not found"}, "id": "1"},
    ),
    (
        "invalid JSON",
        '{"jsonrpc": "2.0", "method": "foobar, "params": "bar", "baz]',
        {"jsonrpc": "2.0", "error": {"code": -32700, "message": "Parse error"}, "id": None},
    ),
    (
        "an invalid Request object",
        '{"jsonrpc": "2.0", "method": 1, "params": "bar"}',
        {"jsonrpc": "2.0", "error": {"code": -32600, "message": "Invalid Request"}, "id": None},
    ),
    (
        "a batch, invalid JSON",
        """[
          {"jsonrpc": "2.0", "method": "sum", "params": [1,2,4], "id": "1"},
          {"jsonrpc": "2.0", "method"
        ]""",
        {"jsonrpc": "2.0", "error": {"code": -32700, "message": "Parse error"}, "id": None},
    ),
    (
        "an empty array",
        "[]",
        {"jsonrpc": "2.0", "error": {"code": -32600, "message": "Invalid Request"}, "id": None},
    ),
    (
        "an invalid batch, not empty",
        "[1]",
        [{"jsonrpc": "2.0", "error": {"code": -32600, "message": "Invalid Request"}, "id": None}],
    ),
    (
        "an invalid batch",
        "[1,2,3]",
        [
            {"jsonrpc": "2.0", "error": {"code": -32600, "message": "Invalid Request"}, "id": None},
            {"jsonrpc": "2.0", "error": {"code": -32600, "message": "Invalid Request"}, "id": None},
            {"jsonrpc": "2.0", "error": {"code": -32600, "message": "Invalid Request"}, "id": None},
        ],
    ),
    (
        "a batch",
        """[
            {"jsonrpc": "2.0", "method": "sum", "params": [1,2,4], "id": "1"},
            {"jsonrpc": "2.0", "method": "notify_hello", "params": [7]},
            {"jsonrpc": "2.0", "method": "subtract", "params": [42,23], "id": "2"},
            {"foo": "boo"},
            {"jsonrpc": "2.0", "method": "foo.get", "params": {"name": "myself"}, "id": "5"},
            {"jsonrpc": "2.0", "method": "get_data", "id": "9"}
        ]""",
        [
            {"jsonrpc": "2.0", "result": 7, "id": "1"},
            {"jsonrpc": "2.0", "result": 19, "id": "2"},
            {"jsonrpc": "2.0", "error": {"code": -32600, "message": "Invalid Request"}, "id": None},
            {"jsonrpc": "2.0", "error": {"code": -32601, "message": "Method not found"}, "id": "5"},
            {"jsonrpc": "2.0", "result": ["hello", 5], "id": "9"},
        ],
    ),
    (
        "a batch of notifications only",
        """[
            {"jsonrpc": "2.0", "method": "notify_sum", "params": [1,2,4]},
            {"jsonrpc": "2.0", "method": "notify_hello", "params": [7]}
        ]""",
        None,
    ),
]


class Spec:
    """The example methods; notifications are counted so that the test sees they ran."""

    def __init__(self) -> None:
        self.notified: list[tuple[str, tuple[Any, ...]]] = []

    def subtract(self, minuend: float, subtrahend: float) -> float:
        return minuend - subtrahend

    def sum(self, *values: float) -> float:
        return sum(values)

    def update(self, *values: Any) -> None:
        self.notified.append(("update", values))

    def notify_hello(self, value: Any) -> None:
        self.notified.append(("notify_hello", (value,)))

    def notify_sum(self, *values: float) -> None:
        self.notified.append(("notify_sum", values))

    def get_data(self) -> list[Any]:
        return ["hello", 5]


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[RpcClient, Spec]]:
    app = Application.build(
        parse_config(CONFIG), transports={"acoustic": MediumHub(IdealMedium()).transport(1)}
    )
    server = RpcServer(OperatorService(app), RpcConfig(bind="tcp://127.0.0.1:*"))
    spec = Spec()
    for name in ("subtract", "sum", "update", "notify_hello", "notify_sum", "get_data"):
        server.register(name, getattr(spec, name))
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            server.poll(time.monotonic())
            time.sleep(0.001)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    client = RpcClient(server.endpoint, timeout_s=10.0)
    try:
        yield client, spec
    finally:
        stop.set()
        thread.join()
        client.close()
        server.close()
        app.close()


def without_data(reply: Any) -> Any:
    """The reply without ``error.data`` (which must be there: a sentence); batches sorted."""
    if isinstance(reply, list):
        return sorted((without_data(item) for item in reply), key=json.dumps)
    error = reply.get("error") if isinstance(reply, dict) else None
    if isinstance(error, dict):
        data = error.pop("data")
        assert isinstance(data, str) and data
    return reply


def in_any_order(expected: Any) -> Any:
    return sorted(expected, key=json.dumps) if isinstance(expected, list) else expected


@pytest.mark.parametrize(
    ("sent", "expected"), [example[1:] for example in EXAMPLES], ids=[e[0] for e in EXAMPLES]
)
def test_the_specification_examples(
    served: tuple[RpcClient, Spec], sent: str, expected: Any
) -> None:
    client, spec = served
    before = len(spec.notified)
    if expected is None:
        assert client.request(sent.encode(), expect_reply=False) is None
        # the first reply after the notification is the probe's: nothing came for the notification
        reply = client.request(PROBE)
        assert reply is not None
        assert json.loads(reply) == {"jsonrpc": "2.0", "result": 1, "id": "probe"}
        ran = [name for name, _ in spec.notified[before:]]
        assert (
            ran
            == {
                "update": ["update"],
                "foobar": [],
                "notify_sum": ["notify_sum", "notify_hello"],
            }[next(n for n in ("update", "foobar", "notify_sum") if n in sent)]
        )
        return
    reply = client.request(sent.encode())
    assert reply is not None
    assert without_data(json.loads(reply)) == in_any_order(expected)
    if "notify_hello" in sent:
        assert spec.notified[before:] == [("notify_hello", (7,))]
