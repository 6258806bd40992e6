"""Unit checks of the linear-algebra predicates behind Def. 1(vi) and Cor. 1 (hybavg.stability), on
matrices whose answers are known exactly (written against survivors of a mutation run,
docs/testing.md)."""

from __future__ import annotations

import numpy as np
import pytest

from hybavg import stability


def test_smallest_singular_value_of_an_empty_matrix_is_zero() -> None:
    assert stability.smallest_singular_value(np.zeros((0, 0))) == 0.0
    assert stability.smallest_singular_value(np.array([[3.0]])) == 3.0
    assert stability.smallest_singular_value(np.diag([2.0, 0.5])) == pytest.approx(0.5, abs=1e-15)


@pytest.mark.parametrize(("S0", "alg", "geo"), [
    (np.array([[0.5]]), 0, 0),                        # one-dimensional, no unit eigenvalue
    (np.array([[1.0]]), 1, 1),                        # one-dimensional, a unit eigenvalue
    (np.eye(3), 3, 3),
    (np.array([[1.0, 1.0], [0.0, 1.0]]), 2, 1),       # a Jordan block: not diagonal
    (np.diag([1.0, 0.5, -0.25]), 1, 1),
])
def test_unit_eigenvalue_blocks_counts(S0: np.ndarray, alg: int, geo: int) -> None:
    ok, a, g, tol = stability.unit_eigenvalue_blocks(S0)
    assert (a, g) == (alg, geo) and ok is (alg == geo)
    assert tol == pytest.approx(stability.RTOL * max(1.0, np.linalg.norm(S0, 2)), rel=1e-15)


def test_rank_of_one_by_one_matrices() -> None:
    assert stability._rank(np.array([[0.0]]), 1e-9) == 0
    assert stability._rank(np.array([[2.0]]), 1e-9) == 1
    assert stability._rank(np.zeros((0, 0)), 1e-9) == 0


def test_tolerances_scale_with_the_matrix_but_never_below_rtol() -> None:
    assert stability._scale(np.array([[1e-3]])) == 1.0
    assert stability._scale(np.array([[4.0]])) == 4.0
    inv, s, tol = stability.invertibility(np.array([[1e-10]]))
    assert not inv and s == 1e-10 and tol == stability.RTOL
    inv, s, tol = stability.invertibility(np.array([[1e3, 0.0], [0.0, 2e-6]]))
    assert inv and tol == pytest.approx(1e3 * stability.RTOL, rel=1e-15)
