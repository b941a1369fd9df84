"""Trace events that one of trace_ab.py's two traces has more of than the other (T15)."""

import collections
import glob
import gzip
import json

r = {}
for n in ("tree", "variant"):
    ev = json.load(gzip.open(glob.glob(f"trab_{n}/**/*.trace.json.gz", recursive=True)[0]))[
        "traceEvents"
    ]
    k = collections.Counter(e["name"] for e in ev if e.get("ph") == "X")
    r[n] = k
for n, o in (("tree", "variant"), ("variant", "tree")):
    print(n, "only/more:", [(x, c, r[o][x]) for x, c in r[n].items() if c > r[o][x]][:20])
