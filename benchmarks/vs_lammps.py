"""The gravel-only benchmark scene in LAMMPS, side by side with jdem.

:func:`inputs` writes the jdem scene (same N, positions, radii, density, k_n, k_t,
damping, friction, dt, skin, walls and pillars) as a LAMMPS data file and input
script in SI units; :func:`run` runs it with ``mpirun -np P lmp`` and reads LAMMPS's
own loop time; :func:`compare` runs jdem (``speed.py``'s worker) and LAMMPS one after the
other and reports jdem/LAMMPS throughput. The file is not called ``lammps.py``: that name would
hide the ``lammps`` package this script runs.

Example (LAMMPS from the ``bench`` extra: ``pip install -e ".[bench]"``)::

    python benchmarks/vs_lammps.py --sizes 5000 --np 1

Mapping of the contact law (jdem's linear law: c_n = 2 ζ_n sqrt(m* k_n),
c_t = 2 ζ_t sqrt(m* k_t), |f_t| <= μ |f_n|, f_n clipped at zero):

- ``--lammps-style granular`` (exact): ``pair_style granular`` with
  ``hooke k_n e damping coeff_restitution``, e = exp(-π ζ_n / sqrt(1 - ζ_n²)). For the
  Hooke normal model LAMMPS then uses η_n = 2 ζ_n sqrt(m* k_n) per contact, jdem's c_n
  exactly; ``tangential linear_history k_t x_γt μ`` with η_t = x_γt η_n, so
  x_γt = (ζ_t sqrt(k_t)) / (ζ_n sqrt(k_n)) gives jdem's c_t; ``limit_damping`` clips
  the total normal force at zero like jdem's ``no_tension``.
- ``--lammps-style hooke`` (classic, the default): ``pair_style gran/hooke/history
  K_n K_t γ_n γ_t μ 1 limit_damping``. LAMMPS's damping force is m* γ_n v_n with γ_n in
  1/s, one value for every pair, so jdem's c_n = 2 ζ_n sqrt(m* k_n) is matched only
  for one reduced mass: γ_n = 2 ζ_n sqrt(k_n / m*_ref), with m*_ref the reduced mass of
  two spheres of the median gravel diameter (10 mm: m = 1.388e-3 kg, m* = 6.94e-4 kg)
  for particle pairs and m*_ref = m (wall of infinite mass) for walls and pillars;
  likewise γ_t = 2 ζ_t sqrt(k_t / m*_ref). Pairs of other sizes are damped by
  sqrt(m*/m*_ref) times jdem's c_n; this changes the dynamics slightly, not the cost.

Units (``units si``): K_n, K_t in N/m (Hooke: force/distance), γ in 1/s, e and μ
dimensionless, lengths in m, density in kg/m³, dt in s. Walls are ``fix wall/gran`` planes;
the pillars are ``fix wall/gran/region`` on the intersection of ``cylinder ... side out``
regions (flat tops at the pillar height, jdem's have hemispherical caps: the gravel
stays below them). LAMMPS integrates with ``fix nve/sphere`` (velocity Verlet with
rotation), rebuilds lists with the same skin and the same skin/2 trigger
(``neigh_modify delay 0 every 1 check yes``) and balances the MPI domains once.
Remaining differences, none of which changes the cost per step: LAMMPS rotates the
tangential history with magnitude rescaling, jdem projects it; LAMMPS's
``linear_history`` and gran/hooke/history limit |f_t| by μ |f_n| as jdem does.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import (
    build,
    case_arguments,
    case_for,
    command,
    csv_list,
    machine,
    out_argument,
    positive,
    run_case,
    write_results,
)

SPEED = Path(__file__).resolve().with_name("speed.py")
"""The script whose worker times the jdem side."""

LOOP = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")
SECTION = re.compile(r"^(Pair|Neigh|Comm|Output|Modify|Other)\s*\|(.*)$")


def lammps_paths() -> tuple[Path, Path, str]:
    """(lmp binary, mpirun, LD_LIBRARY_PATH) of the ``lammps[mpi]`` wheel in this environment."""
    spec = importlib.util.find_spec("lammps")
    if spec is None or spec.origin is None:
        raise RuntimeError('LAMMPS is not installed: pip install "lammps[mpi]" (extra "bench")')
    lmp = Path(spec.origin).parent / "lmp"
    mpirun = Path(sys.executable).parent / "mpirun"
    if not mpirun.exists():
        mpirun = Path(shutil.which("mpirun") or "mpirun")
    libs = [
        str(Path(sys.executable).resolve().parent.parent / "lib"),
        str(Path(sys.prefix) / "lib"),
    ]
    try:
        from importlib import metadata

        libs += [
            str(p.locate().parent) for p in metadata.files("mpich") or [] if "libmpi.so" in str(p)
        ][:1]
    except Exception:
        pass
    ld = ":".join(dict.fromkeys(libs + [os.environ.get("LD_LIBRARY_PATH", "")]))
    return lmp, mpirun, ld.strip(":")


def available() -> bool:
    try:
        lmp, _, _ = lammps_paths()
        return lmp.exists()
    except RuntimeError:
        return False


def _f(x) -> str:
    return f"{float(x):.10g}"


def _median_gravel_mass(scene) -> float:
    ng = scene.system.n_gravel
    r = np.asarray(scene.state.particles.radius[:ng], float)
    m = np.asarray(scene.state.particles.mass[:ng], float)
    return float(m[np.argsort(r)[len(r) // 2]])


def _model(cp, style: str, m_ref: float) -> str:
    """LAMMPS contact-model arguments for jdem ContactParams ``cp`` (floats)."""
    kn, kt, zn, zt, mu = (float(getattr(cp, k)) for k in ("kn", "kt", "zeta_n", "zeta_t", "mu"))
    if style == "granular":
        e = math.exp(-math.pi * zn / math.sqrt(1.0 - zn**2)) if zn > 0 else 1.0
        x_gt = (zt * math.sqrt(kt)) / (zn * math.sqrt(kn)) if zn > 0 and kn > 0 else 0.0
        return (
            f"hooke {_f(kn)} {_f(e)} damping coeff_restitution "
            f"tangential linear_history {_f(kt)} {_f(x_gt)} {_f(mu)} limit_damping"
        )
    gn = 2.0 * zn * math.sqrt(kn / m_ref)
    gt = 2.0 * zt * math.sqrt(kt / m_ref)
    return f"{_f(kn)} {_f(kt)} {_f(gn)} {_f(gt)} {_f(mu)} 1 limit_damping"


def inputs(
    scene, style: str = "hooke", warm: int = 100, steps: int = 100, repeat: int = 3
) -> tuple[str, str, dict]:
    """(data file text, input script text, mapping notes) for a gravel-only jdem scene."""
    from jdem.system import GRAVEL_GRAVEL, GRAVEL_PILLAR, GRAVEL_WALL, ROLLING

    system, params = scene.system, scene.params
    if system.n_water:
        raise ValueError("the LAMMPS comparison covers gravel-only scenes")
    if system.has(ROLLING) or system.law != "linear":
        raise ValueError("the LAMMPS comparison covers the linear law without rolling friction")
    x = np.asarray(scene.state.position, float)
    v = np.asarray(scene.state.velocity, float)
    r = np.asarray(scene.state.particles.radius, float)
    m = np.asarray(scene.state.particles.mass, float)
    rho = m / (4.0 / 3.0 * np.pi * r**3)
    lo, hi = np.asarray(system.domain_lo), np.asarray(system.domain_hi)
    n = len(r)
    lines = [
        "LAMMPS data file: jdem gravel benchmark scene (benchmarks/vs_lammps.py)",
        "",
        f"{n} atoms",
        "1 atom types",
        "",
        f"{_f(lo[0])} {_f(hi[0])} xlo xhi",
        f"{_f(lo[1])} {_f(hi[1])} ylo yhi",
        f"{_f(lo[2])} {_f(hi[2])} zlo zhi",
        "",
        "Atoms # sphere",
        "",
    ]
    lines += [
        f"{i + 1} 1 {2 * r[i]:.12g} {rho[i]:.12g} {x[i, 0]:.12g} {x[i, 1]:.12g} {x[i, 2]:.12g}"
        for i in range(n)
    ]
    if np.any(v):
        lines += ["", "Velocities", ""]
        lines += [f"{i + 1} {v[i, 0]:.12g} {v[i, 1]:.12g} {v[i, 2]:.12g} 0 0 0" for i in range(n)]
    data = "\n".join(lines) + "\n"

    m_ref = _median_gravel_mass(scene)
    gg = params.contact[GRAVEL_GRAVEL]
    if style == "granular":
        pair = ["pair_style granular", f"pair_coeff * * {_model(gg, style, m_ref / 2)}"]
    else:
        pair = [f"pair_style gran/hooke/history {_model(gg, style, m_ref / 2)}", "pair_coeff * *"]
    fix_model = "granular " if style == "granular" else "hooke/history "

    walls = []
    if system.has(GRAVEL_WALL):
        wall = fix_model + _model(params.contact[GRAVEL_WALL], style, m_ref)
        by_axis = {}
        for plane in system.planes:
            nrm = np.asarray(plane.normal, float)
            axis = int(np.argmax(np.abs(nrm)))
            if not np.isclose(abs(nrm[axis]), 1.0):
                raise ValueError(f"plane {plane.name!r}: only axis-aligned planes map to wall/gran")
            side = 0 if nrm[axis] > 0 else 1
            by_axis.setdefault(axis, ["NULL", "NULL"])[side] = _f(plane.point[axis])
        for axis, (a, b) in sorted(by_axis.items()):
            name = "xyz"[axis]
            walls.append(f"fix wall_{name} all wall/gran {wall} {name}plane {a} {b}")
    if system.has(GRAVEL_PILLAR) and system.pillars:
        for k, p in enumerate(system.pillars):
            walls.append(
                f"region p{k} cylinder z {_f(p.x)} {_f(p.y)} {_f(p.radius)} "
                f"{_f(p.z0 - 1.0)} {_f(p.z1)} side out units box"
            )
        names = " ".join(f"p{k}" for k in range(len(system.pillars)))
        walls.append(f"region dam intersect {len(system.pillars)} {names}")
        model = fix_model + _model(params.contact[GRAVEL_PILLAR], style, m_ref)
        walls.append(f"fix pillars all wall/gran/region {model} region dam")

    g = np.asarray(params.gravity, float)
    g_mag = float(np.linalg.norm(g))
    script = [
        "# the gravel-only jdem benchmark scene (benchmarks/vs_lammps.py)",
        "units si",
        "atom_style sphere",
        "dimension 3",
        "boundary f f f",
        "newton off",
        "comm_modify vel yes",
        "read_data data.jdem",
        f"neighbor {_f(system.skin)} bin",
        "neigh_modify delay 0 every 1 check yes",
        *pair,
        *walls,
        f"fix gravity all gravity {_f(g_mag)} vector {_f(g[0] / g_mag)} {_f(g[1] / g_mag)} "
        f"{_f(g[2] / g_mag)}"
        if g_mag > 0
        else "",
        "fix integrate all nve/sphere",
        f"timestep {float(params.dt):.12g}",
        "balance 1.05 shift xyz 20 1.02",
        "thermo_style custom step atoms ke",
        "thermo_modify norm no lost error",
        f"thermo {max(warm, steps)}",
        f"run {warm}",
    ] + [f"run {steps}"] * repeat
    notes = {
        "style": style,
        "m_ref_kg": m_ref,
        "pair": pair,
        "walls": walls,
        "gamma_note": "hooke: gamma_n = 2 zeta_n sqrt(kn/m*_ref), m*_ref = m_ref/2 "
        "(pairs), m_ref (walls, pillars); m_ref = median gravel mass",
    }
    return data, "\n".join(line for line in script if line) + "\n", notes


def parse_log(text: str) -> dict:
    """Loop times, breakdowns, neighbour builds and kinetic energies of a LAMMPS log."""
    loops = [
        dict(seconds=float(a), procs=int(b), steps=int(c), atoms=int(d))
        for a, b, c, d in LOOP.findall(text)
    ]
    breakdown, current = [], None
    for line in text.splitlines():
        if line.startswith("MPI task timing breakdown"):
            current = {}
            breakdown.append(current)
        m = SECTION.match(line)
        if m and current is not None:
            cols = [c.strip() for c in m.group(2).split("|")]
            with_avg = [c for c in cols if c]
            if len(with_avg) >= 2:
                current[m.group(1)] = {
                    "avg_s": float(with_avg[1] if len(with_avg) > 2 else with_avg[0]),
                    "percent": float(with_avg[-1]),
                }
    builds = [int(b) for b in re.findall(r"Neighbor list builds = (\d+)", text)]
    ke = []
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.split()[:3] == ["Step", "Atoms", "KinEng"]:
            rows = []
            for row in lines[i + 1 :]:
                parts = row.split()
                if len(parts) != 3 or not parts[0].isdigit():
                    break
                rows.append((int(parts[0]), int(parts[1]), float(parts[2])))
            ke.append(rows)
    return {"loops": loops, "breakdown": breakdown, "neighbor_builds": builds, "thermo": ke}


def run(
    scene,
    procs: int = 1,
    style: str = "hooke",
    warm: int = 100,
    steps: int = 100,
    repeat: int = 3,
    workdir: str | Path | None = None,
    timeout: float = 280.0,
) -> dict:
    """Run the scene in LAMMPS on ``procs`` MPI ranks; throughput of the timed runs."""
    lmp, mpirun, ld = lammps_paths()
    data, script, notes = inputs(scene, style, warm, steps, repeat)
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="jdem-lammps-")
        workdir = tmp.name
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    (work / "data.jdem").write_text(data)
    (work / "in.jdem").write_text(script)
    env = {**os.environ, "LD_LIBRARY_PATH": ld, "OMP_NUM_THREADS": "1"}
    cmd = [
        str(mpirun),
        "-np",
        str(procs),
        str(lmp),
        "-in",
        "in.jdem",
        "-log",
        "log.lammps",
        "-screen",
        "none",
        "-nocite",
    ]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd, cwd=work, env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return {"procs": procs, "error": f"timed out after {timeout:.0f} s", "command": cmd}
    wall = time.perf_counter() - t0
    log = (work / "log.lammps").read_text() if (work / "log.lammps").exists() else ""
    out = {
        "procs": procs,
        "style": style,
        "n": scene.system.n,
        "warm_steps": warm,
        "steps": steps,
        "repeat": repeat,
        "wall_s": wall,
        "command": " ".join(cmd),
        "notes": notes,
        "returncode": proc.returncode,
    }
    parsed = parse_log(log)
    out.update(
        neighbor_builds=parsed["neighbor_builds"],
        breakdown=parsed["breakdown"][1:],
        loops=parsed["loops"],
        thermo=parsed["thermo"],
    )
    if proc.returncode or len(parsed["loops"]) < 1 + repeat:
        err = [line for line in (log + proc.stdout + proc.stderr).splitlines() if "ERROR" in line]
        out["error"] = err[-1] if err else f"exit {proc.returncode}: {proc.stderr[-500:]}"
    timed = parsed["loops"][1:]
    if timed:
        best = min(timed, key=lambda lp: lp["seconds"])
        out["loop_s"] = [lp["seconds"] for lp in timed]
        out["particle_steps_per_s"] = best["atoms"] * best["steps"] / best["seconds"]
        out["atoms_end"] = timed[-1]["atoms"]
    if parsed["thermo"]:
        out["ke_after_warm"] = parsed["thermo"][0][-1][2] if parsed["thermo"][0] else None
    if tmp is not None:
        tmp.cleanup()
    return out


def compare(args) -> dict:
    """jdem (gravel scene, each precision and --jdem-cpus pinning) against LAMMPS (--np ranks)
    at each size; LAMMPS warms up and runs for the jdem case's steps."""
    if not available():
        return {"error": 'LAMMPS not found: pip install "lammps[mpi]"'}
    rows = []
    for n in args.sizes:
        row = {"n": n, "jdem": {}, "lammps": {}}
        for prec in args.precisions:
            for cpus in args.jdem_cpus:
                key = f"{prec}/{'all' if not cpus else cpus}cpu"
                print(f"  jdem gravel N={n} {prec} cpus={cpus or 'all'} ...", end=" ", flush=True)
                r = run_case(case_for(args, "gravel", n, prec, cpus), args.timeout, SPEED)
                print(r.get("error") or f"{r['particle_steps_per_s'] / 1e6:.3f} M", flush=True)
                row["jdem"][key] = r
        case = case_for(args, "gravel", n, "float64", 0)
        scene, _ = build(case)
        for procs in args.np:
            print(f"  LAMMPS gravel N={n} np={procs} ({args.style}) ...", end=" ", flush=True)
            lam = run(
                scene,
                procs,
                args.style,
                warm=case["steps"],
                steps=case["steps"],
                repeat=args.repeat,
                timeout=args.timeout,
            )
            row["lammps"][f"np{procs}"] = lam
            print(lam.get("error") or f"{lam['particle_steps_per_s'] / 1e6:.3f} M", flush=True)
        row["ratios"] = {
            f"{jkey} / {lkey}": j["particle_steps_per_s"] / lam["particle_steps_per_s"]
            for jkey, j in row["jdem"].items()
            for lkey, lam in row["lammps"].items()
            if "particle_steps_per_s" in j and "particle_steps_per_s" in lam
        }
        rows.append(row)
    return {"style": args.style, "no_pillars": bool(args.no_pillars), "rows": rows}


def table(comparison: dict) -> str:
    if "error" in comparison:
        return f"LAMMPS: {comparison['error']}"
    what = "without pillars" if comparison.get("no_pillars") else "with pillars"
    out = [
        f"Side by side with LAMMPS ({comparison['style']}), gravel-only scene {what}, "
        "particle-steps/s"
    ]
    for row in comparison["rows"]:
        out.append(f"N = {row['n']}")
        for key, j in row["jdem"].items():
            rate = j.get("particle_steps_per_s")
            out.append(
                f"  jdem   {key:16} {rate / 1e6 if rate else float('nan'):8.3f} M"
                f"  ({j.get('steps')} steps)"
            )
        for key, lam in row["lammps"].items():
            rate = lam.get("particle_steps_per_s")
            pair = (lam.get("breakdown") or [{}])[0].get("Pair", {}).get("percent")
            neigh = (lam.get("breakdown") or [{}])[0].get("Neigh", {}).get("percent")
            out.append(
                f"  LAMMPS {key:16} {rate / 1e6 if rate else float('nan'):8.3f} M"
                f"  (Pair {pair}%, Neigh {neigh}%, builds {lam.get('neighbor_builds')})"
                + (f" ERROR {lam['error']}" if lam.get("error") else "")
            )
        for key, ratio in row["ratios"].items():
            out.append(f"  ratio  {key:34} {ratio:6.3f}")
    return "\n".join(out)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python benchmarks/vs_lammps.py",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    case_arguments(p, scenes=("gravel",), sizes=(570, 5000))
    p.add_argument("--np", type=csv_list(positive(int)), default=[1, 2], help="MPI ranks to try")
    p.add_argument(
        "--style",
        choices=("granular", "hooke"),
        default="hooke",
        help="pair granular (exact damping map) or gran/hooke/history (classic)",
    )
    p.add_argument(
        "--jdem-cpus",
        type=csv_list(int),
        default=[0],
        help="jdem worker pinnings (0 = all cores; e.g. 0,1)",
    )
    out_argument(p, "vs_lammps")
    return p


def metrics(comparison: dict) -> dict:
    """jdem / LAMMPS throughput ratios and each side's particle-steps per second."""
    out = {}
    for row in comparison.get("rows", []):
        for key, ratio in row["ratios"].items():
            out[f"{row['n']}/{key}"] = ratio
        for side in ("jdem", "lammps"):
            for key, r in row[side].items():
                if "particle_steps_per_s" in r:
                    out[f"{row['n']}/{side}/{key}/particle_steps_per_s"] = r["particle_steps_per_s"]
    return out


def main(argv=None) -> int:
    """Run the comparison; write the results file; 1 if LAMMPS or a case failed."""
    args = parser().parse_args(argv)
    if args.scenes != ["gravel"]:
        raise SystemExit("--scenes: the LAMMPS comparison covers the gravel scene only")
    comparison = compare(args)
    print()
    print(table(comparison))
    report = {"machine": machine(), "command": command("vs_lammps", argv), **comparison}
    write_results(report, args.out, "vs_lammps", metrics(comparison))
    return 1 if "error" in comparison else 0


if __name__ == "__main__":
    sys.exit(main())
