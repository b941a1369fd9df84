"""Fits that cannot go silently wrong, without a simulation: resumed optimisers continue to the
bit, their states travel through the fit file as plain numbers (no pickle, nothing evaluated),
bad set-ups are named before anything compiles, and malformed fit specifications end in a
ValueError that names the key."""

import copy
import dataclasses
import math
import re
import tomllib
import types
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers.toy import Identity
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jdem
from jdem.calibrate import estimators, fit, optimizers, synth
from jdem.calibrate.experiment import Experiment
from jdem.calibrate.figures import draw
from jdem.calibrate.problem import Evaluation, Linearisation, Problem
from jdem.calibrate.space import Coefficient, ParameterSpace
from jdem.calibrate.spec import FitError, parse_fit
from jdem.scene import dumps_toml

ROOT = Path(__file__).resolve().parents[1]
SPACE = ParameterSpace(tuple(Coefficient(f"water.c{i}", 1e-3, 1e3, 1.0) for i in range(3)))


@dataclasses.dataclass
class Curved:
    """r(theta) = A exp(theta / 2) + bump sin(7 theta) - b: smooth, nonlinear and bumpy (so
    that steps get rejected and smoothed estimates depend on their directions). A candidate
    costs 1, a Jacobian 3."""

    a: np.ndarray
    b: np.ndarray
    bump: float = 0.3
    space: ParameterSpace = SPACE
    unit_seconds: float = 1.0
    experiments: tuple = (Identity(),)

    def _r(self, thetas):
        return np.exp(thetas / 2) @ self.a.T + self.bump * np.sin(7 * thetas).sum(-1, keepdims=True)

    def evaluate(self, thetas):
        thetas = np.atleast_2d(thetas)
        r = self._r(thetas) - self.b
        n = len(r)
        return Evaluation(r, [r[:, None]], [""] * n, float(n), n, float(n))

    def linearise(self, theta, window_s=None, mode="forward"):
        r = self._r(theta[None])[0] - self.b
        j = self.a * (0.5 * np.exp(theta / 2)) + 7 * self.bump * np.cos(7 * theta)[None, :]
        return Linearisation(r, j, j.T @ r, None, [r[None]], "", 3.0, 1, 3.0)

    def cost_units(self):
        return {"unit_of": [1.0], "factors": []}

    def list_widths(self):
        return {}  # no contact lists


@pytest.fixture
def curved():
    rng = np.random.default_rng(5)
    a = rng.standard_normal((10, 3))
    return Curved(a, a @ np.exp(np.array([0.3, -0.6, 0.9]) / 2) + 0.01 * rng.standard_normal(10))


def _fit_file(path, problem, resume=False):
    """A FitFile for ``problem`` at ``path`` (the optimiser state goes through HDF5)."""
    spec = types.SimpleNamespace(title="t", text="", space=problem.space)
    details = {"dt": {}, "dt_corner": {}, "inputs": {}, "weights_list_widths": {}}
    details["profile_width"] = None
    return fit.FitFile(path, spec, details, problem, resume=resume)


def _interrupted_then_resumed(make, problem, budget, k, path):
    """Records of a run stopped after iteration ``k`` (its state through the fit file) and
    resumed, with the theta it returns."""
    out = _fit_file(path, problem)
    records = []

    def stop_after_k(rec):
        out.append(rec, problem, 0.0)
        records.append(rec)
        if rec["iteration"] == k:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        make().run(problem, np.zeros(3), budget, stop_after_k)
    out.close()
    out = _fit_file(path, problem, resume=True)
    state = out.state()
    assert not fit._damage(out.file)
    out.close()
    theta = make().run(problem, np.zeros(3), budget, records.append, state)
    return records, theta


def _assert_same_records(resumed, full, keys):
    assert [r["iteration"] for r in resumed] == [r["iteration"] for r in full]
    for a, b in zip(resumed, full, strict=True):
        for key in keys:
            assert np.array_equal(a[key], b[key]), (a["iteration"], key, a[key], b[key])


@pytest.mark.parametrize("k", [0, 1, 3])
def test_a_resumed_cma_es_fit_is_bit_identical_to_an_uninterrupted_one(curved, tmp_path, k):
    def make():
        return optimizers.CMAES(sigma0=0.5, popsize=5, max_iterations=7)

    full = []
    theta = make().run(curved, np.zeros(3), 1e9, full.append)
    resumed, again = _interrupted_then_resumed(make, curved, 1e9, k, tmp_path / "cma.h5")
    assert np.array_equal(again, theta)
    _assert_same_records(resumed, full, ("theta", "loss", "mean", "sigma", "cost", "runs"))
    with h5py.File(tmp_path / "cma.h5") as f:
        assert f["state/candidates"].shape[0] == k and "pickle" not in f["state"]


def test_a_cma_es_state_that_does_not_replay_is_refused(curved):
    log = []
    optimizers.CMAES(sigma0=0.5, popsize=5, max_iterations=3).run(
        curved, np.zeros(3), 1e9, log.append
    )
    state = copy.deepcopy(log[-1]["state"])
    state["candidates"][1, 2, 0] += 1e-12  # one candidate altered by one part in 1e12
    with pytest.raises(optimizers.ReplayError, match="generation 2 differs from its replay"):
        optimizers.CMAES(sigma0=0.5, popsize=5).run(curved, np.zeros(3), 1e9, log.append, state)
    pickled = {"pickle": np.zeros(8, np.uint8), "cost": 5.0, "runs": 5}
    with pytest.raises(optimizers.ReplayError, match="which jdem never loads"):
        optimizers.CMAES(sigma0=0.5).run(curved, np.zeros(3), 1e9, log.append, pickled)


@pytest.mark.parametrize(
    "estimator, broyden",
    [
        (estimators.AutoDiff(), False),
        (estimators.Smoothed(0.1, 3, 1), False),
        (estimators.Smoothed(0.1, 3, 1), True),
    ],
    ids=["forward", "smoothed", "smoothed-broyden"],
)
def test_a_levenberg_marquardt_resume_under_a_binding_budget_ends_where_the_fit_ends(
    curved, tmp_path, estimator, broyden
):
    budget = 30.0

    def make():
        return optimizers.LevenbergMarquardt(
            estimator, xtol=1e-9, ftol=1e-12, max_iterations=50, broyden=broyden
        )

    full = []
    theta = make().run(curved, np.zeros(3), budget, full.append)
    assert full[-1]["cost"] >= budget and not full[-1]["state"]["converged"]  # it binds
    assert not all(r["accepted"] for r in full)  # a rejected step is among them
    for k in range(len(full)):
        resumed, again = _interrupted_then_resumed(make, curved, budget, k, tmp_path / f"{k}.h5")
        assert np.array_equal(again, theta), k
        _assert_same_records(resumed, full, ("theta", "loss", "lam", "cost", "runs", "accepted"))


@pytest.mark.parametrize(
    "make",
    [
        lambda: optimizers.CMAES(sigma0=0.5, popsize=5, max_iterations=4),
        lambda: optimizers.Adam(estimators.AutoDiff(), 0.3, max_iterations=6),
        lambda: optimizers.LevenbergMarquardt(estimators.AutoDiff(), max_iterations=4),
    ],
    ids=["cma-es", "adam", "levenberg-marquardt"],
)
def test_a_report_continues_from_the_theta_the_optimiser_returned(curved, make):
    log = []
    theta = make().run(curved, np.zeros(3), 1e9, log.append)
    history = {k: np.stack([np.asarray(r[k]) for r in log]) for k in log[-1] if k != "state"}
    assert np.array_equal(optimizers.fitted_theta(history), theta)


def test_a_wall_time_budget_stops_before_the_next_iteration(curved):
    log = []
    budget = optimizers.Budget(1e9, seconds=1e-9)
    optimizers.LevenbergMarquardt(estimators.AutoDiff()).run(
        curved, np.zeros(3), budget, log.append
    )
    assert [r["iteration"] for r in log] == [0]  # the start only
    assert budget.elapsed() > 0 and not budget.left(0.0)
    later = optimizers.Budget(1e9, seconds=100.0, spent_seconds=99.0)
    assert later.elapsed() >= 99.0 and later.left(0.0)


def test_a_tampered_fit_state_is_found(curved, tmp_path):
    path = tmp_path / "fit.h5"
    out = _fit_file(path, curved)
    optimizers.LevenbergMarquardt(estimators.AutoDiff(), max_iterations=2).run(
        curved, np.zeros(3), 1e9, lambda rec: out.append(rec, curved, 0.0)
    )
    out.close()
    with h5py.File(path, "a") as f:
        assert fit._damage(f) == ""
        f["state/theta"][...] = 0.0  # zeroed: a valid HDF5 write with a new checksum
        assert "does not match its sha256 digest" in fit._damage(f)
    with h5py.File(path, "a") as f:  # restored state, but a history that does not lead to it
        del f["state/theta"]
        f["state/theta"] = f["history/theta"][-1]
        assert fit._damage(f) == ""
        f["history/cost"][-1] = 0.0
        assert "state/cost does not match the last history row" in fit._damage(f)
    # bytes flipped on disk in a history chunk: its Fletcher-32 checksum fails
    with h5py.File(path, "r") as f:
        offset = f["history/loss"].id.get_chunk_info(0).byte_offset
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0xFF
    path.write_bytes(bytes(raw))
    with h5py.File(path, "r") as f:
        assert "history/loss cannot be read back" in fit._damage(f)


# --- set-up errors, before any compile ---------------------------------------------------------

COLUMN = {
    "precision": "float64",
    "duration": 0.03,
    "output_interval": 0.003,
    "domain": {"length": 0.12, "width": 0.0124, "height": 0.06},
    "water": {"eta_w": 300.0, "eta_g": 1.0, "s_E": 1e-3},
    "particles": [
        {
            "kind": "water",
            "diameter": 0.006,
            "count": 40,
            "region": {"min": [0.0, 0.0, 0.0], "max": [0.025, 0.0124, 0.04]},
            "packing": "fcc",
            "spacing": 1.0205,
            "seed": 1,
        }
    ],
}


@pytest.fixture(scope="module")
def column():
    return jdem.load_scene(COLUMN)


def _series(observable, times):
    times = np.asarray(times, float)
    return synth._blank(observable, times)


@pytest.mark.parametrize(
    "series, kw, message",
    [
        (
            {"cf": ("captured_fraction", [0.01, 0.02])},
            {},
            "series 'cf' measures 'captured_fraction', which scene",
        ),
        ({"front": ("water_front", [0.01, 0.02])}, {"horizon": 0.005}, "before every measured"),
        (
            {"front": ("water_front", [0.01, 0.02])},
            {"offsets": {"frnt": 0.003}},
            "offset.frnt: no such series",
        ),
        (
            {"front": ("water_front", [0.001, 0.002, 0.003])},
            {},
            "s apart, coarser than the 0.001 s spacing of series 'front'",
        ),
    ],
)
def test_an_experiment_the_scene_cannot_serve_is_refused_by_name(column, series, kw, message):
    made = {sid: _series(obs, times) for sid, (obs, times) in series.items()}
    with pytest.raises(FitError, match=re.escape(message)):
        Experiment("flume", [column], made, ParameterSpace(()), **kw)


def test_a_theta_of_the_wrong_length_is_named(column):
    space = ParameterSpace(
        (
            Coefficient("water.s_E", 1e-4, 1e-2, 1e-3),
            Coefficient("water.eta_w", 10.0, 1e3, 300.0),
            Coefficient("water.eta_g", 0.1, 10.0, 1.0),
        )
    )
    exp = Experiment("flume", [column], {"front": _series("water_front", [0.01])}, space)
    problem = Problem([exp], space)
    expected = (
        "theta has length 2, the fit space has 3 coefficients (water.s_E, water.eta_w, water.eta_g)"
    )
    with pytest.raises(ValueError, match=re.escape(expected)):
        problem.evaluate(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=re.escape(expected)):
        problem.linearise(np.zeros(2))


def test_a_start_point_that_blows_up_is_refused_before_the_fit(column, monkeypatch):
    space = ParameterSpace((Coefficient("water.s_E", 1e-4, 1e-2, 1e-3),))
    exp = Experiment("flume", [column], {"front": _series("water_front", [0.01])}, space)
    problem = Problem([exp], space)
    blown = Evaluation(np.zeros((1, 1)), [], ["flume: member 0 stopped at step 9"], 0.1, 1, 1)
    monkeypatch.setattr(problem, "evaluate", lambda thetas: blown)
    with pytest.raises(FitError, match=r"the start point \{'water.s_E': 0.001.*\} fails: flume"):
        problem.measure_unit(space.theta0)


def test_synth_refuses_a_misspelled_observable_and_negative_noise(column):
    with pytest.raises(jdem.DataError, match="'water_frnt': unknown \\(did you mean 'water_f"):
        synth.template(column, ["water_frnt"], 0.003)
    with pytest.raises(jdem.DataError, match="which scene .* cannot produce"):
        synth.template(column, ["outflow_volume"], 0.003)
    with pytest.raises(jdem.DataError, match="every = 0.001 s: finer than the scene's output"):
        synth.template(column, ["water_front"], 0.001)
    series = synth.template(column, ["water_front"], 0.003)
    with pytest.raises(jdem.DataError, match="noise = -1: a relative measurement error, >= 0"):
        synth.synthesize(COLUMN, {}, series, noise=-1)


@pytest.mark.parametrize("make", [lambda s: jdem.compiled_rollout(s, 1), jdem.compiled_step])
def test_a_rollout_of_a_scene_refuses_a_dt_above_its_stable_limit(column, make):
    too_long = dataclasses.replace(column.params, dt=np.asarray(1.0, column.params.dt.dtype))
    limit = f"above the stable limit {column.limit.dt:.4g} s of the {column.limit.term} contact"
    with pytest.raises(jdem.ParamsError, match=re.escape(f"params.dt = 1.0: {limit}")):
        make(column)(column.state, too_long)


# --- what jdem reads is never executed ----------------------------------------------------------


def test_jdem_never_unpickles_or_evaluates_file_data():
    """No pickle, eval or exec in the package, and every np.load refuses pickles."""
    banned = re.compile(r"\bimport pickle\b|\bpickle\.|\bcloudpickle\b|(?<![\w.])(eval|exec)\(")
    for path in sorted((ROOT / "jdem").rglob("*.py")):
        text = path.read_text()
        assert not banned.search(text), f"{path}: {banned.search(text).group(0)}"
        for call in re.findall(r"np\.load\([^)]*\)", text):
            assert "allow_pickle=False" in call, f"{path}: {call}"
    for path in sorted((ROOT / "calibration").rglob("*.py")):
        for call in re.findall(r"np\.load\([^)]*\)", path.read_text()):
            assert "allow_pickle=False" in call, f"{path}: {call}"


def test_no_shipped_fit_file_holds_a_pickle():
    shipped = (p for p in (ROOT / "calibration").rglob("*.h5") if "cache" not in p.parts)
    files = sorted(shipped)  # not a study's own cache (ignored by git, maybe being written)
    assert files
    for path in files:
        names = []
        with h5py.File(path, "r") as f:
            f.visit(names.append)
            if f.attrs.get("format") == fit.FORMAT:
                assert fit._damage(f) == "", path  # checksums and state digest hold
                assert "inputs" in f.attrs, path
        assert not [n for n in names if "pickle" in n.lower()], path


# --- the fit figure ----------------------------------------------------------------------------


def test_the_fit_figure_labels_its_axes_and_leaves_out_an_all_zero_series():
    x = np.linspace(0.01, 0.1, 5)
    profile = {
        "coordinate": x,
        "measured": x,
        "sigma": 0.01 + 0 * x,
        "fitted": x,
        "band_low": x,
        "band_high": x,
        "start": x,
        "start_band_low": x,
        "start_band_high": x,
        "observable": "water_front",
        "units": "m",
        "coordinate_units": "s",
    }
    zero = {**profile, "measured": 0 * x, "observable": "captured_fraction", "units": "1"}
    history = {"cost": np.arange(3.0), "loss": np.ones(3), "values": np.ones((3, 3))}
    fig = draw(
        {"e/front": profile, "e/captured": zero},
        history,
        SPACE,
        intervals={"water.c0": (0.5, 2.0)},
    )
    drawn = [ax for ax in fig.axes if ax.axison]
    assert [ax.get_title() for ax in drawn] == ["e/front", "loss at the logged point"] + list(
        SPACE.names
    )
    assert drawn[0].get_xlabel() == "t [s]" and drawn[0].get_ylabel() == "water_front [m]"
    assert all(ax.get_xlabel() and ax.get_ylabel() for ax in drawn)
    c0 = drawn[2]
    assert {1e-3, 1e3} <= {line.get_ydata()[0] for line in c0.lines}  # the bounds
    assert not any(ax.get_legend() for ax in drawn) and fig.legends  # one legend, outside
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "95 % interval" in labels and "bounds" in labels and "measured ± σ" in labels


# --- the fit-file parser under random input ----------------------------------------------------

VALID = tomllib.loads(
    """
title = "t"
[parameters]
"water.eta_w" = { lower = 1.0, upper = 1e4, start = 1e3 }
"water.s_E" = { lower = 1e-4, upper = 1e-2, start = 1e-3, transform = "log" }
[method]
optimizer = "cma-es"
popsize = 4
members = 2
budget = 10
uncertainty = "ensemble"
[[experiments]]
name = "a"
scene = "dam_break_ko"
data = "x.h5"
horizon = 0.1
set = { duration = 0.1 }
scale = { L = 0.065 }
offset = { water_front = 0.003 }
"""
)

garbage = st.recursive(
    st.one_of(
        st.sampled_from([math.nan, math.inf, -1, 0, 1, 1e300, True, "", "cma-es", [], {}]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(min_value=-(2**63), max_value=2**63 - 1),
        st.text(max_size=5),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=4), inner, max_size=3)
    ),
    max_leaves=5,
)


def _paths(node, prefix=()):
    items = node.items() if isinstance(node, dict) else enumerate(node)
    out = []
    for key, value in items:
        out.append(prefix + (key,))
        if isinstance(value, dict | list):
            out += _paths(value, prefix + (key,))
    return out


@st.composite
def mutated_fit(draw):
    raw, touched = copy.deepcopy(VALID), []
    for _ in range(draw(st.integers(1, 2))):
        paths = _paths(raw)
        path = draw(st.sampled_from(paths))
        parent = raw
        for key in path[:-1]:
            parent = parent[key]
        if draw(st.booleans()):
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(garbage)
        touched.append(path)
    return raw, touched


def _words(path) -> set:
    return {str(k) for k in path if not isinstance(k, int)}


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(mutated_fit())
def test_a_mutated_fit_specification_parses_or_raises_a_value_error_naming_the_key(case):
    raw, touched = case
    try:
        text = dumps_toml(raw)
    except (TypeError, ValueError):  # not representable as TOML text
        return
    try:
        parse_fit(text)
    except ValueError as err:  # FitError, SceneError, SpaceError
        message = str(err)
        assert message
        named = [w for path in touched for w in _words(path)]
        assert "not valid TOML" in message or any(w in message for w in named), message
