"""The "gw" entries (gap < r + skin) of every frame of a seed run file (docs/PERFORMANCE.md
T14: the list's capacity floor).

    PYTHONSAFEPATH=1 PYTHONPATH=<tree> python wall_entries.py RUN_FILE [SCENE]

SCENE (default sabo_dam_seed) gives the radii, planes and skin. Prints the entries every
10 frames, the largest count and the gravel count.
"""

import sys

import h5py
import numpy as np

import jdem

scene = jdem.load_scene(sys.argv[2] if len(sys.argv) > 2 else "sabo_dam_seed")
system = scene.system
ng = system.n_gravel
r = np.asarray(scene.state.particles.radius)[:ng]
normal = np.asarray([p.normal for p in system.planes])
point = np.asarray([p.point for p in system.planes])
with h5py.File(sys.argv[1], "r") as f:
    x = f["frames/position"][:, :ng]
gap = np.einsum("fikc,kc->fik", x[:, :, None] - point, normal)
entries = (gap < r[:, None] + system.skin).sum((1, 2))
print("entries every 10 frames", entries[::10].tolist())
print("largest", int(entries.max()), "at frame", int(entries.argmax()), "gravel", ng)
