"""ab_step.py variant: the gravel-wall law's force, torque and history staged
(jdem.staging.stage) before their sums."""

from jdem import forces
from jdem.staging import stage
ORIG = forces._gravel_fixed
def staged(gap, n, x, v, w, p, history, cp, params, system):
    f, torque, hist = ORIG(gap, n, x, v, w, p, history, cp, params, system)
    gate = x[0, 0] == x[0, 0]
    xi, theta = hist
    arrs = [a for a in (f, torque, xi, theta) if a is not None]
    out = list(stage(gate, *arrs))
    res = [None if a is None else out.pop(0) for a in (f, torque, xi, theta)]
    return res[0], res[1], (res[2], res[3])
def use(on):
    forces._gravel_fixed = staged if on else ORIG
