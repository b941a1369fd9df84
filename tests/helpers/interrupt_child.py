"""Child process of tests/test_interrupts.py: ``jdem run`` with a real signal at each point.

Usage: python interrupt_child.py SCENE.toml DIR. For each point (loading, compile, chunk,
hdf5, term) the process runs ``jdem run SCENE -o DIR/POINT.h5`` after arranging to send itself
SIGINT (SIGTERM for "term") at that point, through the real signal machinery; the run's
stderr goes to DIR/POINT.err. It prints the exit codes ``jdem.cli.main`` returned (JSON).
One process for all points: one JAX start-up and one compile of the scene.
"""

import json
import os
import signal
import sys
from pathlib import Path

import jax

from jdem import cli, io, placement


def signal_on_call(owner, name, call, signum):
    """Make the ``call``-th call of ``owner.name`` send ``signum`` to this process first.

    Returns a function that undoes the patch.
    """
    original, count = getattr(owner, name), [0]

    def wrapper(*args, **kwargs):
        count[0] += 1
        if count[0] == call:
            os.kill(os.getpid(), signum)
        return original(*args, **kwargs)

    setattr(owner, name, wrapper)
    return lambda: setattr(owner, name, original)


def signal_inside_second_restart_write():
    """SIGINT at the 3rd dataset of the restart point written after the first chunk."""
    original, count, undo = io.RunWriter.write_restart, [0], []

    def write_restart(self, state):
        count[0] += 1
        if count[0] == 2:  # the first call writes the frame-0 restart point at creation
            undo.append(signal_on_call(io, "write_dataset", 3, signal.SIGINT))
        return original(self, state)

    io.RunWriter.write_restart = write_restart

    def restore():
        io.RunWriter.write_restart = original
        for u in undo:
            u()

    return restore


POINTS = {
    # while placing the particles (the scene is loading, nothing is written yet)
    "loading": lambda: signal_on_call(placement, "place_blocks", 1, signal.SIGINT),
    # at the start of the first XLA compile of a chunk
    "compile": lambda: signal_on_call(jax.stages.Lowered, "compile", 1, signal.SIGINT),
    # while the second chunk runs (its result is awaited)
    "chunk": lambda: signal_on_call(jax, "block_until_ready", 2, signal.SIGINT),
    # in the middle of an HDF5 write (the restart point after the first chunk)
    "hdf5": signal_inside_second_restart_write,
    "term": lambda: signal_on_call(jax, "block_until_ready", 2, signal.SIGTERM),
}

if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)  # as a terminal gives it (a CI
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # runner may start us with signals ignored)
    scene, folder = sys.argv[1], Path(sys.argv[2])
    codes = {}
    for point, arrange in POINTS.items():
        with open(folder / f"{point}.err", "w") as err:
            sys.stderr.flush()
            saved = os.dup(2)
            os.dup2(err.fileno(), 2)
            undo = arrange()
            try:
                codes[point] = cli.main(["run", scene, "-o", str(folder / f"{point}.h5"), "-q"])
            finally:
                undo()
                sys.stderr.flush()
                os.dup2(saved, 2)
    print(json.dumps(codes))
