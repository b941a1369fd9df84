"""jdem's version, read from ``pyproject.toml`` (its one source); a leaf module, no jdem imports.

A source tree (a clone, an editable install) reads the ``pyproject.toml`` beside the package,
so the version is right without reinstalling; an installed wheel reads its metadata.
"""

from __future__ import annotations

import tomllib
from importlib import metadata
from pathlib import Path

_PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"


def _read() -> str:
    try:
        project = tomllib.loads(_PYPROJECT.read_text())["project"]
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        project = {}
    if project.get("name") == "jdem" and "version" in project:
        return str(project["version"])
    try:
        return metadata.version("jdem")
    except metadata.PackageNotFoundError:
        return "0+unknown"


__version__ = _read()
