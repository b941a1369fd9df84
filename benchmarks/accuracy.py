"""Error of every capture profile against run time.

A reference run of the seed scene (float64, smallest dt, stiffest s_E) is compared with a sweep
over dt, s_E and precision. For each run: wall time after compile, compile time, and the error of
captured fraction, outflow volume, deposit height, pillar force and water front against the
reference (RMS over the common frames, normalised by the reference's range; the front in metres).
Writes JSON and, with ``--figure``, a Pareto figure (error against wall time).

Example (what docs/PERFORMANCE.md reports)::

  python benchmarks/accuracy.py --duration 1.2 --s-e 1,0.1,0.01,0.001,0.0001 --dt-factors 1,2,4
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from common import command, machine, out_argument, positive, write_results

from jdem.io import read_frames
from jdem.runner import SimulationError, run
from jdem.scene import load_scene

PROFILES = ("captured_fraction", "outflow_volume", "pillar_force", "water_front", "deposit_height")


def one_run(scene_name, overrides, workdir):
    """Run a scene variant; return its profiles and timings (or the failure message)."""
    scene = load_scene(scene_name, dict(overrides))
    path = Path(workdir) / f"run_{abs(hash(tuple(sorted(overrides.items()))))}.h5"
    try:
        result, _ = run(scene, str(path), progress=False)
    except SimulationError as err:
        return {"overrides": overrides, "dt": scene.dt, "failed": str(err)}
    prof = read_frames(path)["profiles"]
    return {
        "overrides": overrides,
        "dt": scene.dt,
        "limit": float(scene.limit.dt),
        "limit_term": scene.limit.term,
        "wall_s": result.wall_seconds - result.compile_seconds,
        "compile_s": result.compile_seconds,
        "profiles": prof,
    }


def profile_errors(prof, ref) -> dict:
    """Normalised RMS error of each profile against the reference profile."""
    out = {}
    for key in PROFILES:
        if key not in prof or key not in ref:
            continue
        a, b = np.asarray(prof[key], float), np.asarray(ref[key], float)
        if key == "pillar_force":
            a, b = a[..., 0], b[..., 0]
        n = min(len(a), len(b))
        diff = np.sqrt(np.mean((a[:n] - b[:n]) ** 2))
        scale = 1.0 if key == "water_front" else max(np.ptp(b[:n]), 1e-30)
        out[key] = float(diff / scale)
    return out


def run_name(row) -> str:
    """``precision/s_E/dt xF`` of a sweep run (the metrics' prefix)."""
    o = row["overrides"]
    return f"{o['precision']}/s_E={o['water.s_E']:g}/dt x{row['dt_factor']:g}"


def pareto_figure(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, key, label in (
        (axes[0], "captured_fraction", "captured fraction error [-]"),
        (axes[1], "water_front", "water front RMS error [m]"),
    ):
        for r in rows:
            if "errors" not in r or key not in r["errors"]:
                continue
            o = r["overrides"]
            marker = "o" if o.get("precision", "float32") == "float32" else "s"
            ax.loglog(
                r["wall_s"],
                max(r["errors"][key], 1e-12),
                marker,
                label=f"s_E={o['water.s_E']:g}, dt x{r['dt_factor']:g}, {o['precision'][-2:]}",
            )
        ax.set(xlabel="wall time after compile [s]", ylabel=label)
    axes[1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python benchmarks/accuracy.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--scene", default="sabo_dam_seed")
    ap.add_argument("--duration", type=positive(float), default=0.3, help="simulated time [s]")
    ap.add_argument("--s-e", default="1,0.1,0.01,0.001,0.0001", help="s_E values of the sweep")
    ap.add_argument("--ref-s-e", type=float, default=None, help="reference s_E (default: max)")
    ap.add_argument(
        "--dt-factors",
        default="1,2,4",
        help="dt = auto dt x factor (factor 1 is the default dt_safety 0.1)",
    )
    ap.add_argument("--ref-dt-factor", type=float, default=0.5)
    ap.add_argument("--precisions", default="float32,float64")
    ap.add_argument(
        "--float64-dt-factors",
        default=None,
        help="dt factors for float64 runs (default: --dt-factors)",
    )
    ap.add_argument("--figure", help="also write the Pareto figure (PNG) here")
    out_argument(ap, "accuracy")
    args = ap.parse_args(argv)
    s_values = [float(s) for s in args.s_e.split(",")]
    ref_s = args.ref_s_e or max(s_values)
    base = {"duration": args.duration, "output_interval": 0.01}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ref_cfg = {
            **base,
            "water.s_E": ref_s,
            "precision": "float64",
            "dt_safety": 0.1 * args.ref_dt_factor,
        }
        ref = one_run(args.scene, ref_cfg, tmp)
        if "failed" in ref:
            raise SystemExit(f"reference run failed: {ref['failed']}")
        print(f"reference: s_E={ref_s:g} dt={ref['dt']:.3g} s wall {ref['wall_s']:.1f} s")
        for prec in args.precisions.split(","):
            for s_e in s_values:
                factors = args.dt_factors
                if prec == "float64" and args.float64_dt_factors:
                    factors = args.float64_dt_factors
                for factor in (float(f) for f in factors.split(",")):
                    cfg = {
                        **base,
                        "water.s_E": s_e,
                        "precision": prec,
                        "dt_safety": 0.1 * factor,
                        "dt_check": False,
                    }
                    r = one_run(args.scene, cfg, tmp)
                    r["dt_factor"] = factor
                    if "profiles" in r:
                        r["errors"] = profile_errors(r.pop("profiles"), ref["profiles"])
                    rows.append(r)
                    print(
                        json.dumps(
                            {k: v for k, v in r.items() if k != "overrides"}
                            | {"s_E": s_e, "precision": prec},
                            default=float,
                        )
                    )
        ref.pop("profiles")
    report = {
        "machine": machine(),
        "command": command("accuracy", argv),
        "reference": ref,
        "runs": rows,
    }
    metrics = {
        f"{run_name(r)}/{key}": value
        for r in rows
        if "errors" in r
        for key, value in [("wall_s", r["wall_s"])] + sorted(r["errors"].items())
    }
    write_results(report, args.out, "accuracy", metrics)
    if args.figure:
        pareto_figure(rows, args.figure)
        print(f"written {args.figure}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
