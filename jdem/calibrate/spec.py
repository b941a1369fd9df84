"""Fit specification files (TOML, like the scene files): experiments, parameters, method.

::

    title = "eta_w from the Koshizuka & Oka dam break"

    [parameters]                      # dotted Params names, as in --set
    "water.eta_w" = { lower = 1e2, upper = 1e5, start = 3e3 }      # transform = "log"
    "water.s_E"   = { lower = 1e-4, upper = 1e-2, start = 1e-3 }

    [method]
    estimator = "auto"                # auto (by the trust check) | forward | reverse | smoothed
                                      # | hybrid (forward + smoothed, bias-guarded)
    window = 0.02                     # [s] derivative window (forward / reverse); none: full run
    optimizer = "levenberg-marquardt" # levenberg-marquardt | adam | cma-es
    members = 4                       # packings per experiment (ensemble)
    budget = 200                      # forward-run equivalents
    width = 1e-3                      # [m] smoothing length of the profiles; default: exact
                                      # profiles unless a derivative is taken through them

    [[experiments]]
    name = "ko"
    scene = "dam_break_ko"            # shipped name or path (relative to this file)
    data = "data/koshizuka_oka_1996.h5"
    set = { duration = 0.18 }         # scene overrides; a duration ends the fitted time
    scale = { L = 0.062, g = 9.81 }   # symbols of dimensionless data
    offset = { water_front = 0.003 }  # added to the prediction of a series [its units]

Every error names the key and the value (:class:`jdem.SceneError` from the shared validator,
or :class:`FitError`), before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

from jdem.calibrate.optimizers import OPTIMIZERS
from jdem.calibrate.space import TRANSFORMS, Coefficient, ParameterSpace, SpaceError
from jdem.schema import REQUIRED, Field, SceneError, check_table


class FitError(ValueError):
    """A fit specification (or its data) is invalid: the message names the key and value."""


COEFFICIENT = {
    "lower": Field("float", REQUIRED),
    "upper": Field("float", REQUIRED),
    "start": Field("float", REQUIRED),
    "transform": Field("str", "log", choices=TRANSFORMS),
}
METHOD = {
    "estimator": Field("str", "auto", choices=("auto", "forward", "reverse", "smoothed", "hybrid")),
    "window": Field("float", None, positive=True, doc="derivative window [s]"),
    "optimizer": Field("str", "levenberg-marquardt", choices=tuple(OPTIMIZERS)),
    "members": Field("int", 4, positive=True, doc="packings per experiment"),
    "budget": Field("float", 200.0, positive=True, doc="forward-run equivalents"),
    "width": Field(
        "float",
        None,
        positive=True,
        doc="profile smoothing length [m]; default: exact profiles where the method takes no "
        "derivative through them (smoothed, cma-es), else 1e-3",
    ),
    "max_iterations": Field("int", None, positive=True),
    "sigma": Field("float", 0.1, positive=True, doc="smoothed: scale in theta"),
    "pairs": Field("int", None, positive=True, doc="smoothed: antithetic pairs (default P)"),
    "bias_threshold": Field(
        "float", 2.0, positive=True, doc="hybrid: bias guard, in combined standard errors"
    ),
    "smoothed_trials": Field(
        "bool",
        False,
        doc="smoothed + levenberg-marquardt: judge each trial by the smoothed estimator's "
        "mean loss over its 2 pairs + 1 runs, not by one run",
    ),
    "broyden": Field(
        "bool",
        False,
        doc="levenberg-marquardt: between estimates, Broyden's rank-1 update of the Jacobian "
        "from each trial (one run per member a step); a new estimate when a step on an updated "
        "Jacobian fails or would end the fit",
    ),
    "learning_rate": Field("float", 0.2, positive=True, doc="adam"),
    "popsize": Field("int", None, positive=True, doc="cma-es population (>= 2)"),
    "sigma0": Field("float", 1.0, positive=True, doc="cma-es initial step in theta"),
    "seed": Field("int", 1, doc="smoothed directions / cma-es sampling"),
    "uncertainty": Field(
        "str",
        "auto",
        choices=("auto", "gauss-newton", "ensemble"),
        doc="uncertainty estimate (auto: jdem.calibrate.trust.choose)",
    ),
    "uncertainty_step": Field(
        "float", None, positive=True, doc="central-difference step in theta (0.1; ensemble 0.3)"
    ),
    "uncertainty_members": Field("int", 8, positive=True, doc="ensemble: fresh packings"),
    "polish": Field(
        "bool",
        True,
        doc="ensemble: end with one Gauss-Newton step from its Jacobian along the identified "
        "directions where the fit stopped short, kept if it lowers the loss",
    ),
}
EXPERIMENT = {
    "name": Field("str", REQUIRED),
    "scene": Field("str", REQUIRED),
    "data": Field("str", REQUIRED),
    "series": Field("strs", None, doc="series ids to fit (default all)"),
    "weight": Field("float", 1.0, positive=True),
    "horizon": Field("float", None, positive=True, doc="fit only data up to this time [s]"),
    "set": Field("table", {}, spec=None),
    "scale": Field("table", {}, spec=None),
    "offset": Field("table", {}, spec=None),
}
TOP = {
    "title": Field("str", ""),
    "parameters": Field("table", REQUIRED, spec=None),
    "method": Field("table", {}, spec=METHOD),
    "experiments": Field("tables", REQUIRED, spec=EXPERIMENT),
}


@dataclasses.dataclass(frozen=True)
class ExperimentSpec:
    name: str
    scene: str
    data: str
    series: tuple | None
    weight: float
    horizon: float | None
    overrides: dict
    scale: dict
    offset: dict


@dataclasses.dataclass(frozen=True)
class FitSpec:
    """A validated fit specification (paths resolved against the file's folder)."""

    title: str
    text: str
    space: ParameterSpace
    method: dict
    experiments: tuple


RESUMABLE = (
    "title",
    "method.budget",
    "method.max_iterations",
    "method.uncertainty",
    "method.uncertainty_step",
    "method.uncertainty_members",
    "method.polish",
)
"""Settings a resumed fit may change: they do not change the iterations already stored (the
uncertainty is estimated after the last one: ``--report`` recomputes it)."""


def flat_keys(value, prefix=""):
    """Dotted key -> leaf of nested tables and lists (``experiments[0].set.duration``)."""
    if isinstance(value, dict):
        items = [(f"{prefix}.{key}", sub) for key, sub in value.items()]
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        items = [(f"{prefix}[{i}]", sub) for i, sub in enumerate(value)]
    else:
        return {prefix.lstrip("."): value}
    return {k: v for path, sub in items for k, v in flat_keys(sub, path).items()}


def _settings(text: str) -> dict:
    """The validated settings of fit-specification ``text``, defaults filled, as dotted keys."""
    cfg = check_table("", tomllib.loads(text), TOP)
    cfg["parameters"] = {
        name: check_table(f"parameters.{name}", entry, COEFFICIENT)
        for name, entry in cfg["parameters"].items()
    }
    flat = flat_keys(cfg)
    return {k: v for k, v in flat.items() if k not in RESUMABLE}


def resume_differences(stored_text: str, text: str) -> list[str]:
    """What fit specification ``text`` changes against ``stored_text`` (the one a fit file was
    started with), one ``key: file X, now Y`` line per setting; empty when a resume is safe.
    Only the :data:`RESUMABLE` settings may change."""
    old, new = _settings(stored_text), _settings(text)

    def show(settings, key):
        return repr(settings[key]) if key in settings else "(absent)"

    return [
        f"{key}: file {show(old, key)}, now {show(new, key)}"
        for key in sorted(old.keys() | new.keys())
        if old.get(key) != new.get(key) or (key in old) != (key in new)
    ]


def _free_table(path, table, number=False):
    """A table with free keys (overrides, symbols): numbers only when ``number``."""
    if not isinstance(table, dict):
        raise SceneError(f"{path} = {table!r}: expected a table")
    for key, value in table.items():
        if number and (
            not isinstance(value, int | float)
            or isinstance(value, bool)
            or not math.isfinite(value)
        ):
            raise SceneError(f"{path}.{key} = {value!r}: expected a finite number")
    return dict(table)


def _parameters(table) -> ParameterSpace:
    if not isinstance(table, dict) or not table:
        raise FitError(
            "parameters: give at least one coefficient, e.g. "
            '"water.eta_w" = { lower = 1e2, upper = 1e5, start = 3e3 }'
        )
    out = []
    for name, entry in table.items():
        if name == "dt" or name.endswith(".dt"):
            raise FitError(
                f"parameters.{name}: dt cannot be fitted: the fit runs every candidate at one "
                "fixed dt (the smallest stable step over the parameter box), so that the loss "
                "is a smooth function of the coefficients and every candidate is stable"
            )
        if not isinstance(entry, dict):
            raise SceneError(f"parameters.{name} = {entry!r}: expected {{lower, upper, start}}")
        c = check_table(f"parameters.{name}", entry, COEFFICIENT)
        try:
            out.append(Coefficient(name, c["lower"], c["upper"], c["start"], c["transform"]))
        except SpaceError as err:
            raise FitError(str(err)) from err
    return ParameterSpace(tuple(out))


def _resolve(path: str, folder: Path) -> str:
    p = Path(path)
    return str(p if p.is_absolute() or not (folder / p).exists() else folder / p)


def load_fit(path) -> FitSpec:
    """Read and validate the fit specification file ``path`` (paths inside are relative to it)."""
    path = Path(path)
    if not path.is_file():
        raise FitError(f"fit specification {str(path)!r}: no such file")
    return parse_fit(path.read_text(), path.parent)


def parse_fit(text: str, folder=".") -> FitSpec:
    """Validate fit-specification TOML ``text``; relative paths are looked up in ``folder``."""
    folder = Path(folder)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise FitError(f"fit specification is not valid TOML: {err}") from err
    cfg = check_table("", raw, TOP)
    space = _parameters(cfg["parameters"])
    experiments = []
    names = set()
    for i, e in enumerate(cfg["experiments"]):
        where = f"experiments[{i}]"
        if e["name"] in names:
            raise FitError(f"{where}.name = {e['name']!r}: used twice")
        names.add(e["name"])
        if "dt" in e["set"]:
            raise FitError(
                f"{where}.set.dt = {e['set']['dt']!r}: a fit sets dt itself (the smallest "
                "stable step over the parameter box, the same for every candidate); remove it"
            )
        experiments.append(
            ExperimentSpec(
                name=e["name"],
                scene=_resolve(e["scene"], folder),
                data=_resolve(e["data"], folder),
                series=tuple(e["series"]) if e["series"] else None,
                weight=e["weight"],
                horizon=e["horizon"],
                overrides=_free_table(f"{where}.set", e["set"]),
                scale=_free_table(f"{where}.scale", e["scale"], number=True),
                offset=_free_table(f"{where}.offset", e["offset"], number=True),
            )
        )
    method = dict(cfg["method"])
    if method["popsize"] is not None and method["popsize"] < 2:
        raise FitError(
            f"method.popsize = {method['popsize']}: CMA-ES needs at least 2 candidates per "
            "generation to rank them (default 4 + 3 ln P)"
        )
    if method["uncertainty_step"] is None and method["uncertainty"] != "auto":
        method["uncertainty_step"] = 0.3 if method["uncertainty"] == "ensemble" else 0.1
    if method["uncertainty"] in ("ensemble", "auto") and method["uncertainty_members"] < 3:
        raise FitError(
            f"method.uncertainty_members = {method['uncertainty_members']}: the ensemble "
            "uncertainty needs at least 3 fresh packings"
        )
    if method["estimator"] == "smoothed" and method["window"] is not None:
        raise FitError("method.window: the smoothed estimator has no window (it runs no tangents)")
    if method["estimator"] == "hybrid" and method["members"] < 2:
        raise FitError(
            f"method.members = {method['members']}: the hybrid estimator weights its parts by "
            "their variances over the packings, which needs at least 2"
        )
    if method["smoothed_trials"] and (
        method["estimator"] not in ("smoothed", "auto")
        or method["optimizer"] != "levenberg-marquardt"
    ):
        raise FitError(
            'method.smoothed_trials = true: needs estimator = "smoothed" (or "auto") and '
            'optimizer = "levenberg-marquardt" '
            f"(got {method['estimator']!r}, {method['optimizer']!r})"
        )
    if method["broyden"] and (
        method["optimizer"] != "levenberg-marquardt" or method["smoothed_trials"]
    ):
        raise FitError(
            'method.broyden = true: needs optimizer = "levenberg-marquardt" with one-run '
            f"trials (got {method['optimizer']!r}, smoothed_trials = "
            f"{str(method['smoothed_trials']).lower()})"
        )
    if method["optimizer"] == "levenberg-marquardt" and method["estimator"] == "reverse":
        raise FitError(
            "method: levenberg-marquardt needs a residual Jacobian; use estimator = "
            '"forward" or "smoothed", or optimizer = "adam" with "reverse"'
        )
    return FitSpec(cfg["title"], text, space, method, tuple(experiments))
