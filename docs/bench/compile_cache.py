"""`jdem run` of a short seed run without a compilation cache, with an empty one (the first run
fills it) and with the filled one, alternating, in fresh processes (docs/PERFORMANCE.md, T7).

    .venv/bin/python docs/bench/compile_cache.py [PAIRS] [DURATION_S]

Prints, per run, the process wall time and the runner's own line (compile seconds, throughput),
and checks that the cached run's frames equal the uncached run's bit for bit.
"""

import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

PAIRS = int(sys.argv[1]) if len(sys.argv) > 1 else 3
DURATION = float(sys.argv[2]) if len(sys.argv) > 2 else 0.1


def run(cache: str, out: Path) -> tuple[float, float]:
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["JDEM_COMPILATION_CACHE"] = cache
    cmd = ["jdem", "run", "sabo_dam_seed", "--set", f"duration={DURATION}", "-q", "-o", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    line = [s for s in proc.stdout.splitlines() + proc.stderr.splitlines() if "wrote" in s][-1]
    compile_s = float(re.search(r"compile ([0-9.]+) s", line).group(1))
    print(f"  {wall:6.1f} s wall | {line}", flush=True)
    return wall, compile_s


def positions(path: Path) -> np.ndarray:
    with h5py.File(path) as f:
        return f["frames/position"][...]


with tempfile.TemporaryDirectory() as tmp:
    tmp = Path(tmp)
    rows = []
    for pair in range(PAIRS):
        cache = str(tmp / f"cache{pair}")
        load = os.getloadavg()[0]
        print(f"pair {pair + 1}: no cache, empty cache, filled cache; load {load:.1f}")
        off = run("off", tmp / "off.h5")
        cold = run(cache, tmp / "cold.h5")
        warm = run(cache, tmp / "warm.h5")
        same = all(
            np.array_equal(positions(tmp / "off.h5"), positions(tmp / name))
            for name in ("cold.h5", "warm.h5")
        )
        rows.append((off, cold, warm, same))
    print("| | no cache | empty cache (fills it) | filled cache | frames equal |")
    print("| --- | --- | --- | --- | --- |")
    for name, k in (("process wall [s]", 0), ("compile [s]", 1)):
        cells = [", ".join(f"{r[i][k]:.1f}" for r in rows) for i in range(3)]
        print(f"| {name} | {' | '.join(cells)} | {all(r[3] for r in rows)} |")
