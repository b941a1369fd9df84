"""Count neighbour-list rebuilds over the full seed run (works on the before and after trees).

Usage: PYTHONPATH=<tree> python count_rebuilds.py OUT.json [duration] [key=value ...]
(scene overrides, e.g. neighbor.skin=0.0015).
Steps the scene's own step (jdem.integrate.make_step) in a lax.scan of one frame (system.stride
steps), counting the steps at which any list's Verlet reference position changed; the host
loops over the frames; overflow is handled by jdem.checked.call (widen and replay the frame).
"""

import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jdem
import jdem.scene
from jdem import checked
from jdem.integrate import make_step

out_path = sys.argv[1]
over = {"duration": float(sys.argv[2])} if len(sys.argv) > 2 else {}
over.update(jdem.scene.parse_override(a) for a in sys.argv[3:])
scene = jdem.load_scene("sabo_dam_seed", over)
system, params = scene.system, scene.params
step = make_step(system)


def frame(state, params):
    def body(carry, _):
        s, count = carry
        new = step(s, params)
        moved = [
            jnp.any(
                new.nbrs[n].candidates.reference_position != s.nbrs[n].candidates.reference_position
            )
            for n in new.nbrs
        ]
        rebuilt = jnp.any(jnp.stack(moved))
        per = jnp.stack([m.astype(jnp.int32) for m in moved] + [rebuilt.astype(jnp.int32)])
        return (new, count + per), None

    z = jnp.zeros(len(state.nbrs) + 1, jnp.int32)
    (s, c), _ = jax.lax.scan(body, (state, z), None, length=system.stride)
    return s, c


fn = jax.jit(frame)
state = scene.state
names = list(state.nbrs) + ["any"]
counts, t_run, t_first, replays = [], 0.0, None, 0
t0 = time.perf_counter()
for f in range(scene.n_frames):
    t1 = time.perf_counter()
    (new, c), state, w = checked.call(lambda s: jax.block_until_ready(fn(s, params)), state, system)
    dt_ = time.perf_counter() - t1
    if t_first is None:
        t_first = dt_
    else:
        t_run += dt_
    replays += w
    counts.append(np.asarray(c).tolist())
    state = new
total = np.sum(counts, 0)
res = {
    "tree": os.environ.get("PYTHONPATH"),
    "n_frames": scene.n_frames,
    "stride": system.stride,
    "steps": scene.n_frames * system.stride,
    "lists": names,
    "rebuilds_per_list": total.tolist(),
    "steps_with_a_rebuild": int(total[-1]),
    "per_frame": counts,
    "first_frame_s_incl_compile": t_first,
    "rest_s": t_run,
    "us_per_step_after_first": 1e6 * t_run / ((scene.n_frames - 1) * system.stride),
    "replays": replays,
    "wall_s": time.perf_counter() - t0,
    "loadavg": os.getloadavg(),
}
json.dump(res, open(out_path, "w"), indent=1)
print({k: v for k, v in res.items() if k != "per_frame"})
