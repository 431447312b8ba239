"""The operator interface on real ZeroMQ sockets: robustness, size cap, CURVE, PUB, CLI, runner."""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any

import pytest
import zmq
import zmq.utils.monitor
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from d2caf.app import Application
from d2caf.cli import main
from d2caf.config import RpcConfig, endpoint_is_local, load_config, parse_config
from d2caf.errors import ConfigError, TransportError
from d2caf.operator import OperatorService
from d2caf.rpc import (
    INVALID_REQUEST,
    UNAUTHENTICATED,
    Dispatcher,
    RpcClient,
    RpcError,
    RpcServer,
    load_keys,
    load_public_key,
    make_keys,
)
from d2caf.transport import IdealMedium, MediumHub

REPO = Path(__file__).resolve().parents[2]
STREAMS: dict[str, Any] = {
    "acoustic": {
        "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
        "frame": {"auth_key_hex": "cd" * 16},
    }
}


def build(rpc: dict[str, Any] | None = None, base: Path | None = None) -> Application:
    document: dict[str, Any] = {
        "instance": {"id": 1, "name": "ops"},
        "task_dictionary": "mcm",
        "streams": STREAMS,
    }
    if rpc is not None:
        document["rpc"] = rpc
    config = parse_config(document, "ops.yaml", base=base)
    return Application.build(config, transports={"acoustic": MediumHub(IdealMedium()).transport(1)})


@contextmanager
def serving(app: Application, config: RpcConfig | None = None) -> Iterator[RpcServer]:
    """An RpcServer polled by a thread (as the runner polls it between steps)."""
    server = RpcServer(
        OperatorService(app), config or app.config.rpc or RpcConfig("tcp://127.0.0.1:*")
    )
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            server.poll(time.monotonic())
            time.sleep(0.001)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        stop.set()
        thread.join()
        server.close()
        app.close()


LOCAL = {"bind": "tcp://127.0.0.1:*"}

# -- malformed input ----------------------------------------------------------------------------
json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=10), children, max_size=5)
    ),
    max_leaves=20,
)
method_names = st.sampled_from(
    ["tasks.inject", "tasks.cancel", "tasks.get", "tasks.list", "world.history", "rpc.methods"]
) | st.text(max_size=15)
requests = st.fixed_dictionaries(
    {"jsonrpc": st.sampled_from(["2.0", "1.0", 2])},
    optional={"method": method_names, "params": json_values, "id": json_values},
)
messages = (
    st.binary(max_size=300)
    | json_values.map(lambda v: json.dumps(v).encode())
    | requests.map(lambda r: json.dumps(r).encode())
    | st.lists(requests, max_size=4).map(lambda b: json.dumps(b).encode())
)


def valid_reply(reply: Any) -> bool:
    if isinstance(reply, list):
        return bool(reply) and all(valid_reply(item) and item is not None for item in reply)
    if not isinstance(reply, dict) or reply.get("jsonrpc") != "2.0" or "id" not in reply:
        return False
    if "error" in reply:
        error = reply["error"]
        return "result" not in reply and isinstance(error["code"], int) and bool(error["data"])
    return "result" in reply


@pytest.fixture(scope="module")
def robust() -> Iterator[tuple[RpcServer, RpcClient, list[Any]]]:
    app = build(LOCAL)
    OperatorService(app).inject("identify", 10.0, 20.0, now_s=0.0)
    with serving(app) as server:
        client = RpcClient(server.endpoint, timeout_s=10.0)
        yield server, client, OperatorService(app).tasks()
        client.close()


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(message=messages)
def test_arbitrary_bytes_and_json_get_answers_and_change_nothing(
    robust: tuple[RpcServer, RpcClient, list[Any]], message: bytes
) -> None:
    _, client, tasks = robust
    client.request(message, expect_reply=False)
    # a probe after it: every reply before the probe's is the message's (none for notifications)
    client.socket.send(b'{"jsonrpc": "2.0", "method": "tasks.list", "id": "probe"}')
    replies = []
    while True:
        assert client.socket.poll(10_000), "the server stopped answering"
        reply = json.loads(client.socket.recv())
        if isinstance(reply, dict) and reply.get("id") == "probe":
            break
        replies.append(reply)
    assert len(replies) <= 1
    assert all(valid_reply(reply) for reply in replies), replies
    assert reply["result"] == tasks  # unauthenticated: nothing can change


def test_a_message_over_the_cap_is_an_invalid_request() -> None:
    with serving(build({**LOCAL, "max_message_bytes": 1024})) as server:
        client = RpcClient(server.endpoint)
        request = {"jsonrpc": "2.0", "method": "tasks.list", "id": 1, "params": {"x": "y" * 2000}}
        reply = client.request(json.dumps(request).encode())
        assert reply is not None
        answer = json.loads(reply)
        assert answer["id"] is None and answer["error"]["code"] == INVALID_REQUEST
        assert "exceeds the 1024 bytes" in answer["error"]["data"]
        # far over the cap: ZeroMQ drops the connection unread; other clients are served
        assert client.request(b"x" * 1024 * 17, expect_reply=False) is None
        with RpcClient(server.endpoint) as other:
            assert other.call("tasks.list") == []
        client.close()


# -- who may write --------------------------------------------------------------------------------
def test_an_unauthenticated_client_cannot_inject_or_cancel() -> None:
    app = build(LOCAL)
    made = OperatorService(app).inject("identify", 1.0, 2.0, now_s=0.0)
    with serving(app) as server, RpcClient(server.endpoint) as client:
        with pytest.raises(RpcError) as refused:
            client.call("tasks.inject", {"task_type": "identify", "east_m": 5, "north_m": 5})
        assert refused.value.code == UNAUTHENTICATED
        assert "CURVE" in refused.value.data
        with pytest.raises(RpcError) as refused:
            client.call("tasks.cancel", [made["id"]])
        assert refused.value.code == UNAUTHENTICATED
        assert client.call("tasks.list") == [made]  # reading is allowed
        methods = {m["name"]: m for m in client.call("rpc.methods")}
        assert methods["tasks.inject"]["writes"] and not methods["tasks.list"]["writes"]


def test_local_writes_when_the_configuration_allows_them() -> None:
    app = build({**LOCAL, "allow_unauthenticated_writes": True})
    with serving(app) as server, RpcClient(server.endpoint) as client:
        made = client.call("tasks.inject", ["reacquire", 30.0, 40.0, 6, None, 12])
        assert (made["task_type"], made["priority"], made["parameter"]) == ("reacquire", 6, 12)
        assert client.call("tasks.get", {"task_id": made["id"]}) == made
        assert client.call("tasks.cancel", [made["id"]])["state"] == "cancelled"
        history = client.call("world.history", {"subject": f"task:{made['id']}"})
        assert [event["data"]["state"] for event in history] == ["open", "cancelled"]
        with pytest.raises(RpcError) as bad:
            client.call("tasks.inject", {"task_type": "reacquire", "east_m": "x", "north_m": 0})
        assert bad.value.code == -32602 and bad.value.data.startswith("east_m:")
        with pytest.raises(RpcError) as bad:
            client.call("tasks.inject", {"task_type": "reacquire"})
        assert bad.value.code == -32602 and "east_m" in bad.value.data


def test_an_inject_retried_with_its_idempotency_key_makes_one_task() -> None:
    app = build({**LOCAL, "allow_unauthenticated_writes": True})
    asked = {"task_type": "identify", "east_m": 30.0, "north_m": 40.0, "idempotency_key": "op-7"}
    with serving(app) as server, RpcClient(server.endpoint, timeout_s=10.0) as client:
        # the first call made the task but its answer went to a socket the client gave up on
        # (it timed out); the client tries again with the same key
        request = {"jsonrpc": "2.0", "method": "tasks.inject", "params": asked, "id": 1}
        with RpcClient(server.endpoint, timeout_s=10.0) as lost:
            reply = lost.request(json.dumps(request).encode())
        assert reply is not None
        first = json.loads(reply)["result"]
        again = client.call("tasks.inject", asked)
        assert again["id"] == first["id"]
        assert [task["id"] for task in client.call("tasks.list")] == [again["id"]]
        assert client.call("tasks.inject", asked) == again  # as often as it likes
        # by position too, the key last
        positional = ["identify", 30.0, 40.0, 3, None, None, "op-7"]
        assert client.call("tasks.inject", positional)["id"] == again["id"]
        # the same key for another task is refused and makes none
        with pytest.raises(RpcError) as reused:
            client.call("tasks.inject", {**asked, "east_m": 31.0})
        assert reused.value.code == -32003
        assert "op-7" in reused.value.data and again["id"] in reused.value.data
        # a new key, or none, makes a new task
        other = client.call("tasks.inject", {**asked, "idempotency_key": "op-8"})
        plain = client.call(
            "tasks.inject", {k: v for k, v in asked.items() if k != "idempotency_key"}
        )
        assert len({again["id"], other["id"], plain["id"]}) == 3
        assert len(client.call("tasks.list")) == 3
        with pytest.raises(RpcError) as long_key:
            client.call("tasks.inject", {**asked, "idempotency_key": "k" * 129})
        assert long_key.value.code == -32602 and long_key.value.data.startswith("idempotency_key")


# -- CURVE ------------------------------------------------------------------------------------------
@pytest.fixture
def keys(tmp_path: Path) -> Path:
    for name in ("server", "operator", "stranger"):
        make_keys(name, tmp_path)
    return tmp_path


def test_a_remote_bind_needs_curve(keys: Path) -> None:
    with pytest.raises(ConfigError, match=r"rpc\.bind: 'tcp://127\.0\.0\.2:\*' is not a loopback"):
        build({"bind": "tcp://127.0.0.2:*"})
    app = build(LOCAL)
    with pytest.raises(ConfigError, match=r"rpc\.bind"):
        RpcServer(OperatorService(app), RpcConfig("tcp://0.0.0.0:5999"))
    app.close()


def handshake(socket_: zmq.Socket[Any], server: RpcServer) -> int:
    """The first handshake outcome the client's socket reports."""
    monitor = socket_.get_monitor_socket(
        zmq.EVENT_HANDSHAKE_SUCCEEDED
        | zmq.EVENT_HANDSHAKE_FAILED_AUTH
        | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
        | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
    )
    socket_.connect(server.endpoint)
    try:
        assert monitor.poll(10_000), "no handshake at all"
        return int(zmq.utils.monitor.recv_monitor_message(monitor)["event"])
    finally:
        socket_.disable_monitor()
        monitor.close(linger=0)


def test_curve_lets_allowed_clients_in_and_keeps_others_out(keys: Path) -> None:
    rpc = {
        "bind": "tcp://127.0.0.2:*",
        "curve": {
            "server_secret_key_file": "server.key_secret",
            "allowed_clients": ["operator.key"],
        },
    }
    app = build(rpc, base=keys)
    server_key = load_public_key(keys / "server.key")
    with serving(app) as server:
        assert server.endpoint.startswith("tcp://127.0.0.2:")
        with RpcClient(
            server.endpoint,
            server_key=server_key,
            client_keys=load_keys(keys / "operator.key_secret"),
        ) as operator:
            made = operator.call(
                "tasks.inject", {"task_type": "identify", "east_m": 3, "north_m": 4}
            )
            assert operator.call("tasks.list") == [made]  # an allowed key is authenticated
        handled = server.handled
        context: zmq.Context[Any] = zmq.Context.instance()
        stranger = context.socket(zmq.DEALER)
        stranger.setsockopt(zmq.LINGER, 0)
        stranger.curve_serverkey = server_key
        stranger.curve_publickey, stranger.curve_secretkey = load_keys(keys / "stranger.key_secret")
        assert handshake(stranger, server) == zmq.EVENT_HANDSHAKE_FAILED_AUTH
        stranger.close(linger=0)
        plain = context.socket(zmq.DEALER)  # no CURVE at all
        plain.setsockopt(zmq.LINGER, 0)
        assert handshake(plain, server) != zmq.EVENT_HANDSHAKE_SUCCEEDED
        plain.close(linger=0)
        with (
            RpcClient(
                server.endpoint,
                server_key=server_key,
                client_keys=load_keys(keys / "stranger.key_secret"),
                timeout_s=0.3,
            ) as refused,
            pytest.raises(TransportError, match="no answer"),
        ):
            refused.call("tasks.inject", {"task_type": "identify", "east_m": 5, "north_m": 5})
        assert server.handled == handled  # nothing of theirs was ever read


# -- PUB --------------------------------------------------------------------------------------------
def test_task_events_are_published() -> None:
    rpc = {**LOCAL, "pub": "tcp://127.0.0.1:*", "allow_unauthenticated_writes": True}
    with serving(build(rpc)) as server, RpcClient(server.endpoint) as client:
        assert server.pub_endpoint is not None
        sub: zmq.Socket[Any] = zmq.Context.instance().socket(zmq.SUB)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.SUBSCRIBE, b"task")
        sub.connect(server.pub_endpoint)
        made: list[str] = []
        deadline = time.monotonic() + 60.0  # a subscription takes a moment to reach the publisher
        while True:
            made.append(client.call("tasks.inject", ["identify", 1.0, 2.0])["id"])
            if sub.poll(500):
                break
            assert time.monotonic() < deadline, f"no event published for {len(made)} injects"
        topic, body = sub.recv_multipart()
        event = json.loads(body)
        assert topic == b"task" and event["kind"] == "task"
        assert event["subject"] in {f"task:{task_id}" for task_id in made}
        assert event["data"]["state"] == "open" and event["seq"] >= 1
        sub.close(linger=0)


# -- the command line ---------------------------------------------------------------------------
def test_keys_are_written_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["keys", "ops", "--dir", str(tmp_path / "k")]) == 0
    public, secret = tmp_path / "k" / "ops.key", tmp_path / "k" / "ops.key_secret"
    assert load_public_key(public) == load_keys(secret)[0]
    assert oct(secret.stat().st_mode & 0o777) == "0o600"
    assert load_public_key(public).decode() in capsys.readouterr().out
    assert main(["keys", "ops", "--dir", str(tmp_path / "k")]) == 1
    assert "exists" in capsys.readouterr().err
    assert main(["keys", "../x", "--dir", str(tmp_path)]) == 1


def test_d2caf_rpc_prints_results_and_one_line_errors(
    keys: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rpc = {
        "bind": "tcp://127.0.0.2:*",
        "curve": {
            "server_secret_key_file": "server.key_secret",
            "allowed_clients": ["operator.key"],
        },
    }
    with serving(build(rpc, base=keys)) as server:
        auth = ["--endpoint", server.endpoint, "--server-key", str(keys / "server.key")]
        auth += ["--key", str(keys / "operator.key_secret")]
        inject = '{"task_type": "identify", "east_m": 7, "north_m": 8}'
        assert main(["rpc", "tasks.inject", inject, *auth]) == 0
        made = json.loads(capsys.readouterr().out)
        assert made["state"] == "open"
        assert main(["rpc", "tasks.list", *auth]) == 0
        assert json.loads(capsys.readouterr().out) == [made]
        assert main(["rpc", "tasks.get", '["7/7"]', *auth]) == 1
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "-32002" in err and "no task 7/7" in err
        assert main(["rpc", "tasks.list", "{oops", *auth]) == 1
        assert "JSON" in capsys.readouterr().err
        assert main(["rpc", "tasks.list", "--endpoint", server.endpoint, "--timeout", "0.2"]) == 1
        assert "no answer" in capsys.readouterr().err


def test_d2caf_run_serves_the_operator_interface_and_logs_every_rpc_commit(
    tmp_path: Path, rpc_run: Callable[..., AbstractContextManager[Any]]
) -> None:
    with rpc_run(tmp_path) as run:
        client = run.client
        status = client.call("instance.status")
        assert (status["id"], status["name"], status["topside"]) == (4, "topside", True)
        made = client.call("tasks.inject", {"task_type": "identify", "east_m": 1, "north_m": 1})
        assert client.call("tasks.list") == [made]
        assert list(client.call("link.stats")) == ["ip"]
        client.call("tasks.cancel", [made["id"]])
        committed = client.call("world.events", {"after_seq": 0})["events"]
    log = run.log
    lines = [json.loads(line) for line in log.splitlines() if line.startswith("{")]
    events = [line["event"] for line in lines]
    assert "rpc_listening" in events and events[-1] == "stopped"
    # the inject and the cancel each logged a `recorded` line, as every commit does
    task_seqs = [e["seq"] for e in committed if e["subject"] == f"task:{made['id']}"]
    assert len(task_seqs) == 2, committed
    recorded = [line["seq"] for line in lines if line["event"] == "recorded"]
    assert set(task_seqs) <= set(recorded), (task_seqs, recorded)


@pytest.mark.parametrize(
    ("message", "code"),
    [
        (b"[" * 5000 + b"]" * 5000, -32700),
        (b'[{"jsonrpc": "2.0", "method": ' + b"[" * 900 + b"]" * 900 + b"}]", -32600),
        (b'{"jsonrpc": "2.0", "method": "rpc.methods", "id": 1e400}', -32600),
        (b'{"jsonrpc": "2.0", "method": "rpc.methods", "id": true}', -32600),
        (b'{"jsonrpc": "2.0", "method": "rpc.methods", "id": NaN}', -32700),
        (b'{"jsonrpc": "2.0", "method": "rpc.methods", "id": 1' + b"0" * 5000 + b"}", -32700),
        (b'\xff{"jsonrpc": "2.0"}', -32700),
        (b'{"jsonrpc": "2.0", "method": "broken", "id": 1}', -32603),
        (b'{"jsonrpc": "2.0", "method": "rpc.methods", "params": [1], "id": 1}', -32602),
        (b'{"jsonrpc": "2.0", "method": "rpc.methods", "params": {"x": 1}, "id": 1}', -32602),
    ],
)
def test_hostile_messages_get_the_right_error(message: bytes, code: int) -> None:
    dispatcher = Dispatcher()

    def broken() -> None:
        raise KeyError("a bug")

    dispatcher.register("broken", broken)
    reply = dispatcher.handle(message)
    assert reply is not None
    answer = json.loads(reply)
    answer = answer[0] if isinstance(answer, list) else answer
    assert answer["error"]["code"] == code and answer["error"]["data"]
    assert dispatcher.handle(b'{"jsonrpc": "2.0", "method": "rpc.methods", "id": 2}') is not None


# -- the documents say what the interface does (issue 16 point 13) ---------------------------------
def test_the_guide_lists_every_rpc_method_and_promises_nothing_already_there() -> None:
    guide = (REPO / "docs" / "running-a-squad.md").read_text(encoding="utf-8")
    assert "will expose" not in guide  # inject and cancel are served
    section = guide.split("## Operator interface (JSON-RPC)")[1].split("\n## ")[0]
    listed = set(re.findall(r"^\| `([a-z_.]+)` \|", section, re.M))
    with serving(build(LOCAL)) as server:
        served = {method["name"] for method in server.dispatcher.describe()}
    assert listed == served


def test_the_example_topside_serves_the_operator_interface_on_loopback() -> None:
    path = REPO / "examples" / "topside.yaml"
    assert "will serve" not in path.read_text(encoding="utf-8")
    config = load_config(path, environ={"D2CAF_ACOUSTIC_KEY": "00" * 16})
    assert config.rpc is not None and config.topside
    assert endpoint_is_local(config.rpc.bind)
    assert config.rpc.pub is not None and endpoint_is_local(config.rpc.pub)
