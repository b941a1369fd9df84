"""The benchmark scripts' pure parts (benchmarks/): the ensemble's gains and table on hand-made
timings, the cases the options build, and the options' refusals. No worker is started."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import accuracy  # noqa: E402
import common  # noqa: E402
import ensemble  # noqa: E402
import gradient  # noqa: E402
import speed  # noqa: E402


def _program(wall_s, cpu_s, members, n=570, steps=1000):
    return {
        "calls": [{"wall_s": wall_s, "cpu_s": cpu_s, "loadavg": 1.0}],
        "median_wall_s": wall_s,
        "median_cpu_s": cpu_s,
        "per_member_particle_steps_per_s": members * n * steps / wall_s,
        "per_member_us_per_step": 1e6 * wall_s / steps / members,
    }


def test_gains_and_cpu_columns_are_the_hand_values():
    """8 members in 0.4 s of wall and 0.8 s of CPU (50 and 100 µs per member-step); member 0
    alone 0.15 s here and 0.1 s (150 µs of CPU) in a one-device process: gain 0.1 / 0.05 = 2
    against the faster run alone, 0.15 / 0.05 = 3 in the same process."""
    alone = {"single": _program(0.1, 0.15, 1), "steps": 1000}
    result = {
        "scene": "seed",
        "n": 570,
        "precision": "float32",
        "members": 8,
        "devices": 8,
        "steps": 1000,
        "spread": _program(0.4, 0.8, 8),
        "one_device": _program(1.2, 1.6, 8),
        "single": _program(0.15, 0.2, 1),
        "single_alone": [alone, {"single": _program(0.12, 0.18, 1), "steps": 1000}],
        "rebuilds_per_1000_steps": {"single": 20.0, "spread": 21.0, "one_device": 25.0},
    }
    result["gains"] = ensemble.gains(result, result["single_alone"])
    assert abs(result["gains"]["spread"]["single_alone"] - 2.0) < 1e-12
    assert abs(result["gains"]["spread"]["same_process"] - 3.0) < 1e-12
    assert abs(result["gains"]["one_device"]["single_alone"] - 2.0 / 3.0) < 1e-12
    row = ensemble.table([result]).splitlines()[-1].split()
    # µs per member-step: alone (one-device process) | here, spread, one device; the gains;
    # CPU µs per member-step: spread | alone
    assert row[7:12] == ["100.0", "|", "150.0", "50.0", "150.0"]
    assert row[12:15] == ["2.00", "3.00", "0.67"]
    assert row[15:18] == ["100.0", "|", "150.0"]


def test_min_capacity_sets_the_list_allocation():
    """``speed.py --min-capacity 4`` reaches the scene: pair rows 1.5 x the fullest row
    (at least 4 slots) and a flat list of 1.5 x the listed pairs, at least 1 per row
    (min_capacity / 4), where the default's floor is 3 per row."""
    args = speed.parser().parse_args(
        ["--scenes", "gravel", "--sizes", "570", "--precisions", "float32", "--min-capacity", "4"]
    )
    (case,) = common.cases_from(args)
    scene, _ = common.build(case)
    system, lists = scene.system, scene.state.nbrs
    assert system.min_capacity == 4
    gg = lists["gg"]
    ng = system.n_gravel
    listed = int(np.sum(np.asarray(gg.idx) < ng))
    fullest = int(np.max(np.sum(np.asarray(gg.idx) < ng, axis=1)))
    assert gg.idx.shape == (ng, max(int(np.ceil(1.5 * fullest)), 4))
    assert gg.pairs.shape[1] == max(int(np.ceil(1.5 * listed)), ng)
    default = common.build({**case, "min_capacity": None})[0].state.nbrs["gg"]
    assert default.pairs.shape[1] == max(int(np.ceil(1.5 * listed)), 3 * ng)


@pytest.mark.parametrize(
    "main, argv",
    [
        (ensemble.main, ["--members", "0"]),
        (ensemble.main, ["--members", "4", "--devices", "-1"]),
        (speed.main, ["--sizes", "570,0"]),
        (gradient.main, ["--frames", "0"]),
        (accuracy.main, ["--duration", "0"]),
    ],
)
def test_counts_and_durations_not_above_zero_are_refused_before_any_work(main, argv, capsys):
    """The command line names the option and the value (argparse's exit status 2)."""
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    value = argv[-1].split(",")[-1]
    assert f"argument {argv[-2]}: {value}: must be > 0" in capsys.readouterr().err


def test_speed_files_drop_the_logs_of_a_no_logs_variant_and_refuse_other_variants():
    with_logs = speed.scene_file("sabo_dam_driftwood")
    without = speed.scene_file("sabo_dam_driftwood:no-logs")
    assert with_logs["logs"] and "logs" not in without
    assert {k: v for k, v in with_logs.items() if k != "logs"} == without
    with pytest.raises(SystemExit, match="the only variant is NAME:no-logs"):
        speed.scene_file("sabo_dam_driftwood:no-water")


def test_speed_files_table_gives_each_scenes_cost_and_ratio():
    runs = [
        {"scene": "a", "n_gravel": 1, "n_water": 2, "n_logs": 3, "dt": 1e-5, "warm_sim_s": 0.3,
         "us_per_step": 300.0, "us_per_step_median": 310.0, "ratio": 1.0},
        {"scene": "b", "n_gravel": 1, "n_water": 2, "n_logs": 0, "dt": 1e-5, "warm_sim_s": 0.3,
         "us_per_step": 150.0, "us_per_step_median": 160.0, "ratio": 0.5},
    ]  # fmt: skip
    lines = speed.files_table({"runs": runs}).splitlines()
    assert lines[2].split()[-3:] == ["300", "310", "1.00"]
    assert lines[3].split()[-3:] == ["150", "160", "0.50"]
