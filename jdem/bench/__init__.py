"""Benchmarks: ``jdem bench speed | accuracy | stability | gradient`` (docs/PERFORMANCE.md).

Shared helpers (machine, memory, worker processes) are in :mod:`jdem.bench.common`.
"""

MODULES = {
    "speed": "speed",
    "accuracy": "accuracy",
    "stability": "limits",
    "gradient": "gradient",
}
"""Command name -> module of jdem.bench (the stability benchmark lives in ``limits``, so that
only one module is called ``stability.py``: :mod:`jdem.stability`)."""
