"""JSON-RPC 2.0 over ZeroMQ: the operator interface of one instance (paper III.E).

The whole of the specification (https://www.jsonrpc.org/specification): single requests and
batches, notifications (no reply, even to an error), parameters by position or by name, ``"id":
null`` when the request could not be read, and the codes

========  =================  ==========================================================
-32700    Parse error        not UTF-8 JSON (``NaN`` and ``Infinity`` are not JSON either)
-32600    Invalid Request    not a request object; an empty batch; a message over the size cap
-32601    Method not found   ``data`` names the method; ``rpc.methods`` lists them
-32602    Invalid params     ``data`` names the parameter and what is wrong with it
-32603    Internal error     a bug in a method (``data``: the exception); the server goes on
-32000    Server error       the instance failed (its store, its links)
-32001    Unauthenticated    inject or cancel from a client without an allowed CURVE key
-32002    Not found          no such task here
-32003    Refused            the task's state forbids it (cancel a done task), or no tasks here
========  =================  ==========================================================

Every error carries ``data``: a sentence saying what was wrong.

Transport: a ROUTER socket (requests; REQ and DEALER clients alike) and an optional PUB socket
that publishes every task and collaborator event of the world model, topic ``task`` or
``collaborator`` and the event as JSON (:func:`d2caf.operator.event_dict`).

Security: without CURVE the server binds loopback addresses only (``127.0.0.1``, ``localhost``,
``::1``, or ``ipc://``; any other address, 127.0.0.2 included, counts as remote). Remote binds
require CURVE: the server's secret key and an allow-list of client public keys, enforced by a
ZAP handler (:class:`zmq.auth.thread.ThreadAuthenticator`) so that other keys cannot even
complete the handshake. Inject and cancel need an authenticated client: a CURVE client in the
allow-list (its key is the frame's ``User-Id``), or any local client when the configuration says
``allow_unauthenticated_writes``. Requests over ``max_message_bytes`` are answered -32600;
ZeroMQ drops connections sending far more (16 times the cap) before they are read.

:class:`RpcServer` is driven by the runner: :meth:`RpcServer.poll` never blocks.
"""

from __future__ import annotations

import contextlib
import inspect
import itertools
import json
import math
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from d2caf.config import RpcConfig, endpoint_is_local, read_key_file
from d2caf.errors import ConfigError, D2cafError, TransportError, UsageError
from d2caf.operator import OperatorService, RefusedError, UnknownTaskError

__all__ = [
    "INTERNAL_ERROR",
    "INVALID_PARAMS",
    "INVALID_REQUEST",
    "METHOD_NOT_FOUND",
    "NOT_FOUND",
    "PARSE_ERROR",
    "REFUSED",
    "SERVER_ERROR",
    "UNAUTHENTICATED",
    "Dispatcher",
    "RpcClient",
    "RpcError",
    "RpcServer",
    "load_keys",
    "load_public_key",
    "make_keys",
]

PARSE_ERROR = -32700
INVALID_REQUEST = -32600
METHOD_NOT_FOUND = -32601
INVALID_PARAMS = -32602
INTERNAL_ERROR = -32603
SERVER_ERROR = -32000
UNAUTHENTICATED = -32001
NOT_FOUND = -32002
REFUSED = -32003

_MESSAGES = {
    PARSE_ERROR: "Parse error",
    INVALID_REQUEST: "Invalid Request",
    METHOD_NOT_FOUND: "Method not found",
    INVALID_PARAMS: "Invalid params",
    INTERNAL_ERROR: "Internal error",
    SERVER_ERROR: "Server error",
    UNAUTHENTICATED: "Unauthenticated",
    NOT_FOUND: "Not found",
    REFUSED: "Refused",
}

MAX_BATCH = 256
"""The most requests one batch may hold."""

_HARD_LIMIT_FACTOR = 16  # ZeroMQ drops a peer sending more than this times the cap
_ZAP_DOMAIN = "d2caf"
_SHOW_CHARS = 80
_TOPICS = ("task", "collaborator")
_KEY_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")


class RpcError(D2cafError):
    """A JSON-RPC error: raised by a method to answer with its own code, or by
    :meth:`RpcClient.call` when the server answered with an error."""

    def __init__(self, code: int, message: str, data: Any = None) -> None:
        super().__init__(f"{code} {message}" + ("" if data is None else f": {data}"))
        self.code = code
        self.message = message
        self.data = data


def _show(value: Any) -> str:
    try:
        text = repr(value)
    except RecursionError:
        return "(nested too deep to show)"
    return text if len(text) <= _SHOW_CHARS else text[: _SHOW_CHARS - 3] + "..."


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def _error(request_id: Any, code: int, data: str) -> dict[str, Any]:
    return {
        "jsonrpc": "2.0",
        "error": {"code": code, "message": _MESSAGES.get(code, "Server error"), "data": data},
        "id": request_id,
    }


def _encode(document: Any) -> bytes:
    return json.dumps(document, allow_nan=False, separators=(",", ":")).encode("ascii")


@dataclass(frozen=True)
class _Method:
    name: str
    fn: Callable[..., Any]
    signature: inspect.Signature
    writes: bool
    doc: str

    def describe(self) -> dict[str, Any]:
        params = [
            {"name": p.name, "required": p.default is inspect.Parameter.empty}
            for p in self.signature.parameters.values()
        ]
        return {"name": self.name, "params": params, "writes": self.writes, "doc": self.doc}


class Dispatcher:
    """The JSON-RPC 2.0 protocol without sockets: a request's bytes in, the reply's bytes out
    (``None``: no reply, for notifications). Never raises on anything a client sends."""

    def __init__(self, *, max_message_bytes: int = 65536, max_batch: int = MAX_BATCH) -> None:
        self.max_message_bytes = max_message_bytes
        self.max_batch = max_batch
        self._methods: dict[str, _Method] = {}
        self.register("rpc.methods", self.describe)

    def register(self, name: str, fn: Callable[..., Any], *, writes: bool = False) -> None:
        """Serve ``fn`` as ``name``; its signature says which parameters it takes, by position
        or by name. ``writes``: it changes the instance (an authenticated client only)."""
        if not isinstance(name, str) or not name:
            raise UsageError(f"name: expected a method name, got {name!r}")
        if not callable(fn):
            raise UsageError(f"fn: {fn!r} is not callable")
        doc = (inspect.getdoc(fn) or "").split("\n\n")[0].replace("\n", " ")
        self._methods[name] = _Method(name, fn, inspect.signature(fn), writes, doc)

    def describe(self) -> list[dict[str, Any]]:
        """Every method: its name, parameters, whether it writes, and what it does."""
        return [self._methods[name].describe() for name in sorted(self._methods)]

    @property
    def names(self) -> list[str]:
        return sorted(self._methods)

    def handle(self, payload: bytes, *, authenticated: bool = False) -> bytes | None:
        """The reply to one message (a request or a batch); ``None`` when none is due."""
        if len(payload) > self.max_message_bytes:
            return _encode(
                _error(
                    None,
                    INVALID_REQUEST,
                    f"a message of {len(payload)} bytes exceeds the {self.max_message_bytes} "
                    "bytes this server takes (rpc.max_message_bytes)",
                )
            )
        try:
            document = json.loads(payload.decode("utf-8"), parse_constant=_refuse_constant)
        except UnicodeDecodeError as exc:
            return _encode(
                _error(None, PARSE_ERROR, f"not UTF-8 text: {exc.reason} at {exc.start}")
            )
        except (ValueError, RecursionError) as exc:
            return _encode(_error(None, PARSE_ERROR, f"not JSON: {exc}"))
        if isinstance(document, list):
            if not document:
                return _encode(_error(None, INVALID_REQUEST, "an empty batch"))
            if len(document) > self.max_batch:
                return _encode(
                    _error(
                        None,
                        INVALID_REQUEST,
                        f"a batch of {len(document)} requests: at most {self.max_batch}",
                    )
                )
            replies = [self._one(item, authenticated) for item in document]
            answered = [reply for reply in replies if reply is not None]
            return self._reply(answered) if answered else None
        reply = self._one(document, authenticated)
        return None if reply is None else self._reply(reply)

    def _reply(self, document: Any) -> bytes:
        try:
            return _encode(document)
        except (TypeError, ValueError, RecursionError) as exc:  # a method gave non-JSON
            return _encode(_error(None, INTERNAL_ERROR, f"the result is not JSON: {exc}"))

    def _one(self, request: Any, authenticated: bool) -> dict[str, Any] | None:
        if not isinstance(request, dict):
            return _error(
                None, INVALID_REQUEST, f"a request is a JSON object, not {_show(request)}"
            )
        if request.get("jsonrpc") != "2.0":
            return _error(None, INVALID_REQUEST, '"jsonrpc" must be exactly "2.0"')
        request_id = request.get("id")
        if request_id is not None and (
            isinstance(request_id, bool)
            or not isinstance(request_id, str | int | float)
            or (isinstance(request_id, float) and not math.isfinite(request_id))  # 1e400
        ):
            return _error(None, INVALID_REQUEST, '"id" must be a string, a number or null')
        name = request.get("method")
        if not isinstance(name, str):
            return _error(None, INVALID_REQUEST, f'"method" must be a string, not {_show(name)}')
        params = request.get("params", [])
        if not isinstance(params, list | dict):
            return _error(
                None,
                INVALID_REQUEST,
                f'"params" must be an array or an object, not {_show(params)}',
            )
        reply = self._call(name, params, authenticated)
        if "id" not in request:
            return None  # a notification: never answered, not even with an error
        reply["id"] = request_id
        return reply

    def _call(
        self, name: str, params: list[Any] | dict[str, Any], authenticated: bool
    ) -> dict[str, Any]:
        method = self._methods.get(name)
        if method is None:
            return _error(
                None, METHOD_NOT_FOUND, f"no method {_show(name)}; rpc.methods lists them"
            )
        if method.writes and not authenticated:
            return _error(
                None,
                UNAUTHENTICATED,
                f"{name} changes the instance: it needs a client with an allowed CURVE key",
            )
        try:
            bound = (
                method.signature.bind(*params)
                if isinstance(params, list)
                else method.signature.bind(**params)
            )
        except TypeError as exc:
            return _error(None, INVALID_PARAMS, f"{name}: {exc}")
        try:
            result = method.fn(*bound.args, **bound.kwargs)
        except RpcError as exc:
            error: dict[str, Any] = {"code": exc.code, "message": exc.message}
            if exc.data is not None:
                error["data"] = exc.data
            return {"jsonrpc": "2.0", "error": error, "id": None}
        except UnknownTaskError as exc:
            return _error(None, NOT_FOUND, str(exc))
        except RefusedError as exc:
            return _error(None, REFUSED, str(exc))
        except UsageError as exc:
            return _error(None, INVALID_PARAMS, str(exc))
        except D2cafError as exc:
            return _error(None, SERVER_ERROR, str(exc))
        except Exception as exc:  # a bug in a method must not stop the server
            return _error(None, INTERNAL_ERROR, f"{name}: {type(exc).__name__}: {exc}")
        return {"jsonrpc": "2.0", "result": result, "id": None}


class _AllowList:
    """The ZAP handler's question: is this CURVE client key allowed?"""

    def __init__(self, keys: Iterable[bytes]) -> None:
        self.keys = frozenset(keys)

    def callback(self, domain: str, key: bytes) -> bool:
        return key in self.keys


class RpcServer:
    """The operator interface of one instance on ZeroMQ sockets; :meth:`poll` serves it."""

    def __init__(
        self,
        service: OperatorService,
        config: RpcConfig | None = None,
        *,
        context: zmq.Context[Any] | None = None,
    ) -> None:
        config = config or RpcConfig()
        self.service = service
        self.config = config
        self.dispatcher = Dispatcher(max_message_bytes=config.max_message_bytes)
        self.handled = 0
        """How many messages were answered (or, for notifications, read)."""
        self.published = 0
        self._now_s = 0.0
        self._curve = config.curve
        if self._curve is None:
            for key, endpoint in (("bind", config.bind), ("pub", config.pub)):
                if endpoint is not None and not endpoint_is_local(endpoint):
                    raise ConfigError(
                        f"rpc.{key}: {endpoint!r} is not a loopback address: "
                        "listening there requires rpc.curve"
                    )
        self._allowed = (
            frozenset() if self._curve is None else frozenset(self._curve.allowed_clients)
        )
        self._own_context = context is None
        self._context: zmq.Context[Any] = zmq.Context() if context is None else context
        self._auth: ThreadAuthenticator | None = None
        self._pub: zmq.Socket[Any] | None = None
        self._router: zmq.Socket[Any] | None = None
        try:
            if self._curve is not None:
                self._auth = ThreadAuthenticator(self._context)
                self._auth.start()
                self._auth.configure_curve_callback(_ZAP_DOMAIN, _AllowList(self._allowed))
            self._router = self._socket(zmq.ROUTER, config.bind)
            self.endpoint = self._router.getsockopt_string(zmq.LAST_ENDPOINT)
            self.pub_endpoint: str | None = None
            if config.pub is not None:
                self._pub = self._socket(zmq.PUB, config.pub)
                self.pub_endpoint = self._pub.getsockopt_string(zmq.LAST_ENDPOINT)
        except zmq.ZMQError as exc:
            self.close()
            raise TransportError(
                f"rpc: cannot listen on {config.bind} / {config.pub}: {exc}"
            ) from exc
        self._published_seq = service.app.world.last_seq()  # publish what happens from now on
        self._register_operator()

    def _socket(self, kind: int, endpoint: str) -> zmq.Socket[Any]:
        sock: zmq.Socket[Any] = self._context.socket(kind)
        sock.setsockopt(zmq.LINGER, 0)
        sock.setsockopt(zmq.MAXMSGSIZE, self.config.max_message_bytes * _HARD_LIMIT_FACTOR)
        if self._curve is not None:
            sock.setsockopt(zmq.ZAP_DOMAIN, _ZAP_DOMAIN.encode())
            sock.setsockopt(zmq.CURVE_SERVER, 1)
            sock.setsockopt(zmq.CURVE_SECRETKEY, self._curve.server_secret_key)
        sock.bind(endpoint)
        return sock

    # -- methods ---------------------------------------------------------------------------------
    def register(self, name: str, fn: Callable[..., Any], *, writes: bool = False) -> None:
        """Serve one more method (see :meth:`Dispatcher.register`)."""
        self.dispatcher.register(name, fn, writes=writes)

    def _register_operator(self) -> None:
        service = self.service

        def status() -> dict[str, Any]:
            """The instance, its squad size and its agents' vehicles."""
            return service.status(self._now_s)

        def collaborators() -> list[dict[str, Any]]:
            """Every collaborator heard, with its liveness."""
            return service.collaborators(self._now_s)

        def tasks_list(state: str | None = None) -> list[dict[str, Any]]:
            """Every task known here (only those in ``state`` if given)."""
            return service.tasks(state)

        def tasks_get(task_id: str) -> dict[str, Any]:
            """One task by id ("creator/sequence")."""
            return service.task(task_id)

        def tasks_inject(
            task_type: str,
            east_m: float,
            north_m: float,
            priority: int = 3,
            area: Mapping[str, Any] | None = None,
            parameter: int | None = None,
        ) -> dict[str, Any]:
            """Create a task here; it is recorded, then sent to the squad."""
            return service.inject(
                task_type,
                east_m,
                north_m,
                now_s=self._now_s,
                priority=priority,
                area=area,
                parameter=parameter,
            )

        def tasks_cancel(task_id: str) -> dict[str, Any]:
            """Cancel a task that is not done or cancelled."""
            return service.cancel(task_id, now_s=self._now_s)

        def history(
            since_s: float = 0, subject: str | None = None, limit: int = 1000
        ) -> list[dict[str, Any]]:
            """World-model events since a time (of one subject if given)."""
            return service.history(since_s, subject, limit)

        def events(after_seq: int = 0, limit: int = 1000) -> dict[str, Any]:
            """World-model events after a sequence number, and the number to ask from next."""
            seq, found = service.events_since(after_seq, limit=limit)
            return {"seq": seq, "events": found}

        def link_stats() -> dict[str, Any]:
            """Per stream: frames and bytes sent, received, refused and lost."""
            return service.link_stats(self._now_s)

        for name, fn, writes in (
            ("instance.status", status, False),
            ("collaborators.list", collaborators, False),
            ("tasks.list", tasks_list, False),
            ("tasks.get", tasks_get, False),
            ("tasks.inject", tasks_inject, True),
            ("tasks.cancel", tasks_cancel, True),
            ("world.history", history, False),
            ("world.events", events, False),
            ("link.stats", link_stats, False),
        ):
            self.register(name, fn, writes=writes)

    # -- serving ---------------------------------------------------------------------------------
    def poll(self, now_s: float, *, max_messages: int = 64) -> int:
        """Answer what has arrived (at most ``max_messages``) and publish new events; never
        blocks. Returns how many messages were read."""
        self._now_s = now_s
        router = self._router
        count = 0
        while router is not None and count < max_messages:
            try:
                frames = router.recv_multipart(flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            except zmq.ZMQError as exc:
                raise TransportError(f"rpc: receive failed: {exc}") from exc
            count += 1
            self._serve(router, frames)
        if self._pub is not None:
            self._publish()
        return count

    def _serve(self, router: zmq.Socket[Any], frames: Sequence[zmq.Frame]) -> None:
        if len(frames) < 2:
            return
        identity = frames[0].bytes
        envelope = [frame.bytes for frame in frames[1:-1]]
        if len(envelope) > 1 or any(envelope):
            # REQ clients put one empty frame before the request; anything else is not ours
            reply: bytes | None = _encode(
                _error(None, INVALID_REQUEST, "a request is one ZeroMQ frame")
            )
            envelope = []
        else:
            try:
                reply = self.dispatcher.handle(
                    frames[-1].bytes, authenticated=self._authenticated(frames[-1])
                )
            except Exception as exc:  # belt and braces: nothing a client sends stops the server
                reply = _encode(_error(None, INTERNAL_ERROR, f"{type(exc).__name__}: {exc}"))
        self.handled += 1
        if reply is not None:
            with contextlib.suppress(zmq.Again, zmq.ZMQError):  # a client gone: nobody to tell
                router.send_multipart([identity, *envelope, reply], flags=zmq.NOBLOCK)

    def _authenticated(self, frame: zmq.Frame) -> bool:
        if self._curve is None:
            return self.config.allow_unauthenticated_writes
        try:
            user = frame.get("User-Id")
        except zmq.ZMQError:
            return False
        key = user.encode("ascii", "replace") if isinstance(user, str) else b""
        return key in self._allowed

    def _publish(self) -> None:
        assert self._pub is not None
        seq, found = self.service.events_since(self._published_seq)
        self._published_seq = seq
        for event in found:
            if event["kind"] in _TOPICS:
                with contextlib.suppress(zmq.Again):  # PUB drops for slow subscribers anyway
                    self._pub.send_multipart(
                        [event["kind"].encode(), _encode(event)], flags=zmq.NOBLOCK
                    )
                    self.published += 1

    def close(self) -> None:
        """Close the sockets and stop the ZAP handler; safe twice."""
        for sock in (self._router, self._pub):
            if sock is not None:
                sock.close(linger=0)
        self._router = self._pub = None
        if self._auth is not None:
            self._auth.stop()
            self._auth = None
        if self._own_context:
            self._context.term()
            self._own_context = False

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class RpcClient:
    """A JSON-RPC client over a DEALER socket (``d2caf rpc``); CURVE when ``server_key`` is set.

    ``client_keys`` is the client's (public, secret) Z85 pair; with a ``server_key`` and none, a
    throw-away pair is made (which a server with an allow-list refuses)."""

    def __init__(
        self,
        endpoint: str,
        *,
        server_key: bytes | None = None,
        client_keys: tuple[bytes, bytes] | None = None,
        timeout_s: float = 5.0,
        context: zmq.Context[Any] | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.timeout_s = timeout_s
        self._ids = itertools.count(1)
        self._context = context or zmq.Context.instance()
        try:
            self.socket: zmq.Socket[Any] = self._context.socket(zmq.DEALER)
            self.socket.setsockopt(zmq.LINGER, 0)
            if server_key is not None:
                public, secret = client_keys or zmq.curve_keypair()
                self.socket.setsockopt(zmq.CURVE_SERVERKEY, server_key)
                self.socket.setsockopt(zmq.CURVE_PUBLICKEY, public)
                self.socket.setsockopt(zmq.CURVE_SECRETKEY, secret)
            self.socket.connect(endpoint)
        except zmq.ZMQError as exc:
            raise TransportError(f"rpc: cannot connect to {endpoint}: {exc}") from exc

    def request(self, payload: bytes, *, expect_reply: bool = True) -> bytes | None:
        """Send raw bytes; the reply (the next message that arrives), or ``None`` if none
        came within ``timeout_s`` (or none was expected)."""
        try:
            self.socket.send(payload, flags=zmq.NOBLOCK)
        except zmq.ZMQError as exc:
            raise TransportError(f"rpc: cannot send to {self.endpoint}: {exc}") from exc
        if not expect_reply:
            return None
        if self.socket.poll(int(self.timeout_s * 1000)) == 0:
            return None
        return self.socket.recv()

    def call(self, method: str, params: Sequence[Any] | Mapping[str, Any] | None = None) -> Any:
        """Call a method: its result, or :class:`RpcError` with the server's error."""
        request_id = next(self._ids)
        request: dict[str, Any] = {"jsonrpc": "2.0", "method": method, "id": request_id}
        if params is not None:
            request["params"] = params if isinstance(params, Mapping) else list(params)
        self.socket.send(_encode(request))
        deadline = time.monotonic() + self.timeout_s
        while True:
            left_ms = int(max(0.0, deadline - time.monotonic()) * 1000)
            if self.socket.poll(left_ms) == 0:
                raise TransportError(
                    f"rpc: no answer from {self.endpoint} in {self.timeout_s:g} s "
                    "(is it running? does it need --server-key and --key?)"
                )
            try:
                reply = json.loads(self.socket.recv())
            except ValueError:
                continue
            if not isinstance(reply, dict) or reply.get("id") != request_id:
                continue  # an answer to an earlier call that timed out
            error = reply.get("error")
            if isinstance(error, dict):
                raise RpcError(
                    int(error.get("code", 0)), str(error.get("message", "")), error.get("data")
                )
            return reply.get("result")

    def close(self) -> None:
        self.socket.close(linger=0)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def load_keys(path: str | Path) -> tuple[bytes, bytes]:
    """The (public, secret) Z85 keys of a ``NAME.key_secret`` file written by :func:`make_keys`."""
    file = Path(path)
    try:
        return read_key_file(file, "public-key"), read_key_file(file, "secret-key")
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def load_public_key(path: str | Path) -> bytes:
    """The public Z85 key of a ``NAME.key`` (or ``NAME.key_secret``) file."""
    try:
        return read_key_file(Path(path), "public-key")
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def make_keys(name: str, directory: str | Path = ".") -> tuple[Path, Path]:
    """Write a CURVE key pair: ``NAME.key`` (public: give it to the server's allow-list, or to
    clients as ``--server-key``) and ``NAME.key_secret`` (keep it). Never overwrites."""
    if not isinstance(name, str) or not _KEY_NAME.fullmatch(name):
        raise UsageError(f"NAME: {name!r} is not a key name (letters, digits, _ . -)")
    folder = Path(directory)
    public, secret = folder / f"{name}.key", folder / f"{name}.key_secret"
    for path in (public, secret):
        if path.exists():
            raise UsageError(f"{path} exists: not overwriting a key")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        zmq.auth.create_certificates(folder, name)
        secret.chmod(0o600)  # readable by its owner only
    except OSError as exc:
        raise UsageError(f"--dir: cannot write keys in {folder}: {exc.strerror}") from None
    return public, secret
