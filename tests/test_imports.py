"""How jdem imports: ``import jdem`` loads no JAX and resolves each public name and submodule on
first access; jdem loads jax-md's ``partition`` and ``space`` without jax-md's package
``__init__`` (jdem/jaxmd.py), and a user's own ``import jax_md`` afterwards still gets all of
jax-md."""

import subprocess
import sys

PACKAGE = """
import sys
import jdem
assert "jax" not in sys.modules, "import jdem imported JAX"
assert set(jdem.__all__) <= set(dir(jdem))
for name in jdem.__all__:
    getattr(jdem, name)
try:
    jdem.no_such_name
except AttributeError as err:
    assert "no_such_name" in str(err)
else:
    raise AssertionError("an unknown name resolved")
assert callable(jdem.observe.make_profiles_fn)  # a submodule, imported on first access
"""

JAX_MD = """
import sys
from jdem import jaxmd, neighbors  # noqa: F401 (the contact lists load jax-md)
assert "jax_md" not in sys.modules, "the namespace stand-in was left behind"
assert not {"jax_md.rigid_body", "jax_md.energy", "jax_md.nn"} & set(sys.modules)
import jax_md
assert jax_md.partition is jaxmd.partition and jax_md.space is jaxmd.space
assert callable(jax_md.energy.soft_sphere_pair) and callable(jax_md.simulate.nve)
"""


def _in_a_fresh_process(code: str):
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr


def test_import_loads_no_jax_and_every_public_name_resolves():
    _in_a_fresh_process(PACKAGE)


def test_jax_md_submodules_load_alone_and_the_package_still_imports_whole():
    _in_a_fresh_process(JAX_MD)
