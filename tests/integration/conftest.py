"""Fixtures of the integration tests: network namespaces, free UDP ports, the MAVLink stub, a
d2caf run serving JSON-RPC, the page tests' browser and topside instance."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import AsyncIterator, Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
import yaml

from d2caf.app import Application
from d2caf.config import parse_config
from d2caf.rpc import RpcClient
from d2caf.transport import IdealMedium, MediumHub, Transport
from d2caf_sitl.netns import NETNS_PREFIX, probe_netns

if TYPE_CHECKING:
    from playwright.async_api import BrowserContext, Page

STOP_TIMEOUT_S = 30.0  # generous: a loaded machine is slow to schedule a stopping process


@pytest.fixture
def netns_prefix() -> list[str]:
    """The command prefix that runs a program in a new loopback-only network namespace.

    Cross-process CAN (python-can ``udp_multicast``) is tested there: nothing leaves the test.
    CI runs as root, where ``unshare -rn`` works. Where the capability is missing (no unshare or
    ip, or the kernel or a container forbids the namespaces) the test is skipped with the
    reason; ``D2CAF_REQUIRE_NETNS=1`` makes that a failure (a machine that must run them). Any
    other failure of the probe fails the test (:func:`d2caf_sitl.netns.probe_netns`).
    """
    probe = probe_netns()
    if probe.outcome == "missing" and os.environ.get("D2CAF_REQUIRE_NETNS") != "1":
        pytest.skip(f"no network namespace here: {probe.reason}")
    if probe.outcome != "available":
        pytest.fail(f"cannot create a loopback-only network namespace: {probe.reason}")
    return list(NETNS_PREFIX)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago (the OS picked it)."""
    return _free_udp_port()


def _stop_process(proc: subprocess.Popen[Any], *, timeout_s: float = STOP_TIMEOUT_S) -> int:
    """Stop ``proc`` with SIGTERM, wait up to ``timeout_s`` for it, kill it if it hangs.

    SIGTERM, not SIGINT: a shell without job control (a CI runner) may start the test run with
    SIGINT ignored, and the children inherit that. Returns the exit code.
    """
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=timeout_s)
        raise


MavlinkStub = Callable[..., "subprocess.Popen[bytes]"]


@pytest.fixture
def mavlink_stub() -> Iterator[MavlinkStub]:
    """Start ``python -m d2caf_sitl.mavlink_vehicle --url URL --lat LAT --lon LON`` (kinematics
    20 x faster than real time, more arguments after them); every stub is stopped at the end.

    Call it as ``mavlink_stub(url, lat_deg, lon_deg, *extra)``.
    """
    procs: list[subprocess.Popen[bytes]] = []

    def start(url: str, lat_deg: float, lon_deg: float, *extra: str) -> subprocess.Popen[bytes]:
        root = Path(__file__).resolve().parents[2]
        paths = [str(root / "sitl"), str(root / "adapters"), str(root)]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(paths)}
        args = ["--url", url, "--lat", str(lat_deg), "--lon", str(lon_deg), "--time-scale", "20"]
        command = [sys.executable, "-m", "d2caf_sitl.mavlink_vehicle", *args, *extra]
        procs.append(subprocess.Popen(command, env=env))
        return procs[-1]

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for proc in procs:
        with contextlib.suppress(subprocess.TimeoutExpired):
            _stop_process(proc)


@dataclass
class RpcRun:
    """A ``d2caf run`` serving JSON-RPC: its client while it runs, its log once stopped."""

    client: RpcClient
    log: str = ""


@pytest.fixture(scope="session")
def rpc_run() -> Callable[..., contextlib.AbstractContextManager[RpcRun]]:
    """:func:`_rpc_run`, for tests and fixtures of any scope."""
    return _rpc_run


@contextlib.contextmanager
def _rpc_run(workdir: Path, **config: Any) -> Iterator[RpcRun]:
    """``d2caf run`` of a topside instance (id 4) with an RPC server open to writes, in
    ``workdir``, for 60 s at most; ``config`` adds or replaces top-level sections. Stopped with
    SIGTERM on leaving, and it must exit 0."""
    port = _free_tcp_port()
    document = {
        "instance": {"id": 4, "name": "topside"},
        "task_dictionary": "mcm",
        "streams": {
            "ip": {"transport": {"kind": "zmq", "bind": f"tcp://127.0.0.1:{_free_tcp_port()}"}}
        },
        "rpc": {"bind": f"tcp://127.0.0.1:{port}", "allow_unauthenticated_writes": True},
        **config,
    }
    path = workdir / "topside.yaml"
    path.write_text(yaml.safe_dump(document), encoding="utf-8")
    process = subprocess.Popen(
        [sys.executable, "-m", "d2caf", "run", str(path), "--duration", "60"],
        cwd=workdir,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])},
    )
    try:
        with RpcClient(f"tcp://127.0.0.1:{port}", timeout_s=20.0) as client:
            run = RpcRun(client)
            yield run
    finally:
        process.send_signal(signal.SIGTERM)
        _, log = process.communicate(timeout=STOP_TIMEOUT_S)
    assert process.returncode == 0, log
    run.log = log


def _free_tcp_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


# -- the browser of the page tests ---------------------------------------------------------------
CHROMIUM = Path(os.environ.get("D2CAF_CHROMIUM", "/usr/bin/chromium"))
# what this machine's closed network needs: no background connections, no first-run work
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync")  # fmt: skip


@dataclass(frozen=True)
class Chromium:
    """Debian's chromium, headless, driven by Playwright (whose own browser download is not
    used); each :meth:`context` starts it on a new, empty profile and closes it at the end."""

    executable: str
    profile_root: Path

    @contextlib.asynccontextmanager
    async def context(
        self, *, viewport: tuple[int, int] = (1400, 900), args: Iterable[str] = ()
    ) -> AsyncIterator[BrowserContext]:
        from playwright.async_api import async_playwright

        profile = Path(tempfile.mkdtemp(prefix="profile-", dir=self.profile_root))
        async with async_playwright() as playwright:
            context = await playwright.chromium.launch_persistent_context(
                str(profile),
                executable_path=self.executable,
                headless=True,
                args=[*CHROMIUM_FLAGS, *args],
                viewport={"width": viewport[0], "height": viewport[1]},
            )
            try:
                yield context
            finally:
                await context.close()

    @staticmethod
    def page_errors(page: Page) -> list[str]:
        """The script errors of ``page`` from now on (a page test ends asserting none came)."""
        errors: list[str] = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        return errors


@pytest.fixture
def chromium(tmp_path: Path) -> Chromium:
    """The page tests' browser. A missing browser fails the test and says how to install it
    (``apt-get install -y chromium``, ``make browser``, or ``D2CAF_CHROMIUM=/path/to/chromium``)."""
    if not CHROMIUM.is_file():
        pytest.fail(
            f"{CHROMIUM} is missing: the browser tests need Debian's chromium "
            "(`apt-get install -y chromium` or `make browser`; D2CAF_CHROMIUM=/path/to/chromium)"
        )
    return Chromium(str(CHROMIUM), tmp_path)


def _topside_app(instance_id: int, transport: Transport | None = None) -> Application:
    document = {
        "instance": {"id": instance_id, "name": "topside"},
        "task_dictionary": "mcm",
        "streams": {
            "acoustic": {
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:1"},
                "frame": {"auth_key_hex": "ab" * 16},
            }
        },
    }
    if transport is None:
        transport = MediumHub(IdealMedium()).transport(instance_id)
    return Application.build(
        parse_config(document, "topside.yaml"), transports={"acoustic": transport}
    )


@pytest.fixture
def topside_app() -> Callable[..., Application]:
    """Builds the page tests' topside instance: ``(instance_id, transport=None)``, its acoustic
    stream on ``transport`` (default: an ideal medium of its own)."""
    return _topside_app
