"""Scale formulas: the factor [SI units per stored unit] of a dimensionless series.

A formula holds numbers, symbols (any name, given by the caller in SI units), ``+ - * / **``
and ``sqrt(...)``, nothing else, in at most :data:`MAX_SCALE_LENGTH` characters (which also
bounds its nesting, so evaluating it cannot exhaust the interpreter's recursion). It is parsed
with :mod:`ast` and evaluated node by node: nothing in it is executed.
"""

from __future__ import annotations

import ast
import math
import operator

from jdem.data.errors import DataError, shown

MAX_SCALE_LENGTH = 200
"""The longest scale formula accepted [characters] ("sqrt(L/(2*g))" has 13)."""

_BINARY = {
    ast.Add: operator.add,
    ast.Sub: operator.sub,
    ast.Mult: operator.mul,
    ast.Div: operator.truediv,
    ast.Pow: operator.pow,
}
_FUNCTIONS = {"sqrt": math.sqrt}


def parse_scale(expression: str) -> ast.AST:
    """The parsed formula; ValueError naming what is not allowed (or a formula too long)."""
    if len(expression) > MAX_SCALE_LENGTH:
        raise ValueError(
            f"{len(expression)} characters: a scale formula has at most {MAX_SCALE_LENGTH}"
        )
    try:
        tree = ast.parse(expression, mode="eval").body
    except SyntaxError as err:
        raise ValueError(f"not a formula ({err.msg})") from None
    called = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id in _FUNCTIONS and id(node) not in called:
            raise ValueError(f"{node.id} is a function, not a symbol: write {node.id}(...)")
        ok = isinstance(node, ast.BinOp | ast.UnaryOp | ast.Name | ast.Load | ast.Call)
        ok = ok or isinstance(node, tuple(_BINARY) + (ast.USub, ast.UAdd))
        ok = ok or (isinstance(node, ast.Constant) and type(node.value) in (int, float))
        if isinstance(node, ast.Call):
            ok = isinstance(node.func, ast.Name) and node.func.id in _FUNCTIONS
            ok = ok and len(node.args) == 1 and not node.keywords
        if not ok:
            raise ValueError(
                "only numbers, symbols, + - * / ** and sqrt(...) are allowed, e.g. 'sqrt(L/(2*g))'"
            )
    return tree


def _checked_tree(expression: str) -> ast.AST:
    """:func:`parse_scale`, its ValueError a DataError naming the formula."""
    try:
        return parse_scale(expression)
    except ValueError as err:
        raise DataError(f"scale {shown(expression)}: {err}") from None


def scale_symbols(expression: str) -> list[str]:
    """The symbols a scale formula needs, sorted ("sqrt(L/(2*g))" -> ["L", "g"])."""
    tree = _checked_tree(expression)
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)} - set(_FUNCTIONS)
    return sorted(names)


def scale_factor(expression: str, **symbols: float) -> float:
    """Evaluate a scale formula for the given symbols (e.g. L [m], g [m/s^2]); must be > 0."""
    tree = _checked_tree(expression)
    missing = [s for s in scale_symbols(expression) if s not in symbols]
    if missing:
        raise DataError(
            f"scale {shown(expression)} needs {', '.join(missing)}: give "
            f"{', '.join(f'{s}=...' for s in missing)} (in SI units)"
        )

    def ev(node):
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return float(symbols[node.id])
        if isinstance(node, ast.UnaryOp):
            return -ev(node.operand) if isinstance(node.op, ast.USub) else ev(node.operand)
        if isinstance(node, ast.Call):
            return _FUNCTIONS[node.func.id](ev(node.args[0]))
        result = _BINARY[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(result, complex):
            raise ValueError("a negative number raised to a fractional power")
        return result

    try:
        value = ev(tree)
    except (ValueError, ZeroDivisionError, OverflowError) as err:
        raise DataError(f"scale {shown(expression)} with {symbols}: {err}") from None
    if not (math.isfinite(value) and value > 0):
        raise DataError(
            f"scale {shown(expression)} with {symbols} = {value!r}: must be finite, > 0"
        )
    return value
