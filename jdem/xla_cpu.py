"""XLA:CPU setting applied when jdem is imported, before JAX creates its CPU backend.

jaxlib 0.10 hands reductions to YNNPACK library fusions on the CPU. On the contact
laws' short reductions (3-vector dot products and norms over (rows, slots, 3) arrays)
those fusions are slow: one of them took 0.83 ms of a 2.4 ms gravel-gravel force
evaluation at N = 5,000, and turning them off (``--xla_cpu_experimental_ynn_fusion_type=``,
an empty list of YNN fusion types) made the step 1.3-2 x faster (benchmarks/speed.py).

The flag is added to ``XLA_FLAGS`` only for the jaxlib versions it was measured on (an
unknown flag aborts XLA), only if ``XLA_FLAGS`` does not set it already, and not when
``JDEM_XLA_DEFAULTS=0``. It has no effect if JAX's CPU backend already exists.
"""

from __future__ import annotations

import os
from importlib import metadata

FLAG = "--xla_cpu_experimental_ynn_fusion_type="
TESTED_JAXLIB = ("0.10.",)


def apply() -> bool:
    """Add :data:`FLAG` to ``XLA_FLAGS`` where it applies; True if it is set afterwards."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_experimental_ynn_fusion_type" in flags:
        return FLAG in flags.split()
    if os.environ.get("JDEM_XLA_DEFAULTS", "1") == "0":
        return False
    try:
        version = metadata.version("jaxlib")
    except metadata.PackageNotFoundError:
        return False
    if not version.startswith(TESTED_JAXLIB):
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {FLAG}".strip()
    return True
