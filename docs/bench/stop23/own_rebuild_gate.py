"""ens_ab.py variant: the rebuild makes its staging gate from the positions, as before stop
23, so that ``vmap`` batches it and drops the rebuild's staging (T15)."""

from jdem import neighbors

REBUILD = neighbors.rebuild


def _own_gate(lists, position, radius, system, gate=None):
    return REBUILD(lists, position, radius, system)


def use(on):
    neighbors.rebuild = _own_gate if on else REBUILD
