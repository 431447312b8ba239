"""The network-namespace probe: tests that need a namespace skip, with the reason, where the
machine cannot make one, and fail only when making one fails some other way."""

from __future__ import annotations

import subprocess
from typing import Any

from d2caf_sitl.netns import probe_netns


def answering(returncode: int, stderr: bytes) -> Any:
    def run(command: list[str], **_: Any) -> subprocess.CompletedProcess[bytes]:
        assert command == ["unshare", "-rn", "ip", "link", "set", "lo", "up"]
        return subprocess.CompletedProcess(command, returncode, b"", stderr)

    return run


def installed(tool: str) -> str:
    return f"/usr/bin/{tool}"


def test_a_namespace_that_can_be_made_is_available() -> None:
    assert probe_netns(run=answering(0, b""), which=installed).outcome == "available"


def test_a_machine_that_forbids_namespaces_lacks_the_capability() -> None:
    for said in (
        b"unshare: unshare failed: Operation not permitted",  # a container without CAP_SYS_ADMIN
        b"unshare: unshare failed: No space left on device",  # max_user_namespaces = 0
        b"unshare: unshare failed: Invalid argument",  # no CONFIG_USER_NS
    ):
        probe = probe_netns(run=answering(1, said), which=installed)
        assert probe.outcome == "missing"
        assert said.decode() in probe.reason


def test_missing_tools_are_named() -> None:
    probe = probe_netns(run=answering(0, b""), which=lambda tool: None if tool == "ip" else tool)
    assert (probe.outcome, probe.reason) == ("missing", "ip not installed (util-linux, iproute2)")


def test_any_other_failure_is_a_failure_not_a_skip() -> None:
    probe = probe_netns(run=answering(2, b"RTNETLINK answers: File exists"), which=installed)
    assert probe.outcome == "failed" and "RTNETLINK answers: File exists" in probe.reason

    def hangs(command: list[str], **_: Any) -> Any:
        raise subprocess.TimeoutExpired(command, 30)

    assert probe_netns(run=hangs, which=installed).outcome == "failed"
