"""A persistent XLA compilation cache for the command line.

Every ``jdem`` process compiles its scene's programs afresh (the seed's rollout: 8-10 s, a fit's
batched rollout and its derivatives: tens of seconds). JAX can keep compiled executables on disk,
keyed by the program, the XLA flags and the jaxlib version, so a second ``jdem run``, a resumed
fit or a ``--report`` of the same scene loads them instead. The cache lives in
``JDEM_COMPILATION_CACHE`` (default ``$XDG_CACHE_HOME/jdem/xla``, i.e. ``~/.cache/jdem/xla``),
holds at most :data:`MAX_BYTES` (least recently used entries go first), and is off with
``JDEM_COMPILATION_CACHE=off``. A cache chosen through JAX's own
``JAX_COMPILATION_CACHE_DIR`` is left as it is. Library users opt in by calling :func:`enable`.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV = "JDEM_COMPILATION_CACHE"
MAX_BYTES = 2 * 1024**3
"""Largest size of the default cache [bytes]."""


def default_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jdem" / "xla"


def enable() -> str | None:
    """Turn JAX's persistent compilation cache on for this process; the folder it uses (None
    when off). Every program is cached, however short its compile."""
    import jax

    chosen = jax.config.jax_compilation_cache_dir
    if chosen:  # JAX_COMPILATION_CACHE_DIR or an earlier call
        return chosen
    folder = os.environ.get(ENV, "")
    if folder.lower() == "off":
        return None
    folder = folder or str(default_dir())
    Path(folder).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_compilation_cache_dir", folder)
    return folder
