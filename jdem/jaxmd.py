"""jax-md's ``partition`` and ``space``, imported without running jax-md's package ``__init__``.

``import jax_md`` (which ``from jax_md import partition`` implies) imports every module of
jax-md, and two do work at import time: ``rigid_body`` jit-compiles its shape tables (over a
hundred small XLA compiles) and ``nn`` imports e3nn-jax. That was 7-14 s of every jdem process
(the CLI, each test subprocess, each notebook kernel) for two modules that need neither. While
they load, the package is an empty namespace over jax-md's own directory; the entry is removed
afterwards, so a later ``import jax_md`` runs the real ``__init__`` and finds these same module
objects in ``sys.modules``.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types


def _submodules(*names):
    if "jax_md" in sys.modules:
        return tuple(importlib.import_module(f"jax_md.{n}") for n in names)
    found = importlib.util.find_spec("jax_md")
    package = types.ModuleType("jax_md")
    package.__path__ = list(found.submodule_search_locations)
    package.__spec__ = found
    sys.modules["jax_md"] = package
    try:
        return tuple(importlib.import_module(f"jax_md.{n}") for n in names)
    finally:
        del sys.modules["jax_md"]


partition, space = _submodules("partition", "space")
