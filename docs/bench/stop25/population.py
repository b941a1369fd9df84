"""A CMA-ES generation's cost on the seed: Problem.evaluate of B thetas x K packings.

Usage: JDEM_CPU_DEVICES=D python population.py [B] [K] [DURATION] [REPEAT]
(default 7 thetas, CMA-ES's population for 3 coefficients, x 2 packings, 0.05 s, 3 calls).
Prints the median wall time of one evaluation after its compile, per member run, and the
single member's forward run (Problem.measure_unit) in the same process.
"""

from __future__ import annotations

import statistics
import sys
import time

import jax
import numpy as np

from jdem.calibrate import synth
from jdem.calibrate.experiment import Experiment, member_scenes
from jdem.calibrate.problem import Problem
from jdem.calibrate.space import Coefficient, ParameterSpace

B, K = int(sys.argv[1]) if len(sys.argv) > 1 else 7, int(sys.argv[2]) if len(sys.argv) > 2 else 2
DURATION = float(sys.argv[3]) if len(sys.argv) > 3 else 0.05
REPEAT = int(sys.argv[4]) if len(sys.argv) > 4 else 3

space = ParameterSpace(
    (
        Coefficient("water.eta_w", 100.0, 3000.0, 900.0),
        Coefficient("water.eta_g", 0.03, 3.0, 0.4),
        Coefficient("water.s_E", 1e-4, 1e-3, 5e-4),
    )
)
scenes = member_scenes("sabo_dam_seed", {"duration": DURATION}, K)
series = synth.template(scenes[0], ["captured_fraction", "water_front"], 0.01)
problem = Problem([Experiment("seed", scenes, series, space)], space)
thetas = np.random.default_rng(0).normal(0.0, 0.3, (B, space.size))
problem.measure_unit(space.theta0)
problem.evaluate(thetas)  # compile, lists sized
walls = []
for _ in range(REPEAT):
    t0 = time.perf_counter()
    problem.evaluate(thetas)
    walls.append(time.perf_counter() - t0)
wall = statistics.median(walls)
print(
    f"devices {len(jax.devices())}: B={B} x K={K}, {DURATION} s: evaluate {wall:.3f} s "
    f"(calls {', '.join(f'{w:.3f}' for w in walls)}), {wall / (B * K):.4f} s per member run; "
    f"one member alone {problem.unit_seconds:.4f} s"
)
