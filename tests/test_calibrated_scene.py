"""The shipped scene ``sabo_dam_calibrated``: the seed scene with the joint fit's coefficients
(calibration/studies/calibrated_scene.py, from calibration/results/joint_seed.json). Nothing
else may differ from the seed, every fitted value must be the fit's, and the file must be what
the script writes from the shipped result (so that a new fit cannot leave a stale scene)."""

import json
import subprocess
import sys
import tomllib
from importlib import resources
from pathlib import Path

import pytest

import jdem

ROOT = Path(__file__).resolve().parents[1]
FIT = ROOT / "calibration" / "results" / "joint_seed.json"


def _scene(name):
    return tomllib.loads(resources.files("jdem.scenes").joinpath(f"{name}.toml").read_text())


def _pop(scene, dotted):
    """Remove and return ``scene``'s value at the dotted coefficient name (None if absent)."""
    *tables, key = dotted.split(".")
    node = scene
    for t in tables:
        node = node[t]
    return node.pop(key, None)


def test_the_calibrated_scene_is_the_seed_with_the_joint_fits_values():
    seed, calibrated = _scene("sabo_dam_seed"), _scene("sabo_dam_calibrated")
    fitted = json.loads(FIT.read_text())["parameters"]
    assert len(fitted) >= 5
    for name, p in fitted.items():
        _pop(seed, name)
        assert _pop(calibrated, name) == pytest.approx(p["value"], rel=5e-4)  # 4 digits
    assert seed.pop("title") != calibrated.pop("title")
    assert calibrated == seed
    scene = jdem.load_scene("sabo_dam_calibrated", duration=0.01)
    assert float(scene.params.water.eta_g) == pytest.approx(fitted["water.eta_g"]["value"], 5e-4)


def test_the_shipped_calibrated_scene_is_what_its_script_writes():
    script = ROOT / "calibration" / "studies" / "calibrated_scene.py"
    done = subprocess.run(
        [sys.executable, str(script), "--check"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stdout + done.stderr
