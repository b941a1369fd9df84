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


def _child(node, part: str, parts: list, depth: int, dotted: str):
    """The container ``node[part]`` on the way to the last key of ``dotted``."""
    where = ".".join(parts[: depth + 1])
    if isinstance(node, list):
        if not part.isdigit() or int(part) >= len(node):
            raise SceneError(f"override {dotted}: {where} is not an index of a list of {len(node)}")
        return node[int(part)]
    following = parts[depth + 1]
    if following.isdigit() and not isinstance(node.get(part), list):
        raise SceneError(
            f"override {dotted}: the scene has no {where} list to take element {following} "
            f"of; add [[{where}]] tables to the scene file first"
        )
    child = node.setdefault(part, {})
    if not isinstance(child, dict | list):
        raise SceneError(f"override {dotted}: {where} is not a table")
    return child


def _set(node, last: str, value, dotted: str, parent: str):
    if not isinstance(node, list):
        node[last] = value
        return
    if not last.isdigit() or int(last) >= len(node):
        raise SceneError(f"override {dotted}: {last} is not an index of {parent} ({len(node)})")
    if isinstance(node[int(last)], dict):
        raise SceneError(
            f"override {dotted}: {parent}.{last} is a whole table; set one of its keys, "
            f"e.g. {parent}.{last}.count={value!r}"
        )
    node[int(last)] = value


def apply_overrides(raw: dict, overrides: dict) -> dict:
    """Set dotted keys ("water.s_E", "particles.0.count") in a copy of the raw scene dict.

    An index selects a list element: a table of an array of tables ("particles.0.count") or
    one number of a list ("particles.0.counts.1").
    """
    out = copy.deepcopy(raw)
    for dotted, value in overrides.items():
        node, parts = out, str(dotted).split(".")
        for depth, part in enumerate(parts[:-1]):
            node = _child(node, part, parts, depth, dotted)
        _set(node, parts[-1], value, dotted, ".".join(parts[:-1]))
    return out
