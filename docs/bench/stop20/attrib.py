"""Kernel time per step of a trace_step.py folder, summed by each kernel's output shape."""

import sys, re, gzip, json, glob, collections
d = sys.argv[1]; passes = 20
txt = open(d + "/hlo.txt").read()
shape = {}
for m in re.finditer(r"^\s*%?([\w.\-]+) = (\(?[a-z0-9]+\[[^=]*?)\s(?:fusion|copy|scatter|gather|while|cond|custom-call|sort|reduce)", txt, re.M):
    shape[m.group(1)] = m.group(2)[:60]
fn = glob.glob(d + "/**/*.trace.json.gz", recursive=True)[0]
ev = json.load(gzip.open(fn))["traceEvents"]
tot = collections.Counter()
for e in ev:
    if e.get("ph") == "X" and "dur" in e: tot[e["name"]] += e["dur"]
groups = collections.Counter()
for k, v in tot.items():
    if k not in shape: continue
    s = shape[k]
    groups[re.sub(r"\{.*", "", s)] += v / passes
tot_k = sum(groups.values())
print("kernels total us/step", round(tot_k))
for s, v in groups.most_common(25): print(f"{v:8.1f}  {s}")
