"""Kernel times of a compiled program from a jax.profiler trace, for trace_ab.py and
trace_ens.py (T15).

``profile(compiled, arg, passes, folder)`` calls ``compiled(arg)`` three times to warm up,
times one call, traces one more into ``folder`` and returns (µs per pass, {kernel: µs per
pass}, {kernel: (output shape, op)}) for the fusions, copies, scatters, gathers, sorts,
reductions and custom calls of the optimized HLO (conditionals and loops left out, since
their events contain their kernels').
"""

import collections
import glob
import gzip
import json
import re
import shutil
import time

import jax

OPS = r"(fusion|copy|scatter|gather|custom-call|sort|reduce)\("


def kernel_kinds(hlo_text):
    """{instruction name: (output shape, op)} of the kernels in an optimized HLO text."""
    pattern = r"^\s*%?([\w.\-]+) = (\(?[a-z0-9]+\[[^=]*?)\s" + OPS
    return {
        m.group(1): (re.sub(r"\{.*", "", m.group(2))[:40], m.group(3))
        for m in re.finditer(pattern, hlo_text, re.M)
    }


def profile(compiled, arg, passes: int, folder: str):
    kinds = kernel_kinds(compiled.as_text())
    for _ in range(3):
        jax.block_until_ready(compiled(arg))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(arg))
    us = (time.perf_counter() - t0) / passes * 1e6
    shutil.rmtree(folder, ignore_errors=True)
    jax.profiler.start_trace(folder)
    jax.block_until_ready(compiled(arg))
    jax.profiler.stop_trace()
    trace = glob.glob(folder + "/**/*.trace.json.gz", recursive=True)[0]
    times = collections.Counter()
    for e in json.load(gzip.open(trace))["traceEvents"]:
        if e.get("ph") == "X" and e.get("name") in kinds:
            times[e["name"]] += e["dur"] / passes
    return us, times, kinds
