"""A safe evaluator for add-on reward expressions written in YAML.

An expression is parsed once and checked against an AST whitelist, then evaluated by
``simpleeval`` (a maintained sandboxed evaluator) on every step; Python's ``eval`` is never
used. An expression computes **numbers only**:

- no attribute access, lambdas, comprehensions, imports, or calls outside :data:`FUNCTIONS`;
- no string or bytes literals, except as a key of a subscript (``info['lane']``); no tuples
  except as an index (``obs[0, 1]``); no ``None``, ``...``, complex numbers, ``<<``, ``>>``,
  ``@``, ``in`` or ``is``;
- every whitelisted function has a fixed number of arguments (numpy's output arguments,
  ``out=`` or positional, are unreachable) and no keyword arguments;
- the exponent of ``**`` is a number literal of magnitude at most :data:`MAX_EXPONENT`.

At run time every intermediate value must be a number or an array of numbers (bool, int,
float) of at most :data:`MAX_ELEMENTS` elements, checked *before* an operator or function
allocates its result; a Python integer never grows past :data:`MAX_INT_BITS` bits (it
continues as a float); and one evaluation may take at most :data:`MAX_SECONDS`.
"""

from __future__ import annotations

import ast
import math
import numbers
import operator as op
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from simpleeval import SimpleEval

from rqcli.errors import RQError

MAX_EXPONENT = 64
MAX_LENGTH = 2000
MAX_KEY_LENGTH = 100
MAX_ELEMENTS = 1_000_000  # per intermediate array (8 MB of float64)
MAX_INT_BITS = 1000  # below float's range, so an int can always continue as a float
MAX_SECONDS = 1.0  # per evaluation, i.e. per env step


class ExpressionError(RQError):
    """The expression is malformed, uses a construct that is not allowed, or failed."""


# ---- values ------------------------------------------------------------------------------------
_SCALARS = frozenset({float, bool, np.float64, np.float32, np.bool_, np.int64, np.int32})


def _numeric_problem(value: Any) -> str | None:
    """Why ``value`` is not a number or an array of numbers (None when it is one)."""
    if type(value) in _SCALARS:
        return None
    if isinstance(value, bool | np.bool_ | np.integer | np.floating):
        return None
    if isinstance(value, int):
        return None if value.bit_length() <= MAX_INT_BITS else "an integer that is too large"
    if isinstance(value, float):
        return None
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biuf":
            return f"an array of {value.dtype} (not numbers)"
        if value.size > MAX_ELEMENTS:
            return f"an array of {value.size} elements (at most {MAX_ELEMENTS})"
        return None
    if isinstance(value, str | bytes):
        return f"a string ({value[:20]!r})"
    return f"a {type(value).__name__}"


def _need_numbers(where: str, *values: Any) -> None:
    for value in values:
        problem = _numeric_problem(value)
        if problem is not None:
            raise ExpressionError(f"{where} needs numbers or arrays of numbers, got {problem}")


def _need_size(where: str, *values: Any) -> None:
    """Refuse an operation whose broadcast result would exceed MAX_ELEMENTS (before computing it)."""
    shapes = [v.shape for v in values if type(v) is np.ndarray and v.ndim]
    if len(shapes) < 2:
        return  # one array (already within MAX_ELEMENTS) and scalars: no larger than it
    try:
        size = math.prod(np.broadcast_shapes(*shapes))
    except ValueError:
        raise ExpressionError(
            f"{where}: array shapes {' and '.join(str(s) for s in shapes)} do not broadcast"
        ) from None
    if size > MAX_ELEMENTS:
        raise ExpressionError(f"{where} would make {size} elements (at most {MAX_ELEMENTS})")


def _small_int(value: Any) -> Any:
    """A Python int past MAX_INT_BITS continues as a float (inf when out of range)."""
    if type(value) is int and value.bit_length() > MAX_INT_BITS:
        try:
            return float(value)
        except OverflowError:
            return math.inf if value > 0 else -math.inf
    return value


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


# ---- operators ---------------------------------------------------------------------------------
def _binary(symbol: str, fn: Callable[[Any, Any], Any]) -> Callable[[Any, Any], Any]:
    where = f"'{symbol}'"

    def apply(a, b):
        _need_numbers(where, a, b)
        _need_size(where, a, b)
        return _small_int(fn(a, b))

    return apply


def _mult(a, b):
    if _is_int(a) and _is_int(b) and a.bit_length() + b.bit_length() > MAX_INT_BITS:
        return float(a) * float(b)  # an exact product would pass MAX_INT_BITS
    return a * b


def _power(a, b):
    # exact for small integer powers; otherwise float64 (NaN, not complex, for (-8) ** 0.5)
    if _is_int(a) and _is_int(b) and b >= 0 and max(a.bit_length(), 1) * b <= MAX_INT_BITS:
        return a**b
    return np.float_power(a, b)


def _unary(symbol: str, fn: Callable[[Any], Any]) -> Callable[[Any], Any]:
    where = f"'{symbol}'"

    def apply(a):
        _need_numbers(where, a)
        return fn(a)

    return apply


OPERATORS: dict[type, Callable] = {
    ast.Add: _binary("+", op.add),
    ast.Sub: _binary("-", op.sub),
    ast.Mult: _binary("*", _mult),
    ast.Div: _binary("/", op.truediv),
    ast.FloorDiv: _binary("//", op.floordiv),
    ast.Mod: _binary("%", op.mod),
    ast.Pow: _binary("**", _power),
    ast.BitAnd: _binary("&", op.and_),
    ast.BitOr: _binary("|", op.or_),
    ast.BitXor: _binary("^", op.xor),
    ast.Eq: _binary("==", op.eq),
    ast.NotEq: _binary("!=", op.ne),
    ast.Lt: _binary("<", op.lt),
    ast.LtE: _binary("<=", op.le),
    ast.Gt: _binary(">", op.gt),
    ast.GtE: _binary(">=", op.ge),
    ast.USub: _unary("-", op.neg),
    ast.UAdd: _unary("+", op.pos),
    ast.Not: _unary("not", op.not_),
    ast.Invert: _unary("~", op.invert),
}


# ---- functions ---------------------------------------------------------------------------------
def _function(name: str, fn: Callable, arity: tuple[int, ...], signature: str):
    """A whitelisted function with a fixed number of numeric arguments (no output argument)."""

    def call(*args):
        if len(args) not in arity:
            raise ExpressionError(f"{signature} takes {_arity_text(arity)}, got {len(args)}")
        _need_numbers(f"{name}()", *args)
        _need_size(f"{name}()", *args)
        return _small_int(fn(*args))

    call.arity = arity  # type: ignore[attr-defined]
    call.signature = signature  # type: ignore[attr-defined]
    return call


def _arity_text(arity: tuple[int, ...]) -> str:
    n = " or ".join(str(a) for a in arity)
    return f"{n} argument{'s' if arity != (1,) else ''}"


def _min(a, b=None):
    return np.min(a) if b is None else np.minimum(a, b)


def _max(a, b=None):
    return np.max(a) if b is None else np.maximum(a, b)


# name -> implementation (numpy, so arrays work too), with its arity
FUNCTIONS: dict[str, Any] = {
    "abs": _function("abs", np.abs, (1,), "abs(x)"),
    "min": _function("min", _min, (1, 2), "min(x) or min(a, b)"),
    "max": _function("max", _max, (1, 2), "max(x) or max(a, b)"),
    "sqrt": _function("sqrt", np.sqrt, (1,), "sqrt(x)"),
    "exp": _function("exp", np.exp, (1,), "exp(x)"),
    "log": _function("log", np.log, (1,), "log(x)"),
    "tanh": _function("tanh", np.tanh, (1,), "tanh(x)"),
    "sin": _function("sin", np.sin, (1,), "sin(x)"),
    "cos": _function("cos", np.cos, (1,), "cos(x)"),
    "sign": _function("sign", np.sign, (1,), "sign(x)"),
    "clip": _function("clip", lambda x, lo, hi: np.clip(x, lo, hi), (3,), "clip(x, low, high)"),
    "where": _function("where", lambda c, a, b: np.where(c, a, b), (3,), "where(cond, a, b)"),
    "sum": _function("sum", np.sum, (1,), "sum(x)"),
    "mean": _function("mean", np.mean, (1,), "mean(x)"),
    "norm": _function("norm", np.linalg.norm, (1,), "norm(x)"),
    "float": _function("float", float, (1,), "float(x)"),
    "int": _function("int", int, (1,), "int(x)"),
    "bool": _function("bool", bool, (1,), "bool(x)"),
}
CONSTANTS: dict[str, Any] = {"pi": np.pi, "e": np.e, "True": True, "False": False}


# ---- the AST whitelist -------------------------------------------------------------------------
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
    ast.boolop,
    *(t for t in OPERATORS if issubclass(t, ast.operator | ast.unaryop | ast.cmpop)),
)
_HINTS = {
    "Attribute": "attribute access (x.y) is not allowed; use the task's feature names or info['key']",
    "Lambda": "lambda is not allowed",
    "ListComp": "comprehensions are not allowed",
    "GeneratorExp": "comprehensions are not allowed",
    "DictComp": "comprehensions are not allowed",
    "SetComp": "comprehensions are not allowed",
    "NamedExpr": "assignment (:=) is not allowed",
    "JoinedStr": "f-strings are not allowed: an add-on expression computes numbers only",
    "LShift": "'<<' is not allowed",
    "RShift": "'>>' is not allowed",
    "MatMult": "'@' is not allowed; use sum(a * b)",
    "In": "'in' is not allowed",
    "NotIn": "'not in' is not allowed",
    "Is": "'is' is not allowed; use ==",
    "IsNot": "'is not' is not allowed; use !=",
    "Starred": "'*' unpacking is not allowed in calls",
}


def _index_parts(node: ast.Subscript) -> set[int]:
    """ids of the nodes that form a subscript's index (where str keys and tuples may appear)."""
    index = node.slice
    return (
        {id(index), *(id(e) for e in index.elts)} if isinstance(index, ast.Tuple) else {id(index)}
    )


def _check(tree: ast.AST, names: set[str]) -> None:
    index_nodes: set[int] = set()
    for sub in ast.walk(tree):
        if isinstance(sub, ast.Subscript):
            index_nodes |= _index_parts(sub)
    for sub in ast.walk(tree):
        if not isinstance(sub, _ALLOWED_NODES):
            what = type(sub).__name__
            raise ExpressionError(
                _HINTS.get(what, f"'{what}' is not allowed in an add-on expression")
            )
        if isinstance(sub, ast.Name):
            _check_name(sub.id, names)
        elif isinstance(sub, ast.Call):
            _check_call(sub)
        elif isinstance(sub, ast.BinOp) and isinstance(sub.op, ast.Pow):
            _check_exponent(sub.right)
        elif isinstance(sub, ast.Constant):
            _check_constant(sub, id(sub) in index_nodes)
        elif isinstance(sub, ast.Tuple) and id(sub) not in index_nodes:
            raise ExpressionError("tuples are only allowed as an index, e.g. obs[0, 1]")


def _check_name(name: str, names: set[str]) -> None:
    if name.startswith("_"):
        raise ExpressionError(f"name '{name}' is not allowed (names may not start with '_')")
    if name not in names and name not in FUNCTIONS and name not in CONSTANTS:
        known = ", ".join(sorted(names))
        raise ExpressionError(
            f"unknown name '{name}'; available: {known} and functions {', '.join(FUNCTIONS)}"
        )


def _check_call(node: ast.Call) -> None:
    if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS:
        raise ExpressionError(f"only these functions may be called: {', '.join(FUNCTIONS)}")
    if node.keywords:
        raise ExpressionError("keyword arguments are not allowed in calls")
    fn = FUNCTIONS[node.func.id]
    if len(node.args) not in fn.arity:
        raise ExpressionError(f"{fn.signature} takes {_arity_text(fn.arity)}, got {len(node.args)}")


def _check_exponent(exp: ast.AST) -> None:
    if isinstance(exp, ast.UnaryOp) and isinstance(exp.op, ast.USub | ast.UAdd):
        exp = exp.operand
    value = exp.value if isinstance(exp, ast.Constant) else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ExpressionError("the exponent of ** must be a number literal")
    if abs(value) > MAX_EXPONENT:
        raise ExpressionError(f"exponent {value} is too large (at most {MAX_EXPONENT})")


def _check_constant(node: ast.Constant, is_index: bool) -> None:
    value = node.value
    if isinstance(value, str) and is_index:
        if len(value) > MAX_KEY_LENGTH:
            raise ExpressionError(f"a key is limited to {MAX_KEY_LENGTH} characters")
        return
    if isinstance(value, str | bytes):
        raise ExpressionError(
            "string literals are not allowed (except as a key, e.g. info['lane']): "
            "an add-on expression computes numbers only"
        )
    if isinstance(value, complex) or not isinstance(value, numbers.Real):
        raise ExpressionError(f"the constant {value!r} is not allowed; use numbers")


# ---- evaluation --------------------------------------------------------------------------------
class _Evaluator(SimpleEval):
    """simpleeval with the value checks above on every node and a time budget per evaluation."""

    deadline = math.inf

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.nodes[ast.Tuple] = self._eval_tuple

    def _eval(self, node):
        if time.perf_counter() > self.deadline:
            raise ExpressionError(f"the expression took longer than {MAX_SECONDS:g} s for one step")
        result = super()._eval(node)
        kind = type(result)
        if kind in _SCALARS:
            return result
        if kind is np.ndarray and result.size > MAX_ELEMENTS:
            raise ExpressionError(f"a value is {_numeric_problem(result)}")
        if kind is str or kind is bytes:
            raise ExpressionError(f"a value is {_numeric_problem(result)}; use numbers")
        return _small_int(result)

    def _eval_subscript(self, node):
        container = self._eval(node.value)
        index = node.slice
        # a str key is read from the AST: it never becomes a value of the expression
        if isinstance(index, ast.Constant) and isinstance(index.value, str):
            key = index.value
        else:
            key = self._eval(index)
        if isinstance(container, np.ndarray) and isinstance(key, np.ndarray):
            _need_numbers("an index", key)
        return container[key]

    def _eval_tuple(self, node):  # only ever an index (checked by the whitelist)
        return tuple(self._eval(e) for e in node.elts)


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
        self._evaluator = _Evaluator(operators=dict(OPERATORS), functions=dict(FUNCTIONS), names={})

    def __call__(self, variables: Mapping[str, Any]) -> Any:
        """The expression's value: a number or an array of numbers (else ExpressionError)."""
        ev = self._evaluator
        ev.names = {**CONSTANTS, **variables}
        ev.deadline = time.perf_counter() + MAX_SECONDS
        try:
            with np.errstate(all="ignore"):  # a NaN/inf result is reported by the caller
                value = ev.eval(self.source, previously_parsed=self._tree)
        except ExpressionError as exc:
            raise ExpressionError(f"evaluating '{self.source}' failed: {exc}") from None
        except Exception as exc:  # noqa: BLE001 - any failure of user code is a user error
            raise ExpressionError(
                f"evaluating '{self.source}' failed: {type(exc).__name__}: {exc}"
            ) from None
        finally:
            ev.deadline = math.inf
        problem = _numeric_problem(value)
        if problem is not None:
            raise ExpressionError(f"'{self.source}' is {problem}, not a number")
        return value
