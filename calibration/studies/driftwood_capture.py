"""The captured fraction of logs against log length over the clear gap of the paper's dam
(docs/VALIDATION.md §11, "Capture of driftwood against log length").

Scene: calibration/studies/scenes/driftwood_capture.toml (the seed's 70 mm flume and dam, 3
pillars of 10 mm at 10 mm clear gap, the seed's dam break of 450 water particles carrying 12
logs of 5 mm diameter, no gravel), 0.7 s. One case is one log length (``LENGTHS``) and one
packing (``SEEDS``: the logs' random positions and directions); each case is one ``jdem`` run
whose logs' trajectories are stored under calibration/studies/cache/driftwood_capture/ as soon
as it ends (resumable: a stopped study continues where it stopped). Per log, from its frames:

- captured: its centre upstream of the dam line at the end (x < dam_x), the definition of the
  gravel's captured fraction;
- stranded: it never came within one log length of the pillars' upstream face (max over the
  frames of x < dam_x - r_pillar - L): the surge left it before the dam; the captured fraction
  counts the logs that reached the dam only (the stranded ones are reported apart);
- its mode: across the pillars (its width across the flume, (L - D) |a_y| + D for the chain's
  spherocylinder of axis a, exceeds the clear gap: it cannot pass so turned) or end-on (it fits
  a gap), at the end for a captured log, in the last frame before it crossed the dam line for a
  passed one;
- in the gaps: a passed log whose centre ends less than a pillar radius downstream of the dam
  line (lodged between the pillars, or left there by the spent surge): the fraction that counts
  these as captured too is the definition's sensitivity to where the line is drawn.

``report`` gives each length's captured fraction as the mean over packings with its standard
error (the spread of the packings' fractions / sqrt(packings)), the pooled binomial standard
error sqrt(p (1 - p) / n) as a cross-check, and writes calibration/results/driftwood_capture.json
and .png. Run (niced, one core):

    .venv/bin/python calibration/studies/driftwood_capture.py run [PACKINGS]   # default 7
    .venv/bin/python calibration/studies/driftwood_capture.py report
"""

from __future__ import annotations

import sys

import numpy as np
from common import CACHE, HERE, ROOT, cached, write_json

SCENE = HERE / "scenes" / "driftwood_capture.toml"
LENGTHS = [0.005, 0.010, 0.015, 0.020, 0.030, 0.050]
"""[m] 0.5, 1, 1.5, 2, 3 and 5 times the 10 mm clear gap."""
SEEDS = [1, 2, 3, 4, 5, 6, 7]
"""The packings, in the order they run: every length of one packing before the next."""
PACKINGS = 7
WORK = CACHE / "driftwood_capture"
RESULT = ROOT / "results" / "driftwood_capture.json"
FIGURE = ROOT / "results" / "driftwood_capture.png"


def case_name(length: float, seed: int) -> str:
    return f"L{length * 1e3:g}mm_seed{seed}"


def simulate(length: float, seed: int) -> dict:
    """One run of the study scene with logs of ``length`` [m] in packing ``seed``: the logs'
    frames, the water's final positions, the dam and the run's cost."""
    from jdem import load_scene, run
    from jdem.io import read_frames

    scene = load_scene(str(SCENE), {"logs.0.length": length, "logs.0.seed": seed})
    path = WORK / f"{case_name(length, seed)}.h5"
    path.unlink(missing_ok=True)  # a run cut short starts again: only finished cases count
    result, _ = run(scene, path, progress=False)
    f = read_frames(path)
    water = f["kind"] == 1
    return {
        "time": f["time"],
        "log_position": f["log_position"],
        "log_orientation": f["log_orientation"],
        "water_final": f["position"][-1][water],
        "outflow_volume": f["profiles"]["outflow_volume"],
        "dam_x": float(f["profiles"]["dam_x"]),
        "pillar_y": f["pillars"]["y"],
        "pillar_radius": float(f["pillars"]["radius"][0]),
        "water_radius": float(f["radius"][water][0]),
        "water_volume": float((4 / 3 * np.pi * f["radius"][water] ** 3).sum()),
        "log_radius": float(scene.config["logs"][0]["diameter"]) / 2,
        "length": length,
        "gap": float(scene.config["pillars"][0]["gap"]),
        "dt": scene.dt,
        "steps": result.steps,
        "compile_s": result.compile_seconds,
        "run_s": result.wall_seconds,
    }


def log_axis(q) -> np.ndarray:
    """The logs' unit axes (..., 3) from their orientations q (..., 4), (w, x, y, z)."""
    from jdem.rigid import rotate

    q = np.asarray(q, dtype=np.float64)
    return np.asarray(rotate(q, np.broadcast_to([0.0, 0.0, 1.0], q.shape[:-1] + (3,))))


def captured_logs(x_final, dam_x: float) -> np.ndarray:
    """Which logs (L,) have their centre x_final (L, 3) [m] upstream of the dam line."""
    return np.asarray(x_final)[:, 0] < dam_x


def stranded_logs(x, dam_x: float, r_pillar: float, length: float) -> np.ndarray:
    """Which logs (L,) never came within one log length of the pillars' upstream face, from
    their centres x (F, L, 3) [m]."""
    return np.asarray(x)[..., 0].max(0) < dam_x - r_pillar - length


def is_across(axis, length: float, diameter: float, gap: float) -> np.ndarray:
    """Whether each log of unit axis (..., 3) is wider across the flume than the gap [m]."""
    return (length - diameter) * np.abs(np.asarray(axis)[..., 1]) + diameter > gap


def classify(case: dict) -> dict:
    """One case's counts: logs, stranded, reached, captured of those reached, and the modes."""
    x, q, dam = case["log_position"], case["log_orientation"], float(case["dam_x"])
    caught = captured_logs(x[-1], dam)
    stranded = stranded_logs(x, dam, float(case["pillar_radius"]), float(case["length"]))
    reached = ~stranded
    upstream = x[..., 0] < dam  # (F, L)
    last_before = np.where(upstream.any(0), upstream.shape[0] - 1 - np.argmax(upstream[::-1], 0), 0)
    shape = float(case["length"]), 2 * float(case["log_radius"]), float(case["gap"])
    across_end = is_across(log_axis(q[-1]), *shape)
    across_crossing = is_across(log_axis(q[last_before, np.arange(q.shape[1])]), *shape)
    kept, passed = reached & caught, reached & ~caught
    in_gaps = passed & (x[-1, :, 0] < dam + float(case["pillar_radius"]))
    return {
        "logs": int(len(caught)),
        "stranded": int(stranded.sum()),
        "reached": int(reached.sum()),
        "captured": int(kept.sum()),
        "captured_all": int(caught.sum()),
        "captured_across": int((kept & across_end).sum()),
        "captured_end_on": int((kept & ~across_end).sum()),
        "passed_across": int((passed & across_crossing).sum()),
        "passed_end_on": int((passed & ~across_crossing).sum()),
        "in_gaps": int(in_gaps.sum()),
        "water_passed": float(case["outflow_volume"][-1] / case["water_volume"]),
    }


def run(packings: int = PACKINGS):
    """Every case of the first ``packings`` seeds (one packing's lengths before the next)."""
    WORK.mkdir(parents=True, exist_ok=True)
    for seed in SEEDS[:packings]:
        for length in LENGTHS:
            name = case_name(length, seed)
            print(f"{name} ...", flush=True)
            case = cached(f"driftwood_capture/{name}", lambda a=length, b=seed: simulate(a, b))
            c = classify(case)
            print(
                f"{name}: {c['captured']} of {c['reached']} reaching the dam captured, "
                f"{c['stranded']} stranded ({float(case['wall_s']):.0f} s)",
                flush=True,
            )
        report()


def cases() -> dict:
    """The finished cases, {(length, seed): case}."""
    out = {}
    for length in LENGTHS:
        for seed in SEEDS:
            path = WORK / f"{case_name(length, seed)}.npz"
            if path.is_file():
                with np.load(path, allow_pickle=False) as f:
                    out[(length, seed)] = {k: f[k] for k in f.files}
    return out


def point(length: float, done: dict) -> dict | None:
    """One length's captured fraction over its finished packings, with standard errors."""
    seeds = [s for s in SEEDS if (length, s) in done]
    if not seeds:
        return None
    counts = [classify(done[(length, s)]) for s in seeds]
    fractions = np.array([c["captured"] / c["reached"] for c in counts if c["reached"]])
    with_gaps = np.array(
        [(c["captured"] + c["in_gaps"]) / c["reached"] for c in counts if c["reached"]]
    )
    total = {k: int(sum(c[k] for c in counts)) for k in counts[0] if k != "water_passed"}
    p = total["captured"] / total["reached"] if total["reached"] else float("nan")
    case = done[(length, seeds[0])]
    steps = np.mean([float(done[(length, s)]["steps"]) for s in seeds])
    run_s = np.mean(
        [float(done[(length, s)]["run_s"] - done[(length, s)]["compile_s"]) for s in seeds]
    )
    return {
        "length_m": length,
        "length_over_gap": length / float(case["gap"]),
        "packings": seeds,
        "fraction": float(fractions.mean()),
        "se_packings": float(fractions.std(ddof=1) / np.sqrt(len(fractions)))
        if len(fractions) > 1
        else None,
        "fraction_with_gaps": float(with_gaps.mean()),
        "se_with_gaps": float(with_gaps.std(ddof=1) / np.sqrt(len(with_gaps)))
        if len(with_gaps) > 1
        else None,
        "fraction_pooled": p,
        "se_binomial": float(np.sqrt(p * (1 - p) / total["reached"])) if total["reached"] else None,
        "per_packing": [{"seed": s, **c} for s, c in zip(seeds, counts, strict=True)],
        **total,
        "water_passed": float(np.mean([c["water_passed"] for c in counts])),
        "dt_s": float(case["dt"]),
        "steps": float(steps),
        "run_s_per_case": float(run_s),
        "us_per_step": float(run_s / steps * 1e6),
    }


def report():
    done = cases()
    points = [p for p in (point(length, done) for length in LENGTHS) if p is not None]
    wanted = [(length, s) for s in SEEDS[:PACKINGS] for length in LENGTHS]
    missing = [case_name(*key) for key in wanted if key not in done]
    payload = {
        "scene": str(SCENE.relative_to(ROOT.parent)),
        "definitions": {
            "captured": "centre upstream of the dam line at the end (x < dam_x)",
            "stranded": "max over the frames of x < dam_x - r_pillar - L (never reached the dam)",
            "fraction": "captured / reached (stranded logs left out), mean over packings",
            "se_packings": "standard deviation of the packings' fractions / sqrt(packings)",
            "se_binomial": "sqrt(p (1 - p) / n) of the pooled logs reaching the dam",
            "fraction_with_gaps": "(captured + passed logs whose centre ends less than a pillar "
            "radius downstream of the dam line) / reached, mean over packings",
            "across": "width across the flume (L - D) |a_y| + D above the gap, else end-on: at "
            "the end (captured), in the last frame upstream of the dam line (passed)",
        },
        "cases_done": len(done),
        "missing": missing,
        "points": points,
    }
    write_json(RESULT, payload)
    if points:
        figure(points, done)
    for p in points:
        se = "-" if p["se_packings"] is None else f"{p['se_packings']:.3f}"
        print(
            f"L/gap {p['length_over_gap']:.1f}: captured {p['fraction']:.3f} +- {se} "
            f"(binomial {p['se_binomial']:.3f}), {p['stranded']} stranded, "
            f"{len(p['packings'])} packings",
            flush=True,
        )
    return payload


def figure(points: list, done: dict):
    """The captured fraction against L / gap, and top views of the end of packing 1."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [length for length in (0.005, 0.015, 0.050) if (length, SEEDS[0]) in done]
    fig = plt.figure(figsize=(11, 4.2 + 1.9 * len(shown)))
    grid = fig.add_gridspec(1 + len(shown), 1, height_ratios=[2.2] + [1] * len(shown))
    ax = fig.add_subplot(grid[0])
    r = np.array([p["length_over_gap"] for p in points])
    f = np.array([p["fraction"] for p in points])
    se = np.array([np.nan if p["se_packings"] is None else p["se_packings"] for p in points])
    ax.errorbar(r, f, yerr=se, fmt="o-", capsize=4, label="mean over packings ± standard error")
    pooled = np.array([p["fraction_pooled"] for p in points])
    binom = np.array([p["se_binomial"] for p in points])
    ax.errorbar(
        r * 1.04,
        pooled,
        yerr=binom,
        fmt="s",
        color="0.5",
        capsize=3,
        ms=4,
        label="pooled logs ± binomial standard error",
    )
    gaps = np.array([p["fraction_with_gaps"] for p in points])
    ax.plot(
        r,
        gaps,
        "^--",
        color="tab:blue",
        mfc="none",
        alpha=0.6,
        label="captured or in the gaps (centre < dam line + pillar radius)",
    )
    ax.axvline(1.0, color="0.7", ls=":")
    ax.set_xscale("log")
    ax.minorticks_off()
    ax.set_xticks(r, [f"{v:g}" for v in r])
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("log length / clear gap")
    ax.set_ylabel("captured fraction of logs reaching the dam")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("Driftwood at the seed's dam (3 pillars of 10 mm, 10 mm gaps), 12 logs of 5 mm")
    for k, length in enumerate(shown):
        top(fig.add_subplot(grid[1 + k]), done[(length, SEEDS[0])])
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=110)
    plt.close(fig)


def top(ax, case: dict):
    """Top view at the end: water, pillars, logs (captured dark, passed light)."""
    from matplotlib.patches import Circle, Polygon

    w = case["water_final"]
    ax.scatter(w[:, 0], w[:, 1], s=9, color="tab:blue", alpha=0.3, lw=0)
    for y in case["pillar_y"]:
        centre = (float(case["dam_x"]), float(y))
        ax.add_patch(Circle(centre, float(case["pillar_radius"]), color="0.3"))
    x, axis = case["log_position"][-1], log_axis(case["log_orientation"][-1])
    length, d = float(case["length"]), 2 * float(case["log_radius"])
    for c, a, k in zip(x, axis, captured_logs(x, float(case["dam_x"])), strict=True):
        along = a[:2] / max(np.linalg.norm(a[:2]), 1e-12)  # the log's outline seen from above
        half = max(length * np.linalg.norm(a[:2]), d) / 2
        side = np.array([-along[1], along[0]]) * d / 2
        corners = [
            c[:2] + u * half * along + v * side for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1))
        ]
        ax.add_patch(Polygon(corners, color="saddlebrown" if k else "burlywood", ec="k", lw=0.4))
    ax.set_xlim(0.0, 0.30)
    ax.set_ylim(0.0, 0.07)
    ax.set_aspect("equal")
    ax.set_ylabel("y [m]")
    ax.set_xlabel("x [m]")
    ax.set_title(
        f"L = {float(case['length']) * 1e3:g} mm, packing 1, t = {float(case['time'][-1]):.1f} s "
        "(captured dark, passed light, water blue)",
        fontsize=9,
    )


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else "report"
    if what == "run":
        run(int(sys.argv[2]) if len(sys.argv) > 2 else PACKINGS)
    else:
        report()
