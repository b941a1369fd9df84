"""jdem loads jax-md's ``partition`` and ``space`` without jax-md's package ``__init__``
(jdem/jaxmd.py), and a user's own ``import jax_md`` afterwards still gets all of jax-md."""

import subprocess
import sys

CHILD = """
import sys
from jdem import jaxmd, neighbors  # noqa: F401 (the contact lists load jax-md)
assert "jax_md" not in sys.modules, "the namespace stand-in was left behind"
assert not {"jax_md.rigid_body", "jax_md.energy", "jax_md.nn"} & set(sys.modules)
import jax_md
assert jax_md.partition is jaxmd.partition and jax_md.space is jaxmd.space
assert callable(jax_md.energy.soft_sphere_pair) and callable(jax_md.simulate.nve)
"""


def test_jax_md_submodules_load_alone_and_the_package_still_imports_whole():
    child = [sys.executable, "-c", CHILD]
    done = subprocess.run(child, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
