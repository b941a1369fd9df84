"""Calibration: identify eta_w, eta_g, s_E (any coefficient) from measured profiles.

Typical use (docs/CALIBRATION.md)::

    from jdem import calibrate
    spec = calibrate.load_fit("calibration/fits/dam_break_ko.toml")
    problem, details = calibrate.build_problem(spec)
    problem.measure_unit(spec.space.theta0)
    report = calibrate.trust_check(problem, spec.space.theta0, calibrate.AutoDiff(window=0.03))
    calibrate.run_fit(spec, "fit.h5")        # what ``jdem calibrate FIT.toml`` does

The pieces: :class:`ParameterSpace` (dotted names, bounds, theta <-> Params), :class:`Experiment`
(packings x measured series, jitted predictions), :class:`Problem` (checked batched evaluation
and costs), the estimators (:class:`AutoDiff`, :class:`Smoothed`), the
optimisers (:class:`LevenbergMarquardt`, :class:`Adam`, :class:`CMAES`), :func:`trust_check`,
:mod:`~jdem.calibrate.uncertainty` and :func:`synthesize`.
"""

from jdem.calibrate.estimators import AutoDiff, Estimate, Smoothed
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.fit import build_problem, run_fit
from jdem.calibrate.optimizers import CMAES, Adam, LevenbergMarquardt
from jdem.calibrate.problem import Problem
from jdem.calibrate.space import Coefficient, ParameterSpace, SpaceError
from jdem.calibrate.spec import FitError, load_fit, parse_fit
from jdem.calibrate.synth import synthesize
from jdem.calibrate.trust import trust_check

__all__ = [
    "CMAES",
    "Adam",
    "AutoDiff",
    "Coefficient",
    "Estimate",
    "Experiment",
    "FitError",
    "LevenbergMarquardt",
    "ParameterSpace",
    "Problem",
    "Smoothed",
    "SpaceError",
    "build_problem",
    "load_fit",
    "member_scenes",
    "parse_fit",
    "run_fit",
    "synthesize",
    "trust_check",
]
