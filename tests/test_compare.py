"""benchmarks/compare.py on a two-commit repository and a fake benchmark (no jdem run)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import compare  # noqa: E402

FAKE_BENCH = """
import argparse, json, fakelib
p = argparse.ArgumentParser()
p.add_argument("--scale", type=float, default=1.0)
p.add_argument("-o", "--out")
args = p.parse_args()
with open(fakelib.__file__ + ".runs", "a") as log:  # one line per process, in its own tree
    log.write("run\\n")
with open(args.out, "w") as f:
    json.dump({"metrics": {"value_s": args.scale * fakelib.VALUE, "fixed": 2.0}}, f)
"""


def _git(repo, *args):
    subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(repo), *args],
        check=True,
        capture_output=True,
    )


@pytest.fixture
def repo(tmp_path):
    """A repository whose library ``fakelib`` has VALUE 1.0 at HEAD~1 and 3.0 at HEAD."""
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    for value in (1.0, 3.0):
        (repo / "fakelib.py").write_text(f"VALUE = {value}\n")
        _git(repo, "add", "fakelib.py")
        _git(repo, "commit", "-q", "-m", f"VALUE {value}")
    bench = tmp_path / "fake_bench.py"
    bench.write_text(FAKE_BENCH)
    return repo, bench


def _compare(repo, bench, *revs, extra=(), bench_args=()):
    argv = [*revs, "--package", "fakelib", "--repo", str(repo), *extra]
    return compare.main([*argv, "--", str(bench), *bench_args])


def test_ratios_are_b_over_a_of_each_revisions_library(repo, tmp_path, capsys):
    """Two repeats alternate A B A B: the ratio of VALUE 3 over VALUE 1 is 3 in every pair;
    the benchmark's own arguments reach it; the metric that does not change has ratio 1."""
    repo, bench = repo
    out = tmp_path / "ratios.json"
    _compare(
        repo,
        bench,
        "HEAD~1",
        "HEAD",
        extra=["--repeats", "2", "-o", str(out)],
        bench_args=["--scale", "2"],
    )
    report = json.loads(out.read_text())
    rows = report["ratios"]
    assert rows["value_s"]["a"] == [2.0, 2.0] and rows["value_s"]["b"] == [6.0, 6.0]
    assert rows["value_s"]["ratios"] == [3.0, 3.0]
    assert rows["value_s"]["median_ratio"] == rows["value_s"]["min_ratio"] == 3.0
    assert rows["fixed"]["median_ratio"] == 1.0
    assert [r["metrics"]["value_s"] for r in report["runs"]["A"]] == [2.0, 2.0]
    assert report["a"].startswith("HEAD~1 (") and report["b"].startswith("HEAD (")
    printed = capsys.readouterr().out
    order = [line.split()[0] for line in printed.splitlines() if line.startswith("  ")]
    assert order == ["A", "B", "A", "B"]
    assert "value_s" in printed and "3.000  [3.000, 3.000]" in printed


def test_working_tree_and_metric_filter(repo, capsys, monkeypatch):
    """``.`` runs the uncommitted library in place; --metric keeps the matching metrics only.
    Run from inside the repository, whose own ``fakelib`` must not stand in for revision A's."""
    repo, bench = repo
    monkeypatch.chdir(repo)
    (repo / "fakelib.py").write_text("VALUE = 4.5\n")  # not committed
    _compare(repo, bench, "HEAD", ".", extra=["--repeats", "1", "--metric", "value*"])
    printed = capsys.readouterr().out
    assert "1.500  [1.500, 1.500]" in printed
    assert "fixed" not in printed
    assert (repo / "fakelib.py.runs").read_text() == "run\n"  # one B process ran in the repo


def test_refusals_name_the_problem(repo):
    repo, bench = repo
    with pytest.raises(SystemExit, match="after --"):
        compare.main(["HEAD~1", "HEAD", "--repo", str(repo)])
    with pytest.raises(SystemExit, match="revision 'no-such-rev'"):
        _compare(repo, bench, "no-such-rev", "HEAD")
    with pytest.raises(SystemExit, match="--package json: imports from"):
        compare.main(["HEAD~1", "HEAD", "--package", "json", "--repo", str(repo), "--", str(bench)])
    with pytest.raises(SystemExit, match="benchmark 'nonexistent'"):
        compare.main(["HEAD~1", "HEAD", "--repo", str(repo), "--", "nonexistent"])
