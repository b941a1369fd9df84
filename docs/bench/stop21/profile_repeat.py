"""The profile's per-piece timing: best of 2 calls against best of 15 (docs/PERFORMANCE.md, T13).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree at 68e04a8> python docs/bench/stop21/profile_repeat.py

Runs `jdem.bench.speed.profile_pieces` on the seed's initial state with `_time`'s repeat set to
2 and 15, alternating (the tree at 68e04a8 has `_time(fn, *args, repeat=2)`).
"""
import jax, jdem
from jdem.bench import speed
scene = jdem.load_scene("sabo_dam_seed")
orig = speed._time
for rep in (2, 15, 2, 15):
    speed._time = lambda fn, *a, repeat=2: orig(fn, *a, repeat=rep)
    pp = speed.profile_pieces(scene, scene.state, scene.params, 10)
    print(rep, {k: round(v * 1e6) for k, v in pp.items() if k.endswith("_s") and not isinstance(v, dict)})
