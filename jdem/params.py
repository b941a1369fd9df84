"""Calibratable coefficients and material constants, as JAX pytrees.

Everything a user may differentiate or sweep lives here as an array leaf, so
``jax.grad``/``jax.jvp``/``jax.vmap`` act on it without recompiling. What changes
the compiled code (which laws exist, counts, capacities) lives in
:class:`jdem.system.System` instead.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from jdem.pytree import pytree_dataclass

WATER_BULK_MODULUS = 2.25e9
"""E_w of docs/MODEL.md eq 4 at s_E = 1 [Pa]."""


@pytree_dataclass
class ContactParams:
    """Gravel contact coefficients for one pair of material kinds (docs/MODEL.md §6).

    Attributes:
      kn: normal spring stiffness [N/m] (linear law).
      kt: tangential spring stiffness [N/m] (linear law).
      zeta_n: normal damping ratio [-], c_n = 2 zeta_n sqrt(m* k_n).
      zeta_t: tangential damping ratio [-], c_t = 2 zeta_t sqrt(m* k_t).
      mu: Coulomb friction coefficient [-].
      mu_roll: rolling-resistance coefficient [-] (used only when the scene enables it).
      youngs: Young's modulus E [Pa] (Hertz-Mindlin law only).
      poisson: Poisson's ratio nu [-] (Hertz-Mindlin law only).
    """

    kn: jax.Array
    kt: jax.Array
    zeta_n: jax.Array
    zeta_t: jax.Array
    mu: jax.Array
    mu_roll: jax.Array
    youngs: jax.Array
    poisson: jax.Array


@pytree_dataclass
class WaterParams:
    """Water-particle coefficients (docs/MODEL.md §3-5).

    Attributes:
      eta_w: water-water normal damping coefficient eta_w [N s/m^3].
      eta_g: water-gravel drag coefficient eta_g [-].
      s_E: E_w scale [-]; the pressure modulus is s_E * 2.25e9 Pa.
      rho_w: water density [kg/m^3] (drag law, eq 7).
    """

    eta_w: jax.Array
    eta_g: jax.Array
    s_E: jax.Array
    rho_w: jax.Array

    @property
    def modulus(self) -> jax.Array:
        """s_E * E_w [Pa]."""
        return self.s_E * WATER_BULK_MODULUS


@pytree_dataclass
class Params:
    """All traced parameters of a run.

    Attributes:
      dt: time step [s].
      gravity: gravitational acceleration in the flume frame, shape (3,) [m/s^2].
      contact: ContactParams per pair name ("gravel-gravel", "gravel-wall", "gravel-pillar").
      water: WaterParams, or None for a scene without water.
    """

    dt: jax.Array
    gravity: jax.Array
    contact: dict
    water: WaterParams | None

    def replace(self, **changes) -> Params:
        return dataclasses.replace(self, **changes)


def as_arrays(tree, dtype):
    """Cast every leaf of a parameter pytree to a JAX array of ``dtype``."""
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), tree)


def to_dict(params: Params) -> dict:
    """Plain-float view of ``params`` for HDF5 attributes and reports."""

    def leaf(x):
        x = jnp.asarray(x)
        return x.tolist()

    out = {"dt": leaf(params.dt), "gravity": leaf(params.gravity), "contact": {}}
    for name, cp in params.contact.items():
        out["contact"][name] = {k: leaf(v) for k, v in dataclasses.asdict(cp).items()}
    if params.water is not None:
        out["water"] = {k: leaf(v) for k, v in dataclasses.asdict(params.water).items()}
    return out


class ParamPathError(ValueError):
    """A dotted parameter name that is not a coefficient of the scene."""


ALIASES = {"rolling_friction": "mu_roll"}
"""Scene-file key -> Params field, where the two differ (``contact.PAIR.rolling_friction``)."""

SCENE_KEYS = {field: key for key, field in ALIASES.items()}
"""Params field -> scene-file key."""


def leaf_paths(params: Params) -> list[str]:
    """Dotted names of every scalar coefficient: "dt", "water.eta_w", "contact.gravel-wall.mu"."""
    out = ["dt"]
    for pair, cp in params.contact.items():
        out += [f"contact.{pair}.{f.name}" for f in dataclasses.fields(cp)]
    if params.water is not None:
        out += [f"water.{f.name}" for f in dataclasses.fields(params.water)]
    return out


def _split(params: Params, path: str) -> tuple[str, ...]:
    parts = path.split(".")
    parts[-1] = ALIASES.get(parts[-1], parts[-1])
    if ".".join(parts) not in leaf_paths(params):
        import difflib

        close = difflib.get_close_matches(path, leaf_paths(params), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ParamPathError(
            f"parameter {path!r}: not a coefficient of this scene{hint}; "
            f"known: {', '.join(leaf_paths(params))}"
        )
    return tuple(parts)


def get_leaf(params: Params, path: str) -> jax.Array:
    """The coefficient at dotted ``path`` (the keys of ``--set``: "water.eta_w")."""
    parts = _split(params, path)
    if parts == ("dt",):
        return params.dt
    if parts[0] == "water":
        return getattr(params.water, parts[1])
    return getattr(params.contact[parts[1]], parts[2])


def replace_leaves(params: Params, values: dict) -> Params:
    """``params`` with the coefficients at dotted paths replaced (like Brax's ``tree_replace``).

    Values keep their traced identity (no cast), so ``jax.grad`` flows through them.
    """
    water, contact, dt = params.water, dict(params.contact), params.dt
    for path, value in values.items():
        parts = _split(params, path)
        if parts == ("dt",):
            dt = value
        elif parts[0] == "water":
            water = dataclasses.replace(water, **{parts[1]: value})
        else:
            contact[parts[1]] = dataclasses.replace(contact[parts[1]], **{parts[2]: value})
    return params.replace(dt=dt, water=water, contact=contact)
