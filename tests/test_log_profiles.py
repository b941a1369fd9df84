"""The driftwood's capture profiles (jdem/observe.py) on hand-placed logs whose answers are
known by hand: the captured count and volume fraction, the alignment of the logs at the dam,
the smooth forms' sharp limit and gradients, the runner's stored profiles, and a scene without
logs that gets none of them."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jdem
from jdem import observe, rigid
from jdem.data.format import OBSERVABLES

DAM = 0.5  # the dam line x [m]
D = 0.004  # log diameter [m]
LENGTHS = (0.02, 0.02, 0.04, 0.04)  # the two blocks' logs [m]
LOG_NAMES = ("captured_logs", "captured_log_fraction", "log_alignment")


def _scene(logs=True, **top):
    """One gravel sphere and (with ``logs``) two logs 20 mm and two 40 mm long; dam line 0.5 m."""
    block = {"count": 2, "diameter": D, "region": {"min": [0.0, 0.0, 0.0], "max": [0.3, 0.2, 0.2]}}
    d = {
        "duration": 0.002,
        "domain": {"length": 1.0, "width": 0.2, "height": 0.2, "walls": ["bed"]},
        "particles": [
            {
                "kind": "gravel",
                "diameter": 0.006,
                "count": 1,
                "region": {"min": [0.9, 0.0, 0.0], "max": [0.906, 0.006, 0.006]},
            }
        ],
        "logs": [{**block, "length": 0.02}, {**block, "length": 0.04, "seed": 1}] if logs else [],
        "contact": {"gravel-gravel": {"kn": 1e4, "zeta_n": 0.3, "mu": 0.5}},
        "observe": {"dam_x": DAM},
    }
    d.update(top)
    return jdem.load_scene(d)


SCENE = _scene()


def _quaternion(phi):
    """A log lying in the x-y plane at angle ``phi`` [rad] to the flow x: e3 turned onto x
    (about y), then about z."""
    along_x = rigid.quat_from_axis_angle(jnp.asarray([0.0, 1.0, 0.0]), math.pi / 2)
    return rigid.quat_multiply(
        rigid.quat_from_axis_angle(jnp.asarray([0.0, 0.0, 1.0]), phi), along_x
    )


def _poses(x, phi, shift=0.0, turn=0.0):
    """Centres (4, 3) at x (+ ``shift``) and orientations (4, 4) at angles phi (+ ``turn``)."""
    x = jnp.asarray(x, jnp.float32) + shift
    position = jnp.stack([x, jnp.full_like(x, 0.1), jnp.full_like(x, 0.01)], 1)
    return position, jax.vmap(_quaternion)(jnp.asarray(phi, jnp.float32) + turn)


def _frame(x, phi, shift=0.0, turn=0.0):
    """A frame as the runner stores it (the logs' datasets beside the particles')."""
    position, orientation = _poses(x, phi, shift, turn)
    return {
        "position": SCENE.state.position,
        "log_position": position,
        "log_orientation": orientation,
    }


class _Frame:
    def __init__(self, arrays):
        self.__dict__.update(arrays)


def _profiles(frame, width=None, names=LOG_NAMES):
    return observe.make_profiles_fn(SCENE, width, names)(_Frame(frame))


DEG = math.pi / 180
# log 0 (20 mm) 10 mm upstream of the dam, end-on: at the dam; log 1 (20 mm) 50 mm upstream,
# across: captured, but more than its length from the dam; log 2 (40 mm) 30 mm upstream at
# 45 degrees: at the dam; log 3 (40 mm) downstream, end-on
MIXED = ([0.49, 0.45, 0.47, 0.55], [0.0, 90 * DEG, 45 * DEG, 0.0])
MIXED_ANSWER = {
    "captured_logs": 3.0,
    "captured_log_fraction": (0.02 + 0.02 + 0.04) / 0.12,  # same diameter: volume ~ length
    "log_alignment": (1.0 + math.cos(45 * DEG)) / 2,  # the mean over logs 0 and 2
}


def test_the_log_lengths_and_volumes_come_from_the_chains():
    np.testing.assert_allclose(observe.log_lengths(SCENE.state.logs), LENGTHS, rtol=1e-6)
    volumes = np.pi * (D / 2) ** 2 * np.asarray(LENGTHS)
    np.testing.assert_allclose(observe.log_volumes(SCENE.state.logs), volumes, rtol=1e-6)


def test_the_log_profiles_match_the_hand_answers():
    out = _profiles(_frame(*MIXED))
    for name, expected in MIXED_ANSWER.items():
        assert float(out[name]) == pytest.approx(expected, rel=1e-6), name


@pytest.mark.parametrize("phi, expected", [(0.0, 1.0), (90.0, 0.0), (45.0, math.cos(45 * DEG))])
def test_alignment_is_one_end_on_zero_across_and_cos_45_between(phi, expected):
    """Every log 10 mm upstream of the dam line (within its length) at angle phi to the flow."""
    out = _profiles(_frame([0.49] * 4, [phi * DEG] * 4))
    assert float(out["log_alignment"]) == pytest.approx(expected, abs=1e-6)
    assert float(out["captured_logs"]) == 4.0


def test_no_log_at_the_dam_gives_zero_alignment_with_finite_gradients():
    far = ([0.6, 0.65, 0.7, 0.3], [0.0] * 4)  # three downstream, one 0.2 m upstream
    for width in (None, 5e-3):
        fn = observe.make_profiles_fn(SCENE, width, ["log_alignment"])

        def alignment(s, fn=fn):
            return fn(_Frame(_frame(*far, shift=s)))["log_alignment"]

        assert float(alignment(0.0)) == pytest.approx(0.0, abs=1e-6)
        assert np.isfinite(float(jax.grad(alignment)(jnp.float32(0.0))))


def test_the_smooth_forms_reach_the_exact_ones_as_the_width_shrinks():
    """Log 0 moved to 0.5 mm upstream of the dam line: a sigmoid of width w errs by at most
    exp(-0.5 mm / w) per log, 7e-3 at w = 0.1 mm, below round-off at 0.02 mm."""
    x, phi = MIXED
    frame = _frame([DAM - 5e-4, *x[1:]], phi)
    exact = _profiles(frame)
    errors = {}
    for width in (1e-4, 2e-5):
        smooth = _profiles(frame, width)
        errors[width] = {n: abs(float(smooth[n]) - float(exact[n])) for n in LOG_NAMES}
        for name in LOG_NAMES:
            assert errors[width][name] <= 4 * math.exp(-5e-4 / width) + 1e-6, (width, name)
    assert all(errors[1e-4][n] > 1e-4 for n in LOG_NAMES)  # the smoothing is there ...
    assert all(errors[2e-5][n] < 1e-6 for n in LOG_NAMES)  # ... and vanishes


@pytest.mark.parametrize(
    "name, shift, turn",
    [
        ("captured_logs", 5e-4, None),  # log 0 crossing the dam line
        ("captured_log_fraction", 5e-4, None),
        ("log_alignment", 5e-4, None),  # log 0 leaving the dam: the mean moves to log 2's cos
        ("log_alignment", None, 0.1),  # every log turned: d mean|cos| / d angle
    ],
)
def test_the_smooth_forms_have_the_gradients_of_their_values(name, shift, turn):
    """jax.grad of the smooth profile (width 5 mm) against central differences, non-zero."""
    fn = observe.make_profiles_fn(SCENE, 5e-3, [name])
    x, phi = MIXED
    x = [DAM - 5e-4, *x[1:]]

    def value(a):
        moved = {"shift": a} if turn is None else {"turn": a}
        return fn(_Frame(_frame(x, phi, **moved)))[name]

    at = shift if turn is None else turn
    h = 2e-4 if turn is None else 1e-3
    g = float(jax.grad(value)(jnp.float32(at)))
    fd = (float(value(jnp.float32(at + h))) - float(value(jnp.float32(at - h)))) / (2 * h)
    assert g != 0.0 and g == pytest.approx(fd, rel=0.02)


def test_a_state_and_a_stored_frame_give_the_same_profiles():
    """The calibration's record path (a State, its ``logs``) and the runner's (the frames'
    log datasets, mapped over frames) agree."""
    position, orientation = _poses(*MIXED)
    state = SCENE.state.replace(
        logs=SCENE.state.logs.replace(position=position, orientation=orientation)
    )
    from_state = observe.make_profiles_fn(SCENE, None, LOG_NAMES)(state)
    frames = {k: np.asarray(v)[None] for k, v in _frame(*MIXED).items()}
    frames["time"] = np.zeros(1)
    stored, units = observe.profiles(SCENE, frames)
    for name in LOG_NAMES:
        assert units[name] == "1" == OBSERVABLES[name].units
        assert stored[name][0] == pytest.approx(float(from_state[name]), rel=1e-6)
        assert float(from_state[name]) == pytest.approx(MIXED_ANSWER[name], rel=1e-6)


def test_the_run_file_stores_the_log_profiles(tmp_path):
    import h5py

    scene = _scene(output_stride=50)
    _, final = jdem.run(scene, str(tmp_path / "run.h5"), progress=False)
    last = observe.make_profiles_fn(scene)(final)
    with h5py.File(tmp_path / "run.h5", "r") as f:
        for name in LOG_NAMES:
            assert f[f"profiles/{name}"].attrs["units"] == "1"
            assert f[f"profiles/{name}"][-1] == pytest.approx(float(last[name]), rel=1e-6)


def test_a_scene_without_logs_gets_no_log_profiles():
    plain = _scene(logs=False)
    names = observe.available_profiles(plain)
    assert not set(names) & set(LOG_NAMES)
    # its profiles read no log datasets: a frame without any gives them all
    out = observe.make_profiles_fn(plain)(_Frame({"position": plain.state.position}))
    assert set(out) == set(names)
    with pytest.raises(ValueError, match="do not exist"):
        observe.make_profiles_fn(plain, names=["captured_logs"])
    # nor does a scene with logs and no dam line
    assert not set(observe.available_profiles(_scene(observe={}))) & set(LOG_NAMES)
    # and jdem synth refuses to measure one there, saying what the log profiles need
    from jdem.calibrate import synth
    from jdem.data import DataError

    with pytest.raises(DataError, match="cannot produce.*the log profiles logs and a dam line"):
        synth.template(plain, ["captured_logs"], 0.001)


def test_jdem_data_import_reads_the_log_observables(tmp_path, capsys):
    """A lab's log counts and volume fractions (in %) imported with ``jdem data import``:
    stored dimensionless, the percentage converted; a length unit is refused by name."""
    from jdem import cli
    from jdem.data import read_measured

    path = tmp_path / "logs.csv"
    path.write_text(
        "# overhead video of the dam, run 1\nt,n,share,cos\n0.5,12,100,0.2\n1.0,7,55,0.6\n"
    )
    out = tmp_path / "logs.h5"
    shared = ["data", "import", str(path), "-o", str(out), "--source", "flume B"]
    shared += ["--coordinate-column", "t", "--coordinate-units", "s", "--sigma", "0.5"]
    series = [
        ("count", "captured_logs", "n", "1"),
        ("share", "captured_log_fraction", "share", "%"),
        ("alignment", "log_alignment", "cos", "1"),
    ]
    args = [
        arg
        for sid, obs, col, units in series
        for arg in ("--id", sid, "--observable", obs, "--value-column", col, "--units", units)
    ]
    assert cli.main([*shared, *args]) == 0
    data = read_measured(out)
    np.testing.assert_allclose(data.series["count"].value, [12, 7])
    np.testing.assert_allclose(data.series["share"].value, [1.0, 0.55])
    np.testing.assert_allclose(data.series["share"].sigma, [0.005, 0.005])
    assert {s.units for s in data.series.values()} == {"1"}
    refused = [*shared, "--force", "--id", "n", "--observable", "captured_logs"]
    assert cli.main([*refused, "--value-column", "n", "--units", "mm"]) != 0
    assert "units = 'mm': this column is in '1'" in capsys.readouterr().err
