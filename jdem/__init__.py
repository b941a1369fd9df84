"""jdem: a differentiable discrete-element simulator in JAX for debris flows and sabo dams.

Typical use::

    import jdem
    scene = jdem.load_scene("sabo_dam_seed", duration=0.05)
    rollout = jdem.compiled_rollout(scene.system, n_frames=10)
    final, frames = rollout(scene.state, scene.params)     # pure, differentiable
    jdem.run(scene, "run.h5")                              # chunked, checked, written to HDF5
"""

__version__ = "0.1.0"

from jdem import xla_cpu  # noqa: E402  (before anything creates the JAX CPU backend)

xla_cpu.apply()

from jdem import members  # noqa: E402

members.use_environment()  # JDEM_CPU_DEVICES, before JAX's first computation

from jdem import compile_cache  # noqa: E402, F401  (jdem.compile_cache.enable())
from jdem.data import DataError, MeasuredData, Series, read_measured, write_measured  # noqa: E402
from jdem.integrate import Frames, compiled_rollout, compiled_step, make_rollout, make_step  # noqa: E402
from jdem.io import RunFileError  # noqa: E402
from jdem.params import ContactParams, Params, WaterParams  # noqa: E402
from jdem.runner import SimulationError, run  # noqa: E402
from jdem.scene import Scene, load_scene, shipped_scenes  # noqa: E402
from jdem.schema import SceneError  # noqa: E402
from jdem.state import State  # noqa: E402
from jdem.system import System  # noqa: E402
from jdem.validate import ParamsError, validate_params  # noqa: E402

__all__ = [
    "DataError",
    "MeasuredData",
    "Series",
    "read_measured",
    "write_measured",
    "SimulationError",
    "run",
    "ContactParams",
    "Frames",
    "Params",
    "ParamsError",
    "RunFileError",
    "Scene",
    "SceneError",
    "State",
    "System",
    "WaterParams",
    "compiled_rollout",
    "compiled_step",
    "load_scene",
    "make_rollout",
    "make_step",
    "shipped_scenes",
    "validate_params",
]
