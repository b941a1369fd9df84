"""Compare two revisions on one benchmark: alternating processes, ratios of their metrics.

::

    python benchmarks/compare.py REV_A REV_B [--repeats N] [--metric GLOB] -- BENCH [ARGS...]

Each revision (a git revision, or ``.`` for the working tree as it is, uncommitted changes
included) is exported with ``git archive`` into a temporary folder. The benchmark script
(``BENCH``: a name of this folder, such as ``speed``, or a path) is the one of this checkout
for both, and only the library changes: each of its processes runs with ``PYTHONPATH`` set to
one revision's tree (checked: ``--package``, default ``jdem``, must import from there). The
processes alternate, A B A B ..., ``--repeats`` pairs, so that both see the same machine load;
each writes its results file (``-o`` is appended to ``ARGS``), whose ``"metrics"`` table
(name -> number) is collected. Printed per metric: the median of A and of B and the ratio
B / A of each side-by-side pair, its median and range. On a shared host absolute times move
between runs by tens of per cent; ratios of neighbouring processes are what carries over.

Example::

    python benchmarks/compare.py main . --repeats 3 -- speed --scenes seed --sizes 570
"""

from __future__ import annotations

import argparse
import fnmatch
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
WORKING_TREE = "."


def split_argv(argv: list[str]) -> tuple[list[str], list[str]]:
    """(compare's own arguments, BENCH and its arguments), split at the first ``--``."""
    if "--" not in argv:
        raise SystemExit("compare.py: give the benchmark after --: REV_A REV_B -- BENCH [ARGS]")
    cut = argv.index("--")
    bench = argv[cut + 1 :]
    if not bench:
        raise SystemExit("compare.py: no benchmark after --")
    return argv[:cut], bench


def script_path(name: str) -> Path:
    """A benchmark of this folder by name (``speed``), or a script by path."""
    path = Path(name)
    if path.suffix != ".py":
        path = HERE / f"{name}.py"
    if not path.is_file():
        raise SystemExit(f"compare.py: benchmark {name!r}: no script {path}")
    return path.resolve()


def export(repo: Path, rev: str, into: Path) -> Path:
    """The tree of ``rev`` of ``repo`` (``.``: the repository's folder itself); its path."""
    if rev == WORKING_TREE:
        return repo
    tar = into.with_suffix(".tar")
    proc = subprocess.run(
        ["git", "-C", str(repo), "archive", "--format=tar", "-o", str(tar), rev],
        capture_output=True,
        text=True,
    )
    if proc.returncode:
        raise SystemExit(f"compare.py: revision {rev!r}: {proc.stderr.strip()}")
    into.mkdir(parents=True)
    with tarfile.open(tar) as archive:
        archive.extractall(into, filter="data")
    tar.unlink()
    return into


def describe(repo: Path, rev: str) -> str:
    """``rev (short hash)``, or ``. (working tree at short hash)``."""
    target = "HEAD" if rev == WORKING_TREE else rev
    proc = subprocess.run(
        ["git", "-C", str(repo), "rev-parse", "--short", f"{target}^{{commit}}"],
        capture_output=True,
        text=True,
    )
    short = proc.stdout.strip() or "?"
    return f". (working tree at {short})" if rev == WORKING_TREE else f"{rev} ({short})"


def check_import(tree: Path, package: str, env: dict) -> None:
    """Fail unless ``package`` imports from ``tree`` under ``env``."""
    code = "import importlib.util, sys; s = importlib.util.find_spec(sys.argv[1]); print(s.origin)"
    proc = subprocess.run(  # -P: not the current folder first, as a script's process has it
        [sys.executable, "-P", "-c", code, package], env=env, capture_output=True, text=True
    )
    origin = proc.stdout.strip()
    if proc.returncode or not Path(origin).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(
            f"compare.py: --package {package}: imports from {origin or proc.stderr.strip()!r}, "
            f"not from {tree}"
        )


def run_once(script: Path, args: list[str], tree: Path, out: Path) -> dict:
    """One process of the benchmark on ``tree``'s library; its metrics, wall time and load. No
    persistent compilation cache: a revision must not load the other's compiled programs."""
    env = {**os.environ, "PYTHONPATH": str(tree), "JDEM_COMPILATION_CACHE": "off"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(script), *args, "-o", str(out)],
        env=env,
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if proc.returncode or not out.is_file():
        raise SystemExit(
            f"compare.py: {script.name} on {tree} exited {proc.returncode}:\n"
            f"{(proc.stdout + proc.stderr)[-3000:]}"
        )
    metrics = json.loads(out.read_text()).get("metrics")
    if not isinstance(metrics, dict) or not metrics:
        raise SystemExit(f"compare.py: {out} has no 'metrics' table (name -> number)")
    return {"metrics": metrics, "wall_s": wall, "loadavg": load}


def ratios(runs_a: list[dict], runs_b: list[dict], patterns: list[str]) -> dict:
    """Per metric of both sides (matching a pattern): medians and the paired ratios B / A."""
    names = [n for n in runs_a[0]["metrics"] if all(n in r["metrics"] for r in runs_a + runs_b)]
    if patterns:
        names = [n for n in names if any(fnmatch.fnmatchcase(n, p) for p in patterns)]
    out = {}
    for name in names:
        a = [float(r["metrics"][name]) for r in runs_a]
        b = [float(r["metrics"][name]) for r in runs_b]
        paired = [y / x if x else float("nan") for x, y in zip(a, b, strict=True)]
        out[name] = {
            "a": a,
            "b": b,
            "ratios": paired,
            "median_ratio": statistics.median(paired),
            "min_ratio": min(paired),
            "max_ratio": max(paired),
        }
    return out


def table(rows: dict) -> str:
    """Plain-text table: metric, median A, median B, median B / A and its range."""
    width = max([len("metric")] + [len(n) for n in rows])
    head = f"{'metric':{width}} {'A median':>11} {'B median':>11} {'B/A median':>10}  range"
    lines = [head, "-" * len(head)]
    for name, r in rows.items():
        lines.append(
            f"{name:{width}} {statistics.median(r['a']):11.4g} {statistics.median(r['b']):11.4g} "
            f"{r['median_ratio']:10.3f}  [{r['min_ratio']:.3f}, {r['max_ratio']:.3f}]"
        )
    return "\n".join(lines)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python benchmarks/compare.py",
        description=__doc__.split("\n\n")[0],
        epilog="The benchmark and its arguments follow --.",
    )
    p.add_argument("rev_a", metavar="REV_A", help="git revision A (or . for the working tree)")
    p.add_argument("rev_b", metavar="REV_B", help="git revision B (or . for the working tree)")
    p.add_argument("--repeats", type=int, default=3, help="A B pairs (default 3)")
    p.add_argument(
        "--metric",
        action="append",
        default=[],
        metavar="GLOB",
        help="only the metrics matching this pattern (repeatable; default: all)",
    )
    p.add_argument("--package", default="jdem", help="the library that must import from each tree")
    p.add_argument("--repo", type=Path, default=HERE.parent, help="the git repository")
    p.add_argument("-o", "--out", help="also write every run's metrics and the ratios as JSON")
    return p


def main(argv=None) -> int:
    """Build both revisions, alternate their processes, print the ratios."""
    own, bench = split_argv(sys.argv[1:] if argv is None else list(argv))
    args = parser().parse_args(own)
    if args.repeats < 1:
        raise SystemExit(f"compare.py: --repeats {args.repeats}: must be >= 1")
    script, bench_args = script_path(bench[0]), bench[1:]
    repo = args.repo.resolve()
    with tempfile.TemporaryDirectory(prefix="jdem-compare-") as tmp:
        tmp = Path(tmp)
        trees = {
            "A": export(repo, args.rev_a, tmp / "A"),
            "B": export(repo, args.rev_b, tmp / "B"),
        }
        for tree in trees.values():
            check_import(tree, args.package, {**os.environ, "PYTHONPATH": str(tree)})
        print(
            f"A = {describe(repo, args.rev_a)}, B = {describe(repo, args.rev_b)}; "
            f"{args.repeats} x A B of {script.name} {' '.join(bench_args)}",
            flush=True,
        )
        runs = {"A": [], "B": []}
        for i in range(args.repeats):
            for side in ("A", "B"):
                run = run_once(script, bench_args, trees[side], tmp / f"{side}{i}.json")
                runs[side].append(run)
                print(f"  {side} {i + 1}: {run['wall_s']:.1f} s, load {run['loadavg']:.2f}")
    rows = ratios(runs["A"], runs["B"], args.metric)
    if not rows:
        raise SystemExit("compare.py: no metric common to both sides matches --metric")
    print()
    print(table(rows))
    if args.out:
        report = {
            "a": describe(repo, args.rev_a),
            "b": describe(repo, args.rev_b),
            "bench": [str(script), *bench_args],
            "runs": runs,
            "ratios": rows,
        }
        Path(args.out).write_text(json.dumps(report, indent=1))
        print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
