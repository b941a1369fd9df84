"""``--set KEY=VALUE`` overrides: parse them and apply them to a raw scene dict."""

from __future__ import annotations

import copy
import tomllib

from jdem.schema import SceneError


def parse_override(item: str) -> tuple[str, object]:
    """'a.b=1e-3' -> ('a.b', 0.001); the value is read as TOML, else as a string."""
    if "=" not in item:
        raise SceneError(f"--set {item!r}: expected KEY=VALUE, e.g. duration=0.05")
    key, raw = item.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip(), value


def apply_overrides(raw: dict, overrides: dict) -> dict:
    """Set dotted keys ("water.s_E", "particles.0.count") in a copy of the raw scene dict."""
    out = copy.deepcopy(raw)
    for dotted, value in overrides.items():
        node, parts = out, dotted.split(".")
        for depth, part in enumerate(parts[:-1]):
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise SceneError(
                        f"override {dotted}: {where} is not an index of a list of {len(node)}"
                    )
                node = node[int(part)]
            else:
                node = node.setdefault(part, {})
                if not isinstance(node, dict | list):
                    raise SceneError(f"override {dotted}: {where} is not a table")
        last = parts[-1]
        if isinstance(node, list):
            raise SceneError(f"override {dotted}: give an index into {'.'.join(parts[:-1])}")
        node[last] = value
    return out
