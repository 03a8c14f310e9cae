import numpy as np
import pytest

from rqcli.safe_expr import ExpressionError, SafeExpression

NAMES = {"x", "obs", "info", "action"}

HOSTILE = [
    "__import__('os').system('true')",
    "().__class__",
    "().__class__.__bases__[0].__subclasses__()",
    "9**9**9",
    "2 ** x",
    "(lambda: 1)()",
    "[i for i in range(10)]",
    "{i: i for i in range(3)}",
    "sum(i for i in range(3))",
    "obs.__len__()",
    "info.get('x')",
    "x.real",
    "open('/etc/passwd')",
    "exec('1')",
    "eval('1')",
    "getattr(x, 'real')",
    "_secret",
    "(y := 3)",
    "abs(x, out=x)",
    "'" + "a" * 101 + "'",
    "undefined_name + 1",
    "x +",
]


@pytest.mark.parametrize("source", HOSTILE)
def test_hostile_expressions_are_refused(source):
    with pytest.raises(ExpressionError):
        SafeExpression(source, NAMES)


@pytest.mark.parametrize(
    ("source", "variables", "expected"),
    [
        ("-abs(x) / 2.4", {"x": -1.2}, -0.5),
        ("0.5 * x / (3 - 1)", {"x": 2}, 0.5),
        ("-0.1 * (x < 0)", {"x": -3.0}, -0.1),
        ("-0.1 * (x < 0)", {"x": 3.0}, 0.0),
        ("clip(x, -1, 1) + max(x, 0)", {"x": 5.0}, 6.0),
        ("where(x > 0, 1.0, -1.0)", {"x": -2.0}, -1.0),
        ("sqrt(x ** 2)", {"x": -3.0}, 3.0),
        ("obs[0] + obs[1]", {"obs": [1.0, 2.0]}, 3.0),
        ("info['k'] * 2", {"info": {"k": 1.5}}, 3.0),
        ("1 if x > 0 else -1", {"x": 1}, 1),
        ("-pi if x else e", {"x": 0}, 2.718281828459045),
    ],
)
def test_whitelisted_expressions_evaluate(source, variables, expected):
    names = NAMES | set(variables)
    assert float(SafeExpression(source, names)(variables)) == pytest.approx(expected)


def test_error_messages_say_what_is_wrong():
    with pytest.raises(ExpressionError, match="unknown name 'y'"):
        SafeExpression("y + 1", NAMES)
    with pytest.raises(ExpressionError, match="attribute access"):
        SafeExpression("x.real", NAMES)
    with pytest.raises(ExpressionError, match="too large"):
        SafeExpression("x ** 1000", NAMES)


def test_runtime_failure_is_an_expression_error():
    expr = SafeExpression("obs[5]", NAMES)
    with pytest.raises(ExpressionError, match="failed"):
        expr({"obs": [1.0]})


# ---- numbers only: no strings, no output arguments, bounded work ---------------------------------
@pytest.mark.parametrize(
    ("source", "message"),
    [
        ("'%0999999999d' % 1", "string literals are not allowed"),
        ("b'x' * 3", "string literals are not allowed"),
        ("'3'", "string literals are not allowed"),
        ("f'{x}'", "f-strings are not allowed"),
        ("clip(obs, 0, 0, obs)", "clip(x, low, high) takes 3 arguments, got 4"),
        ("abs(obs, obs)", "abs(x) takes 1 argument, got 2"),
        ("sum(obs, 0, None, obs)", "sum(x) takes 1 argument, got 4"),
        ("where(x > 0, obs, obs, obs)", "where(cond, a, b) takes 3 arguments, got 4"),
        ("min(x, 1, obs)", "min(x) or min(a, b) takes 1 or 2 arguments, got 3"),
        ("abs(*obs)", "unpacking is not allowed"),
        ("(1,) * 10**9", "tuples are only allowed as an index"),
        ("obs[None]", "the constant None is not allowed"),
        ("1j * x", "the constant 1j is not allowed"),
        ("1 << 1000", "'<<' is not allowed"),
        ("obs @ obs", "'@' is not allowed"),
        ("x is x", "'is' is not allowed"),
        ("info['" + "k" * 101 + "']", "a key is limited to 100 characters"),
    ],
)
def test_non_numeric_and_output_constructs_are_refused_with_a_reason(source, message):
    with pytest.raises(ExpressionError) as err:
        SafeExpression(source, NAMES)
    assert message in str(err.value)


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        ("sum(obs**2)", 14.0),
        ("sum(obs*30000)", 180000.0),
        ("mean(obs) + min(obs) + max(obs)", 6.0),
        ("max(obs, 2.5)[0]", 2.5),
        ("norm(obs) ** 2", 14.0),
        ("x ** -1", 0.5),
        ("sum(obs[1:3])", 5.0),
        ("sum(where(obs > 1, obs, 0))", 5.0),
        ("sum(obs[obs > 1])", 5.0),
        ("sum(clip(obs, 0, 2))", 5.0),
        ("info['k'] * 2", 3.0),
        ("int(x) + float(x) + bool(x)", 5.0),
    ],
)
def test_ordinary_expressions_evaluate(source, expected):
    obs = np.array([1.0, 2.0, 3.0])
    value = SafeExpression(source, NAMES)({"x": 2.0, "obs": obs, "info": {"k": 1.5}})
    assert float(value) == pytest.approx(expected)
    np.testing.assert_array_equal(obs, [1.0, 2.0, 3.0])  # inputs are never written


def test_a_string_value_or_a_container_is_not_a_number():
    expr = SafeExpression("info['mode'] * 10**9", NAMES)
    with pytest.raises(ExpressionError, match=r"a value is a string \('abc'\); use numbers"):
        expr({"info": {"mode": "abc"}})
    with pytest.raises(ExpressionError, match="'info' is a dict, not a number"):
        SafeExpression("info", NAMES)({"info": {}})
    with pytest.raises(
        ExpressionError, match=r"'\+' needs numbers or arrays of numbers, got a list"
    ):
        SafeExpression("info['v'] + 1", NAMES)({"info": {"v": [1, 2]}})


def test_huge_numbers_stay_cheap():
    import time

    start = time.perf_counter()
    value = SafeExpression("(((10**64)**64)**64)**64 * 10", NAMES)({})
    assert value == np.inf and time.perf_counter() - start < 0.1
    assert SafeExpression("int(1e300) * int(1e300)", NAMES)({}) == np.inf
    assert SafeExpression("2 ** 10", NAMES)({}) == 1024  # small integer powers stay exact
    assert np.isnan(SafeExpression("(-8.0) ** 0.5", NAMES)({}))  # NaN, not a complex number


def test_array_and_time_budgets(monkeypatch):
    from rqcli import safe_expr

    obs = np.ones(50)
    monkeypatch.setattr(safe_expr, "MAX_ELEMENTS", 40)
    with pytest.raises(ExpressionError, match="an array of 50 elements"):
        SafeExpression("obs * 2", NAMES)({"obs": obs})
    monkeypatch.setattr(safe_expr, "MAX_ELEMENTS", 60)
    column, row = {"obs": np.ones((30, 1))}, {"row": np.ones((1, 30))}
    with pytest.raises(ExpressionError, match=r"'\*' would make 900 elements \(at most 60\)"):
        SafeExpression("obs * info['row']", NAMES)({**column, "info": row})
    with pytest.raises(ExpressionError, match="do not broadcast"):
        SafeExpression("obs * obs[1:]", NAMES)({"obs": obs})
    monkeypatch.setattr(safe_expr, "MAX_SECONDS", 1e-9)
    with pytest.raises(ExpressionError, match="took longer than 1e-09 s for one step"):
        SafeExpression("x + 1", NAMES)({"x": 1.0})
