"""Child process of tests/test_members.py, with three CPU devices (JDEM_CPU_DEVICES=3):
jdem.members.over_members on toy functions and on the float64 seed step, written to an .npz."""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jdem import checked
from jdem.calibrate.experiment import member_scenes
from jdem.integrate import ENSEMBLE_AXIS, make_step, prime_at_start
from jdem.members import over_members
from jdem.precision import set_precision

sys.path.insert(0, str(Path(__file__).parents[1]))  # tests/: the helpers package
from helpers.squeezed import squeezed  # noqa: E402

STEPS = 30
X = np.array([3.0, -1.0, 4.0, 1.5, -9.0])


def toys() -> dict:
    """Five members on the three devices (two per device, the last one padded)."""
    x, c = jnp.asarray(X), jnp.asarray(2.0)

    def shifted(x, c):
        return c * x + jax.lax.pmax(x, "m")

    def square(x, c):
        return c * x * x

    spread = over_members(shifted, (0, None), "m")
    grad = jax.grad(lambda c: jnp.sum(over_members(square, (0, None), "m")(x, c)))(c)
    return {
        "devices": np.asarray(len(jax.devices())),
        "shifted": np.asarray(jax.jit(spread)(x, c)),
        "shifted_one_device": np.asarray(
            over_members(shifted, (0, None), "m", jax.devices()[:1])(x, c)
        ),
        "grad": np.asarray(jax.jit(lambda c: grad)(c)),
        "jacfwd": np.asarray(jax.jacfwd(lambda c: over_members(square, (0, None), "m")(x, c))(c)),
    }


def seed() -> dict:
    """Three packings of the float64 seed, squeezed into contact (helpers/squeezed.py), stepped
    STEPS times: spread over two devices (two members on the first, one and a padded copy on
    the second) and each alone; the gradient of the members' summed positions in the water
    and contact coefficients, both ways."""
    set_precision("float64")
    scenes = member_scenes("sabo_dam_seed", {"precision": "float64"}, 3)
    system, params = scenes[0].system, scenes[0].params
    batch = checked.stack([squeezed(sc, k) for k, sc in enumerate(scenes)], system)
    member = [jax.tree_util.tree_map(lambda a, k=k: a[k], batch) for k in range(3)]

    def run(axis_name):
        step = make_step(system, axis_name)

        def go(state, coeffs):
            p = params.replace(water=coeffs[0], contact=coeffs[1])
            s = prime_at_start(state, p, system)
            return jax.lax.scan(lambda s, _: (step(s, p), None), s, None, length=STEPS)[0]

        return go

    spread = over_members(run(ENSEMBLE_AXIS), (0, None), ENSEMBLE_AXIS, jax.devices()[:2])
    alone = run(None)

    def summed(fn):
        """grad of the summed final positions, with the final state: one program each way."""

        def loss(coeffs, state):
            final = fn(state, coeffs)
            return jnp.sum(final.position), final

        return jax.jit(jax.grad(loss, has_aux=True))

    def flat(tree):
        return np.concatenate([np.ravel(g) for g in jax.tree_util.tree_leaves(tree)])

    coeffs = (params.water, params.contact)
    g_spread, final = summed(spread)(coeffs, batch)
    out = {"n_members": np.asarray(3), "grad_spread": flat(g_spread), "grad_alone": 0.0}
    alone_grad = summed(alone)
    for k in range(3):
        g_one, one = alone_grad(coeffs, member[k])
        out["grad_alone"] = out["grad_alone"] + flat(g_one)
        for name in ("position", "velocity", "force"):
            out[f"spread_{name}_{k}"] = np.asarray(getattr(final, name)[k])
            out[f"alone_{name}_{k}"] = np.asarray(getattr(one, name))
    return out


if __name__ == "__main__":
    np.savez(sys.argv[1], **toys(), **seed())
