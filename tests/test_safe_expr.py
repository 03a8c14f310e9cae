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
