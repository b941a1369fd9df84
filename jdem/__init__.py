"""jdem: a differentiable discrete-element simulator in JAX for debris flows and sabo dams.

Typical use::

    import jdem
    scene = jdem.load_scene("sabo_dam_seed", duration=0.05)
    rollout = jdem.compiled_rollout(scene, n_frames=10)  # checks dt against scene.limit
    final, frames = rollout(scene.state, scene.params)     # pure, differentiable
    jdem.run(scene, "run.h5")                              # chunked, checked, written to HDF5

``import jdem`` does not import JAX: each public name, and each submodule such as
``jdem.observe``, loads on first use (PEP 562), so commands that need no JAX start without it.
"""

import os

from jdem import (
    compile_cache,  # noqa: F401  (jdem.compile_cache.enable(); no JAX)
    xla_cpu,
)
from jdem._version import __version__

xla_cpu.apply()  # before anything creates the JAX CPU backend

if os.environ.get("JDEM_CPU_DEVICES", "").strip():  # jdem.members.ENV; JAX only when it is set
    from jdem import members

    members.use_environment()  # before JAX's first computation

_PUBLIC = {
    "jdem.integrate": (
        "Frames",
        "compiled_rollout",
        "compiled_step",
        "make_ensemble_rollout",
        "make_rollout",
        "make_step",
    ),
    "jdem.io": ("RunFileError",),
    "jdem.data": ("DataError", "MeasuredData", "Series", "read_measured", "write_measured"),
    "jdem.params": ("ContactParams", "Params", "WaterParams"),
    "jdem.runner": ("SimulationError", "run"),
    "jdem.scene": ("Scene", "load_scene", "shipped_scenes"),
    "jdem.schema": ("SceneError",),
    "jdem.state": ("State",),
    "jdem.system": ("System",),
    "jdem.validate": ("ParamsError", "validate_params"),
}
_HOME = {name: module for module, names in _PUBLIC.items() for name in names}

__all__ = sorted(_HOME) + ["__version__"]


def __getattr__(name: str):
    """A public name, or a submodule (``jdem.observe``), imported on first access."""
    import importlib
    import importlib.util

    module = _HOME.get(name)
    if module is not None:
        value = getattr(importlib.import_module(module), name)
        globals()[name] = value
        return value
    if not name.startswith("_") and importlib.util.find_spec(f"jdem.{name}") is not None:
        return importlib.import_module(f"jdem.{name}")
    raise AttributeError(f"module 'jdem' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))
