"""Whole seed runs with the gravel-wall law staged or not, alternating in one process (T13):

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python docs/bench/stop21/seed_stage.py ROUNDS 0,1

"1" stages (docs/bench/stop20/stage_walls.py); the integrate module's cached programs are
cleared before each run so that each run compiles its own. Writes $TMPDIR/stage_<0|1>.h5 (default /tmp).
"""
import os, sys, time
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "stop20"))
import stage_walls
import jdem
from jdem import integrate
from jdem.runner import run
rounds = int(sys.argv[1])
order = [s == "1" for s in sys.argv[2].split(",")] if len(sys.argv) > 2 else [False, True]
for r in range(rounds):
    for on in order:
        stage_walls.use(on)
        for f in vars(integrate).values():
            if hasattr(f, "cache_clear"):
                f.cache_clear()
        scene = jdem.load_scene("sabo_dam_seed")
        t0 = time.perf_counter()
        result, final = run(scene, os.path.join(os.environ.get("TMPDIR", "/tmp"), f"stage_{int(on)}.h5"), progress=False)
        wall = time.perf_counter() - t0
        print(f"round {r+1} staged={on}: wall {wall:.1f} s compile {result.compile_seconds:.1f} s "
              f"simulation {wall - result.compile_seconds:.1f} s replays {result.replays} "
              f"load {os.getloadavg()[0]:.1f}", flush=True)
