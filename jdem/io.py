"""HDF5 run files: frames, particles, geometry, capture profiles and a restart point.

Layout (documented in docs/OUTPUT.md; every dataset has a ``units`` attribute):

  /            attrs: jdem_version, scene_name, scene_text, overrides (JSON), params (JSON),
                      system (JSON), dt, stride, n_frames_planned, frames_written, status
  particles/   radius (N), mass (N), kind (N; attr names = "gravel,water")
  walls/       names, point (P,3), normal (P,3);  pillars/ x, y, z0, z1, radius, water
  frames/      time (F), step (F), position (F,N,3), velocity (F,N,3), omega (F,Ng,3),
               wall_force (F,P,3), pillar_force (F,K,3), pressure (F,Nw)
  profiles/    capture profiles (jdem.observe), written at the end of a run
  restart/     the state after the last written frame (for ``jdem run --resume``)
"""

from __future__ import annotations

import dataclasses
import json

import h5py
import jax.numpy as jnp
import numpy as np

from jdem import __version__, neighbors
from jdem.params import to_dict
from jdem.state import State
from jdem.system import KIND_NAMES

FRAME_UNITS = {
    "time": "s",
    "step": "1",
    "position": "m",
    "velocity": "m/s",
    "omega": "rad/s",
    "wall_force": "N",
    "pillar_force": "N",
    "pressure": "Pa",
}


def _system_json(system) -> str:
    d = dataclasses.asdict(system)
    d["terms"] = sorted(system.terms)
    return json.dumps(d)


def _chunks(shape) -> tuple:
    """HDF5 chunk of about 1 MiB along the frame axis (every dimension >= 1)."""
    per_frame = 8 * max(1, int(np.prod(shape)))
    return (max(1, min(64, 2**20 // per_frame)),) + tuple(max(1, d) for d in shape)


class RunWriter:
    """Append-only writer of a run file; every :meth:`append` is flushed to disk."""

    def __init__(self, path, scene, resume: bool = False):
        self.scene = scene
        self.file = h5py.File(path, "a" if resume else "w")
        if not resume:
            self._create(scene)

    def _create(self, scene):
        f, system = self.file, scene.system
        f.attrs.update(
            jdem_version=__version__,
            scene_name=scene.name,
            scene_text=scene.text,
            overrides=json.dumps(scene.overrides),
            params=json.dumps(to_dict(scene.params)),
            system=_system_json(system),
            dt=scene.dt,
            stride=system.stride,
            n_frames_planned=scene.n_frames,
            frames_written=0,
            status="running",
        )
        p = scene.state.particles
        g = f.create_group("particles")
        g.create_dataset("radius", data=np.asarray(p.radius)).attrs["units"] = "m"
        g.create_dataset("mass", data=np.asarray(p.mass)).attrs["units"] = "kg"
        kind = g.create_dataset("kind", data=np.asarray(scene.kind, np.int8))
        kind.attrs.update(names=",".join(KIND_NAMES), units="1")
        w = f.create_group("walls")
        w.create_dataset("names", data=[pl.name for pl in system.planes], dtype=h5py.string_dtype())
        w.create_dataset("point", data=np.reshape([pl.point for pl in system.planes], (-1, 3)))
        w.create_dataset("normal", data=np.reshape([pl.normal for pl in system.planes], (-1, 3)))
        pg = f.create_group("pillars")
        for key in ("x", "y", "z0", "z1", "radius"):
            pg.create_dataset(
                key, data=np.asarray([getattr(pi, key) for pi in system.pillars], float)
            ).attrs["units"] = "m"
        pg.create_dataset(
            "water", data=[pi.water for pi in system.pillars], dtype=h5py.string_dtype()
        )
        fr = f.create_group("frames")
        state = scene.state
        shapes = {
            "time": (),
            "step": (),
            "position": state.position.shape,
            "velocity": state.velocity.shape,
            "wall_force": state.wall_force.shape,
            "pillar_force": state.pillar_force.shape,
            "pressure": state.pressure.shape,
        }
        if state.omega is not None:
            shapes["omega"] = state.omega.shape
        dtype = np.dtype(system.precision)
        for key, shape in shapes.items():
            if 0 in shape:
                continue  # e.g. pillar_force without pillars, pressure without water
            ds = fr.create_dataset(
                key,
                shape=(0,) + shape,
                maxshape=(None,) + shape,
                dtype=np.int64 if key == "step" else dtype,
                chunks=_chunks(shape),
            )
            ds.attrs["units"] = FRAME_UNITS[key]
        f.flush()

    @property
    def frames_written(self) -> int:
        return int(self.file.attrs["frames_written"])

    def append(self, frames, count: int | None = None):
        """Append the first ``count`` frames of a Frames pytree and flush."""
        fr = self.file["frames"]
        start = self.frames_written
        for key in fr:
            data = np.asarray(getattr(frames, key))
            data = data[:count] if count is not None else data
            ds = fr[key]
            ds.resize(start + len(data), axis=0)
            ds[start:] = data
        self.file.attrs["frames_written"] = start + (len(frames.time) if count is None else count)
        self.file.flush()

    def write_restart(self, state: State):
        """Replace the restart group with ``state`` (the state after the last written frame)."""
        if "restart" in self.file:
            del self.file["restart"]
        g = self.file.create_group("restart")
        g.attrs["frames"] = self.frames_written
        for key in (
            "position",
            "velocity",
            "force",
            "omega",
            "torque",
            "wall_force",
            "pillar_force",
            "pressure",
            "step",
            "health",
        ):
            value = getattr(state, key)
            if value is not None:
                g.create_dataset(key, data=np.asarray(value))
        for key, value in state.history.items():
            g.create_dataset(f"history/{key}", data=np.asarray(value))
        for name, cl in state.nbrs.items():
            sub = g.create_group(f"nbrs/{name}")
            nb = cl.candidates
            sub.create_dataset("idx", data=np.asarray(nb.idx))
            sub.create_dataset("pairs", data=np.asarray(cl.idx))
            sub.create_dataset("flat_pairs", data=np.asarray(cl.pairs))
            sub.create_dataset("reference_position", data=np.asarray(nb.reference_position))
            sub.attrs["cell_list_capacity"] = (
                -1 if nb.cell_list_capacity is None else int(nb.cell_list_capacity)
            )
        self.file.flush()

    def write_group(self, name: str, data: dict, units: dict):
        """Replace group ``name`` with arrays ``data`` (attrs ``units`` per dataset)."""
        if name in self.file:
            del self.file[name]
        g = self.file.create_group(name)
        for key, value in data.items():
            g.create_dataset(key, data=np.asarray(value)).attrs["units"] = units.get(key, "1")
        self.file.flush()

    def truncate(self, count: int):
        """Drop frames beyond ``count`` (written after the last restart point)."""
        for ds in self.file["frames"].values():
            ds.resize(count, axis=0)
        self.file.attrs["frames_written"] = count
        self.file.flush()

    def set_status(self, status: str):
        self.file.attrs["status"] = status
        self.file.flush()

    def close(self):
        self.file.close()


def read_frames(path) -> dict:
    """All frames of a run file as NumPy arrays, plus particles/geometry under their keys."""
    with h5py.File(path, "r") as f:
        out = {key: f["frames"][key][()] for key in f["frames"]}
        for key in f["particles"]:
            out[key] = f["particles"][key][()]
        out["wall_names"] = [
            n.decode() if isinstance(n, bytes) else n for n in f["walls/names"][()]
        ]
        out["pillars"] = {key: f["pillars"][key][()] for key in f["pillars"]}
        out["attrs"] = dict(f.attrs)
        if "profiles" in f:
            out["profiles"] = {key: f["profiles"][key][()] for key in f["profiles"]}
    return out


def run_scene_source(path) -> tuple[str, dict]:
    """(scene text, overrides) stored in a run file, to rebuild its Scene."""
    with h5py.File(path, "r") as f:
        return f.attrs["scene_text"], json.loads(f.attrs["overrides"])


def read_restart(path, scene) -> tuple[State, int]:
    """The restart State of a run file (exactly as it was in memory) and its frame count."""
    with h5py.File(path, "r") as f:
        if "restart" not in f:
            raise ValueError(f"{path}: no restart point (the run wrote no complete chunk)")
        g = f["restart"]
        dtype = np.dtype(scene.system.precision)
        state = scene.state

        def arr(key, dt=dtype):
            return jnp.asarray(g[key][()], dt)

        nbrs = {}
        for name, cl in state.nbrs.items():
            sub = g[f"nbrs/{name}"]
            idx = jnp.asarray(sub["idx"][()], jnp.int32)
            cap = int(sub.attrs["cell_list_capacity"])
            candidates = dataclasses.replace(
                cl.candidates,
                idx=idx,
                reference_position=arr(f"nbrs/{name}/reference_position"),
                max_occupancy=idx.shape[1],
                cell_list_capacity=None if cap < 0 else cap,
            )
            pairs = jnp.asarray(sub["pairs"][()], jnp.int32)
            flat = jnp.asarray(sub["flat_pairs"][()], jnp.int32)
            nbrs[name] = neighbors.ContactList(candidates, pairs, jnp.asarray(False), flat)
        state = state.replace(
            position=arr("position"),
            velocity=arr("velocity"),
            force=arr("force"),
            omega=arr("omega") if "omega" in g else None,
            torque=arr("torque") if "torque" in g else None,
            history={key: arr(f"history/{key}") for key in state.history},
            nbrs=nbrs,
            wall_force=arr("wall_force"),
            pillar_force=arr("pillar_force"),
            pressure=arr("pressure"),
            step=jnp.asarray(g["step"][()], jnp.int32),
            health=jnp.asarray(g["health"][()], jnp.int32),
        )
        return state, int(g.attrs["frames"])
