"""How much a point's loss depends on the contact lists' widths (docs/FIT.md, "Why the widths
matter").

On the reduced joint twin's fit on smooth profiles (width 1e-3 m:
calibration/results/joint_twin_smooth.toml, its fitted values from joint_twin_smooth.fit.json)
and the fit's own packings:

- ``loss``: each experiment's part of the loss 0.5 |r|^2 (without the packing-spread weights)
  on the lists as set up, again in the same process (the same program: the same bits), and
  after one doubling of every list;
- ``divergence``: on one packing of the a = 1 collapse, the largest velocity difference
  between the two widths after 1, 2, 5 and 20 frames of one compiled rollout, and after 50
  steps each compiled alone (0: a single step rounds the same at both widths).

Writes calibration/results/list_widths.json. About 5 minutes on one core:

    nice .venv/bin/python calibration/studies/list_widths.py
"""

from __future__ import annotations

import json

import jax
import numpy as np
from common import ROOT, write_json

from jdem import checked
from jdem.calibrate.fit import build_problem
from jdem.calibrate.spec import load_fit
from jdem.integrate import make_rollout, make_step

SPEC = ROOT / "results" / "joint_twin_smooth.toml"
FIT = ROOT / "results" / "joint_twin_smooth.fit.json"
OUT = ROOT / "results" / "list_widths.json"
COLLAPSE = "collapse_a1"
FRAMES = (1, 2, 5, 20)
STEPS = 50


def losses(problem, theta) -> dict:
    """Each experiment's part of 0.5 |r|^2 at ``theta``."""
    ev = problem.evaluate(theta[None])
    cuts = np.cumsum([e.size for e in problem.experiments])[:-1]
    parts = np.split(ev.residuals[0], cuts)
    return {
        e.name: float(0.5 * np.sum(r**2)) for e, r in zip(problem.experiments, parts, strict=True)
    }


def divergence(exp) -> dict:
    """Max |v difference| [m/s] between the set-up and the doubled lists of one packing."""
    narrow = jax.tree_util.tree_map(lambda a: a[0], exp.states)
    wide = checked.widen(narrow, exp.system)
    params = exp.base_params

    def gap(a, b):
        return float(np.max(np.abs(np.asarray(a.velocity) - np.asarray(b.velocity))))

    out = {}
    for frames in FRAMES:
        rollout = jax.jit(make_rollout(exp.system, frames))
        out[f"rollout_{frames}_frames"] = gap(rollout(narrow, params)[0], rollout(wide, params)[0])
    step = jax.jit(make_step(exp.system))
    a, b = narrow, wide
    for _ in range(STEPS):
        a, b = step(a, params), step(b, params)
    out[f"steps_{STEPS}_alone"] = gap(a, b)
    return out


def main():
    spec = load_fit(SPEC)
    problem, _ = build_problem(spec, log=lambda line: None)
    fitted = json.loads(FIT.read_text())["parameters"]
    theta = problem.space.theta([fitted[n]["value"] for n in problem.space.names])
    result = {"theta": theta.tolist(), "set_up_widths": problem.list_widths()}
    result["loss"] = {"set_up": losses(problem, theta), "set_up_again": losses(problem, theta)}
    for exp in problem.experiments:
        exp.states = checked.widen(exp.states, exp.system)
    result["doubled_widths"] = problem.list_widths()
    result["loss"]["doubled"] = losses(problem, theta)
    problem, _ = build_problem(spec, log=lambda line: None, members=1)  # one packing, set up
    (exp,) = [e for e in problem.experiments if e.name == COLLAPSE]
    result["divergence"] = {COLLAPSE: divergence(exp)}
    write_json(OUT, result)
    for key, parts in result["loss"].items():
        print(key, {k: round(v, 3) for k, v in parts.items()})
    print("max |dv| [m/s]", result["divergence"][COLLAPSE])


if __name__ == "__main__":
    main()
