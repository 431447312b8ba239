"""Whether this machine can make a loopback-only network namespace (``unshare -rn``, then
iproute2's ``ip``), as ``d2caf squad --netns`` and the cross-process CAN tests need.

:func:`probe_netns` tells three cases apart: it works; the capability is missing (no ``unshare``
or ``ip``, or the kernel or a container forbids new user or network namespaces: a test skips,
saying which); or the probe failed some other way (a test fails: that is a real failure).
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

__all__ = ["NETNS_PREFIX", "NetnsProbe", "probe_netns"]

NETNS_PREFIX: tuple[str, ...] = ("unshare", "-rn")
"""The command prefix that runs a program in a new user and network namespace."""

_MISSING_CAPABILITY = (
    "operation not permitted",  # EPERM: a container's seccomp, or unprivileged namespaces off
    "permission denied",
    "no space left on device",  # ENOSPC: user.max_user_namespaces or max_net_namespaces is 0
    "invalid argument",  # EINVAL: a kernel built without user or network namespaces
    "function not implemented",
)

Runner = Callable[..., "subprocess.CompletedProcess[Any]"]


@dataclass(frozen=True)
class NetnsProbe:
    outcome: Literal["available", "missing", "failed"]
    reason: str = ""


def probe_netns(
    *, run: Runner = subprocess.run, which: Callable[[str], str | None] = shutil.which
) -> NetnsProbe:
    """Try ``unshare -rn ip link set lo up`` and say what came of it."""
    absent = [tool for tool in ("unshare", "ip") if which(tool) is None]
    if absent:
        return NetnsProbe("missing", f"{' and '.join(absent)} not installed (util-linux, iproute2)")
    command: Sequence[str] = [*NETNS_PREFIX, "ip", "link", "set", "lo", "up"]
    try:
        done = run(command, capture_output=True, timeout=30)
    except subprocess.TimeoutExpired:
        return NetnsProbe("failed", f"{' '.join(command)} did not end within 30 s")
    except OSError as exc:
        return NetnsProbe("failed", f"{' '.join(command)}: {exc}")
    if done.returncode == 0:
        return NetnsProbe("available")
    said = (
        done.stderr.decode(errors="replace") if isinstance(done.stderr, bytes) else str(done.stderr)
    )
    said = said.strip() or f"exit status {done.returncode}"
    if any(sign in said.lower() for sign in _MISSING_CAPABILITY):
        return NetnsProbe("missing", f"this machine cannot make a network namespace: {said}")
    return NetnsProbe("failed", f"{' '.join(command)} failed: {said}")
