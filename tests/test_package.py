"""The package interface: `import jdem` loads no JAX; each public name and submodule resolves."""

import subprocess
import sys

CHILD = """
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


def test_import_loads_no_jax_and_every_public_name_resolves():
    child = [sys.executable, "-c", CHILD]
    done = subprocess.run(child, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
