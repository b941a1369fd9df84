"""Dam-break twins: do the measurements that ``jdem design`` names pin the water coefficients
(docs/VALIDATION.md, §8)?

The Koshizuka & Oka dam break (scene ``dam_break_ko``) run to 0.4 s, past the surge's impact on
the tank's downstream wall (about 0.26 s), at known water coefficients :data:`TRUTH`. Two twins,
each with synthetic data (``jdem synth``'s :func:`jdem.calibrate.synth.synthesize`: one packing
no fit uses, sigma from 8 packings' spread and 1 % noise) and a fit file
calibration/fits/dam_break_<twin>_twin.toml that fits eta_w and s_E from a start 3 x off in each
(smoothed Levenberg-Marquardt on 4 packings, the ensemble uncertainty on 16 fresh ones):

- ``wall``: the water front every 10 ms, as the video of the paper gives it, and the x force on
  the end wall at 1 kHz, as a load cell behind it would;
- ``designed``: the same, and the smallest set that ``jdem design`` names at the wall twin's
  result, the depth gauges at 0.2 and 0.3 m every frame (1 ms).

After each fit, ``jdem design`` of its file with the start at the fitted values (what a user
can run after a fit; its default lab measurements as candidates) predicts the information of
the fit's data along each direction, on 16 packings of its own: the design is right when the
fit's measured information lies within a factor of 2 of it. For the designed twin the report
also gives the prediction that named its gauges (the wall twin's design with its chosen set).
Run (resumable: a stopped fit continues with ``run``):

    .venv/bin/python calibration/studies/dam_break_twin.py run [wall|designed]
    .venv/bin/python calibration/studies/dam_break_twin.py report [wall|designed]

``run`` makes the data (calibration/data/dam_break_<twin>_twin.h5, once), runs the fit
(calibration/results/dam_break_<twin>_twin.fit.h5 with its .json and .png) and the design
(calibration/results/dam_break_<twin>_twin.design.toml, .json, .png); ``report`` writes
calibration/results/dam_break_<twin>_twin.json: truth, start, each direction the fit identifies
with its interval and whether it holds the truth, and the design's predicted information
along it beside the fit's measured one.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass

import h5py
import numpy as np
from common import ROOT, write_json

TRUTH = {"water.eta_w": 30.0, "water.s_E": 3.0e-3}
"""The twins' water coefficients [N s/m^3, -]: inside the box of the dam-break fit
(eta_w 1-1e4, s_E 1e-4-1e-2), where damping and compressibility both act."""
SCENE = "dam_break_ko"
SET = {"duration": 0.4, "output_interval": 0.001, "domain.height": 0.5}
"""The experiment's settings: to 0.4 s (the impact and its reflection), frames at 1 kHz, the
domain 0.5 m tall (the run-up on the end wall rises above the scene's 0.2 m)."""
WALL = {"water_front": 0.01, "end_wall_force_x": 0.001}
"""The wall twin's synthetic data: each observable and its sampling interval [s]."""


@dataclass(frozen=True)
class Twin:
    """One twin: its name, its synthetic series (observable: sampling interval [s]) and its
    data's title; its files are named after it."""

    name: str
    series: dict
    title: str

    def file(self, what: str):
        """The twin's file ``what`` (a key of :data:`FILES`)."""
        folder, suffix = FILES[what]
        return ROOT / folder / f"dam_break_{self.name}_twin{suffix}"


FILES = {
    "data": ("data", ".h5"),
    "spec": ("fits", ".toml"),
    "fit": ("results", ".fit.h5"),
    "design_spec": ("results", ".design.toml"),
    "design": ("results", ".design.json"),
    "result": ("results", ".json"),
}
"""Each file of a twin: its folder under calibration/ and the suffix of its name."""


TWINS = {
    "wall": Twin("wall", WALL, "dam-break twin: water front and end-wall force"),
    "designed": Twin(
        "designed",
        {**WALL, "water_depth@0.2": 0.001, "water_depth@0.3": 0.001},
        "dam-break twin: water front, end-wall force, depth gauges at 0.2 and 0.3 m",
    ),
}
NAMED_BY = {"designed": "wall"}
"""The twin whose design named each designed twin's added measurements."""


def make_data(twin: Twin) -> None:
    """The twin's synthetic data (written once; its truth checked on every run)."""
    from jdem import load_scene, read_measured
    from jdem.calibrate.synth import synthesize, template
    from jdem.data.hdf5 import write_measured

    if not twin.file("data").is_file():
        overrides = {**SET, **TRUTH}
        scene = load_scene(SCENE, overrides)
        series = {}
        for observable, every in twin.series.items():
            series.update(template(scene, [observable], every))
        data = synthesize(
            SCENE, overrides, series, members=8, first=100, noise=0.01, title=twin.title
        )
        write_measured(twin.file("data"), data)
    stored = read_measured(twin.file("data")).truth
    wrong = {k: v for k, v in TRUTH.items() if not np.isclose(stored[k], v, rtol=1e-6)}
    if wrong:
        raise SystemExit(f"{twin.file('data')}: its truth {stored} is not the twin's {TRUTH}")


def _log(line):
    print(line, flush=True)


def design_text(twin: Twin, fitted: dict) -> str:
    """The fit file with its starts at ``fitted``: the design at the fit's result."""
    lines = []
    for line in twin.file("spec").read_text().splitlines():
        name = line.split(" = ", 1)[0].strip('"')
        if name in fitted:
            line = re.sub(r"start = [^ }]+", f"start = {fitted[name]!r}", line)
        lines.append(line)
    return "\n".join(lines) + "\n"


def run(twin: Twin) -> None:
    from jdem import cli
    from jdem.calibrate.fit import run_fit
    from jdem.calibrate.spec import load_fit

    make_data(twin)
    status = None
    if twin.file("fit").is_file():
        with h5py.File(twin.file("fit")) as f:
            status = str(f.attrs.get("status"))
    if status != "complete":
        run_fit(load_fit(twin.file("spec")), twin.file("fit"), resume=status is not None, log=_log)
    if not twin.file("design").is_file():
        fit = json.loads(twin.file("fit").with_suffix(".json").read_text())
        fitted = {n: p["value"] for n, p in fit["parameters"].items()}
        twin.file("design_spec").write_text(design_text(twin, fitted))
        if cli.main(["design", str(twin.file("design_spec")), "-o", str(twin.file("design"))]):
            raise SystemExit("jdem design failed")
    report(twin)


def along(w, directions: list, names: list) -> float:
    """A design's information along the unit log-direction ``w``: w' F w, F the positive part
    of its eigen-``directions``."""
    f = sum(
        max(e["information"], 0.0) * np.outer(v, v)
        for e in directions
        for v in [np.array([e["combination"][n] for n in names])]
    )
    return float(w @ f @ w)


def report(twin: Twin) -> dict:
    """The fit's identified directions against the truth and the design's prediction."""
    from jdem.calibrate.spec import load_fit

    fit = json.loads(twin.file("fit").with_suffix(".json").read_text())
    design = json.loads(twin.file("design").read_text())
    names = list(fit["parameters"])
    truth_psi = np.log([TRUTH[n] for n in names])
    predicted = design["current"]["directions"]  # these data, at the fit's result
    named_by = TWINS.get(NAMED_BY.get(twin.name, ""))
    naming = json.loads(named_by.file("design").read_text()) if named_by else None
    directions = []
    for d in fit["directions"]:
        w = np.array([d["combination"][n] for n in names])
        entry = {k: d[k] for k in ("combination", "status", "information", "information_se")}
        entry["truth"] = float(w @ truth_psi)
        designs = {"design": predicted}
        if naming:  # the prediction of the design that named these measurements
            designs["naming_design"] = naming["directions_after"]
        for key, prediction in designs.items():
            entry[f"{key}_information"] = along(w, prediction, names)
            entry[f"measured_over_{key}"] = (
                d["information"] / entry[f"{key}_information"]
                if entry[f"{key}_information"]
                else None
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
        "fit_file": str(twin.file("fit").relative_to(ROOT.parent)),
        "series": twin.series,
        "truth": TRUTH,
        "start": {c.name: c.start for c in load_fit(twin.file("spec")).space.coefficients},
        "fitted": {n: p["value"] for n, p in fit["parameters"].items()},
        "parameters": fit["parameters"],
        "directions": directions,
        "design": {
            "file": str(twin.file("design").relative_to(ROOT.parent)),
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
    if naming:
        payload["named_by"] = {
            "file": str(named_by.file("design").relative_to(ROOT.parent)),
            "chosen": naming["chosen"],
            "directions_after": naming["directions_after"],
        }
    write_json(twin.file("result"), payload)
    for d in directions:
        combo = " + ".join(f"{c:.2f} ln {n}" for n, c in d["combination"].items())
        held = "" if "covers" not in d else f", interval {d['interval_95']}, covers {d['covers']}"
        named = (
            f", naming design {d['naming_design_information']:.3g}"
            if "naming_design_information" in d
            else ""
        )
        print(
            f"{combo}: {d['status']}, information {d['information']:.3g} "
            f"(design {d['design_information']:.3g}{named}), truth {d['truth']:.3f}{held}"
        )
    print(f"written {twin.file('result')}")
    return payload


if __name__ == "__main__":
    what = sys.argv[1] if len(sys.argv) > 1 else ""
    twin = TWINS.get(sys.argv[2] if len(sys.argv) > 2 else "wall")
    if what not in ("run", "report") or twin is None:
        raise SystemExit(__doc__)
    (run if what == "run" else report)(twin)
