"""ab_step.py variant: the law only on touching (particle, plane) entries (needs
sparse_walls.patch applied to the tree; SG, SW = 1/0: gravel, water planes; SF = 1: compact
with neighbors.flat_pairs instead of a cumsum)."""

import os
from jdem import forces
forces.SPARSE["water"] = os.environ.get("SW", "1") == "1"
forces.SPARSE["gravel"] = os.environ.get("SG", "1") == "1"
forces.SPARSE["flat"] = os.environ.get("SF", "0") == "1"
def use(on):
    forces.SPARSE["on"] = on
