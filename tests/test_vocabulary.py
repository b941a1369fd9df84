"""The project speaks of what it is, not of how it was made.

Every tracked text file is searched for the vocabulary of work logs: numbered work rounds and
stops, tracker and item numbers, section codes of old measurement logs ("T19"), and words about
machines being lent. History belongs in git and CHANGELOG.md's versions. The patterns are written
so that physics and code do not match (``T = t sqrt(2g/L)``, ``es.stop()``, ``.item()``,
``round(x, 3)``, ``t0``); :func:`test_patterns_catch_log_words` proves that they can fail.
"""

import json
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PATTERNS = [
    re.compile(r"\b(?:stop|round)s? ?[-#]?[0-9]+\b", re.IGNORECASE),
    re.compile(r"\bwork rounds?\b", re.IGNORECASE),
    re.compile(r"\bissues? ?[-#]?[0-9]+\b", re.IGNORECASE),
    re.compile(r"\bitems? [0-9]+\b", re.IGNORECASE),
    re.compile(r"\bsessions? ?[0-9]+\b", re.IGNORECASE),
    re.compile(r"\bhelper-[0-9]+\b", re.IGNORECASE),
    re.compile(r"\b(?:was|were|is|not) lent\b", re.IGNORECASE),
    re.compile(r"\bT[0-9]{1,2}\b"),
]


def offending(text: str) -> list[str]:
    """The log words in ``text``."""
    return [m.group(0) for p in PATTERNS for m in p.finditer(text)]


def tracked_text_files():
    names = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.split(b"\0")
    for name in filter(None, names):
        path = ROOT / name.decode()
        if not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue  # binary (HDF5, PNG)
        text = data.decode("utf-8", errors="replace")
        yield path, notebook_text(text) if path.suffix == ".ipynb" else text


def notebook_text(text: str) -> str:
    """A notebook's sources and text outputs (not its base64 images)."""
    parts = []
    for cell in json.loads(text)["cells"]:
        parts.append("".join(cell["source"]))
        for out in cell.get("outputs", []):
            parts.append("".join(out.get("text", "")))
            parts.append("".join(out.get("data", {}).get("text/plain", "")))
    return "\n".join(parts)


def test_patterns_catch_log_words():
    for words in ["stop 27", "T19", "issue-9 target", "item 3", "round 35", "was not lent"]:
        assert offending(words), words
    for fine in ["T = t √(2g/L)", "es.stop()", "x.item()", "round(x, 3)", "t0 = 1", "T = 0.4"]:
        assert not offending(fine), fine


def test_no_process_vocabulary_in_tracked_files():
    hits = []
    for path, text in tracked_text_files():
        if path == Path(__file__).resolve():
            continue
        for i, line in enumerate(text.splitlines(), 1):
            for word in offending(line):
                hits.append(f"{path.relative_to(ROOT)}:{i}: {word!r}")
    assert not hits, "words about how the project was made:\n" + "\n".join(hits[:50])


def test_no_reference_outside_the_repository():
    hits = []
    for path, text in tracked_text_files():
        if path == Path(__file__).resolve():
            continue
        for i, line in enumerate(text.splitlines(), 1):
            if "../shared" in line or "shared/MODEL.md" in line or "shared/DESIGN.md" in line:
                hits.append(f"{path.relative_to(ROOT)}:{i}")
    assert not hits, "references to files outside the repository:\n" + "\n".join(hits[:50])
