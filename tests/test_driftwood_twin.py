"""A reduced twin fit of one wood coefficient: the friction of the logs on the chute's bed,
``contact.wood-wall.mu``, from the captured log count of the tiny driftwood scene
(tests/scenes/driftwood_chute.toml: seven logs sliding end-on down a 30 degree chute into two
pillars; six pass, one stays). Synthetic data made with ``jdem synth`` at mu = 0.2 (every frame
of 5 ms), and a fit started a factor 2 above the truth, at 0.4 (a = g (sin 30 - mu cos 30)
halved: every log 46 % late at the dam line), must find it within its 95 % interval
(Gauss-Newton on the fit's own packing, widened by the reduced chi^2). The smoothed count
(width 3 mm, about a frame of a log's travel) has six steps, staggered in time, so that its
derivative sees where each crossing lies."""

import json
from pathlib import Path

import numpy as np
import pytest

from jdem import cli, data
from jdem.calibrate.experiment import member_scenes

SCENE = Path(__file__).parent / "scenes" / "driftwood_chute.toml"
TRUTH = 0.2

FIT = """
title = "driftwood twin: wood-bed friction from the captured log count"
[parameters]
"contact.wood-wall.mu" = { lower = 0.05, upper = 0.55, start = 0.4 }
[method]
estimator = "forward"
optimizer = "levenberg-marquardt"
members = 1
budget = 40
width = 3e-3
uncertainty = "gauss-newton"
[[experiments]]
name = "chute"
scene = "chute.toml"
data = "chute.h5"
"""


def test_each_packing_draws_its_own_logs_where_the_lab_put_them():
    """The packings vary the seeds of the log blocks too (one System, one program): each log
    moves, but within its block's region, 0.1 mm of slack either way."""
    first, second = member_scenes(str(SCENE), {}, 2)
    assert first.system == second.system
    a, b = (np.asarray(s.state.logs.position) for s in (first, second))
    assert np.all(np.any(a != b, axis=1)) and np.abs(a - b).max() <= 2e-4


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    d = tmp_path_factory.mktemp("driftwood")
    (d / "chute.toml").write_text(SCENE.read_text())
    args = ["synth", str(d / "chute.toml"), "-o", str(d / "chute.h5")]
    args += ["--set", f"contact.wood-wall.mu={TRUTH}", "--observables", "captured_logs"]
    args += ["--every", "0.005", "--members", "2", "--packing", "0", "--noise", "0"]
    assert cli.main(args) == 0
    (d / "fit.toml").write_text(FIT)
    assert cli.main(["calibrate", str(d / "fit.toml"), "-o", str(d / "fit.h5")]) == 0
    return d


def test_the_synthetic_logs_pass_the_gaps_and_one_stays(twin):
    """The data say what the scene was built for: seven logs upstream at the start, the six in
    the gaps' lanes past the dam line by the end, the one in a pillar's lane held by it."""
    count = data.read_measured(twin / "chute.h5").series["captured_logs"].value
    assert count[0] == 7 and count[-1] == 1 and np.all(np.diff(count) <= 0)


def test_the_wood_friction_is_recovered_within_its_interval(twin):
    result = json.loads((twin / "fit.json").read_text())
    mu = result["parameters"]["contact.wood-wall.mu"]
    assert result["truth"]["contact.wood-wall.mu"] == pytest.approx(TRUTH)
    assert mu["identified"]
    assert result["covered_95"]["contact.wood-wall.mu"]  # the truth within the 95 % interval
