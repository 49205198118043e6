"""Tests for the safe expression language."""

import numpy as np
import pytest

from parsph.expr import ExprError, compile_expr


def _fd(f, x, y, h=1e-6):
    return (f(x + h, y) - f(x - h, y)) / (2 * h), (f(x, y + h) - f(x, y - h)) / (2 * h)


def test_values_basic():
    f = compile_expr("max(0, 0.2 - 0.05*(x-10)**2)")
    x = np.array([8.0, 10.0, 11.0, 20.0])
    np.testing.assert_allclose(f(x), [0.0, 0.2, 0.15, 0.0])
    assert f(x).dtype == np.float64


def test_operators_and_constants():
    x = np.array([1.5, -2.0])
    y = np.array([0.5, 3.0])
    np.testing.assert_allclose(compile_expr("x % 1")(x), np.mod(x, 1))
    np.testing.assert_allclose(compile_expr("-x + +y")(x, y), -x + y)
    np.testing.assert_allclose(compile_expr("x**2 / y - 3*x")(x, y), x**2 / y - 3 * x)
    np.testing.assert_allclose(compile_expr("pi + e")(x), np.pi + np.e)
    np.testing.assert_allclose(compile_expr("2*t")(x, t=1.5), [3.0, 3.0])


@pytest.mark.parametrize("text", ["1/0", "0/0", "1/t", "log(0)*x", "x/(2 - 2)", "0**-1", "1 % 0"])
def test_a_division_by_zero_of_constants_is_not_finite_not_an_exception(text):
    """As over arrays: the constants (and a scalar t) are numpy scalars, so ``1/0`` is
    inf, which the scene checks report by field, and not a ZeroDivisionError (which
    came out as a traceback)."""
    f = compile_expr(text)
    x = np.array([0.0, 1.0])
    assert not np.isfinite(f(x, t=0.0)).all()
    dx, _ = f.gradient(x, t=0.0)
    assert dx.shape == x.shape


def test_comparisons_give_floats():
    x = np.array([0.0, 1.0, 2.0])
    np.testing.assert_array_equal(compile_expr("x < 1")(x), [1, 0, 0])
    np.testing.assert_array_equal(compile_expr("x <= 1")(x), [1, 1, 0])
    np.testing.assert_array_equal(compile_expr("x > 1")(x), [0, 0, 1])
    np.testing.assert_array_equal(compile_expr("x >= 1")(x), [0, 1, 1])
    np.testing.assert_array_equal(compile_expr("0 < x <= 2")(x), [0, 1, 1])


def test_functions():
    x = np.array([0.3, 1.2, 2.5])
    y = np.array([-0.7, 0.4, 1.1])
    cases = {
        "abs(y)": np.abs(y),
        "sqrt(x)": np.sqrt(x),
        "exp(y)": np.exp(y),
        "log(x)": np.log(x),
        "sin(x) + cos(y) + tan(x)": np.sin(x) + np.cos(y) + np.tan(x),
        "arctan(y) + atan(x)": np.arctan(y) + np.arctan(x),
        "atan2(y, x)": np.arctan2(y, x),
        "tanh(y)": np.tanh(y),
        "hypot(x, y)": np.hypot(x, y),
        "floor(3*y)": np.floor(3 * y),
        "min(x, y, 0.5)": np.minimum(np.minimum(x, y), 0.5),
        "max(x, y, 1)": np.maximum(np.maximum(x, y), 1),
        "where(y > 0, x, -x)": np.where(y > 0, x, -x),
        "clip(x, 0.5, 2)": np.clip(x, 0.5, 2),
    }
    for text, want in cases.items():
        np.testing.assert_allclose(compile_expr(text)(x, y), want, err_msg=text)


def test_broadcast_to_shape_of_x():
    f = compile_expr("3.0")
    out = f(np.zeros((4, 2)))
    assert out.shape == (4, 2) and out.dtype == np.float64
    np.testing.assert_array_equal(out, 3.0)
    out[0, 0] = 1.0  # writable copy
    assert compile_expr("x + y")(np.zeros(3), 1.0).shape == (3,)
    assert compile_expr("x")(2).shape == ()


def test_y_required_when_used():
    with pytest.raises(ExprError, match="uses y"):
        compile_expr("x + y")(np.zeros(3))


@pytest.mark.parametrize(
    "text",
    [
        "sin(x)*y**2 + 0.3*x**3 - x/y",
        "atan2(y, x) + hypot(x, y) + tanh(x*y)",
        "exp(-x) * log(y + 2) + sqrt(x + 1) + cos(y)/3 + tan(0.2*x) + arctan(y)",
        "2**x + x**y + (x*y) % 0.7",
        "max(0, 1 - x*y) + min(x, y, 0.9) + abs(x - y)",
        "where(x > 1, x**3, -x) + clip(x*y, 0.2, 0.8)",
        "floor(x) + (x < 1) * y + 5 - -x",
    ],
)
def test_gradient_matches_finite_differences(text):
    f = compile_expr(text)
    rng = np.random.default_rng(0)
    x = rng.uniform(0.1, 2.0, 50)
    y = rng.uniform(0.1, 2.0, 50)
    dx, dy = f.gradient(x, y)
    fx, fy = _fd(f, x, y)
    np.testing.assert_allclose(dx, fx, atol=1e-6, rtol=1e-6)
    np.testing.assert_allclose(dy, fy, atol=1e-6, rtol=1e-6)


def test_gradient_active_branch_and_1d():
    f = compile_expr("max(0, 0.2 - 0.05*(x-10)**2)", ("x",))
    dx, dy = f.gradient(np.array([9.0, 20.0]))
    np.testing.assert_allclose(dx, [0.1, 0.0])
    np.testing.assert_array_equal(dy, [0.0, 0.0])
    dx, _ = compile_expr("x**2").gradient(np.array([-3.0]))  # integer power of a negative
    np.testing.assert_allclose(dx, [-6.0])


@pytest.mark.parametrize(
    ("text", "token"),
    [
        ("__import__('os')", "__import__"),
        ("x.real", "x.real"),
        ("os.system('ls')", "os.system"),
        ("lambda: 1", "lambda"),
        ("[i for i in x]", "for"),
        ("(i for i in x)", "comprehension"),
        ("x[0]", "x[0]"),
        ("foo + 1", "foo"),
        ("np.sin(x)", "np.sin"),
        ("eval('1')", "eval"),
        ("x == 1", "x == 1"),
        ("x if x else y", "where"),
        ("x and y", "and"),
        ("not x", "not x"),
        ("'text'", "'text'"),
        ("True", "True"),
        ("1j", "1j"),
        ("[1, 2]", "[1, 2]"),
        ("x // 2", "x // 2"),
        ("min(x, key=abs)", "key=abs"),
        ("sqrt(x, y)", "sqrt"),
        ("atan2(x)", "atan2"),
        ("1 +", "syntax"),
        ("", "empty"),
    ],
)
def test_rejected(text, token):
    with pytest.raises(ExprError) as info:
        compile_expr(text)
    assert token in str(info.value)
    assert isinstance(info.value, ValueError)


def test_variables_restricted():
    with pytest.raises(ExprError, match="'y'"):
        compile_expr("x + y", ("x",))
    with pytest.raises(ExprError, match="'t'"):
        compile_expr("t", ("x", "y"))
    f = compile_expr("x + 1", ("x",))
    assert f.uses == {"x"} and not f.is_constant
    assert compile_expr("2*pi").is_constant


def test_non_string_rejected():
    with pytest.raises(ExprError):
        compile_expr(3.0)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "text",
    [
        "max(-x, -1.5, -1.5 + (x - 2)*0.8)",
        "max(0.5, sqrt(x), -0.0*y) + min(0.5, log(y), 0.0*x)",  # NaN after a number
        "min(x, y, 0.5) - clip(x*y, -1, 1) + where(x > y, x, -y)",
        "sqrt(abs(x)) * exp(-x**2) / (1 + y**2) + log(abs(y) + 1e-3)",
        "(x % 0.7) + floor(y) + 2**x + x**y",
        "atan2(y, x) + hypot(x, y) + tanh(x) + arctan(y) + sin(x)*cos(y) + tan(0.1*x)",
        "(0 <= x < 1) * (-x) + (x >= y) - (y <= 0 <= x)",
        "-(-x) + 3 - pi*e",
    ],
)
def test_the_value_and_the_gradient_share_their_value_to_the_bit(text):
    """An expression is bound once into two closures (``Expr._value``, ``Expr._grad``):
    the value's, and the value's with its derivatives.  The two run the same numpy
    operations for the value, so they agree to the bit, NaN, inf and -0.0 included."""
    f = compile_expr(text)
    x = np.array([-2.0, -0.5, -0.0, 0.0, 0.3, 1.0, 2.5, np.nan, np.inf, -np.inf])
    y = np.array([1.0, -0.0, 0.5, -1.0, 0.3, 0.0, -2.0, 1.0, 0.5, np.nan])
    env = {"x": x, "y": y, "t": 0.0}
    with np.errstate(all="ignore"):
        value = np.broadcast_to(f._grad(env)[0], x.shape)
    np.testing.assert_array_equal(f(x, y).view(np.int64), np.asarray(value).view(np.int64))
