"""The topside web page: a live map and tables of one instance, served with aiohttp.

:class:`TopsideServer` serves an :class:`~d2caf.operator.OperatorService` to a browser inside
the asyncio loop that steps the instance; :func:`run_topside` is ``d2caf topside CONFIG``.
"""

from __future__ import annotations

from d2caf.topside.run import run_topside
from d2caf.topside.server import STATIC_DIR, TopsideServer

__all__ = ["STATIC_DIR", "TopsideServer", "run_topside"]
