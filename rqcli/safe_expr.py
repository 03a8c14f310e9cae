"""A safe evaluator for add-on reward expressions written in YAML.

An expression is parsed once, checked against an AST whitelist (no attribute access, no
lambdas, comprehensions, imports or calls outside the math whitelist, no huge powers), and
then evaluated by ``simpleeval`` (a maintained sandboxed evaluator) on every step. Python's
``eval`` is never used.
"""

from __future__ import annotations

import ast
from collections.abc import Mapping
from typing import Any

import numpy as np
from simpleeval import SimpleEval

from rqcli.errors import RQError

# Whitelisted functions: name -> implementation (numpy, so arrays work too).
FUNCTIONS: dict[str, Any] = {
    "abs": np.abs,
    "min": np.minimum,
    "max": np.maximum,
    "sqrt": np.sqrt,
    "exp": np.exp,
    "log": np.log,
    "tanh": np.tanh,
    "sin": np.sin,
    "cos": np.cos,
    "sign": np.sign,
    "clip": np.clip,
    "where": np.where,
    "sum": np.sum,
    "mean": np.mean,
    "norm": np.linalg.norm,
    "float": float,
    "int": int,
    "bool": bool,
}
CONSTANTS: dict[str, Any] = {"pi": np.pi, "e": np.e, "True": True, "False": False}

_ALLOWED_NODES = (
    ast.Expression,
    ast.BinOp,
    ast.UnaryOp,
    ast.BoolOp,
    ast.Compare,
    ast.IfExp,
    ast.Call,
    ast.Name,
    ast.Load,
    ast.Constant,
    ast.Subscript,
    ast.Slice,
    ast.Tuple,
    ast.operator,
    ast.unaryop,
    ast.boolop,
    ast.cmpop,
)
MAX_EXPONENT = 64
MAX_LENGTH = 2000


class ExpressionError(RQError):
    """The expression is malformed or uses a construct that is not allowed."""


def _check(node: ast.AST, names: set[str]) -> None:
    for sub in ast.walk(node):
        if not isinstance(sub, _ALLOWED_NODES):
            what = type(sub).__name__
            hint = {
                "Attribute": "attribute access (x.y) is not allowed; use the task's feature names or info['key']",
                "Lambda": "lambda is not allowed",
                "ListComp": "comprehensions are not allowed",
                "GeneratorExp": "comprehensions are not allowed",
                "DictComp": "comprehensions are not allowed",
                "SetComp": "comprehensions are not allowed",
                "NamedExpr": "assignment (:=) is not allowed",
            }.get(what, f"'{what}' is not allowed in an add-on expression")
            raise ExpressionError(hint)
        if isinstance(sub, ast.Name):
            if sub.id.startswith("_"):
                raise ExpressionError(
                    f"name '{sub.id}' is not allowed (names may not start with '_')"
                )
            if sub.id not in names and sub.id not in FUNCTIONS and sub.id not in CONSTANTS:
                known = ", ".join(sorted(names))
                raise ExpressionError(
                    f"unknown name '{sub.id}'; available: {known} and functions {', '.join(FUNCTIONS)}"
                )
        if isinstance(sub, ast.Call):
            if not isinstance(sub.func, ast.Name) or sub.func.id not in FUNCTIONS:
                raise ExpressionError(f"only these functions may be called: {', '.join(FUNCTIONS)}")
            if sub.keywords:
                raise ExpressionError("keyword arguments are not allowed in calls")
        if isinstance(sub, ast.BinOp) and isinstance(sub.op, ast.Pow):
            exp = sub.right
            if not (isinstance(exp, ast.Constant) and isinstance(exp.value, int | float)):
                raise ExpressionError("the exponent of ** must be a number literal")
            if abs(exp.value) > MAX_EXPONENT:
                raise ExpressionError(f"exponent {exp.value} is too large (at most {MAX_EXPONENT})")
        if isinstance(sub, ast.Constant) and isinstance(sub.value, str) and len(sub.value) > 100:
            raise ExpressionError("string literals are limited to 100 characters")


class SafeExpression:
    """A parsed, whitelisted expression over a fixed set of variable names."""

    def __init__(self, source: str, names: set[str] | frozenset[str]):
        if not isinstance(source, str) or not source.strip():
            raise ExpressionError("the expression is empty")
        if len(source) > MAX_LENGTH:
            raise ExpressionError(f"the expression is longer than {MAX_LENGTH} characters")
        self.source = source.strip()
        try:
            tree = ast.parse(self.source, mode="eval")
        except SyntaxError as exc:
            raise ExpressionError(
                f"syntax error in expression at column {exc.offset}: {exc.msg}"
            ) from None
        _check(tree, set(names))
        self._tree = tree.body
        self._evaluator = SimpleEval(functions=dict(FUNCTIONS), names={})

    def __call__(self, variables: Mapping[str, Any]) -> Any:
        self._evaluator.names = {**CONSTANTS, **variables}
        try:
            with np.errstate(all="ignore"):  # a NaN/inf result is reported by the caller
                return self._evaluator.eval(self.source, previously_parsed=self._tree)
        except Exception as exc:  # noqa: BLE001 - any failure of user code is a user error
            raise ExpressionError(
                f"evaluating '{self.source}' failed: {type(exc).__name__}: {exc}"
            ) from None
