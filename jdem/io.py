"""HDF5 run files: frames, particles, geometry, capture profiles and a restart point.

Layout (documented in docs/OUTPUT.md; every dataset has a ``units`` attribute):

  /            attrs: jdem_version, scene_name, scene_text, overrides (JSON), params (JSON),
                      system (JSON), fingerprint (JSON), dt, stride, duration,
                      n_frames_planned, frames_written, status
  particles/   radius (N), mass (N), kind (N; attr names = "gravel,water")
  walls/       names, point (P,3), normal (P,3);  pillars/ x, y, z0, z1, radius, water
  frames/      time (F), step (F), position (F,N,3), velocity (F,N,3), omega (F,Ng,3),
               wall_force (F,P,3), pillar_force (F,K,3), pressure (F,Nw); with logs
               log_position (F,L,3), log_orientation (F,L,4), log_velocity, log_omega (F,L,3)
  logs/        (with logs) mass (L), inertia (L,3), radius (L), offsets (L,S,3), present (L,S),
               impermeable (L)
  profiles/    capture profiles (jdem.observe), written at the end of a run
  restart/     the state after the last written frame (for ``jdem run --resume``)

Numeric datasets carry Fletcher-32 checksums, so a damaged file is found when it is opened
(:func:`check_run_file`), not after a compile. :class:`RunWriter` writes through
:class:`jdem.outputs.H5File`: locked for the run, created under a temporary name and renamed
into place once it holds its frame-0 restart point, disk reserved before and flushed after
every chunk; ``status`` says "complete" only at the end.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np

from jdem import neighbors, outputs
from jdem._version import __version__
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
    "log_position": "m",
    "log_orientation": "1",  # unit quaternion (w, x, y, z), body frame to flume frame
    "log_velocity": "m/s",
    "log_omega": "rad/s",
}
LOG_KEYS = ("position", "orientation", "velocity", "omega", "force", "torque")
"""The logs' evolving state in a restart point (restart/logs/...)."""
LOG_UNITS = {"orientation": "1", "force": "N", "torque": "N m", "mass": "kg",
             "inertia": "kg m^2", "radius": "m", "offsets": "m", "present": "1", "impermeable": "1",
             "position": "m", "velocity": "m/s", "omega": "rad/s"}  # fmt: skip
"""Units of the logs' datasets (logs/ and restart/logs/)."""
RESTART_UNITS = {
    **FRAME_UNITS,
    "force": "N",
    "torque": "N m",
    "health": "1",
    "history": "m",  # tangential spring displacement xi
    "history_roll": "rad",  # accumulated rolling angle
    "idx": "1",
    "pairs": "1",
    "reference_position": "m",
}
STATE_KEYS = (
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
)
REQUIRED_ATTRS = (
    "scene_name",
    "scene_text",
    "overrides",
    "params",
    "system",
    "stride",
    "n_frames_planned",
    "frames_written",
    "status",
)
OUTPUT_FIELDS = ("stride", "chunk_frames")
"""System fields that only shape the output: a resumed run may differ in chunk_frames."""


class RunFileError(ValueError):
    """A run file is missing, unreadable, damaged, or does not fit the scene it is used with."""


def _system_json(system) -> str:
    d = dataclasses.asdict(system)
    d["terms"] = sorted(system.terms)
    return json.dumps(d)


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def fingerprint(scene) -> dict:
    """What a restart point must share with the scene besides its System and Params JSON.

    ``particles``: radii, masses, kinds; ``initial_state``: the start positions and velocities.
    """
    p, st = scene.state.particles, scene.state
    out = {
        "particles": _digest(p.radius, p.mass, scene.kind),
        "initial_state": _digest(st.position, st.velocity),
    }
    if st.logs is not None:
        lg = st.logs
        out["logs"] = _digest(lg.mass, lg.inertia, lg.offsets, lg.position, lg.orientation)
    return out


def _chunks(shape) -> tuple:
    """HDF5 chunk of about 1 MiB along the frame axis (every dimension >= 1)."""
    per_frame = 8 * max(1, int(np.prod(shape)))
    return (max(1, min(64, 2**20 // per_frame)),) + tuple(max(1, d) for d in shape)


def write_dataset(group, name: str, data, units: str, **attrs):
    """A dataset with a ``units`` attribute; numeric, non-empty arrays get a checksum."""
    data = np.asarray(data)
    checksum = data.dtype.kind in "biuf" and data.ndim > 0 and data.size > 0
    ds = group.create_dataset(name, data=data, fletcher32=checksum)
    ds.attrs.update(units=units, **attrs)
    return ds


def _strings(group, name: str, values):
    ds = group.create_dataset(name, data=list(values), dtype=h5py.string_dtype())
    ds.attrs["units"] = "1"


def _nbytes(tree) -> int:
    """Bytes of the arrays in a pytree (None leaves are empty)."""
    return sum(np.asarray(a).nbytes for a in jax.tree_util.tree_leaves(tree))


RESERVE_FACTOR = 2
"""Disk reserved before a write: twice its arrays' bytes (checksums, HDF5 metadata, the old
restart point kept until the new one is in place), plus :data:`jdem.outputs.RESERVE_SLACK`."""


class RunWriter:
    """Append-only writer of a run file (:class:`jdem.outputs.H5Output`: locked, created
    atomically at the first flush, disk reserved and flushed at every :meth:`append`)."""

    def __init__(self, path, scene, resume: bool = False):
        self.scene = scene
        self.file = outputs.H5File(path, resume=resume)
        if not resume:
            with self.file.writing():
                self._create(scene)
            self.write_restart(scene.state)

    def _reserve(self, tree):
        self.file.reserve(RESERVE_FACTOR * _nbytes(tree) + outputs.RESERVE_SLACK)

    def _create(self, scene):
        f, system = self.file, scene.system
        f.attrs.update(
            jdem_version=__version__,
            scene_name=scene.name,
            params=json.dumps(to_dict(scene.params)),
            fingerprint=json.dumps(fingerprint(scene)),
            dt=scene.dt,
            stride=system.stride,
            frames_written=0,
            status="running",
        )
        self._plan(scene)
        p = scene.state.particles
        g = f.create_group("particles")
        write_dataset(g, "radius", p.radius, "m")
        write_dataset(g, "mass", p.mass, "kg")
        write_dataset(g, "kind", np.asarray(scene.kind, np.int8), "1", names=",".join(KIND_NAMES))
        w = f.create_group("walls")
        _strings(w, "names", [pl.name for pl in system.planes])
        write_dataset(w, "point", np.reshape([pl.point for pl in system.planes], (-1, 3)), "m")
        write_dataset(w, "normal", np.reshape([pl.normal for pl in system.planes], (-1, 3)), "1")
        pg = f.create_group("pillars")
        for key in ("x", "y", "z0", "z1", "radius"):
            write_dataset(pg, key, [getattr(pi, key) for pi in system.pillars], "m")
        _strings(pg, "water", [pi.water for pi in system.pillars])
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
        if state.logs is not None:
            lg = f.create_group("logs")
            for key in ("mass", "inertia", "radius", "offsets", "present", "impermeable"):
                write_dataset(lg, key, getattr(state.logs, key), LOG_UNITS[key])
            for key in ("position", "orientation", "velocity", "omega"):
                shapes[f"log_{key}"] = getattr(state.logs, key).shape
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
                fletcher32=True,
            )
            ds.attrs["units"] = FRAME_UNITS[key]

    def set_plan(self, scene):
        """Record what the scene asks for: text, overrides, System, duration, frames."""
        with self.file.writing():
            self._plan(scene)
        self.file.flush()

    def _plan(self, scene):
        self.file.attrs.update(
            scene_text=scene.text,
            overrides=json.dumps(scene.overrides),
            system=_system_json(scene.system),
            duration=float(scene.config["duration"]),
            n_frames_planned=scene.n_frames,
        )

    @property
    def frames_written(self) -> int:
        return int(self.file.attrs["frames_written"])

    def append(self, frames, count: int | None = None):
        """Append the first ``count`` frames of a Frames pytree and flush."""
        self._reserve(frames)
        with self.file.writing():
            fr = self.file["frames"]
            start = self.frames_written
            for key in fr:
                data = np.asarray(getattr(frames, key))
                data = data[:count] if count is not None else data
                ds = fr[key]
                ds.resize(start + len(data), axis=0)
                ds[start:] = data
            written = start + (len(frames.time) if count is None else count)
            self.file.attrs["frames_written"] = written
        self.file.flush()

    def write_restart(self, state: State):
        """Replace the restart group with ``state`` (the state after the last written frame).

        The new group is written beside the old one and then moved into place, so the file
        always holds one complete restart point.
        """
        self._reserve(state)
        with self.file.writing():
            self._restart_group(state)
        self.file.flush()

    def _restart_group(self, state: State):
        g = self.file.create_group("restart_new")
        g.attrs["frames"] = self.frames_written
        for key in STATE_KEYS:
            value = getattr(state, key)
            if value is not None:
                write_dataset(g, key, value, RESTART_UNITS[key])
        for key, value in state.history.items():
            unit = RESTART_UNITS["history_roll" if key.endswith("_roll") else "history"]
            write_dataset(g, f"history/{key}", value, unit)
        if state.logs is not None:
            for key in LOG_KEYS:
                write_dataset(g, f"logs/{key}", getattr(state.logs, key), LOG_UNITS[key])
        for name, cl in state.nbrs.items():
            sub = g.create_group(f"nbrs/{name}")
            nb = cl.candidates
            write_dataset(sub, "idx", nb.idx, "1")
            write_dataset(sub, "pairs", cl.idx, "1")
            write_dataset(sub, "flat_pairs", cl.pairs, "1")
            write_dataset(sub, "reference_position", nb.reference_position, "m")
            sub.attrs["cell_list_capacity"] = (
                -1 if nb.cell_list_capacity is None else int(nb.cell_list_capacity)
            )
            sub.attrs["cell_capacity"] = cl.cell_capacity
        if "restart" in self.file:
            del self.file["restart"]
        self.file.move("restart_new", "restart")

    def write_group(self, name: str, data: dict, units: dict):
        """Replace group ``name`` with arrays ``data`` (attrs ``units`` per dataset)."""
        self._reserve(data)
        with self.file.writing():
            if name in self.file:
                del self.file[name]
            g = self.file.create_group(name)
            for key, value in data.items():
                write_dataset(g, key, value, units.get(key, "1"))
        self.file.flush()

    def truncate(self, count: int):
        """Drop frames beyond ``count`` (written after the last restart point)."""
        with self.file.writing():
            for ds in self.file["frames"].values():
                ds.resize(count, axis=0)
            self.file.attrs["frames_written"] = count
        self.file.flush()

    def set_status(self, status: str):
        """Record the run's status; nothing is written once a write has failed (the file
        stays as it was at its last flush: status "running", resumable)."""
        if self.file.failed:
            return
        with self.file.writing():
            self.file.attrs["status"] = status
        self.file.flush()

    def close(self):
        self.file.close()


def _os_error(path, err: Exception) -> RunFileError:
    """A RunFileError that says what HDF5's message means for the user."""
    text = str(err)
    if "truncated file" in text:
        why = "is truncated (cut off while being written or copied); it cannot be read"
    elif "file signature not found" in text:
        why = "is not an HDF5 file"
    elif "lock" in text:
        why = "is open in another process (is a run still writing it?); wait for it to end"
    elif isinstance(err, IsADirectoryError) or Path(path).is_dir():
        why = "is a directory, not a run file; give the .h5 file"
    else:
        why = f"cannot be opened ({text})"
    return RunFileError(f"run file {str(path)!r} {why}")


def open_run_file(path, mode: str = "r"):
    """h5py.File(path, mode) with the user's error for a missing, locked or damaged file."""
    if mode == "r" and not Path(path).exists():
        raise RunFileError(f"run file {str(path)!r} does not exist")
    try:
        return h5py.File(path, mode)
    except (OSError, ValueError) as err:
        raise _os_error(path, err) from err


def _read_all(f) -> str | None:
    """Name of the first object of an open file that cannot be read back, or None."""
    bad = []

    def visit(name, obj):
        if bad:
            return
        try:
            if isinstance(obj, h5py.Dataset):
                obj[()]
            dict(obj.attrs)
        except (OSError, KeyError, RuntimeError, ValueError, TypeError) as err:
            bad.append(f"{name} ({err})")

    try:
        f.visititems(visit)
    except (OSError, KeyError, RuntimeError, ValueError, TypeError) as err:
        return f"the group structure ({err})"
    return bad[0] if bad else None


def _inconsistency(f) -> str | None:
    """What does not add up between the attributes, frames and restart point, or None."""
    n = int(f.attrs["frames_written"])
    for key, ds in f["frames"].items():
        if ds.shape[0] < n:
            return f"frames/{key} has {ds.shape[0]} frames, frames_written says {n}"
    if "restart" not in f:
        return None
    g = f["restart"]
    k = int(g.attrs.get("frames", -1))
    if not 0 <= k <= n:
        return f"the restart point is at frame {k}, the file has {n}"
    if "step" in g and k > 0 and int(g["step"][()]) != int(f["frames/step"][k - 1]):
        return f"restart/step {int(g['step'][()])} is not the step of frame {k}"
    return None


def _mark_corrupt(path, why: str):
    """Best effort: record in the file's status that it is damaged (keeps the status true)."""
    try:
        with h5py.File(path, "r+") as f:
            f.attrs["status"] = f"corrupt: {why}; not resumable"
    except (OSError, KeyError, RuntimeError, ValueError):
        pass


def check_run_file(path) -> dict:
    """Open a run file, read every object back (checksums) and return its root attributes.

    Raises:
      RunFileError for a missing path, a directory, a file that is not HDF5, truncated,
      locked by a running writer, not a jdem run file, damaged (the first unreadable object
      is named and the status set to "corrupt: ..."), or inconsistent.
    """
    with open_run_file(path, "r") as f:
        try:
            attrs = dict(f.attrs)
        except (OSError, KeyError, RuntimeError, ValueError) as err:
            raise RunFileError(
                f"run file {str(path)!r} is corrupted: its attributes ({err})"
            ) from err
        missing = [a for a in REQUIRED_ATTRS if a not in attrs]
        if missing or "frames" not in f:
            raise RunFileError(
                f"{str(path)!r} is not a jdem run file (missing {', '.join(missing) or 'frames'})"
            )
        bad = _read_all(f)
        wrong = None if bad else _inconsistency(f)
    if bad and "filter returned failure" in bad:
        bad = f"{bad.split(' ')[0]} (its checksum fails)"
    if bad:
        _mark_corrupt(path, f"{bad} unreadable")
        raise RunFileError(
            f"run file {str(path)!r} is corrupted: {bad} cannot be read back; the file "
            f"cannot be trusted and the run cannot be resumed: start a new run"
        )
    if wrong:
        raise RunFileError(
            f"run file {str(path)!r} is inconsistent: {wrong}; it cannot be resumed: "
            f"start a new run"
        )
    return attrs


def read_frames(path) -> dict:
    """All frames of a run file as NumPy arrays, plus particles/geometry under their keys
    (``pillars``, and ``logs`` with logs: dicts of the groups' datasets).

    Raises RunFileError (see :func:`check_run_file`) for a missing or damaged file, or one
    without frames.
    """
    attrs = check_run_file(path)
    if int(attrs["frames_written"]) == 0:
        raise RunFileError(f"run file {str(path)!r} has no frames yet (status: {attrs['status']})")
    with open_run_file(path, "r") as f:
        out = {key: f["frames"][key][()] for key in f["frames"]}
        for key in f["particles"]:
            out[key] = f["particles"][key][()]
        out["wall_names"] = [
            n.decode() if isinstance(n, bytes) else n for n in f["walls/names"][()]
        ]
        out["pillars"] = {key: f["pillars"][key][()] for key in f["pillars"]}
        if "logs" in f:
            out["logs"] = {key: f["logs"][key][()] for key in f["logs"]}
        out["attrs"] = dict(f.attrs)
        if "profiles" in f:
            out["profiles"] = {key: f["profiles"][key][()] for key in f["profiles"]}
    return out


def run_scene_source(path) -> tuple[str, str, dict]:
    """(scene name, scene text, overrides) stored in a run file, to rebuild its Scene."""
    with open_run_file(path, "r") as f:
        return f.attrs["scene_name"], f.attrs["scene_text"], json.loads(f.attrs["overrides"])


FIRST = ("n_gravel", "n_water", "terms", "law", "precision")
"""System fields named first when a scene differs from a run file's (they say the most)."""


def _show_json(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else f"{text[:57]}..."


def _json_differences(stored: dict, current: dict, prefix: str, skip=()) -> list[str]:
    out = []
    keys = sorted(
        set(stored) | set(current),
        key=lambda k: (k not in FIRST, FIRST.index(k) if k in FIRST else 0, k),
    )
    for key in keys:
        if key in skip:
            continue
        a, b = stored.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _json_differences(a, b, f"{prefix}{key}.")
        elif a != b and _names(a) and _names(b):
            only_a, only_b = sorted(set(a) - set(b)), sorted(set(b) - set(a))
            out.append(f"{prefix}{key}: file only {only_a}, scene only {only_b}")
        elif a != b:
            out.append(f"{prefix}{key}: file {_show_json(a)}, scene {_show_json(b)}")
    return out


def _names(value) -> bool:
    return isinstance(value, list) and all(isinstance(v, str) for v in value)


def scene_differences(attrs: dict, scene) -> list[str]:
    """How ``scene`` differs from the scene that wrote a run file (its restart point's shapes
    and physics): System fields other than the output ones, Params, particles, initial state.
    """
    out = _json_differences(
        json.loads(attrs["system"]), json.loads(_system_json(scene.system)), "", OUTPUT_FIELDS
    )
    out += _json_differences(json.loads(attrs["params"]), to_dict(scene.params), "params.")
    stored = json.loads(attrs.get("fingerprint", "{}"))
    current = fingerprint(scene)
    out += [
        f"{key.replace('_', ' ')} (another packing, sizes or seed)"
        for key in stored
        if stored[key] != current[key]
    ]
    return out


def read_restart(path, scene) -> tuple[State, int]:
    """The restart State of a run file (exactly as it was in memory) and its frame count."""
    with open_run_file(path, "r") as f:
        if "restart" not in f:
            raise RunFileError(
                f"run file {str(path)!r} has no restart point (written by a jdem that stored one "
                f"only after the first chunk): start a new run"
            )
        g = f["restart"]
        dtype = np.dtype(scene.system.precision)
        state = scene.state

        def arr(key, dt=dtype):
            return jnp.asarray(g[key][()], dt)

        nbrs = {}
        for name, cl in state.nbrs.items():
            if f"nbrs/{name}" not in g or "pairs" not in g[f"nbrs/{name}"]:
                raise RunFileError(
                    f"run file {str(path)!r}: its restart point predates the {name!r} pair "
                    f"rows; it cannot be resumed: start a new run"
                )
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
            cell_capacity = int(sub.attrs.get("cell_capacity", cl.cell_capacity))
            nbrs[name] = neighbors.ContactList(
                candidates, pairs, jnp.asarray(False), flat, cell_capacity
            )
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
        if state.logs is not None:
            logs = {key: arr(f"logs/{key}") for key in LOG_KEYS}
            state = state.replace(logs=state.logs.replace(**logs))
        return state, int(g.attrs["frames"])


NOT_RESUMABLE = ("failed", "corrupt")
"""Status prefixes of a file that cannot be resumed (a resumed failure fails again)."""


def check_resume(path, scene) -> dict:
    """Check that the run file ``path`` can be continued by ``scene``; return its attributes.

    Raises:
      RunFileError when the file is damaged (:func:`check_run_file`), failed, belongs to
      another scene (:func:`scene_differences`), spaces its frames differently, or already
      holds more frames than ``scene`` asks for.
    """
    attrs = check_run_file(path)
    where = f"run file {str(path)!r}"
    status = str(attrs["status"])
    if status.startswith(NOT_RESUMABLE):
        raise RunFileError(
            f"{where} cannot be resumed: its status is {status!r}; a resumed failure fails "
            f"again the same way: change the scene and start a new run"
        )
    differences = scene_differences(attrs, scene)
    if differences:
        more = len(differences) - 4
        shown = "; ".join(differences[:4]) + (f" (and {more} more)" if more > 0 else "")
        raise RunFileError(
            f"{where} was written by scene {attrs['scene_name']!r}, which differs from the "
            f"scene {scene.name!r} given to resume it: {shown}. A resumed run continues "
            f"exactly the run in the file (only duration, chunk_frames and observe.* may "
            f"change): resume it with `jdem run --resume {path}`, or start a new run"
        )
    if int(attrs["stride"]) != scene.system.stride:
        raise RunFileError(
            f"{where} records a frame every {int(attrs['stride'])} steps, the scene every "
            f"{scene.system.stride}: the frame spacing (output_interval, output_stride) cannot "
            f"change on resume; load the scene with output_stride = {int(attrs['stride'])}"
        )
    with open_run_file(path, "r") as f:
        restart_frames = int(f["restart"].attrs["frames"]) if "restart" in f else 0
    if scene.n_frames < restart_frames:
        t = restart_frames * scene.system.stride * scene.dt
        raise RunFileError(
            f"{where} already holds {restart_frames} frames (t = {t:.6g} s), more than the "
            f"{scene.n_frames} frames of duration = {scene.config['duration']!r} s: give a "
            f"duration >= {t:.6g} s"
        )
    return attrs
