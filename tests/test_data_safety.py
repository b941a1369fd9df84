"""Crafted measured-data files and concurrent writers (jdem.data.hdf5, jdem.data.scales).

The reader follows no link out of the file, a scale formula cannot exhaust recursion, and two
`jdem data import --append` processes on one file keep both series.
"""

import os
import subprocess
import sys
from pathlib import Path

import filelock
import h5py
import numpy as np
import pytest

from jdem import outputs
from jdem.data import (
    MAX_SCALE_LENGTH,
    DataError,
    MeasuredData,
    Series,
    read_measured,
    scale_factor,
    updating,
    write_measured,
)

ROOT = Path(__file__).resolve().parents[1]


def data(**series):
    def front(scale=1.0):
        return Series(
            observable="water_front",
            coordinate=[0.0, 0.1, 0.2],
            value=np.array([0.06, 0.08, 0.12]) * scale,
            sigma=0.002,
            units="m",
            coordinate_units="s",
        )

    return MeasuredData(title="flume", source="lab", series=series or {"front": front()})


@pytest.fixture
def good(tmp_path):
    path = tmp_path / "good.h5"
    write_measured(path, data())
    return path


@pytest.fixture
def elsewhere(tmp_path):
    """A valid file the crafted links point to: were a link followed, it would load."""
    path = tmp_path / "elsewhere.h5"
    write_measured(path, data())
    return path


def relink(name, link):
    def change(f, elsewhere):
        del f[name]
        f[name] = link(str(elsewhere))

    return change


def external_storage(f, elsewhere):
    raw = Path(elsewhere).with_suffix(".bin")
    raw.write_bytes(np.full(3, 0.002).tobytes())
    del f["series/front/sigma"]
    ds = f.create_dataset("series/front/sigma", (3,), "<f8", external=[(str(raw), 0, 24)])
    ds.attrs["units"] = "m"


def virtual(f, elsewhere):
    layout = h5py.VirtualLayout(shape=(3,), dtype="f8")
    layout[:] = h5py.VirtualSource(str(elsewhere), "series/front/sigma", shape=(3,))
    del f["series/front/sigma"]
    f.create_virtual_dataset("series/front/sigma", layout).attrs["units"] = "m"


LINKS = {
    "external series group": (
        relink("series/front", lambda e: h5py.ExternalLink(e, "/series/front")),
        r"series/front is an external link to .*elsewhere\.h5:/series/front; the reader follows "
        r"no link out of the file",
    ),
    "external series/": (
        relink("series", lambda e: h5py.ExternalLink(e, "/series")),
        r"series is an external link to .*elsewhere\.h5:/series",
    ),
    "external dataset": (
        relink("series/front/value", lambda e: h5py.ExternalLink(e, "/series/front/value")),
        r"series/front/value is an external link",
    ),
    "dangling soft link": (
        relink("series/front/sigma", lambda e: h5py.SoftLink("/nowhere")),
        r"series/front/sigma is a soft link to /nowhere; the reader follows no link",
    ),
    "circular soft link": (
        relink("series", lambda e: h5py.SoftLink("/series")),
        r"series is a soft link to /series",
    ),
    "soft link": (
        relink("series/front/sigma", lambda e: h5py.SoftLink("/series/front/value")),
        r"series/front/sigma is a soft link to /series/front/value; the reader follows no link",
    ),
    "external storage": (external_storage, r"series/front/sigma keeps its data in external files"),
    "virtual dataset": (virtual, r"series/front/sigma keeps its data in other datasets"),
}


@pytest.mark.parametrize("case", list(LINKS))
def test_a_link_out_of_the_file_is_refused_not_followed(good, elsewhere, case):
    change, message = LINKS[case]
    with h5py.File(good, "a") as f:
        change(f, elsewhere)
    with pytest.raises(DataError, match=message) as err:
        read_measured(good)
    assert str(err.value).startswith(f"{good}: ")


def test_a_scale_formula_has_at_most_its_length_so_recursion_is_bounded(good):
    within = "-" * (MAX_SCALE_LENGTH - 2) + "L"  # 198 nested negations
    assert scale_factor(within, L=2.0) == 2.0
    assert scale_factor("sqrt(" * 30 + "L" + ")" * 30, L=2.0) == pytest.approx(2.0 ** (0.5**30))
    with pytest.raises(DataError, match=r"'L\*\*L\*\*L.*with \{'L': 10\.0\}: .*(Numerical|range)"):
        scale_factor("L" + "**L" * 60, L=10.0)
    for crafted in ("-" * 100_000 + "L", "(" * 5000 + "L" + ")" * 5000, "L" + "*L" * 50_000):
        with pytest.raises(DataError, match=r"characters: a scale formula has at most 200"):
            scale_factor(crafted, L=1.0)
    with h5py.File(good, "a") as f:
        f["series/front/value"].attrs["units"] = "1"
        f["series/front"].attrs["value_scale"] = "-" * 100_000 + "L"
    with pytest.raises(DataError, match=r"value_scale'\] = '-----.*: 100001 characters: a scale"):
        read_measured(good)


def test_an_update_waits_for_another_writer_and_then_says_who_holds_it(good):
    other = filelock.FileLock(str(outputs.lock_path(good)))  # as another process holds it
    with other:
        with pytest.raises(
            outputs.OutputError, match=r"good\.h5: another jdem .* \(waited 0\.2 s\)"
        ):
            with updating(good, timeout=0.2):
                pass
    with updating(good, timeout=0.2):
        write_measured(good, data())  # the writer takes the same lock again
    assert read_measured(good) == data()


APPEND = """
import sys, time
from pathlib import Path
import jdem.data
from jdem import cli

csv, out, key, ready, other = sys.argv[1:]
read = jdem.data.read_measured

def slow_read(path):  # widen the read-modify-write: both processes are inside it at once
    d = read(path)
    time.sleep(1.0)
    return d

jdem.data.read_measured = slow_read
Path(ready).touch()
while not Path(other).exists():
    time.sleep(0.005)
sys.exit(cli.main(["data", "import", csv, "-o", out, "--append", "--id", key,
                   "--observable", "water_front", "--coordinate-column", "t",
                   "--value-column", "front", "--units", "mm", "--coordinate-units", "ms",
                   "--sigma", "1"]))
"""


def test_two_concurrent_appends_keep_both_series(tmp_path, good):
    csv = tmp_path / "lab.csv"
    csv.write_text("t,front\n0,62\n50,80\n100,121\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    ready = [tmp_path / "ready_a", tmp_path / "ready_b"]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", APPEND, str(csv), str(good), key, str(mine), str(other)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for key, mine, other in (("a", *ready), ("b", *ready[::-1]))
    ]
    results = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], results
    assert sorted(read_measured(good).series) == ["a", "b", "front"]
