"""Whole seed runs (`jdem.runner.run`, 1.2 s) with different Verlet skins, alternating in one
process (docs/PERFORMANCE.md, T12). The skin is a numerical parameter: the contacts are the same
(every pair within r_i + r_j + skin is listed, rebuilt when a particle moved skin/2), only the
list lengths and the rebuild count change.

    PYTHONSAFEPATH=1 python docs/bench/stop20/seed_skin.py SKIN_MM,SKIN_MM,... ROUNDS [OUTDIR]

Keeps each skin's last run file (OUTDIR/seed_skin_<mm>.h5) for compare_profiles.py.
"""

import os
import sys
import time

import jdem
from jdem import neighbors
from jdem.runner import run

skins = [float(s) for s in sys.argv[1].split(",")]
rounds = int(sys.argv[2])
out = sys.argv[3] if len(sys.argv) > 3 else "."
for r in range(rounds):
    for mm in skins:
        scene = jdem.load_scene("sabo_dam_seed", {"neighbor.skin": mm * 1e-3})
        path = os.path.join(out, f"seed_skin_{mm:g}.h5")
        t0 = time.perf_counter()
        result, final = run(scene, path, progress=False)
        wall = time.perf_counter() - t0
        rate = result.n_particles * result.steps / (wall - result.compile_seconds)
        print(
            f"round {r + 1} skin {mm:g} mm: {result.steps} steps, wall {wall:.1f} s, "
            f"compile {result.compile_seconds:.1f} s, simulation {wall - result.compile_seconds:.1f} s, "
            f"replays {result.replays}, {rate / 1e6:.2f} M p-steps/s after compile, "
            f"lists {neighbors.sizes(final.nbrs)}, load {os.getloadavg()[0]:.1f}",
            flush=True,
        )
