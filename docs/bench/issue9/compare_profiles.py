"""Compare the capture profiles of the before and after seed runs (jdem.bench.accuracy.profile_errors)."""

import json
import sys

import h5py
import numpy as np

from jdem.bench.accuracy import profile_errors


def load(p):
    with h5py.File(p, "r") as f:
        g = f["profiles"]
        return {k: np.asarray(g[k]) for k in g if isinstance(g[k], h5py.Dataset)}


a, b = load(sys.argv[1]), load(sys.argv[2])  # after, before (reference)
print(
    "times:",
    len(a["time"]),
    a["time"][:3],
    a["time"][-1],
    "|",
    len(b["time"]),
    b["time"][:3],
    b["time"][-1],
)
# align on common times
ta, tb = np.round(a["time"], 9), np.round(b["time"], 9)
common = np.intersect1d(ta, tb)
ia = np.searchsorted(ta, common)
ib = np.searchsorted(tb, common)
keys = [k for k in a if k in b and np.shape(a[k])[:1] == np.shape(a["time"]) and k != "time"]
pa = {k: a[k][ia] for k in keys}
pb = {k: b[k][ib] for k in keys}
print("common frames", len(common), "keys", keys)
err = profile_errors(pa, pb)
print(json.dumps(err, indent=1))
for k in ("captured_fraction", "outflow_volume", "water_front"):
    print(k, "final before", float(pb[k][-1]), "after", float(pa[k][-1]))
json.dump(
    {"common_frames": int(len(common)), "errors_after_vs_before": err},
    open(sys.argv[3], "w"),
    indent=1,
)
# deposit shape: (T, B) at deposit_time
if "deposit_height" in a and "deposit_height" in b:
    print("deposit_time", a.get("deposit_time"), b.get("deposit_time"))
    n = min(len(a["deposit_height"]), len(b["deposit_height"]))
    e = profile_errors(
        {"deposit_height": a["deposit_height"][:n]}, {"deposit_height": b["deposit_height"][:n]}
    )
    print("deposit", e)
    err.update(e)
    json.dump(
        {"common_frames": int(len(common)), "errors_after_vs_before": err},
        open(sys.argv[3], "w"),
        indent=1,
    )
