"""Parameter checks at the Python API boundary, with messages that name the leaf.

The scene loader checks what a scene file says; these checks cover what a user passes to
``jdem.run``, the compiled rollout and step, and the calibration entry points: a
:class:`jdem.params.Params` pytree whose leaves must have the structure, dtype (the scene's
precision) and shape of the scene's, be finite and have the sign the scene schema requires.
They run on the host, on concrete values only, never inside ``jax.jit`` / ``jax.grad`` traces.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np

from jdem.params import ContactParams, Params, WaterParams
from jdem.scene_spec import PAIRS
from jdem.system import System

POSITIVE = frozenset({"dt", "s_E", "rho_w"})
"""Leaves that must be > 0; ``gravity`` may have any sign; every other leaf must be >= 0."""

BELOW = {"zeta_n": 1.0, "poisson": 0.5}
"""Upper bounds (exclusive) of the scene schema: an underdamped contact, Poisson's ratio."""


class ParamsError(ValueError):
    """A Params pytree does not fit the scene: the message names the leaf, the value and why."""


def _show(host: np.ndarray) -> str:
    return f"{float(host):.6g}" if host.ndim == 0 else np.array2string(host, precision=6)


def _fail(path: str, why: str):
    raise ParamsError(f"{path}: {why}")


def _bad_value(path: str, host: np.ndarray, why: str):
    raise ParamsError(f"{path} = {_show(host)}: {why}")


def _check_leaf(path: str, value, ref) -> None:
    """dtype, shape, finiteness and sign of one leaf against its reference leaf."""
    dtype = getattr(value, "dtype", None)
    if dtype is None:
        _fail(
            path,
            f"a {type(value).__name__} ({value!r}), expected an array of dtype {ref.dtype}: "
            f"use jnp.asarray(value, jnp.{ref.dtype})",
        )
    if dtype != ref.dtype:
        _fail(path, f"dtype {dtype}, expected {ref.dtype} (the scene's precision)")
    if tuple(value.shape) != tuple(ref.shape):
        _fail(path, f"shape {tuple(value.shape)}, expected {tuple(ref.shape)}")
    host = np.asarray(value)
    if not np.all(np.isfinite(host)):
        _bad_value(path, host, "must be finite")
    name = path.rsplit(".", 1)[-1]
    if name in POSITIVE and not np.all(host > 0):
        _bad_value(path, host, "must be > 0")
    if name != "gravity" and name not in POSITIVE and not np.all(host >= 0):
        _bad_value(path, host, "must be >= 0")
    if name in BELOW and not np.all(host < BELOW[name]):
        _bad_value(path, host, f"must be < {BELOW[name]}")


def _join(path: str, key) -> str:
    return f"{path}.{key}" if path else str(key)


def _walk(path: str, value, ref) -> None:
    if ref is None:
        if value is not None:
            _fail(path, f"a {type(value).__name__}, expected None (the scene has none)")
        return
    if dataclasses.is_dataclass(ref):
        if type(value) is not type(ref):
            _fail(path, f"a {type(value).__name__}, expected a {type(ref).__name__}")
        for field in dataclasses.fields(ref):
            _walk(_join(path, field.name), getattr(value, field.name), getattr(ref, field.name))
        return
    if isinstance(ref, dict):
        if not isinstance(value, dict):
            _fail(path, f"a {type(value).__name__}, expected a dict with keys {sorted(ref)}")
        if set(value) != set(ref):
            _fail(path, f"keys {sorted(value)}, expected {sorted(ref)}")
        for key in ref:
            _walk(_join(path, key), value[key], ref[key])
        return
    _check_leaf(path, value, ref)


def _leaf_name(path) -> str:
    key = path[-1]
    return str(getattr(key, "name", getattr(key, "key", key)))


def _bounds(name: str) -> tuple[float, float, float]:
    """(strict lower, lower, strict upper) bound of a leaf named ``name``."""
    if name == "gravity":
        return -np.inf, -np.inf, np.inf
    if name in POSITIVE:
        return 0.0, -np.inf, np.inf
    return -np.inf, 0.0, BELOW.get(name, np.inf)


@dataclasses.dataclass(frozen=True)
class Signature:
    """What a valid Params looks like, flattened: tree, dtypes, shapes, per-element bounds."""

    like: object
    treedef: object
    dtypes: tuple
    shapes: tuple
    bounds: np.ndarray  # (3, elements): strict lower, lower, strict upper

    @classmethod
    def of(cls, like) -> Signature:
        """The signature of the reference Params ``like`` (arrays or ShapeDtypeStruct leaves)."""
        with_paths, treedef = jax.tree_util.tree_flatten_with_path(like)
        shapes = tuple(tuple(leaf.shape) for _, leaf in with_paths)
        columns = [
            np.repeat(np.asarray(_bounds(_leaf_name(path)))[:, None], int(np.prod(shape)), 1)
            for (path, _), shape in zip(with_paths, shapes, strict=True)
        ]
        bounds = np.concatenate(columns, 1) if columns else np.zeros((3, 0))
        dtypes = tuple(np.dtype(leaf.dtype) for _, leaf in with_paths)
        return cls(like, treedef, dtypes, shapes, bounds)

    def valid(self, leaves, treedef) -> bool:
        """True when the flattened params fit: the fast path of :meth:`check` (one pass)."""
        if treedef != self.treedef:
            return False
        hosts = [np.asarray(leaf) for leaf in leaves]
        for h, dtype, shape, leaf in zip(hosts, self.dtypes, self.shapes, leaves, strict=True):
            if h.dtype != dtype or h.shape != shape or not hasattr(leaf, "dtype"):
                return False
        v = np.concatenate([h.ravel() for h in hosts]) if hosts else np.zeros(0)
        gt, ge, lt = self.bounds
        return bool(np.all(np.isfinite(v) & (v > gt) & (v >= ge) & (v < lt)))

    def check(self, params, where: str = "params") -> None:
        """Raise ParamsError naming the first leaf of ``params`` that does not fit."""
        leaves, treedef = jax.tree_util.tree_flatten(params)
        if not self.valid(leaves, treedef):
            _walk(where, params, self.like)
            raise ParamsError(f"{where}: does not fit the scene's parameters")  # pragma: no cover


def validate_params(params, like, where: str = "params") -> None:
    """Check ``params`` against the reference ``like`` (the scene's Params); raise ParamsError.

    Every leaf must sit where ``like`` has one (``water=None`` on a water scene names ``water``),
    have ``like``'s dtype and shape (dt a scalar, gravity (3,)), be finite, and have the sign
    the scene schema requires: dt, s_E and rho_w > 0; gravity any; every other coefficient
    >= 0, zeta_n < 1 and poisson < 0.5. Costs ~0.3 ms for the seed scene's 30 leaves.

    Args:
      params: the jdem.params.Params to check (concrete arrays, not tracers).
      like: the reference Params, e.g. ``scene.params``.
      where: the name of ``params`` in the messages, e.g. "params" or "theta".
    Raises:
      ParamsError, e.g. ``params.water.eta_w: dtype float16, expected float32``.
    """
    Signature.of(like).check(params, where)


def _spec(dtype, shape=()):
    return jax.ShapeDtypeStruct(shape, dtype)


def _reference(system: System, pairs: tuple) -> Params:
    dtype = np.dtype(system.precision)
    contact = {
        pair: ContactParams(*(_spec(dtype) for _ in dataclasses.fields(ContactParams)))
        for pair in pairs
    }
    water = None
    if system.n_water:
        water = WaterParams(*(_spec(dtype) for _ in dataclasses.fields(WaterParams)))
    return Params(dt=_spec(dtype), gravity=_spec(dtype, (3,)), contact=contact, water=water)


def _pairs(system: System, params) -> tuple:
    given = getattr(params, "contact", None)
    given = given if isinstance(given, dict) else {}
    return tuple(p for p in PAIRS if p in system.terms or p in given)


def reference_params(system: System, params) -> Params:
    """The Params structure the compiled code of ``system`` reads (leaves: ShapeDtypeStruct).

    Its contact pairs are those the scene's terms use, plus any other pair ``params`` carries
    (a scene lists every pair once it has gravel); water is present exactly when the scene has
    water particles.
    """
    return _reference(system, _pairs(system, params))


class Checked:
    """A jitted ``fn(state, params)`` whose ``params`` are validated on the host first.

    The check runs only on concrete arguments: under ``jax.jit`` / ``jax.grad`` / ``jax.vmap``
    tracing the call goes straight through. Parameters identical (the same immutable JAX
    arrays) to those of the last checked call are not checked again. Attributes (``lower``,
    ...) are the jitted function's.
    """

    def __init__(self, fn, system: System):
        self._fn, self._system = fn, system
        self._signatures, self._last = {}, None
        functools.update_wrapper(self, fn)

    def _check(self, params, leaves, treedef):
        pairs = _pairs(self._system, params)
        if pairs not in self._signatures:
            self._signatures[pairs] = Signature.of(_reference(self._system, pairs))
        signature = self._signatures[pairs]
        if not signature.valid(leaves, treedef):
            signature.check(params)

    def _same_as_last(self, leaves, treedef) -> bool:
        if self._last is None or self._last[0] != treedef:
            return False
        return all(a is b for a, b in zip(self._last[1], leaves, strict=True))

    def __call__(self, state, params):
        leaves, treedef = jax.tree_util.tree_flatten(params)
        if not any(isinstance(leaf, jax.core.Tracer) for leaf in leaves):
            if not self._same_as_last(leaves, treedef):
                self._check(params, leaves, treedef)
                immutable = all(isinstance(leaf, jax.Array) for leaf in leaves)
                self._last = (treedef, leaves) if immutable else None
        return self._fn(state, params)

    def __getattr__(self, name):
        return getattr(self._fn, name)
