"""jdem.bench.ensemble's gains and table, on hand-made timings (no worker is started)."""

from jdem.bench import ensemble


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
