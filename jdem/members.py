"""Ensemble members spread over devices, each device stepping its share (one vmapped batch, or
on the CPU its members one after the other).

On the 2-core CPU a ``vmap`` of K seed members on one device costs what K runs one after the
other cost (docs/PERFORMANCE.md, 'Ensembles'): the batch does the same work per member, and a
570-particle step leaves the second core mostly idle. Members on separate devices run
concurrently, so :func:`over_members` splits the member axis over the devices JAX has
(``jax.shard_map`` over a one-axis mesh) and steps each device's share. On the CPU the
devices are host devices, one by default: :func:`use_cpu_devices` (or ``JDEM_CPU_DEVICES``
in the environment, read at import) sets their number before JAX's first computation. It is
a per-process choice because a single run in such a process was up to 1.7 x slower, so
``jdem calibrate`` and ``benchmarks/ensemble.py`` set it and ``jdem run`` does not. On a
machine with several GPUs the devices are the GPUs.

What a shared ``axis_name`` reduces (the rebuild decision, the staging gates) is reduced over
one batch: on GPUs the members of one device; on several CPU devices, where each device steps
its members one after the other, each member alone. Members of different devices always
rebuild independently.
A member count that the devices do not divide is padded with copies of the last member, whose
outputs are dropped (their derivatives are zero).
"""

from __future__ import annotations

import math
import os
import warnings

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, PartitionSpec

MESH_AXIS = "members"
ENV = "JDEM_CPU_DEVICES"
ENSEMBLE_DEVICES = os.cpu_count() or 1
"""CPU devices of the ensemble commands (``jdem calibrate``, ``jdem synth``,
``benchmarks/ensemble.py``): one per core. On the 2-core machine a process with 2 devices was
as fast as one with 8 over 1,000-step windows of 8 seed members, and faster over full 1.2 s
runs: 1.03-1.08 x for a CMA-ES generation of 7 x 2 members, 1.3 x for 4 members, 1.6-1.9 x for
2, in alternating processes (docs/PERFORMANCE.md, "Ensembles")."""


def use_cpu_devices(n: int, started_ok: bool = False) -> bool:
    """Give JAX's CPU backend ``n`` devices; before JAX's first computation in the process.

    Once the backend has started its device count is fixed: that is an error, or with
    ``started_ok`` (a default, not a request) the count is left as it is. True when the
    backend has (or will have) ``n`` devices.
    """
    if int(n) < 1:
        raise ValueError(f"use_cpu_devices: n = {n} (at least 1)")
    if jax.config.jax_num_cpu_devices == int(n):
        return True
    try:
        jax.config.update("jax_num_cpu_devices", int(n))
    except RuntimeError as err:
        if started_ok:
            return False
        raise RuntimeError(
            f"use_cpu_devices({n}): JAX's CPU backend already exists with "
            f"{len(jax.devices('cpu'))} devices; call it (or set {ENV}) before the "
            "first computation"
        ) from err
    return True


def use_environment() -> None:
    """:func:`use_cpu_devices` with ``JDEM_CPU_DEVICES`` when it is set (at import); a warning
    if JAX's CPU backend had already started with another count."""
    value = os.environ.get(ENV, "").strip()
    if not value:
        return
    try:
        n = int(value)
    except ValueError:
        raise ValueError(f"{ENV} = {value!r}: expected a whole number of devices") from None
    if n < 1:
        raise ValueError(f"{ENV} = {value!r}: at least 1 device")
    if not use_cpu_devices(n, started_ok=True):
        warnings.warn(
            f"{ENV} = {n} not applied: JAX's CPU backend had started before jdem was imported, "
            f"with {len(jax.devices('cpu'))} devices",
            stacklevel=2,
        )


def layout(k: int, n_devices: int) -> tuple[int, int]:
    """(devices used, members per device) for ``k`` members on ``n_devices``: the fewest
    members per device, then the fewest devices that reach it."""
    if k < 1 or n_devices < 1:
        raise ValueError(f"layout: k = {k} members on {n_devices} devices")
    per = math.ceil(k / n_devices)
    return math.ceil(k / per), per


def _padded(a, total: int):
    """``a`` (k, ...) extended to (total, ...) with copies of its last member."""
    extra = total - a.shape[0]
    if extra == 0:
        return a
    return jnp.concatenate([a, jnp.repeat(a[-1:], extra, axis=0)])


def _one_after_another(batched, in_axes):
    """``batched`` (a vmapped function) over the leading member axis of the ``in_axes == 0``
    arguments, one member after the other (``lax.map``), each as a batch of one: what the
    batch's axis reduces is then each member's own."""

    def call(*args):
        def member(xs):
            it = iter(xs)
            one = [
                jax.tree_util.tree_map(lambda a: a[None], next(it)) if ax == 0 else arg
                for arg, ax in zip(args, in_axes, strict=True)
            ]
            return jax.tree_util.tree_map(lambda a: a[0], batched(*one))

        members = tuple(arg for arg, ax in zip(args, in_axes, strict=True) if ax == 0)
        return jax.lax.map(member, members)

    return call


def over_members(fn, in_axes, axis_name: str, devices=None):
    """``jax.vmap(fn, in_axes, axis_name=axis_name)``, with the member axis split over devices.

    ``in_axes``: a tuple, 0 for an argument with a leading member axis, None for one shared by
    all members (it is replicated). Every output has the leading member axis. ``devices``:
    the devices to use (default ``jax.devices()``); with one device this is the plain vmap.
    On several CPU devices each device steps its members one after the other, each with its
    own reductions over ``axis_name``: 1.12-1.26 x faster per member than one batch per device
    with 2-4 members per device (benchmarks/ensemble.py), where on one device the batch is
    faster. On other devices (GPUs) each device's share is one batch.
    """
    batched = jax.vmap(fn, in_axes=in_axes, axis_name=axis_name)

    def call(*args):
        chosen = list(jax.devices() if devices is None else devices)  # at trace time
        sizes = {
            leaf.shape[0]
            for arg, ax in zip(args, in_axes, strict=True)
            if ax == 0
            for leaf in jax.tree_util.tree_leaves(arg)
        }
        if len(sizes) != 1:
            raise ValueError(f"over_members: the member axes differ in size: {sorted(sizes)}")
        (k,) = sizes
        used, per = layout(k, len(chosen))
        if used == 1:
            return batched(*args)
        padded = tuple(
            jax.tree_util.tree_map(lambda a: _padded(a, used * per), arg) if ax == 0 else arg
            for arg, ax in zip(args, in_axes, strict=True)
        )
        cpu = chosen[0].platform == "cpu"
        share = _one_after_another(batched, in_axes) if per > 1 and cpu else batched
        mesh = Mesh(chosen[:used], (MESH_AXIS,))
        specs = tuple(PartitionSpec(MESH_AXIS) if ax == 0 else PartitionSpec() for ax in in_axes)
        # check_vma=False: with the check, a lax.cond under the vmap fails to trace ("pvary is
        # a invariant->variant collective", jax 0.10); the replicated inputs' cotangents are
        # still summed over the devices (tests/test_members.py)
        out = jax.shard_map(
            share, mesh=mesh, in_specs=specs, out_specs=PartitionSpec(MESH_AXIS), check_vma=False
        )(*padded)
        return jax.tree_util.tree_map(lambda a: a[:k], out)

    return call
