"""Material terms and scalar expressions on arrays (core/terms.py, no bpy)."""
import numpy as np

from radiosity_addon.core.color import LUMINANCE
from radiosity_addon.core.terms import evaluate, evaluate_scalar


def _sample(src):
    return {"A": np.array([[0.5, 0.25, 1.0], [1.0, 1.0, 1.0]]), "B": np.full((2, 3), 2.0)}[src]


def test_terms_are_sums_of_products():
    terms = [(np.array([1.0, 2.0, 3.0]), ()), (np.array([0.5, 0.5, 0.5]), ("A", "B"))]
    got = evaluate(terms, 2, _sample)
    np.testing.assert_allclose(got, [[1.5, 2.25, 4.0], [2.0, 3.0, 4.0]])
    assert evaluate([], 2, _sample).shape == (2, 3)


def test_scalar_expressions():
    alpha = lambda src: np.array([0.2, 0.8])          # noqa: E731
    one = [(np.ones(3), ("A",))]
    ev = lambda e: evaluate_scalar(e, 2, _sample, alpha)   # noqa: E731
    np.testing.assert_allclose(ev(("CONST", 0.3)), [0.3, 0.3])
    np.testing.assert_allclose(ev(("ALPHA", "img")), [0.2, 0.8])
    np.testing.assert_allclose(ev(("CHAN", one, 1)), [0.25, 1.0])
    np.testing.assert_allclose(ev(("CHAN", one, "LUM")), _sample("A") @ LUMINANCE)
    c = ("CONST", 0.5)
    np.testing.assert_allclose(ev(("MATH", "DIVIDE", ("ALPHA", "img"), ("CONST", 0.0), False)), 0.0)
    np.testing.assert_allclose(ev(("MATH", "ADD", ("ALPHA", "img"), c, True)), [0.7, 1.0])
    np.testing.assert_allclose(ev(("MATH", "SUBTRACT", c, ("ALPHA", "img"), False)), [0.3, -0.3])
    np.testing.assert_allclose(ev(("MATH", "POWER", ("CONST", -1.0), c, False)), 0.0)   # nan -> 0
    np.testing.assert_allclose(ev(("MATH", "MINIMUM", c, ("ALPHA", "img"), False)), [0.2, 0.5])
    np.testing.assert_allclose(ev(("MATH", "LESS_THAN", ("ALPHA", "img"), c, False)), [1.0, 0.0])
    np.testing.assert_allclose(ev(("MATH", "GREATER_THAN", ("ALPHA", "img"), c, False)), [0.0, 1.0])
