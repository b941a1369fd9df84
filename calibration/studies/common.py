"""Shared set-up of the calibration studies on the paper's seed scene (docs/VALIDATION.md).

Bounds, truths and starts of the twin experiments, the synthetic data sets, and a resumable
piece cache: every costly piece of a study is stored under ``calibration/studies/cache/`` as
soon as it is computed, so a study that is stopped continues where it stopped.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from jdem.calibrate.space import Coefficient, ParameterSpace

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CACHE = HERE / "cache"

BOUNDS = {
    "water.eta_w": (1.0e2, 3.0e3),
    "water.eta_g": (0.03, 3.0),
    "water.s_E": (1.0e-4, 1.0e-3),
}
"""The box of the seed twin experiments. Its stiffest corner (eta_w = 3e3, s_E = 1e-3) sets
dt = 1.64e-5 s, close to the error-against-run-time report's recommendation (s_E = 1e-3,
dt auto = 1.76e-5 s, float32): the cheapest setting that report supports."""

TRUTHS = {
    "a": {"water.eta_w": 1.5e3, "water.eta_g": 0.3, "water.s_E": 5.0e-4},
    "b": {"water.eta_w": 3.0e2, "water.eta_g": 1.2, "water.s_E": 2.0e-4},
    "c": {"water.eta_w": 8.0e2, "water.eta_g": 0.08, "water.s_E": 8.0e-4},
}
"""Three known parameter sets spread over the box."""

STARTS = {
    "a": {"water.eta_w": 5.0e2, "water.eta_g": 0.9, "water.s_E": 2.0e-4},
    "b": {"water.eta_w": 9.0e2, "water.eta_g": 0.4, "water.s_E": 5.0e-4},
    "c": {"water.eta_w": 2.0e2, "water.eta_g": 0.25, "water.s_E": 3.0e-4},
}
"""Starts 2-3 x off the truth in every coefficient."""

OBSERVABLES = ["captured_fraction", "outflow_volume", "water_front"]
EVERY = 0.02
DEPOSIT_TIMES = [0.4, 0.8, 1.2]
DEPOSIT_X = np.arange(0.035, 0.26, 0.01)
SCENE = "sabo_dam_seed"
DATA_MEMBERS = 8


def space(start="a") -> ParameterSpace:
    return ParameterSpace(
        tuple(Coefficient(n, lo, hi, STARTS[start][n]) for n, (lo, hi) in BOUNDS.items())
    )


def fit_dt() -> float:
    from jdem.calibrate.fit import fit_dt as corner_dt

    return corner_dt(SCENE, {}, space())[0]


def data_path(truth: str, horizon: float) -> Path:
    return ROOT / "data" / f"seed_twin_{truth}_{horizon:g}s.h5"


def synthetic_data(truth: str, horizon: float, dt: float):
    """The synthetic measurements of truth ``truth`` up to ``horizon`` (made once, cached)."""
    from jdem import load_scene, read_measured, write_measured
    from jdem.calibrate import synth

    path = data_path(truth, horizon)
    if path.is_file():
        return read_measured(path)
    over = {"duration": horizon, "dt": dt}
    scene = load_scene(SCENE, over)
    times = [t for t in DEPOSIT_TIMES if t <= horizon + 1e-9]
    series = synth.template(scene, OBSERVABLES, EVERY, times, DEPOSIT_X)
    data = synth.synthesize(SCENE, {**over, **TRUTHS[truth]}, series, DATA_MEMBERS, noise=0.01)
    write_measured(path, data)
    return data


def cached(name: str, compute):
    """``compute()`` once: its dict of arrays/numbers is kept in CACHE/name.npz."""
    CACHE.mkdir(parents=True, exist_ok=True)
    path = CACHE / f"{name}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    t0 = time.perf_counter()
    out = compute()
    out["wall_s"] = time.perf_counter() - t0
    out["loadavg"] = os.getloadavg()[0]
    np.savez(path, **{k: np.asarray(v) for k, v in out.items()})
    return out


def write_json(path: Path, payload: dict):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=1, default=float) + "\n")
