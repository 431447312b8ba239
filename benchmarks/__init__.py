"""Side-by-side measurements of d2caf against its peers: they print figures, never assert.

Run them all from the repository root with ``python -m benchmarks`` (``make bench``);
``--quick`` makes a short run, ``--only NAME`` runs one module, ``--json FILE`` writes the figures.

A benchmark is any module of this package whose name does not start with ``_`` and that defines
``run(options: Options) -> dict``: it prints its tables on ``options.console`` and returns its
figures (plain JSON values) for ``--json``.
"""

from benchmarks._harness import Options, measure

__all__ = ["Options", "measure"]
