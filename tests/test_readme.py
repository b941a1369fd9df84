"""The README's code runs as written, at reduced size, so it cannot drift from the package.

The ```python blocks run with their 0.05 s duration shortened; the calibration walk-through runs
its shell commands (all but the fit itself) and checks its fit file with the fit-file reader.
"""

import re
import shlex
from pathlib import Path

from jdem import cli
from jdem.calibrate.spec import parse_fit
from jdem.params import leaf_paths
from jdem.scene import load_scene

README = (Path(__file__).parents[1] / "README.md").read_text()
FULL, SHORT = "duration=0.05", "duration=0.02"


def blocks(lang: str) -> list[str]:
    """The README's fenced code blocks of language ``lang``."""
    return re.findall(rf"^```{lang}\n(.*?)^```", README, flags=re.S | re.M)


def commands(block: str) -> list[list[str]]:
    """The ``jdem`` command lines of a shell block (continuations joined, comments cut)."""
    text = block.replace("\\\n", " ")
    lines = (line.split("#", 1)[0].strip() for line in text.splitlines())
    return [shlex.split(line)[1:] for line in lines if line.startswith("jdem ")]


def test_python_blocks_run(tmp_path, monkeypatch):
    code = blocks("python")
    assert code and all(FULL in c for c in code), "the snippet's duration is what we shorten"
    monkeypatch.chdir(tmp_path)
    for c in code:
        exec(compile(c.replace(FULL, SHORT), "README.md", "exec"), {})
    assert (tmp_path / "run.h5").is_file()


def test_calibration_walkthrough(tmp_path, monkeypatch):
    (shell,) = [b for b in blocks("sh") if "jdem calibrate" in b]
    steps = commands(shell)
    assert [s[0] for s in steps] == ["scenes", "data", "calibrate"]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "run1.csv").write_text("t,volume,err\n0.0,0.0,0.01\n0.2,0.05,0.01\n0.4,0.2,0.02\n")
    for argv in steps[:2]:
        assert cli.main(argv) == 0, argv
    (fit_text,) = blocks("toml")
    spec = parse_fit(fit_text, tmp_path)
    (exp,) = spec.experiments
    assert Path(exp.data).is_file()
    scene = load_scene(exp.scene, {"duration": 0.01})  # the copied scene loads
    assert set(spec.space.names) <= set(leaf_paths(scene.params))
