"""Whole seed runs with a step variant on or off, alternating in one process (T13):

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop21/seed_stage.py ROUNDS 0,1 [VARIANT]

VARIANT is a module of docs/bench/stop20 with ``use(on)``: ``stage_walls`` (default: the
gravel-wall law staged) or ``sparse_toggle`` (the law on touching plane entries; the tree needs
docs/bench/stop20/sparse_walls.patch, and SG / SW pick the gravel and water planes). The
integrate module's cached programs are cleared before each run so that each run compiles its
own. Writes $TMPDIR/<VARIANT>_<0|1>.h5 (default /tmp).
"""

import importlib
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "stop20"))
import jdem  # noqa: E402
from jdem import integrate  # noqa: E402
from jdem.runner import run  # noqa: E402

rounds = int(sys.argv[1])
order = [s == "1" for s in sys.argv[2].split(",")] if len(sys.argv) > 2 else [False, True]
name = sys.argv[3] if len(sys.argv) > 3 else "stage_walls"
variant = importlib.import_module(name)
for r in range(rounds):
    for on in order:
        variant.use(on)
        for f in vars(integrate).values():
            if hasattr(f, "cache_clear"):
                f.cache_clear()
        scene = jdem.load_scene("sabo_dam_seed")
        path = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"{name}_{int(on)}.h5")
        t0 = time.perf_counter()
        result, final = run(scene, path, progress=False)
        wall = time.perf_counter() - t0
        print(
            f"round {r + 1} {name}={on}: wall {wall:.1f} s compile {result.compile_seconds:.1f} s "
            f"simulation {wall - result.compile_seconds:.1f} s replays {result.replays} "
            f"load {os.getloadavg()[0]:.1f}",
            flush=True,
        )
