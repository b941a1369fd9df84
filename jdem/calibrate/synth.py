"""Synthetic measurements at known parameters (twin experiments): ``jdem synth``.

A synthetic experiment is one packing that no fit uses (member ``first``, default 100, of
:func:`jdem.calibrate.experiment.member_scenes`), run at the true parameters and measured with
the exact (unsmoothed) capture profiles, as a lab would. Its uncertainty is what makes a real
flume run differ from the model's ensemble mean:

    sigma^2 = spread^2 + (noise * scale)^2 + resolution^2

spread: the standard deviation of the profile over ``members`` packings (the held-out one
included) at the true parameters, pointwise; noise: a relative measurement error (of the
series' range), also added to the values as Gaussian noise; resolution: the instrument floor of
each observable (:data:`RESOLUTION`), which keeps sigma > 0 where every packing agrees (before
the water arrives). The truth is stored in the file, and the file is marked synthetic.
"""

from __future__ import annotations

import difflib

import numpy as np

from jdem import observe
from jdem.calibrate.experiment import Experiment, member_scenes, unavailable
from jdem.calibrate.problem import Problem
from jdem.calibrate.space import ParameterSpace
from jdem.data import OBSERVABLES, DataError, MeasuredData, Series
from jdem.data.errors import FieldError
from jdem.data.format import place_of
from jdem.params import ParamPathError, get_leaf, leaf_paths

RESOLUTION = {
    "captured_fraction": 1e-3,
    "outflow_volume": 1e-8,
    "pillar_force_x": 1e-4,
    "end_wall_force_x": 1e-4,
    "water_front": 1e-4,
    "deposit_height": 1e-4,
    "water_depth": 1e-4,
    "surface_velocity": 1e-3,
    "captured_volume": 1e-8,
    "gravel_front": 1e-4,
    "gravel_top": 1e-4,
    "captured_logs": 0.1,
    "captured_log_fraction": 1e-3,
    "log_alignment": 0.02,
}
"""Instrument floor of each observable, in its SI units (0.1 %, 10 mL, 0.1 mN on the dam and
on the end wall, 0.1 mm, 0.1 mm, 0.1 mm, 1 mm/s, 10 mL, 0.1 mm, 0.1 mm; a tenth of a log,
0.1 % of the log volume, and 0.02 in |cos|, a log's angle to the flow read to about 1-2
degrees from video)."""

NONNEGATIVE = ("captured_fraction", "outflow_volume", "deposit_height", "water_depth")
NONNEGATIVE += ("captured_volume", "captured_logs", "captured_log_fraction", "log_alignment")
"""Observables that cannot be negative: their noisy synthetic values are clipped at 0."""


def _coefficient(params, key: str) -> bool:
    """Whether override ``key`` sets a coefficient (``rolling_friction`` is ``mu_roll``)."""
    try:
        get_leaf(params, key)
    except ParamPathError:
        return False
    return True


def _blank(name, coordinate, time=None, at=None) -> Series:
    """A series template: where to measure ``name``, no values yet."""
    coordinate = np.asarray(coordinate, float)
    return Series(
        observable=name,
        coordinate=coordinate,
        value=np.zeros(len(coordinate)),
        sigma=1.0,
        units=OBSERVABLES[name].units,
        coordinate_units="m" if time is not None else "s",
        time=time,
        at=at,
    )


def located(entry: str) -> tuple[str, float | tuple | None]:
    """``NAME`` or ``NAME@PLACE`` -> (observable, place): a located observable's place is its
    gauge or section x [m] (``water_depth@0.075``) or a size class ``D_MIN:D_MAX`` [m]
    (``captured_volume@0.008:0.012``). DataError naming the entry for an unknown observable or
    a bad or missing place."""
    name, _, where = entry.partition("@")
    if name not in OBSERVABLES:
        close = difflib.get_close_matches(name, list(OBSERVABLES), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise DataError(f"observable {name!r}: unknown{hint}; known: {', '.join(OBSERVABLES)}")
    place = None
    if where:
        try:
            numbers = [float(v) for v in where.split(":")]
        except ValueError:
            raise DataError(f"observable {entry!r}: the place {where!r} is not a number") from None
        place = numbers[0] if len(numbers) == 1 else tuple(numbers)
    try:
        place_of(name, place)
    except FieldError as e:
        raise DataError(f"observable {entry!r}: {e.why}; write NAME@PLACE") from None
    return name, place


def template(scene, observables, every: float, deposit_times=(), deposit_x=None) -> dict:
    """Series to synthesise: time series sampled every ``every`` seconds (a located one, given
    as ``NAME@PLACE`` (:func:`located`), has the series id ``NAME@PLACE``), deposit profiles at
    ``deposit_times`` on ``deposit_x`` [m] (default: the scene's deposit bins)."""
    places = {entry: located(entry) for entry in observables}
    observables = [name for name, _ in places.values()]
    times = np.arange(every, scene.config["duration"] + 1e-3 * every, every)
    frame_dt = scene.system.stride * scene.dt
    coarse = observe.sampling_problem("every", [0.0, every], frame_dt, scene.dt)
    if coarse and any(n != "deposit_height" for n in observables):
        raise DataError(
            f"every = {every:g} s: finer than the scene's output frames ({frame_dt:.4g} s "
            f"apart), between which the model would be interpolated; set output_interval <= "
            f"{every:g} (--set output_interval={every:g})"
        )
    out = {}
    for entry, (name, place) in places.items():
        if name != "deposit_height":
            out[entry] = _blank(name, times, at=place)
            continue
        if deposit_x is None:
            edges = observe.deposit_edges(scene)
            deposit_x = 0.5 * (edges[1:] + edges[:-1])
        for t in deposit_times:
            out[f"deposit_height_t{t:.2f}"] = _blank(name, deposit_x, float(t))
    cannot = unavailable(scene, out)
    if cannot:
        raise DataError(cannot)
    return out


def synthesize(
    source,
    overrides: dict,
    series: dict,
    members: int = 8,
    first: int = 100,
    noise: float = 0.0,
    seed: int = 0,
    title: str = "",
) -> MeasuredData:
    """Synthetic measurements of ``series`` (templates: coordinates only) for the scene
    ``source`` with ``overrides`` (which set the true parameters).

    Returns MeasuredData with value = packing ``first`` (+ noise), sigma as in the module
    doc, ``truth`` = every water coefficient and every coefficient set in ``overrides``.
    """
    if not (np.isfinite(noise) and noise >= 0):
        raise DataError(f"noise = {noise!r}: a relative measurement error, >= 0")
    scenes = member_scenes(source, overrides, members, first)
    space = ParameterSpace(())
    exp = Experiment("synth", scenes, series, space, width=None)
    ev = Problem([exp], space).evaluate(np.zeros((1, 0)))
    if ev.failed[0]:
        raise RuntimeError(f"the synthetic run failed: {ev.failed[0]}")
    pred = ev.members[0][0]  # (K, R)
    rng = np.random.default_rng(seed)
    out = {}
    for sid, s in exp.series.items():
        cut = exp.target.slices[sid]
        values, spread = pred[0, cut], pred[:, cut].std(axis=0, ddof=1)
        meas = noise * max(float(np.ptp(pred[:, cut].mean(0))), RESOLUTION[s.observable])
        sigma = np.sqrt(spread**2 + meas**2 + RESOLUTION[s.observable] ** 2)
        noisy = values + meas * rng.standard_normal(len(values))
        if s.observable in NONNEGATIVE:
            noisy = np.maximum(noisy, 0.0)
        out[sid] = Series(
            observable=s.observable,
            coordinate=s.coordinate,
            value=noisy,
            sigma=sigma,
            units=s.units,
            coordinate_units=s.coordinate_units,
            time=s.time,
            at=s.at,
            source=f"jdem synth: packing {first} of {members} at the true parameters",
        )
    params = scenes[0].params
    names = [n for n in leaf_paths(params) if n.startswith("water.") and n != "water.rho_w"]
    names += [k for k in overrides if _coefficient(params, k) and k not in names]
    truth = {n: float(get_leaf(params, n)) for n in names}
    return MeasuredData(
        title=title or f"synthetic {scenes[0].name}",
        source=f"jdem synth {scenes[0].name}",
        series=out,
        synthetic=True,
        truth=truth,
        notes=(
            f"members={members}, held-out packing={first}, relative noise={noise}, seed={seed}; "
            f"sigma^2 = packing spread^2 + (noise * range)^2 + resolution^2; "
            f"overrides={overrides}"
        ),
        scene=scenes[0].text,
    )
