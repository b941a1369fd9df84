"""Process start-up of jdem: import, then load the seed scene (first in the process)."""
import time
t0 = time.perf_counter()
import jdem
t1 = time.perf_counter()
scene = jdem.load_scene("sabo_dam_seed")
t2 = time.perf_counter()
print(f"import {t1 - t0:.2f} s, load_scene {t2 - t1:.2f} s")
