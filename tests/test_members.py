"""jdem.members: ensemble members spread over devices, each device's share one vmapped batch.

The spread cases run in a process of their own with three CPU devices
(tests/helpers/members_child.py: the device count is fixed when JAX's CPU backend starts). Toy
functions check which members share a reduction and that padded copies add nothing to a
derivative; the float64 seed, squeezed into sliding contact, checks that a member spread over
devices steps exactly as it does alone, and that reverse mode sums the members' gradients.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jdem import members

CHILD = Path(__file__).parent / "helpers" / "members_child.py"
X = np.array([3.0, -1.0, 4.0, 1.5, -9.0])  # as in the worker


@pytest.mark.parametrize(
    "k, devices, expected",
    [
        (8, 8, (8, 1)),
        (16, 8, (8, 2)),
        (5, 3, (3, 2)),
        (3, 2, (2, 2)),
        (4, 3, (2, 2)),
        (1, 8, (1, 1)),
    ],
)
def test_layout_is_the_fewest_members_per_device_on_the_fewest_devices(k, devices, expected):
    assert members.layout(k, devices) == expected


def test_bad_device_counts_are_named():
    with pytest.raises(ValueError, match="k = 0 members"):
        members.layout(0, 2)
    with pytest.raises(ValueError, match="n = 0"):
        members.use_cpu_devices(0)


def test_the_device_count_after_the_backend_started_is_refused():
    import jax

    jax.numpy.zeros(1).block_until_ready()  # the backend exists
    with pytest.raises(RuntimeError, match="already exists with 1 devices"):
        members.use_cpu_devices(5)


def test_an_environment_value_too_late_for_the_backend_is_a_warning(monkeypatch):
    import jax

    jax.numpy.zeros(1).block_until_ready()  # as when jax computed before `import jdem`
    monkeypatch.setenv(members.ENV, "4")
    with pytest.warns(UserWarning, match="JDEM_CPU_DEVICES = 4 not applied"):
        members.use_environment()
    assert len(jax.devices()) == 1


@pytest.mark.parametrize("value, message", [("four", "whole number"), ("0", "at least 1")])
def test_a_malformed_environment_value_is_named(monkeypatch, value, message):
    monkeypatch.setenv(members.ENV, value)
    with pytest.raises(ValueError, match=f"JDEM_CPU_DEVICES = '{value}': .*{message}"):
        members.use_environment()


@pytest.fixture(scope="module")
def spread(tmp_path_factory):
    out = tmp_path_factory.mktemp("members") / "spread.npz"
    env = {**os.environ, members.ENV: "3"}
    proc = subprocess.run(
        [sys.executable, str(CHILD), str(out)], capture_output=True, text=True, env=env
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dict(np.load(out))


def test_which_members_share_a_reduction_and_the_padding_is_dropped(spread):
    """Five members on three CPU devices: (0, 1), (2, 3), (4 and its padded copy), each
    device's members one after the other, so pmax over the member axis is each member's own:
    c x + x. On one device the five are one batch: c x + the largest x."""
    assert int(spread["devices"]) == 3
    c = 2.0
    np.testing.assert_array_equal(spread["shifted"], c * X + X)
    np.testing.assert_array_equal(spread["shifted_one_device"], c * X + X.max())


def test_derivatives_through_spread_members_count_each_member_once(spread):
    """d/dc sum_k c x_k^2 = sum_k x_k^2 over the five members (the padded copy of x_4 = -9
    would add 81), in reverse mode (replicated c: a sum over devices) and forward mode."""
    assert float(spread["grad"]) == pytest.approx(np.sum(X * X), rel=1e-15)
    np.testing.assert_array_equal(spread["jacfwd"], X * X)


def test_seed_members_spread_over_devices_step_as_they_do_alone(spread):
    """Float64, 30 steps of three packings in sliding contact, two devices: positions,
    velocities and forces equal each member's run alone to 1e-12 of the array's scale (the
    same expressions; a member mapped to another's data would differ by O(1))."""
    for k in range(int(spread["n_members"])):
        for name in ("position", "velocity", "force"):
            a, b = spread[f"spread_{name}_{k}"], spread[f"alone_{name}_{k}"]
            scale = np.abs(b).max()
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * scale, err_msg=f"{name} {k}")
    assert not np.array_equal(spread["alone_position_0"], spread["alone_position_1"])


def test_reverse_mode_over_spread_members_sums_their_gradients(spread):
    """The gradient of the members' summed positions in the water and contact coefficients
    equals the sum of the three members' gradients alone, to 1e-12 of the largest entry (a
    device's share left out of the sum, or the padded copy counted, changes it by a third)."""
    ref = spread["grad_alone"]
    scale = np.abs(ref).max()
    assert np.count_nonzero(ref) >= 8  # contact and water coefficients act in these steps
    np.testing.assert_allclose(spread["grad_spread"], ref, rtol=0, atol=1e-12 * scale)
