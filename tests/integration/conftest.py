"""Fixtures of the integration tests."""

from __future__ import annotations

import shutil
import subprocess

import pytest


@pytest.fixture
def netns_prefix() -> list[str]:
    """The command prefix that runs a program in a new loopback-only network namespace.

    Cross-process CAN (python-can ``udp_multicast``) is tested there: nothing leaves the test.
    CI runs as root, where ``unshare -rn`` works; a machine where it does not fails the test
    with the reason, it does not skip it.
    """
    prefix = ["unshare", "-rn"]
    assert shutil.which("unshare") and shutil.which("ip"), "unshare and ip (iproute2) are needed"
    try:
        done = subprocess.run(
            [*prefix, "ip", "link", "set", "lo", "up"], capture_output=True, timeout=10
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise AssertionError(f"cannot create a loopback-only network namespace: {exc}") from exc
    assert done.returncode == 0, f"cannot create a network namespace: {done.stderr!r}"
    return prefix
