"""Write the shipped scene ``sabo_dam_calibrated`` from the seed scene and the joint fit.

The scene is ``jdem/scenes/sabo_dam_seed.toml`` with every coefficient of the joint fit
(calibration/fits/joint_seed.toml) set to its fitted value, as calibration/results/joint_seed.json
gives it, each line saying what the data told about it (identified with its 95 % interval,
bounded on one side, or not identified by these data). Everything else is the seed's, so a run
of the two scenes differs only by the fit. Run after the joint fit has reported:

    .venv/bin/python calibration/studies/calibrated_scene.py

``--check`` writes nothing and exits 1 if the shipped scene is not what this script writes.
"""

from __future__ import annotations

import json
import re
import sys

from common import ROOT

SCENES = ROOT.parent / "jdem" / "scenes"
SEED = SCENES / "sabo_dam_seed.toml"
OUT = SCENES / "sabo_dam_calibrated.toml"
FIT = ROOT / "results" / "joint_seed.json"

TITLE = "Sabo dam: the paper's scene with the joint calibration's coefficients"
HEADER = """\
# The paper's sabo-dam scene (sabo_dam_seed) with the coefficients of the joint calibration:
# calibration/fits/joint_seed.toml fitted both rolling resistances and the gravel friction to a
# gravel column collapse (Lube et al. 2005), eta_w and s_E to the Koshizuka & Oka (1996)
# dam-break front, and eta_g to the seed scene's capture profiles (a synthetic twin: no flume
# data of the seed are published, so eta_g here demonstrates the fit, it measures nothing).
# Each fitted line says what the data told about it (calibration/results/joint_seed.json).
# Written by calibration/studies/calibrated_scene.py: edit that, not this file.
"""


def _verdict(p: dict) -> str:
    """What the fit says about one coefficient, for its line's comment."""
    if p.get("identified") and p.get("interval_95"):
        low, high = p["interval_95"]
        return f"fitted: identified, 95 % interval [{low:.3g}, {high:.3g}]"
    for side in ("lower", "upper"):
        if p.get(f"{side}_bound") is not None:
            return f"fitted: {p['identifiability']} at {p[f'{side}_bound']:.3g}"
    return f"fitted: {p['identifiability']}"


def _table_and_key(name: str) -> tuple[str, str]:
    """('contact.gravel-gravel', 'mu') of a dotted coefficient name."""
    table, _, key = name.rpartition(".")
    return table, key


def calibrated_text(seed: str, parameters: dict) -> str:
    """The seed scene's text with each fitted coefficient's line replaced (or added at the end
    of its table), and the header and title of the calibrated scene."""
    lines = seed.splitlines()
    while lines and lines[0].startswith("#"):  # the seed's own header
        lines.pop(0)
    want = {}
    for name, p in parameters.items():
        table, key = _table_and_key(name)
        want.setdefault(table, {})[key] = f"{key} = {p['value']:.4g}  # {_verdict(p)}"
    out, table, done = [], "", set()

    def close(table):
        for key, line in want.get(table, {}).items():
            if (table, key) not in done:
                out.append(line)
                done.add((table, key))

    for line in lines:
        header = re.match(r"^\[([^\]]+)\]", line)
        if header:
            while out and not out[-1].strip():  # added keys go before the blank lines
                out.pop()
            close(table)
            out.append("")
            table = header.group(1)
        key = re.match(r"^([A-Za-z_]+)\s*=", line)
        if key and key.group(1) in want.get(table, {}):
            out.append(want[table][key.group(1)])
            done.add((table, key.group(1)))
            continue
        if line.startswith("title = "):
            line = f"title = {json.dumps(TITLE)}"
        out.append(line)
    close(table)
    missing = sorted(f"{t}.{k}" for t in want for k in want[t] if (t, k) not in done)
    if missing:
        raise SystemExit(f"the seed scene has no table for {', '.join(missing)}")
    known = sum(bool(p.get("identified")) for p in parameters.values())
    summary = (
        f"# {known} of the {len(parameters)} fitted coefficients are identified by those data.\n"
    )
    return HEADER + summary + "\n".join(out).replace("\n\n\n", "\n\n") + "\n"


def main(argv):
    parameters = json.loads(FIT.read_text())["parameters"]
    text = calibrated_text(SEED.read_text(), parameters)
    if "--check" in argv:
        same = OUT.is_file() and OUT.read_text() == text
        print(f"{OUT.name} {'is' if same else 'is not'} what {FIT.name} gives")
        return 0 if same else 1
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
