"""The dam-break twin with the force on the tank's end wall: does the measurement that
``jdem design`` names pin the water coefficients (docs/VALIDATION.md, §8)?

The Koshizuka & Oka dam break (scene ``dam_break_ko``) run to 0.4 s, past the surge's impact on
the tank's downstream wall (about 0.2 s), at known water coefficients :data:`TRUTH`. Its
synthetic data (``jdem synth``'s :func:`jdem.calibrate.synth.synthesize`: one packing no fit
uses, sigma from 8 packings' spread and 1 % noise) are the water front every 10 ms, as the
video of the paper gives it, and the x force on the end wall at 1 kHz, as a load cell behind it
would. The fit file calibration/fits/dam_break_wall_twin.toml fits eta_w and s_E from a start
3 x off in each (smoothed Levenberg-Marquardt on 4 packings, the ensemble uncertainty on 16
fresh ones). Then ``jdem design`` of the same file with its start at the fitted values (what a
user can run after a fit; its default lab measurements as candidates) predicts the
information of these data along each direction, on 16 packings of its own: the design is
right when the fit's measured information lies within a factor of 2 of it. Run (resumable:
a stopped fit continues with ``run``):

    .venv/bin/python calibration/studies/dam_break_twin.py run
    .venv/bin/python calibration/studies/dam_break_twin.py report

``run`` makes the data (calibration/data/dam_break_wall_twin.h5, once), runs the fit
(calibration/results/dam_break_wall_twin.fit.h5 with its .json and .png) and the design
(calibration/results/dam_break_wall_twin.design.toml, .json, .png); ``report`` writes
calibration/results/dam_break_wall_twin.json: truth, start, each direction the fit identifies
with its interval and whether it holds the truth, and the design's predicted information
along it beside the fit's measured one.
"""

from __future__ import annotations

import json
import re
import sys

import h5py
import numpy as np
from common import ROOT, write_json

TRUTH = {"water.eta_w": 30.0, "water.s_E": 3.0e-3}
"""The twin's water coefficients [N s/m^3, -]: inside the box of the dam-break fit
(eta_w 1-1e4, s_E 1e-4-1e-2), where damping and compressibility both act."""
SCENE = "dam_break_ko"
SET = {"duration": 0.4, "output_interval": 0.001, "domain.height": 0.5}
"""The experiment's settings: to 0.4 s (the impact and its reflection), frames at 1 kHz, the
domain 0.5 m tall (the run-up on the end wall rises above the scene's 0.2 m)."""
SERIES = {"water_front": 0.01, "end_wall_force_x": 0.001}
"""The synthetic data: each observable and its sampling interval [s]."""
DATA = ROOT / "data" / "dam_break_wall_twin.h5"
SPEC = ROOT / "fits" / "dam_break_wall_twin.toml"
DESIGN_SPEC = ROOT / "results" / "dam_break_wall_twin.design.toml"
FIT = ROOT / "results" / "dam_break_wall_twin.fit.h5"
DESIGN = ROOT / "results" / "dam_break_wall_twin.design.json"
RESULT = ROOT / "results" / "dam_break_wall_twin.json"


def make_data() -> None:
    """The twin's synthetic data (written once; its truth checked on every run)."""
    from jdem import load_scene, read_measured
    from jdem.calibrate.synth import synthesize, template
    from jdem.data.hdf5 import write_measured

    if not DATA.is_file():
        overrides = {**SET, **TRUTH}
        scene = load_scene(SCENE, overrides)
        series = {}
        for observable, every in SERIES.items():
            series.update(template(scene, [observable], every))
        title = "dam-break twin: water front and end-wall force"
        data = synthesize(SCENE, overrides, series, members=8, first=100, noise=0.01, title=title)
        write_measured(DATA, data)
    stored = read_measured(DATA).truth
    wrong = {k: v for k, v in TRUTH.items() if not np.isclose(stored[k], v, rtol=1e-6)}
    if wrong:
        raise SystemExit(f"{DATA}: its truth {stored} is not the twin's {TRUTH}")


def _log(line):
    print(line, flush=True)


def design_text(fitted: dict) -> str:
    """The fit file with its starts at ``fitted``: the design at the fit's result."""
    lines = []
    for line in SPEC.read_text().splitlines():
        name = line.split(" = ", 1)[0].strip('"')
        if name in fitted:
            line = re.sub(r"start = [^ }]+", f"start = {fitted[name]!r}", line)
        lines.append(line)
    return "\n".join(lines) + "\n"


def run() -> None:
    from jdem import cli
    from jdem.calibrate.fit import run_fit
    from jdem.calibrate.spec import load_fit

    make_data()
    status = None
    if FIT.is_file():
        with h5py.File(FIT) as f:
            status = str(f.attrs.get("status"))
    if status != "complete":
        run_fit(load_fit(SPEC), FIT, resume=status is not None, log=_log)
    if not DESIGN.is_file():
        fit = json.loads(FIT.with_suffix(".json").read_text())
        DESIGN_SPEC.write_text(design_text({n: p["value"] for n, p in fit["parameters"].items()}))
        if cli.main(["design", str(DESIGN_SPEC), "-o", str(DESIGN)]):
            raise SystemExit("jdem design failed")
    report()


def report() -> dict:
    """The fit's identified directions against the truth and the design's prediction."""
    from jdem.calibrate.spec import load_fit

    fit = json.loads(FIT.with_suffix(".json").read_text())
    design = json.loads(DESIGN.read_text())
    names = list(fit["parameters"])
    truth_psi = np.log([TRUTH[n] for n in names])
    predicted = design["current"]["directions"]  # these data, at the fit's result
    directions = []
    for d in fit["directions"]:
        w = np.array([d["combination"][n] for n in names])
        entry = {k: d[k] for k in ("combination", "status", "information", "information_se")}
        entry["truth"] = float(w @ truth_psi)
        # the design's information along w: w' F w, F the positive part of its directions'
        f = sum(
            max(e["information"], 0.0) * np.outer(v, v)
            for e in predicted
            for v in [np.array([e["combination"][n] for n in names])]
        )
        entry["design_information"] = float(w @ f @ w)
        entry["measured_over_design"] = (
            d["information"] / entry["design_information"] if entry["design_information"] else None
        )
        if d["interval_95"] is not None:
            lo, hi = d["interval_95"]
            entry.update(
                value=d["value"],
                interval_95=[lo, hi],
                sigma_log=d["sigma_log"],
                covers=bool(lo <= entry["truth"] <= hi),
            )
        directions.append(entry)
    payload = {
        "fit_file": str(FIT.relative_to(ROOT.parent)),
        "truth": TRUTH,
        "start": {c.name: c.start for c in load_fit(SPEC).space.coefficients},
        "fitted": {n: p["value"] for n, p in fit["parameters"].items()},
        "parameters": fit["parameters"],
        "directions": directions,
        "design": {
            "file": str(DESIGN.relative_to(ROOT.parent)),
            "packings": design["packings"],
            "directions": predicted,
            "directions_with_every_candidate": design["directions_with_every_candidate"],
            "statement": design["statement"],
        },
        "member_runs": fit["member_runs"],
        "cost_forward_runs": fit["cost_forward_runs"],
        "uncertainty_cost_forward_runs": fit["uncertainty_cost_forward_runs"],
        "wall_seconds": fit["wall_seconds"],
        "reduced_chi2": fit["reduced_chi2"],
    }
    write_json(RESULT, payload)
    for d in directions:
        combo = " + ".join(f"{c:.2f} ln {n}" for n, c in d["combination"].items())
        held = "" if "covers" not in d else f", interval {d['interval_95']}, covers {d['covers']}"
        print(
            f"{combo}: {d['status']}, information {d['information']:.3g} "
            f"(design {d['design_information']:.3g}), truth {d['truth']:.3f}{held}"
        )
    print(f"written {RESULT}")
    return payload


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else ""
    if what == "run":
        run()
    elif what == "report":
        report()
    else:
        raise SystemExit(__doc__)
